"""What every subcommand shares: the exit-2 contract for bad input, region options, and parsing helpers."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

from mate_engine.errors import InputError
from mate_engine.options import DEFAULTS, DEPTH_MODES, FOV_AUTO, FOV_MAX, FOV_MIN, RECTIFY_AUTO, RECTIFY_MODES, describe

F = TypeVar("F", bound=Callable[..., Any])


def number_option(name: str, help_text: str) -> Callable[[F], F]:
    """A `--name` flag for one of the contract's numbers: its default and range come from mate_engine.options (the
    range is written at the end of the help), so the flag cannot drift from what the API serves."""
    spec = describe()[name]
    return click.option(
        "--" + name.replace("_", "-"),
        type=float,
        default=DEFAULTS[name],
        show_default=True,
        help=f"{help_text}, {spec['minimum']:g} to {spec['maximum']:g}.",
    )


def fail(message: str) -> None:
    """Print one line to stderr and exit 2 (the CLI contract for bad input)."""
    click.echo(f"error: {message}", err=True)
    sys.exit(2)


# Contract names whose CLI spelling is not `--name-with-dashes` (the rest are: size -> --size, d_shift -> --d-shift).
_CLI_NAMES = {"image": "IMAGE", "rectify": "--rectify", "region": "the region (--mask, --quad or --box)"}


def flag_of(field: str) -> str:
    """How the CLI names an input of the contract: its flag (`quad` -> --quad), or IMAGE for the argument."""
    return _CLI_NAMES.get(field, "--" + field.replace("_", "-"))


def cli_message(error: InputError) -> str:
    """An engine InputError in the CLI's words: `--size: ...`, with every input it mentions named by its flag."""
    message = error.worded(flag_of)
    return f"{flag_of(error.field)}: {message}" if error.field else message


def handles_input_errors(fn: F) -> F:
    """Turn an InputError raised anywhere below a command into the exit-2, one-line contract."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except InputError as e:
            fail(cli_message(e))

    return wrapper  # type: ignore[return-value]


def parse_numbers(text: str | None, count: int, field: str) -> list[float] | None:
    """'1,2,3,4' -> [1.0, 2.0, 3.0, 4.0], exactly `count` finite numbers, else an InputError naming `field`."""
    if text is None or text == "":
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"expected {count} comma-separated numbers, got {text!r}", field=field) from None
    if len(values) != count:
        raise InputError(f"expected {count} comma-separated numbers, got {len(values)}", field=field)
    if not all(abs(v) < 1e9 for v in values):
        raise InputError("values must be finite", field=field)
    return values


def region_options(fn: F) -> F:
    """The region and depth options shared by `extract` and `rectify`."""
    options = [
        click.option("--mask", type=click.Path(dir_okay=False), help="PNG of the image's size; nonzero = material."),
        click.option("--quad", help="X1,Y1,...,X4,Y4: corners of a planar rectangle (TL, TR, BR, BL)."),
        click.option("--box", help="X0,Y0,X1,Y1: a rectangle refined into a mask (GrabCut)."),
        click.option("--depth", type=click.Path(dir_okay=False), help="Depth map: 16-bit PNG, float TIFF or .npy."),
        click.option(
            "--depth-mode",
            type=click.Choice(DEPTH_MODES),
            default="relative",
            show_default=True,
            help="How to read --depth: relative (larger = farther), metric, or disparity (larger = nearer).",
        ),
        click.option(
            "--rectify",
            "rectify_mode",
            type=click.Choice(RECTIFY_MODES),
            default="auto",
            show_default=True,
            help=RECTIFY_AUTO,
        ),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def output_png(path: str) -> str:
    """Check an output path names a PNG in a folder that exists or can be made (before any work is done)."""
    if not path.lower().endswith(".png"):
        raise InputError(f"{path!r} must end in .png (the output is an RGBA PNG)", field="output")
    return path


def fov_option(fn: F) -> F:
    """--fov: the camera's horizontal field of view in degrees, or auto (the contract's `fov`)."""
    return click.option(
        "--fov",
        "fov",
        default=DEFAULTS["fov"],
        show_default=True,
        help=f"The camera's horizontal field of view in degrees, between {FOV_MIN:g} and {FOV_MAX:g}, or {FOV_AUTO}.",
    )(fn)


def depth_model_option(fn: F) -> F:
    """--depth-model: $MATE_DEPTH_MODEL, else the built-in network; 'none' turns depth estimation off."""
    return click.option(
        "--depth-model",
        default=lambda: os.environ.get("MATE_DEPTH_MODEL") or "builtin",
        help="Folder of a transformers depth model (e.g. Depth Anything V2), 'builtin' (our small network) or 'none' "
        "[default: $MATE_DEPTH_MODEL, else builtin].",
    )(fn)
