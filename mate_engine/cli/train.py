"""`mate train` (DESIGN section 2)."""

import click


@click.command("train")
def train_command() -> None:
    """Not built yet."""
    raise click.ClickException("mate train is not built yet")
