"""`mate train` (docs/DESIGN.md section 2): train the codec, the depth network or the diffusion model from a preset."""

from __future__ import annotations

import shlex
import sys

import click

from mate_engine.cli.common import handles_input_errors


@click.command("train")
@click.option("--target", type=click.Choice(["diffusion", "codec", "depth"]), required=True, help="What to train.")
@click.option("--preset", type=click.Choice(["tiny", "small", "paper"]), default="tiny", show_default=True)
@click.option(
    "--data",
    required=True,
    help="A folder written by `mate synth`, or render:N to render N samples in memory first.",
)
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Run folder (state, checkpoint).")
@click.option("--steps", type=click.IntRange(min=1), default=None, help="Total steps (default: the preset's).")
@click.option("--resume", is_flag=True, help="Continue the run saved in --out.")
@click.option(
    "--materials", type=click.Path(file_okay=False, exists=True), default=None,
    help="Folders of real maps to mix in (rendering with render:N; and codec crops).",
)  # fmt: skip
@click.option("--hdri", type=click.Path(file_okay=False, exists=True), default=None, help="HDRIs for render:N.")
@click.option(
    "--codec", "codec_dir", type=str, default=None,
    help="Diffusion: a frozen codec checkpoint folder, or 'space_to_depth' for the lossless codec "
    "(default: the preset's; tiny: space_to_depth, small: the shipped codec).",
)  # fmt: skip
@click.option("--batch-size", type=click.IntRange(min=1), default=None, help="Per-process batch (default: preset's).")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=None, help="Learning rate override.")
@click.option("--resolution", type=click.IntRange(min=16), default=None, help="Training crop edge (default: preset's).")
@click.option(
    "--concat-reference/--no-concat-reference", default=None,
    help="Diffusion: also concatenate the condition latent to the main U-Net's input (default: the preset's).",
)  # fmt: skip
@click.option(
    "--init-from", type=click.Path(file_okay=False), default=None,
    help="Diffusion: start from the weights of this checkpoint folder (same layout; fresh optimiser). With --resume "
    "the saved state wins.",
)  # fmt: skip
@click.option(
    "--parts", type=click.Choice(["all", "predictor", "refiner"]), default=None,
    help="Diffusion: train every part; the predictor alone with the rest frozen; or the refiner (both U-Nets) on "
    "the frozen predictor's residual (default: the preset's).",
)  # fmt: skip
@click.option(
    "--augment/--no-augment", default=None,
    help="Diffusion: flips, turns and colour swaps of each training sample (default: the preset's).",
)  # fmt: skip
@click.option(
    "--albedo-variation", type=click.FloatRange(min=0, max=1), default=None, metavar="SPREAD",
    help="Diffusion: vary half the samples' albedo and photo alike by a smooth random field, this std of log "
    "gain (0: none; default: the preset's).",
)  # fmt: skip
@click.option(
    "--foreshorten", type=click.FloatRange(min=0, max=0.8), default=None, metavar="STRONGEST",
    help="Diffusion: squeeze half the training crops' photo and maps alike along a random direction, by a scale "
    "down to 1 - STRONGEST, as an unrectified tilt would (0: none; default: the preset's).",
)  # fmt: skip
@click.option(
    "--residual-warp", type=str, default=None, metavar="CORNER,BEND",
    help="Diffusion: the bounds of each condition's residual distortion, as fractions of the edge (corners, "
    "smooth bend); 0,0 for none (default: the preset's; tiny: 0.005,0.0025).",
)  # fmt: skip
@click.option(
    "--predictor-context", type=click.IntRange(min=0), default=None, metavar="WIDTH",
    help="Diffusion: give the predictor a context of the whole photo, a small CNN of this width over the "
    "reference (0: none; default: the preset's, none).",
)  # fmt: skip
@click.option(
    "--normal-relief-std", type=click.FloatRange(min=0, max=1), default=None, metavar="SPREAD",
    help="Diffusion: leave the normal out of the predictor's structure loss on crops whose true normal X or Y "
    "spreads less than this ([-1, 1] units; 0: only flat ones; default: the preset's, 0).",
)  # fmt: skip
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda (torchrun: one GPU a rank).")
@handles_input_errors
def train_command(
    target: str,
    preset: str,
    data: str,
    out: str,
    steps: int | None,
    resume: bool,
    materials: str | None,
    hdri: str | None,
    codec_dir: str | None,
    batch_size: int | None,
    lr: float | None,
    resolution: int | None,
    concat_reference: bool | None,
    init_from: str | None,
    parts: str | None,
    augment: bool | None,
    albedo_variation: float | None,
    foreshorten: float | None,
    residual_warp: str | None,
    predictor_context: int | None,
    normal_relief_std: float | None,
    seed: int,
    device: str,
) -> None:
    """Train TARGET from PRESET on --data into --out (resumable; metrics in OUT/metrics.jsonl, model in
    OUT/checkpoint). Multi-GPU: torchrun --nproc-per-node N -m service.cli train ..."""
    import contextlib
    import signal

    from mate_engine.training.runner import run_training

    # A stopped container or `kill` sends SIGTERM: treat it like Ctrl-C, so the loop saves its state first.
    with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    from mate_engine.errors import InputError
    from mate_engine.training.augment import FULL_AUGMENT, NO_AUGMENT
    from mate_engine.training.residual_warp import parse_residual_warp

    if residual_warp is not None and target != "diffusion":
        raise InputError("the condition's residual warp applies to --target diffusion only", "residual_warp")
    if predictor_context and target != "diffusion":
        raise InputError("the predictor's context applies to --target diffusion only", "predictor_context")
    if albedo_variation is not None and target != "diffusion":
        raise InputError("the albedo variation applies to --target diffusion only", "albedo_variation")
    if foreshorten is not None and target != "diffusion":
        raise InputError("foreshortening applies to --target diffusion only", "foreshorten")
    if normal_relief_std is not None and target != "diffusion":
        raise InputError("the normal's relief threshold applies to --target diffusion only", "normal_relief_std")
    overrides = {
        "batch_size": batch_size,
        "lr": lr,
        "resolution": resolution,
        "concat_reference": concat_reference,
        "train_parts": parts,
        "augment": None if augment is None else FULL_AUGMENT if augment else NO_AUGMENT,
        "albedo_variation": albedo_variation,
        "foreshorten": foreshorten,
        "residual_warp": None if residual_warp is None else parse_residual_warp(residual_warp),
        "predictor_context": predictor_context,
        "normal_relief_std": normal_relief_std,
    }
    summary = run_training(
        target,
        preset,
        data,
        out,
        steps=steps,
        resume=resume,
        materials=materials,
        hdri=hdri,
        codec_dir=codec_dir,
        init_from=init_from,
        seed=seed,
        device=device,
        overrides=overrides,
        command="mate " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
    )
    click.echo(
        f"trained {target} for {summary['steps']} steps in {summary['wall_seconds']:.0f} s; "
        f"final loss {summary['final_loss']:.4f}; checkpoint in {out}/checkpoint",
        err=True,
    )
