"""Coarse rectification: speed beside cv2.warpPerspective, and accuracy on analytically rendered tilted planes.

    .venv/bin/python bench/rectify.py [--quick]

Speed: the whole-image depth rectification (relative depth, fixed d_shift 0.8 and auto) of a 1 MP and a 4 MP photo,
beside cv2.warpPerspective of the same photo to the rectified output's size, timed in the same process, interleaved,
best of N; once with OpenCV's default threads and once with OpenCV on one thread.
Accuracy: a dot grid on planes tilted 30, 45 and 60 degrees; the residual of the affine fit lattice -> dot centroids
in the rectified image (grid spacings, RMS and max) for metric depth, relative depth with d_shift 0.8, relative
depth with auto, and the quad homography.
The default path (a photo and a region, no depth): material patches on planes tilted 0 to 75 degrees, three fields
of view, six materials (analytic renders: neither network saw them). The geometry each method gives is measured on
a dot grid rendered through the same camera, about 12 dots across the region: none; metric depth; relative depth,
auto shift; the quad; the old default (the built-in network's depth, auto shift); and the default path (the plane
estimated from the material photo, or none when it is not trusted), with its tilt error in degrees. Also: the
default path with a wrong field of view, and its time on a 1 MP photo. Prints tables; writes
bench/results/rectify.json.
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

from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.photo_plane import PlaneEstimate, estimate_plane
from mate_engine.geometry.plane_scene import (
    PlaneScene,
    Texture,
    dot_texture,
    framed_rectangle,
    image_texture,
    lattice_residual,
    render_plane,
)
from mate_engine.geometry.rectify import Rectified, rectify_depth, rectify_none, rectify_plane, rectify_quad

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


DEFAULT_TILTS = (0.0, 15.0, 30.0, 45.0, 60.0, 70.0, 75.0)
DEFAULT_FOVS = (40.0, 55.0, 70.0)
YAWS = (0.0, 10.0, -20.0)  # cycled over the tilts: the tilt's direction varies
MATERIALS = ("tiles", "bricks", "planks", "weave", "terrazzo", "dots")
MATERIAL_SEED = 9001  # not a training seed (training draws from its own data seeds)
DEFAULT_SIZE = (640, 480)
DOTS_ACROSS = 12


def material_texture(name: str) -> Texture:
    """A procedural material's albedo, 1 plane unit a tile; "dots" is the dot grid itself as the photo."""
    if name == "dots":
        return dot_texture(0.2)
    from mate_engine.synth.materials import procedural_material
    from mate_engine.synth.random import SampleRng

    mat = procedural_material(SampleRng(MATERIAL_SEED, sum(map(ord, name))), 512, name)
    return image_texture(mat.albedo.permute(1, 2, 0).numpy().astype(np.float64), 1.0)


def residual_of(result: Rectified) -> float | None:
    """The dot grid's non-affine residual (RMS grid spacings); None when the grid is destroyed (< 6 whole dots)."""
    try:
        return lattice_residual(result.image, result.mask).rms
    except ValueError:
        return None


def region_mask(quad: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(mask, [np.round(quad * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def tilt_error_deg(normal: np.ndarray, scene: PlaneScene) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(normal @ scene.rotation[:, 2]))))))


def default_decision(
    image: np.ndarray, mask: np.ndarray, grid: PlaneScene, intrinsics: Intrinsics
) -> tuple[float | None, PlaneEstimate, float]:
    """The default path's plane estimate on `image` (HxWx3 uint8) over `mask` (HxW bool), the residual its decision
    (rectify by the plane, or leave the region) leaves on the dot grid `grid` seen through the same camera, and the
    estimate's time in ms."""
    start = time.perf_counter()
    est = estimate_plane(image, mask, intrinsics)
    estimate_ms = (time.perf_counter() - start) * 1e3
    if est.trusted and est.normal is not None:
        result = rectify_plane(grid.image, mask, est.normal, intrinsics, axis=est.axis)
    else:
        result = rectify_none(grid.image, mask)
    return residual_of(result), est, estimate_ms


def default_case(
    texture: Texture,
    tilt: float,
    yaw: float,
    fov: float,
    size: tuple[int, int],
    builtin: Any,
    assumed_fov: float | None,
) -> dict[str, Any]:
    """One plane: every method's residual on the dot grid, and the default path's decision and tilt error."""
    photo = render_plane(*size, texture, tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov, distance=3.0)
    half, quad = framed_rectangle(photo)
    mask = region_mask(quad, size)
    grid = render_plane(*size, dot_texture(2 * half / DOTS_ACROSS), tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov)
    intr = photo.intrinsics if assumed_fov is None else Intrinsics.from_fov(*size, assumed_fov)
    default, est, estimate_ms = default_decision(photo.image, mask, grid, intr)
    row: dict[str, Any] = {
        "tilt_deg": tilt,
        "yaw_deg": yaw,
        "fov_deg": fov,
        "assumed_fov_deg": assumed_fov,
        "default": default,
        "trusted": est.trusted,
        "reason": est.reason,
        "tilt_error_deg": None if est.normal is None else tilt_error_deg(est.normal, grid),
        "estimate_ms": estimate_ms,
    }
    if assumed_fov is not None:
        return row
    rel = relative_depth(grid)
    row["none"] = residual_of(rectify_none(grid.image, mask))
    row["metric"] = residual_of(rectify_depth(grid.image, mask, grid.depth, "metric", grid.intrinsics)[0])
    row["relative_auto"] = residual_of(rectify_depth(grid.image, mask, rel, "relative", grid.intrinsics, "auto")[0])
    row["quad"] = residual_of(rectify_quad(grid.image, quad, grid.intrinsics))
    if builtin is not None:  # the previous default: the built-in network's depth of the material photo
        depth = builtin.estimate(photo.image)
        row["builtin_depth"] = residual_of(rectify_depth(grid.image, mask, depth, "relative", grid.intrinsics)[0])
    return row


def default_path(materials: tuple[str, ...], tilts: tuple[float, ...], fovs: tuple[float, ...]) -> list[dict[str, Any]]:
    try:
        from mate_engine.models.depth_net import BuiltinDepthProvider

        builtin: Any = BuiltinDepthProvider()
    except (ImportError, OSError):
        builtin = None
    rows = []
    for name in materials:
        texture = material_texture(name)
        for fov in fovs:
            for i, tilt in enumerate(tilts):
                row = default_case(texture, tilt, YAWS[i % len(YAWS)], fov, DEFAULT_SIZE, builtin, None)
                rows.append({"material": name, **row})
    return rows


def fov_sensitivity(tilts: tuple[float, ...]) -> list[dict[str, Any]]:
    """The default path on tiles seen with a 55 degree lens, told another field of view."""
    texture = material_texture("tiles")
    rows = []
    for assumed in (30.0, 40.0, 55.0, 70.0, 90.0):
        for i, tilt in enumerate(tilts):
            row = default_case(texture, tilt, YAWS[i % len(YAWS)], 55.0, DEFAULT_SIZE, None, assumed)
            rows.append({"material": "tiles", **row})
    return rows


def default_speed(repeats: int) -> list[dict[str, Any]]:
    """The default path (estimate + rectification) on 1 MP photos tilted 45 degrees: tiles (the lines cue decides),
    bricks (the lines decide, loose enough with a framed region to ask the rhythm and the courses to sharpen them:
    the slowest path), dots (the texture-elements cue decides, with its bootstrap) and terrazzo (both fail, the
    texture gradient is tried last), a framed region and the whole photo."""
    from mate_engine.geometry.rectify import rectify_default

    size = SPEED_SIZES["1MP"]
    rows = []
    for name in ("tiles", "bricks", "dots", "terrazzo"):
        photo = render_plane(*size, material_texture(name), tilt_deg=45.0, yaw_deg=10.0, fov_deg=55.0, supersample=1)
        _, quad = framed_rectangle(photo)
        for region, mask in (("framed", region_mask(quad, size)), ("whole", np.ones(size[::-1], bool))):
            times = best_of({"default": partial(rectify_default, photo.image, mask, photo.intrinsics)}, repeats)
            result, _ = rectify_default(photo.image, mask, photo.intrinsics)
            rows.append({"material": name, "region": region, "ms": times["default"], "method": result.method})
    return rows


def fmt(value: float | None) -> str:
    return "destroyed" if value is None else f"{value:.4f}"


def print_default(rows: list[dict[str, Any]]) -> None:
    names = ("none", "metric", "relative_auto", "quad", "builtin_depth", "default")
    print(f"{'material':>9} {'fov':>4} {'tilt':>4} " + " ".join(f"{n:>13}" for n in names) + "  trusted  tilt err")
    for r in rows:
        cells = " ".join(f"{fmt(r.get(n)):>13}" for n in names)
        err = "-" if r["tilt_error_deg"] is None else f"{r['tilt_error_deg']:.2f}"
        print(f"{r['material']:>9} {r['fov_deg']:4.0f} {r['tilt_deg']:4.0f} {cells}  {r['trusted']!s:>7}  {err:>8}")


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per tilt band: cases, default <= 0.05, default worse than none, the default's worst residual."""
    out = {}
    for band, lo, hi in (("0-70", 0.0, 70.0), ("75", 70.5, 90.0)):
        sel = [r for r in rows if lo <= r["tilt_deg"] <= hi]
        ok = [r for r in sel if r["default"] is not None and r["default"] <= 0.05]
        worse = [r for r in sel if r["none"] is not None and (r["default"] is None or r["default"] > r["none"] + 1e-4)]
        out[band] = {
            "cases": len(sel),
            "default_within_0.05": len(ok),
            "default_worse_than_none": len(worse),
            "rectified": sum(r["trusted"] for r in sel),
            "worst_default": max((r["default"] for r in sel if r["default"] is not None), default=None),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and a smaller accuracy render")
    parser.add_argument("--default-only", action="store_true", help="only the default path's tables")
    args = parser.parse_args()
    repeats = 3 if args.quick else 9
    default_rows = default_path(
        MATERIALS[:3] if args.quick else MATERIALS, DEFAULT_TILTS, DEFAULT_FOVS[1:2] if args.quick else DEFAULT_FOVS
    )
    print_default(default_rows)
    summary = summarise(default_rows)
    print(json.dumps(summary, indent=1))
    fov_rows = fov_sensitivity(DEFAULT_TILTS)
    print("\nthe default path on tiles with a 55 degree lens, told another field of view:")
    for assumed in sorted({r["assumed_fov_deg"] for r in fov_rows}):
        cells = " ".join(
            f"{r['tilt_deg']:.0f}:{fmt(r['default'])}{'' if r['trusted'] else '(none)'}"
            for r in fov_rows
            if r["assumed_fov_deg"] == assumed
        )
        print(f"assumed {assumed:4.0f}: {cells}")
    default_timing = default_speed(repeats)
    for t in default_timing:
        print(f"default path, 1 MP {t['material']}, {t['region']} region: {t['ms']:.1f} ms ({t['method']})")
    speed_rows = [] if args.default_only else speed(repeats, None) + speed(repeats, 1)
    accuracy_rows = [] if args.default_only else accuracy((512, 384) if args.quick else ACCURACY_SIZE)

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
        "command": "python bench/rectify.py"
        + (" --quick" if args.quick else "")
        + (" --default-only" if args.default_only else ""),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "opencv_threads": cv2.getNumThreads()},
        "speed": speed_rows,
        "accuracy": accuracy_rows,
        "default_path": {"rows": default_rows, "summary": summary, "fov": fov_rows, "speed_1mp": default_timing},
    }
    if args.default_only and RESULTS.exists():  # keep the last full run's speed and accuracy rows, say whose is which
        previous = json.loads(RESULTS.read_text())
        record = {**previous, "default_path": {**record["default_path"], "command": record["command"]}}
    RESULTS.write_text(json.dumps(record, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
