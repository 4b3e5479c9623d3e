"""`mate synth` (DESIGN section 2)."""

import click


@click.command("synth")
def synth_command() -> None:
    """Not built yet."""
    raise click.ClickException("mate synth is not built yet")
