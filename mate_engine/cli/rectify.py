"""`mate rectify` (DESIGN section 2)."""

import click


@click.command("rectify")
def rectify_command() -> None:
    """Not built yet."""
    raise click.ClickException("mate rectify is not built yet")
