"""The `mate` entry point: the engine's subcommands plus the service's processes.

The service commands import their stacks inside the command, so `mate extract` never loads FastAPI or Celery and
`mate api` never loads torch.
"""

from __future__ import annotations

import click

from mate_engine.cli import engine

main = click.Group(
    name="mate",
    help=engine.help,
    commands=dict(engine.commands),
    context_settings={"help_option_names": ["-h", "--help"]},
)
main = click.version_option(package_name="mate")(main)


if __name__ == "__main__":
    main()
