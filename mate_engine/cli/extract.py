"""`mate extract` (docs/DESIGN.md section 2): a photo and its region -> the zip of tileable PBR maps (section 4)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import click

from mate_engine.cli.common import (
    depth_model_option,
    fov_option,
    handles_input_errors,
    number_option,
    region_options,
)
from mate_engine.errors import InputError
from mate_engine.options import (
    DEFAULTS,
    ENGINES,
    NORMAL_CONVENTIONS,
    SCHEDULERS,
    SIZE_MAX,
    SIZE_MULTIPLE,
    check_options,
)


def output_zip(path: str) -> str:
    """Check the output names a .zip (before any work is done)."""
    if not path.lower().endswith(".zip"):
        raise InputError(f"{path!r} must end in .zip (the output is the result zip)", field="output")
    return path


@click.command("extract")
@click.argument("image", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output zip (docs/DESIGN.md section 4)."
)
@region_options
# The contract's options are free text judged by mate_engine.options (not click.Choice or IntRange), so a wrong
# value gets the one-line exit 2 with the contract's own words rather than click's usage block.
@click.option(
    "--size",
    type=int,
    default=DEFAULTS["size"],
    show_default=True,
    help=f"Output edge in pixels, a multiple of {SIZE_MULTIPLE} (or of a coarser model's granularity) to {SIZE_MAX}.",
)
@click.option("--steps", type=int, default=DEFAULTS["steps"], show_default=True, help="Denoising steps (1 to 1000).")
@click.option(
    "--seed", type=int, default=DEFAULTS["seed"], show_default=True, help="Random seed: same seed, same maps."
)
@click.option("--tileable/--no-tileable", default=DEFAULTS["tileable"], show_default=True, help="Seamless maps.")
@click.option(
    "--fill-highlights/--keep-highlights",
    default=DEFAULTS["fill_highlights"],
    show_default=True,
    help="Fill clipped specular highlights from elsewhere in the region before reading the maps.",
)
@click.option(
    "--normal-convention",
    metavar="[" + "|".join(NORMAL_CONVENTIONS) + "]",
    default=DEFAULTS["normal_convention"],
    show_default=True,
    help="Green channel +Y up (OpenGL, Blender, glTF) or down (DirectX, Unreal).",
)
@click.option(
    "--normal-bits",
    type=int,
    default=DEFAULTS["normal_bits"],
    show_default=True,
    help="normal.png's bit depth: 8 or 16.",
)
@number_option("normal_strength", "How strongly viewers apply the normal map (glTF normalTexture.scale)")
@number_option("height_scale", "Relief of height 0 to 1 in material widths (viewers' displacement; shapes ao.png)")
@click.option(
    "--checkpoint",
    default=lambda: os.environ.get("MATE_CHECKPOINT") or None,
    help="Diffusion checkpoint folder [default: $MATE_CHECKPOINT, else the shipped weights].",
)
@click.option(
    "--device",
    type=click.Choice(["auto", "cpu", "cuda"]),
    default="auto",
    show_default=True,
    help="auto: CUDA when available (half precision), else CPU.",
)
@click.option(
    "--engine",
    metavar="[" + "|".join(ENGINES) + "]",
    default=DEFAULTS["engine"],
    show_default=True,
    help="diffusion: the model; classical: the hand-made method (no model; honours --size and --tileable).",
)
@number_option("guidance", "Classifier-free guidance (1: none)")
@number_option(
    "strength", "How much the diffusion refines the model's prediction (1: from pure noise; 0: the prediction alone)"
)
@click.option("--scheduler", default=DEFAULTS["scheduler"], show_default=True, help=", ".join(SCHEDULERS) + ".")
@click.option(
    "--codec",
    default=None,
    help="Codec folder replacing the checkpoint's (e.g. the 'vae' folder of Stable Diffusion v1.4 on disk).",
)
@depth_model_option
@click.option(
    "--d-shift", default=DEFAULTS["d_shift"], show_default=True, help="Depth shift on [0, 1] depth, or 'auto'."
)
@fov_option
@handles_input_errors
def extract_command(
    image: str,
    output: str,
    mask: str | None,
    quad: str | None,
    box: str | None,
    depth: str | None,
    depth_mode: str,
    rectify_mode: str,
    size: int,
    steps: int,
    seed: int,
    tileable: bool,
    fill_highlights: bool,
    normal_convention: str,
    normal_bits: int,
    normal_strength: float,
    height_scale: float,
    checkpoint: str | None,
    device: str,
    engine: str,
    guidance: float,
    strength: float,
    scheduler: str,
    codec: str | None,
    depth_model: str | None,
    d_shift: str,
    fov: str,
) -> None:
    """Extract tileable PBR maps (albedo, normal, roughness, height) from IMAGE's region into a zip."""
    from mate_engine.geometry.inputs import load_inputs
    from mate_engine.maps import check_export_options, write_material_zip

    out_path = output_zip(output)
    options = {"engine": engine, "size": size, "steps": steps, "seed": seed, "tileable": tileable,
               "fill_highlights": fill_highlights, "normal_convention": normal_convention, "guidance": guidance,
               "strength": strength, "scheduler": scheduler}  # fmt: skip
    check_options(options)  # the contract, before any work (the pipeline adds its model's granularity once loaded)
    check_export_options(normal_bits, normal_strength, height_scale)  # before minutes of work, not after
    image_sha256 = hashlib.sha256(Path(image).read_bytes()).hexdigest() if Path(image).is_file() else ""
    request = load_inputs(
        image,
        mask=mask,
        quad=quad,
        box=box,
        depth=depth,
        depth_mode=depth_mode,  # type: ignore[arg-type]
        mode=rectify_mode,  # type: ignore[arg-type]
        d_shift=d_shift,
        fov_deg=fov,
    )
    del options["engine"]  # ExtractOptions holds the knobs of one engine, not the choice between them
    if engine == "classical":
        result = _classical(request, depth_model, options, image_sha256)
    else:
        result = _diffusion(
            request,
            checkpoint=checkpoint,
            device=device,
            codec=codec,
            depth_model=depth_model,
            options=options,
            image_sha256=image_sha256,
        )
    maps, rgba, info, notes = result.maps, result.rectified.rgba(), result.info, result.notes
    info.normal_bits, info.normal_strength, info.height_scale = normal_bits, normal_strength, height_scale
    write_material_zip(out_path, maps, rgba, info)
    for note in notes:
        click.echo(f"note: {note}", err=True)
    timings = ", ".join(f"{k} {v / 1000:.2f} s" for k, v in info.timings_ms.items())
    w, h = maps.size
    click.echo(f"wrote {out_path} ({w}x{h}; {timings})", err=True)


def _diffusion(
    request: Any,
    *,
    checkpoint: str | None,
    device: str,
    codec: str | None,
    depth_model: str | None,
    options: dict[str, Any],
    image_sha256: str,
) -> Any:
    """Load the pipeline and run it with a progress bar over the stages and the steps (stderr)."""
    from tqdm import tqdm

    from mate_engine.extraction import ExtractOptions
    from mate_engine.pipeline import ExtractionPipeline

    extract_options = ExtractOptions(**options)
    needs_depth = request.depth is None and request.quad is None and request.mode in ("auto", "depth")
    pipeline = ExtractionPipeline.load(
        checkpoint, device=device, codec=codec, depth_model=depth_model if needs_depth else None
    )
    pipeline.check_options(extract_options)
    with tqdm(total=extract_options.steps, desc="rectifying", unit="step", leave=False, disable=None) as bar:

        def progress(stage: str, step: int, total: int) -> None:
            bar.set_description_str(stage)
            if stage == "sampling" and step > 0:
                bar.total = total
                bar.n = step
                bar.refresh()

        return pipeline.run(request, extract_options, progress=progress, image_sha256=image_sha256)


def _classical(request: Any, depth_model: str | None, options: dict[str, Any], image_sha256: str) -> Any:
    """The classical engine (no model) at the asked size, seamless when tileable; its zip has the same contract."""
    from mate_engine.evaluation.baselines import run_classical
    from mate_engine.extraction import ExtractOptions
    from mate_engine.models.depth_net import load_depth_provider

    needs_depth = request.depth is None and request.quad is None and request.mode in ("auto", "depth")
    provider = load_depth_provider(depth_model) if needs_depth else None
    return run_classical(request, ExtractOptions(**options), depth_provider=provider, image_sha256=image_sha256)
