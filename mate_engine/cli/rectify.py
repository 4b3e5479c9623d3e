"""`mate rectify` (docs/DESIGN.md section 2): a region's coarse rectified texture, as an RGBA PNG (alpha = mask)."""

from __future__ import annotations

import click

from mate_engine.cli.common import depth_model_option, fov_option, handles_input_errors, region_options


@click.command("rectify")
@click.argument("image", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output RGBA PNG.")
@region_options
@click.option(
    "--d-shift",
    default="auto",
    show_default=True,
    help="Depth shift on [0, 1] depth (the paper uses 0.8), or 'auto': the shift that makes the region most planar.",
)
@click.option("--sample-scale", type=float, default=1.0, show_default=True, help="Target size over the region's size.")
@fov_option
@depth_model_option
@handles_input_errors
def rectify_command(
    image: str,
    output: str,
    mask: str | None,
    quad: str | None,
    box: str | None,
    depth: str | None,
    depth_mode: str,
    rectify_mode: str,
    d_shift: str,
    sample_scale: float,
    fov: str,
    depth_model: str | None,
) -> None:
    """Rectify IMAGE's region (mask, quad, box or the whole image) into a fronto-parallel texture."""
    from tqdm import tqdm

    from mate_engine.cli.common import output_png
    from mate_engine.geometry.inputs import load_inputs
    from mate_engine.geometry.rectify import rectify_request
    from mate_engine.maps import write_png
    from mate_engine.models.depth_net import load_depth_provider

    out_path = output_png(output)
    with tqdm(total=3, desc="rectify", unit="stage", leave=False, disable=None) as bar:
        bar.set_postfix_str("reading inputs")
        request = load_inputs(
            image,
            mask=mask,
            quad=quad,
            box=box,
            depth=depth,
            depth_mode=depth_mode,  # type: ignore[arg-type]
            mode=rectify_mode,  # type: ignore[arg-type]
            d_shift=d_shift,  # type: ignore[arg-type]
            sample_scale=sample_scale,
            fov_deg=fov,
        )
        bar.update()
        needs_provider = request.depth is None and request.mode in ("auto", "depth") and request.quad is None
        provider = load_depth_provider(depth_model) if needs_provider else None
        bar.set_postfix_str("rectifying")
        bar.update()
        result = rectify_request(request, depth_provider=provider)
        write_png(out_path, result.rgba())
        bar.update()
    for note in result.notes:
        click.echo(f"note: {note}", err=True)
    h, w = result.mask.shape
    shift = f", d_shift {result.d_shift:.3g}" if result.d_shift is not None else ""
    click.echo(f"wrote {out_path} ({w}x{h}, {result.method}{shift})", err=True)
