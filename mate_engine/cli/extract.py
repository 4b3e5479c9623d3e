"""`mate extract` (DESIGN section 2)."""

import click


@click.command("extract")
def extract_command() -> None:
    """Not built yet."""
    raise click.ClickException("mate extract is not built yet")
