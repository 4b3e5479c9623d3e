"""`mate synth` (docs/DESIGN.md section 2): render a synthetic training set of photos and their ground-truth maps."""

from __future__ import annotations

import sys

import click

from mate_engine.cli.common import handles_input_errors


@click.command("synth")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Data set folder (resumable).")
@click.option("--count", required=True, type=int, help="Number of samples (>= 1).")
@click.option("--size", default=256, show_default=True, type=int, help="Image and map edge in pixels (32..2048).")
@click.option("--seed", default=0, show_default=True, type=int, help="Data set seed: same seed, same bytes.")
@click.option("--materials", type=click.Path(), help="Folder of real material folders (default: procedural only).")
@click.option("--hdri", type=click.Path(), help="Folder of .hdr/.exr environments (default: procedural skies).")
@click.option("--batch", default=4, show_default=True, type=int, help="Samples rendered together.")
@click.option("--device", default="cpu", show_default=True, help="torch device, e.g. cpu or cuda.")
@click.option("--threads", default=1, show_default=True, type=int, help="torch CPU threads (run processes to scale).")
@handles_input_errors
def synth_command(
    out: str,
    count: int,
    size: int,
    seed: int,
    materials: str | None,
    hdri: str | None,
    batch: int,
    device: str,
    threads: int,
) -> None:
    """Render COUNT samples (photo, mask, depth, pose and rotated GT maps) into OUT; see docs/SYNTH.md."""
    import torch
    from tqdm import tqdm

    from mate_engine.errors import InputError
    from mate_engine.synth.dataset import check_size, write_dataset

    if count < 1:
        raise InputError(f"count must be at least 1, got {count}", field="count")
    check_size(size)
    if batch < 1:
        raise InputError(f"batch must be at least 1, got {batch}", field="batch")
    torch.set_num_threads(max(1, threads))
    bar: tqdm[None] | None = None

    def advance(n: int) -> None:  # the bar opens on first progress, so a bad input prints only its one line
        nonlocal bar
        if bar is None:
            bar = tqdm(total=count, desc="synth", unit="sample", file=sys.stderr)
        bar.update(n)

    try:
        rendered = write_dataset(
            out, count, size=size, seed=seed, materials_dir=materials, hdri_dir=hdri, batch=batch, device=device,
            progress=advance,
        )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    click.echo(f"{out}: {count} samples ({rendered} rendered now, {count - rendered} already there)", err=True)
