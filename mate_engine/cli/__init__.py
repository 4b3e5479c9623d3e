"""The engine's subcommands as one click group (docs/DESIGN.md section 2, a contract).

One module a subcommand, so each stays small; every module imports only click at the top and loads torch inside the
command, so `mate --help` and the service's commands start fast.
"""

import click

from mate_engine.cli.eval import eval_command
from mate_engine.cli.extract import extract_command
from mate_engine.cli.rectify import rectify_command
from mate_engine.cli.synth import synth_command
from mate_engine.cli.train import train_command


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mate")
def engine() -> None:
    """MatE: tileable PBR materials (albedo, normal, roughness, height) from one photo."""


engine.add_command(extract_command)
engine.add_command(rectify_command)
engine.add_command(synth_command)
engine.add_command(train_command)
engine.add_command(eval_command)
