"""Synthetic data throughput and a contact sheet to look at.

    .venv/bin/python bench/synth.py [--count 16] [--sizes 256 512] [--materials DIR] [--hdri DIR]

Measures samples per second of the whole per-sample path that `mate synth` runs (scene drawing, material
generation or loading, ray casting, shading, film, ground truth, PNG encoding; not the disk), at each size, for
procedural-only data and, when the real folders exist, for real materials under real HDRIs. The baseline beside
each number is the same work rendered one sample per batch instead of four. Caches (prefiltered HDRIs and the
procedural sky pool) are filled first and timed apart: they are a one-off cost per process.

Writes bench/results/synth.json, the contact sheet bench/results/synth_sheet.png (16 samples: photo, mask, depth,
then the GT albedo, normal, roughness, height) and a small copy for the README at docs/images/synth_sheet.png.
The CPU is shared with other work: the load average is recorded beside the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mate_engine.synth.dataset import encode_sample  # noqa: E402
from mate_engine.synth.render import Sample, SynthConfig, SynthRenderer  # noqa: E402

REAL = Path("/work/shared/data/real")


def throughput(renderer: SynthRenderer, start: int, count: int, batch: int) -> tuple[float, float]:
    """(samples per wall-clock second, samples per CPU second of this process) over `count` new samples rendered
    `batch` at a time and encoded as the writer does. With one thread on a busy shared CPU, the second is what an
    idle core would give; the first is what this machine gave at the time."""
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(start, start + count, batch):
        for sample in renderer.render(list(range(i, min(i + batch, start + count)))):
            encode_sample(sample)
    return count / (time.perf_counter() - t0), count / (time.process_time() - c0)


def sheet_row(sample: Sample, tile: int) -> np.ndarray:
    """One row of the contact sheet: photo, mask over the photo, depth, GT albedo, normal, roughness, height."""

    def fit(img: np.ndarray) -> np.ndarray:
        img = np.clip(img, 0, 1)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        return cv2.resize(img.astype(np.float32), (tile, tile), interpolation=cv2.INTER_AREA)

    photo = sample.image.astype(np.float32) / 255
    overlay = photo * 0.35 + 0.65 * sample.mask[..., None] * np.array([1.0, 0.55, 0.1]) * photo.mean()
    overlay = np.where(sample.mask[..., None], photo * 0.6 + 0.4 * np.array([1.0, 0.6, 0.1]), photo * 0.35)
    d = sample.depth
    depth = np.where(d > 0, 1 - (d - d[d > 0].min()) / max(np.ptp(d[d > 0]), 1e-6), 0) if (d > 0).any() else d
    m = sample.maps
    tiles = [photo, overlay, depth * 0.9 + 0.1 * (d > 0), m.albedo, m.normal * 0.5 + 0.5, m.roughness, m.height]
    row = np.concatenate([fit(t) for t in tiles], axis=1)
    label = f"{sample.meta['material']['name'][:22]} | {sample.meta['hdri'][:22]}"
    cv2.putText(row, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (1, 1, 1), 1, cv2.LINE_AA)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--materials", default=str(REAL / "materials") if (REAL / "materials").is_dir() else None)
    parser.add_argument("--hdri", default=str(REAL / "hdri") if (REAL / "hdri").is_dir() else None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    sources: list[tuple[str, str | None, str | None]] = [("procedural", None, None)]
    if args.materials and args.hdri:
        sources.append(("real", args.materials, args.hdri))
    results: list[dict[str, Any]] = []
    columns = ("wall /s", "CPU /s", "b1 wall", "b1 CPU")
    print(f"{'size':>5} {'data':>11} " + " ".join(f"{c:>8}" for c in columns) + f" {'caches s':>9} {'load':>5}")
    for size in args.sizes:
        for name, mats, hdris in sources:
            renderer = SynthRenderer(SynthConfig(size=size), args.seed, mats, hdris)
            t0 = time.perf_counter()
            renderer.warm_up()
            caches = time.perf_counter() - t0
            throughput(renderer, 0, 4, 4)  # first materials, LUTs
            fast, fast_cpu = throughput(renderer, 1000, args.count, 4)
            slow, slow_cpu = throughput(renderer, 2000, args.count, 1)
            load = os.getloadavg()[0]
            results.append(
                {"size": size, "data": name, "samples_per_s_batch4": fast, "samples_per_cpu_s_batch4": fast_cpu,
                 "samples_per_s_batch1": slow, "samples_per_cpu_s_batch1": slow_cpu, "cache_fill_s": caches,
                 "count": args.count, "load_average_1min": load}
            )  # fmt: skip
            print(
                f"{size:>5} {name:>11} {fast:>8.2f} {fast_cpu:>8.2f} {slow:>8.2f} {slow_cpu:>8.2f} {caches:>9.1f}"
                f" {load:>5.1f}"
            )

    # Contact sheet: 16 samples at 256, half procedural, half real when available.
    tile = 160
    rows = []
    for _, mats, hdris in sources:
        renderer = SynthRenderer(SynthConfig(size=256), args.seed + 1, mats, hdris)
        n = 16 // len(sources)
        for s in renderer.render(list(range(0, 4 * n, 4))):  # every 4th: a new material each row
            rows.append(sheet_row(s, tile))
    header = np.ones((22, tile * 7, 3), np.float32) * 0.15
    for k, text in enumerate(["photo", "mask", "depth", "albedo", "normal", "roughness", "height"]):
        cv2.putText(header, text, (k * tile + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (1, 1, 1), 1, cv2.LINE_AA)
    half = (len(rows) + 1) // 2
    left = np.concatenate([header, *rows[:half]], axis=0)
    right = np.concatenate([header, *rows[half:]], axis=0)
    sheet = (np.concatenate([left, np.ones((left.shape[0], 8, 3)), right], axis=1) * 255).astype(np.uint8)
    out_dir = ROOT / "bench" / "results"
    out_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_dir / "synth_sheet.png"), sheet[..., ::-1])
    # The README copy: half size, a 256-colour palette (photos survive it well), under 500 KB.
    small = Image.fromarray(sheet).resize((sheet.shape[1] // 2, sheet.shape[0] // 2), Image.Resampling.LANCZOS)
    (ROOT / "docs" / "images").mkdir(parents=True, exist_ok=True)
    palette = small.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    palette.save(ROOT / "docs" / "images" / "synth_sheet.png", optimize=True)
    meta = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "torch": torch.__version__,
    }
    (out_dir / "synth.json").write_text(json.dumps({"results": results, "machine": meta}, indent=1))
    print(f"sheet: {out_dir / 'synth_sheet.png'}; docs copy: docs/images/synth_sheet.png")


if __name__ == "__main__":
    main()
