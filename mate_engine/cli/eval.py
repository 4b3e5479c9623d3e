"""`mate eval` (DESIGN section 2)."""

import click


@click.command("eval")
def eval_command() -> None:
    """Not built yet."""
    raise click.ClickException("mate eval is not built yet")
