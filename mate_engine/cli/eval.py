"""`mate eval` (docs/DESIGN.md section 2): an engine against ground truth, per map, beside the identity and classical
baselines; a Markdown report on stdout (or --markdown FILE) and JSON with --json."""

from __future__ import annotations

import json

import click

from mate_engine.cli.common import handles_input_errors
from mate_engine.options import STRENGTH_MAX, STRENGTH_MIN


@click.command("eval")
@click.option("--data", required=True, type=click.Path(file_okay=False), help="A folder written by `mate synth`.")
@click.option(
    "--checkpoint", type=click.Path(file_okay=False), default=None,
    help="Diffusion checkpoint folder (default: the shipped one).",
)  # fmt: skip
@click.option(
    "--engine", type=click.Choice(["diffusion", "classical", "identity"]), default="diffusion", show_default=True,
    help="What to evaluate; the identity and classical baselines are always reported beside it.",
)  # fmt: skip
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Write the full report here.")
@click.option("--markdown", "md_out", type=click.Path(dir_okay=False), default=None, help="Write the tables here.")
@click.option(
    "--all-samples", is_flag=True,
    help="Also use samples with procedural materials or skies (default: only real materials under HDRI files).",
)  # fmt: skip
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Evaluate at most this many samples.")
@click.option(
    "--skip", type=click.IntRange(min=0), default=0, show_default=True,
    help="Leave out the first this many samples (--skip 24 --limit 24: the held-out photos that choose the "
    "pipeline's settings, docs/TRAINING.md).",
)  # fmt: skip
@click.option("--steps", type=click.IntRange(min=1), default=None, help="Diffusion steps (default: the pipeline's).")
@click.option("--size", type=click.IntRange(min=16), default=None, help="Output size (default: the pipeline's).")
@click.option(
    "--strength", type=click.FloatRange(STRENGTH_MIN, STRENGTH_MAX), default=None,
    help="Diffusion refinement strength (default: the pipeline's; see mate extract --strength).",
)  # fmt: skip
@click.option(
    "--depth-model", default="builtin", show_default=True,
    help="Depth provider for rectification: builtin, a transformers folder, or none.",
)  # fmt: skip
@click.option(
    "--geometry", type=click.Choice(["default", "exact"]), default="default", show_default=True,
    help="What the engines are given: the photo and its mask (default: the product's default geometry path), or "
    "also the render's metric depth (exact: the output is in the truth's frame).",
)  # fmt: skip
@click.option(
    "--sheet", "sheet_out", type=click.Path(dir_okay=False), default=None,
    help="Write a contact sheet PNG here: per sample the photo, then the truth's, the engine's and the classical "
    "baseline's four maps.",
)  # fmt: skip
@click.option("--sheet-rows", type=click.IntRange(min=1), default=6, show_default=True, help="Samples on the sheet.")
@handles_input_errors
def eval_command(
    data: str,
    checkpoint: str | None,
    engine: str,
    json_out: str | None,
    md_out: str | None,
    all_samples: bool,
    limit: int | None,
    skip: int,
    steps: int | None,
    size: int | None,
    strength: float | None,
    depth_model: str,
    geometry: str,
    sheet_out: str | None,
    sheet_rows: int,
) -> None:
    """Evaluate ENGINE on the synthetic set in --data (held-out materials and HDRIs, rendered by mate synth)."""
    from mate_engine.errors import InputError
    from mate_engine.evaluation.report import default_engines, evaluate, load_eval_samples, markdown
    from mate_engine.maps import atomic_path
    from mate_engine.models.depth_net import load_depth_provider
    from mate_engine.runtime import flush_denormals

    flush_denormals()

    samples = load_eval_samples(data, real_only=not all_samples, limit=None if limit is None else skip + limit)
    if not samples:
        raise InputError(
            f"{data!r} holds no samples with real materials under HDRI files (add --all-samples to use all)", "data"
        )
    if skip >= len(samples):
        raise InputError(f"--skip {skip} leaves no samples ({len(samples)} to evaluate in {data!r})", "skip")
    samples = samples[skip:]
    provider = load_depth_provider(depth_model)
    engines = default_engines(engine, checkpoint, steps, size, samples, provider, strength)
    report = evaluate(
        samples, engines, provider, geometry="exact" if geometry == "exact" else "default",
        sheet_rows=sheet_rows if sheet_out else 0,
    )  # fmt: skip
    report.info.update(
        {"data": data, "checkpoint": checkpoint or "shipped", "depth_model": depth_model, "skipped": skip}
    )
    text = markdown(report, title=f"Evaluation on {data}")
    if md_out:
        with atomic_path(md_out) as tmp:
            tmp.write_text(text)
    click.echo(text)
    if sheet_out:
        from mate_engine.evaluation.contact_sheet import contact_sheet
        from mate_engine.maps import write_png

        write_png(sheet_out, contact_sheet(report.sheet))
        click.echo(f"contact sheet: {sheet_out}", err=True)
    if json_out:
        with atomic_path(json_out) as tmp:
            tmp.write_text(json.dumps(report.to_json(), indent=1) + "\n")
