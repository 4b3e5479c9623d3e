"""Extraction: time per stage and peak memory; the loop's overhead; cached vs per-step reference; windowed memory.

    .venv/bin/python bench/extract.py [--quick] [--steps N] [--threads N]

Random-init checkpoints (timing and memory do not depend on the weights): `tiny` with the tiny 4x codec, `small`
with the 8x codec preset (`wide8`, the SD VAE's factor). The photo is procedural (640x480) with a quad region
(homography rectification), so the rectifying stage is the real one.

1. Stages: `ExtractionPipeline.run` for tiny and small at 256 and 512 px, each in its own process so that the peak
   resident memory (sampled every 2 ms during the run, minus the RSS before it) belongs to that case alone.
2. Loop overhead: the sampler's time over (steps x one main-U-Net pass at the same size), interleaved in one
   process, best of N.
3. Cached vs per-step reference: the sampler with the reference run once (cached) or at every step (per_step), on
   one model in one process, interleaved, best of N; the reference latent is the output's size (as in training).
4. Windows: peak memory of a 1024 px extraction with windows over 512 px, over a 512 px one (one window), each in
   its own process.

The CPU is shared with other work; times are best-of-N where repeated, and the load average is recorded.
Prints a table; writes bench/results/extract.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "extract.json"
CODEC_FOR = {"tiny": "tiny", "small": "wide8"}


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class PeakRSS:
    """Samples this process's resident memory every 2 ms while inside; `peak - before` is what the work took."""

    def __enter__(self) -> PeakRSS:
        self.before = rss_bytes()
        self.peak = self.before
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def _poll(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_bytes())
            time.sleep(0.002)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_bytes())

    @property
    def delta_mb(self) -> float:
        return (self.peak - self.before) / 2**20


def photo(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 640x480 procedural photo (tiles and noise) and a quad around most of it."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:480, 0:640]
    tiles = ((xx // 40 + yy // 40) % 2).astype(np.float32)
    image = np.clip(0.3 + 0.4 * tiles[..., None] + 0.1 * rng.standard_normal((480, 640, 3)), 0, 1)
    quad = np.array([[80, 60], [560, 90], [600, 430], [40, 400]], np.float64)
    return (image * 255).astype(np.uint8), quad


def checkpoint_for(preset: str, root: Path) -> Path:
    from mate_engine.checkpoint import save_random_checkpoint

    folder = root / preset
    if not (folder / "config.json").is_file():
        save_random_checkpoint(folder, preset=preset, codec=CODEC_FOR[preset], reference_size=256)  # type: ignore[arg-type]
    return folder


def request() -> Any:
    from mate_engine.geometry.inputs import RectifyRequest
    from mate_engine.geometry.region import mask_from_quad

    image, quad = photo()
    mask = mask_from_quad(quad, image.shape[1], image.shape[0])
    return RectifyRequest(image=image, mask=mask, quad=quad, mode="quad")


# ---------------------------------------------------------------------------------------------------------------
# Cases run in a child process each (clean peak memory)


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    import torch

    from mate_engine.extraction import ExtractOptions
    from mate_engine.pipeline import ExtractionPipeline

    torch.set_num_threads(case["threads"])
    pipeline = ExtractionPipeline.load(case["checkpoint"])
    options = ExtractOptions(
        size=case["size"], steps=case["steps"], window=case.get("window"), reference_size=case["reference_size"]
    )
    # First-call costs (kernel selection per shape, allocator growth) out of the measurement.
    pipeline.run(request(), ExtractOptions(size=pipeline.size_multiple * 2, steps=1, reference_size=64))
    with PeakRSS() as mem:
        result = pipeline.run(request(), options)
    return {
        **{k: v for k, v in case.items() if k != "checkpoint"},
        "timings_ms": result.info.timings_ms,
        "total_ms": sum(result.info.timings_ms.values()),
        "peak_rss_delta_mb": mem.delta_mb,
        "rss_before_mb": mem.before / 2**20,
        "parameters": pipeline.model.parameter_counts(),
    }


def loop_overhead(checkpoint: Path, size: int, steps: int, repeats: int, threads: int) -> dict[str, Any]:
    """The sampler's time over (steps x one main-U-Net pass as the loop makes it: the output's latent size, the
    reference's features injected, circular padding as when tileable), interleaved in one process, best of N (the
    load of a shared CPU changes within seconds, so the two are measured side by side)."""
    import torch

    from mate_engine.pipeline import ExtractionPipeline
    from mate_engine.sampling.sampler import SamplerSettings, sample
    from mate_engine.sampling.tiling import circular_padding

    torch.set_num_threads(threads)
    pipeline = ExtractionPipeline.load(checkpoint)
    model = pipeline.model
    edge = size // int(pipeline.codec.downsample_factor)
    reference = torch.randn(1, model.config.latent_channels, edge, edge)
    x = torch.randn(1, model.config.map_channels, edge, edge)
    condition, mask = torch.randn(1, model.config.latent_channels, edge, edge), torch.ones(1, 1, edge, edge)
    settings = SamplerSettings(steps=steps)

    def passes() -> None:
        with torch.no_grad(), circular_padding(model.main):
            features = model.encode_reference(reference)  # the loop computes these once too
            concat = None
            if model.config.concat_reference:  # so is the aligned condition (and the predictor's maps)
                padding = circular_padding(model.predictor) if model.predictor is not None else nullcontext()
                with padding:
                    concat, _ = model.aligned_condition(condition, mask)
            for _ in range(steps):
                model.denoise(x, 500, features, concat)

    def loop() -> None:
        sample(
            model, reference, None, (edge, edge), settings, torch.Generator().manual_seed(0),
            concat_latent=condition, concat_mask=mask,
        )  # fmt: skip

    best = {"passes": float("inf"), "loop": float("inf")}
    for _ in range(repeats):
        for name, fn in (("passes", passes), ("loop", loop)):
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], (time.perf_counter() - t) * 1e3)
    return {"size": size, "steps": steps, "loop_ms": best["loop"], "passes_ms": best["passes"],
            "overhead": best["loop"] / best["passes"]}  # fmt: skip


def child(case: dict[str, Any]) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, __file__, "--case", json.dumps(case)], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"case {case} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------------------------
# Cached vs per-step reference (one process)


def reference_speedup(checkpoint: Path, size: int, steps: int, repeats: int, threads: int) -> dict[str, Any]:
    import torch

    from mate_engine.pipeline import ExtractionPipeline
    from mate_engine.sampling.sampler import SamplerSettings, sample

    torch.set_num_threads(threads)
    pipeline = ExtractionPipeline.load(checkpoint)
    model = pipeline.model
    edge = size // int(pipeline.codec.downsample_factor)
    reference = torch.randn(1, model.config.latent_channels, edge, edge)
    settings = SamplerSettings(steps=steps)
    best = {"cached": float("inf"), "per_step": float("inf")}
    for _ in range(repeats):
        for mode in best:
            model.config.reference_mode = mode  # type: ignore[assignment]
            t = time.perf_counter()
            sample(model, reference, None, (edge, edge), settings, torch.Generator().manual_seed(0))
            best[mode] = min(best[mode], (time.perf_counter() - t) * 1e3)
    speedup = best["per_step"] / best["cached"]
    return {"size": size, "steps": steps, **{f"{k}_ms": v for k, v in best.items()}, "speedup": speedup}


# ---------------------------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny only, fewer steps (a smoke run)")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: steadier on a shared CPU)")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(json.loads(args.case))))
        return

    presets = ["tiny"] if args.quick else ["tiny", "small"]
    steps = 3 if args.quick else args.steps
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        checkpoints = {p: checkpoint_for(p, Path(tmp)) for p in presets}
        stages = []
        for preset in presets:
            for size in (256, 512):
                case = {"preset": preset, "size": size, "steps": steps, "threads": args.threads,
                        "reference_size": 256, "window": 512, "checkpoint": str(checkpoints[preset])}  # fmt: skip
                stages.append(child(case))
                print(f"  stages {preset} {size}: {stages[-1]['total_ms'] / 1000:.1f} s", file=sys.stderr)
        windows = []
        for preset in presets:
            for size in (512, 1024):
                case = {"preset": preset, "size": size, "steps": 2, "threads": args.threads, "reference_size": 256,
                        "window": 512, "checkpoint": str(checkpoints[preset])}  # fmt: skip
                windows.append(child(case))
                print(f"  windows {preset} {size}: {windows[-1]['peak_rss_delta_mb']:.0f} MB", file=sys.stderr)
        speedups = [reference_speedup(checkpoints[p], 256, steps, 3, args.threads) for p in presets]
        overheads = [loop_overhead(checkpoints[p], 256, steps, 3, args.threads) for p in presets]

    memory_ratio = {
        p: next(w for w in windows if w["preset"] == p and w["size"] == 1024)["peak_rss_delta_mb"]
        / next(w for w in windows if w["preset"] == p and w["size"] == 512)["peak_rss_delta_mb"]
        for p in presets
    }
    report = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "threads": args.threads,
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "steps": steps,
        "stages": stages,
        "windows": windows,
        "window_memory_ratio_1024_over_512": memory_ratio,
        "reference_speedup": dict(zip(presets, speedups, strict=True)),
        "loop_overhead": dict(zip(presets, overheads, strict=True)),
        "targets": {"loop_overhead": "<= 1.15", "reference_speedup": ">= 1.6", "window_memory_ratio": "<= 1.5"},
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2))
    print_table(report)


def print_table(report: dict[str, Any]) -> None:
    names = ["rectifying", "encoding", "sampling", "decoding", "packaging"]
    print(f"steps {report['steps']}, torch threads {report['machine']['threads']}, "
          f"load average {report['machine']['loadavg_before'][0]:.1f} (shared CPU)")  # fmt: skip
    print("| preset | px | " + " | ".join(f"{n} ms" for n in names) + " | peak MB |")
    print("|---|---|" + "---|" * (len(names) + 1))
    for row in report["stages"]:
        t = row["timings_ms"]
        cells = [f"{t[n]:.0f}" for n in names]
        cells.append(f"{row['peak_rss_delta_mb']:.0f}")
        print(f"| {row['preset']} | {row['size']} | " + " | ".join(cells) + " |")
    print()
    print("| preset | output | steps | loop ms | steps x U-Net pass ms | overhead |")
    print("|---|---|---|---|---|---|")
    for preset, o in report["loop_overhead"].items():
        print(f"| {preset} | {o['size']} px | {o['steps']} | {o['loop_ms']:.0f} | {o['passes_ms']:.0f} | "
              f"{o['overhead']:.3f} |")  # fmt: skip
    print()
    print("| preset | reference | cached ms | per-step ms | speed-up |")
    print("|---|---|---|---|---|")
    for preset, s in report["reference_speedup"].items():
        print(f"| {preset} | {s['size']} px | {s['cached_ms']:.0f} | {s['per_step_ms']:.0f} | {s['speedup']:.2f}x |")
    print()
    print("| preset | 512 px peak MB | 1024 px (windows of 512) peak MB | ratio |")
    print("|---|---|---|---|")
    for preset, ratio in report["window_memory_ratio_1024_over_512"].items():
        rows = {w["size"]: w["peak_rss_delta_mb"] for w in report["windows"] if w["preset"] == preset}
        print(f"| {preset} | {rows[512]:.0f} | {rows[1024]:.0f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
