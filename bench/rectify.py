"""Coarse rectification: speed beside cv2.warpPerspective, and accuracy on analytically rendered tilted planes.

    .venv/bin/python bench/rectify.py [--quick]

Speed: the whole-image depth rectification (relative depth, fixed d_shift 0.8 and auto) of a 1 MP and a 4 MP photo,
beside cv2.warpPerspective of the same photo to the rectified output's size, timed in the same process, interleaved,
best of N; once with OpenCV's default threads and once with OpenCV on one thread.
Accuracy: a dot grid on planes tilted 30, 45 and 60 degrees; the residual of the affine fit lattice -> dot centroids
in the rectified image (grid spacings, RMS and max) for metric depth, relative depth with d_shift 0.8, relative
depth with auto, and the quad homography. Prints a table; writes bench/results/rectify.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mate_engine.geometry.plane_scene import PlaneScene, dot_texture, lattice_residual, render_plane
from mate_engine.geometry.rectify import rectify_depth, rectify_quad

RESULTS = Path(__file__).resolve().parent / "results" / "rectify.json"
SPEED_SIZES = {"1MP": (1152, 864), "4MP": (2304, 1728)}
TILTS = (30.0, 45.0, 60.0)
ACCURACY_SIZE = (1024, 768)
FOV_DEG = 45.0


def relative_depth(scene: PlaneScene) -> np.ndarray:
    """An arbitrary affine map of Z (larger = farther): what a relative depth estimator gives."""
    return np.where(scene.hit, 5.0 * scene.depth + 2.0, 0.0).astype(np.float32)


def best_of(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Milliseconds, the best of `repeats` interleaved rounds (the machine is shared; the minimum is the signal)."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], (time.perf_counter() - t) * 1e3)
    return best


def speed(repeats: int, threads: int | None) -> list[dict[str, Any]]:
    """Timings with OpenCV's default thread pool (threads None) or pinned to `threads` (1: both sides on one core,
    the fairer comparison on a shared machine: the NumPy parts of rectification run on one core anyway)."""
    default_threads = cv2.getNumThreads()
    if threads is not None:
        cv2.setNumThreads(threads)
    rows = []
    try:
        rows = _speed_rows(repeats, cv2.getNumThreads())
    finally:
        cv2.setNumThreads(default_threads)
    return rows


def _speed_rows(repeats: int, threads: int) -> list[dict[str, Any]]:
    rows = []
    for label, (w, h) in SPEED_SIZES.items():
        scene = render_plane(w, h, dot_texture(0.1), tilt_deg=45.0, fov_deg=FOV_DEG, distance=3.0, supersample=1)
        rel = relative_depth(scene)
        depth_08 = partial(rectify_depth, scene.image, scene.hit, rel, "relative", scene.intrinsics, 0.8)
        depth_auto = partial(rectify_depth, scene.image, scene.hit, rel, "relative", scene.intrinsics, "auto")
        out_h, out_w = depth_08()[0].mask.shape
        # the same photo warped to the same output size: the exact-homography baseline
        quad = scene.quad(1.0, 0.75).astype(np.float32)
        dst = np.array([[0, 0], [out_w - 1, 0], [out_w - 1, out_h - 1], [0, out_h - 1]], np.float32)
        homography = cv2.getPerspectiveTransform(quad, dst)
        times = best_of(
            {
                "warp": partial(cv2.warpPerspective, scene.image, homography, (out_w, out_h), flags=cv2.INTER_LINEAR),
                "depth_0.8": depth_08,
                "depth_auto": depth_auto,
            },
            repeats,
        )
        rows.append(
            {
                "size": label,
                "opencv_threads": threads,
                "input": [w, h],
                "output": [out_w, out_h],
                "warp_ms": times["warp"],
                "rectify_ms": times["depth_0.8"],
                "rectify_auto_ms": times["depth_auto"],
                "ratio": times["depth_0.8"] / times["warp"],
                "ratio_auto": times["depth_auto"] / times["warp"],
            }
        )
    return rows


def accuracy(size: tuple[int, int]) -> list[dict[str, Any]]:
    rows = []
    for tilt in TILTS:
        scene = render_plane(*size, dot_texture(0.2), tilt_deg=tilt, yaw_deg=10.0, fov_deg=FOV_DEG, distance=3.0)
        rel = relative_depth(scene)
        z = scene.depth[scene.hit]
        methods: dict[str, Callable[[], Any]] = {
            "metric": partial(rectify_depth, scene.image, scene.hit, scene.depth, "metric", scene.intrinsics),
            "relative_0.8": partial(rectify_depth, scene.image, scene.hit, rel, "relative", scene.intrinsics, 0.8),
            "relative_auto": partial(rectify_depth, scene.image, scene.hit, rel, "relative", scene.intrinsics, "auto"),
            "quad": partial(lambda s: (rectify_quad(s.image, s.quad(1.2, 0.9), s.intrinsics), None), scene),
        }
        photo = lattice_residual(scene.image)
        row: dict[str, Any] = {
            "tilt_deg": tilt,
            "true_shift": float(z.min() / (z.max() - z.min())),
            "photo_rms": photo.rms,
        }
        for name, fn in methods.items():
            result = fn()[0]
            fit = lattice_residual(result.image, result.mask)
            row[name] = {"rms": fit.rms, "max": fit.max, "dots": fit.count, "d_shift": result.d_shift}
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and a smaller accuracy render")
    args = parser.parse_args()
    repeats = 3 if args.quick else 9
    speed_rows = speed(repeats, None) + speed(repeats, 1)
    accuracy_rows = accuracy((512, 384) if args.quick else ACCURACY_SIZE)

    header = f"{'size':>5} {'threads':>7} {'output':>10} {'warp ms':>8} {'rect ms':>8} {'ratio':>6} {'auto ms':>8}"
    print(header + f" {'ratio':>6}")
    for r in speed_rows:
        out = f"{r['output'][0]}x{r['output'][1]}"
        print(
            f"{r['size']:>5} {r['opencv_threads']:>7} {out:>10} {r['warp_ms']:8.2f} {r['rectify_ms']:8.2f}"
            f" {r['ratio']:6.1f} {r['rectify_auto_ms']:8.2f} {r['ratio_auto']:6.1f}"
        )
    print()
    names = ("metric", "relative_0.8", "relative_auto", "quad")
    print(f"{'tilt':>5} {'shift*':>7} {'photo':>7} " + " ".join(f"{n:>22}" for n in names))
    for r in accuracy_rows:
        cells = " ".join(f"{r[n]['rms']:10.4f} (max {r[n]['max']:6.3f})" for n in names)
        print(f"{r['tilt_deg']:5.0f} {r['true_shift']:7.3f} {r['photo_rms']:7.3f} {cells}")
    print("residual: RMS grid spacings of the affine fit (max in brackets); shift*: relative depth's true d_shift")

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "command": "python bench/rectify.py" + (" --quick" if args.quick else ""),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "opencv_threads": cv2.getNumThreads()},
        "speed": speed_rows,
        "accuracy": accuracy_rows,
    }
    RESULTS.write_text(json.dumps(record, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
