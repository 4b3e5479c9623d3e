"""The default geometry path on renders of real materials: how far off the photo's plane is, and whether the
decision left the region better than no rectification.

    .venv/bin/python bench/rectify_real.py --data data/eval512 [--limit 48]

`bench/rectify.py` measures the default path on analytic, flat planes of procedural materials. This one takes the
photos of a `mate synth` folder (real materials under HDRIs, on gently curved surfaces) and, for each, the region's
best plane through its rendered metric depth as the truth (least squares on the camera-space points; the surface's
bend is what that plane leaves). It reports the default path's cue and decision, the angle between its normal and
the truth's, and the residual it leaves (`photo_plane.predicted_residual`: a lattice regular on the true plane,
PREDICT_GRID steps across the region, through the estimate's homography; RMS non-affine grid spacings) beside
leaving the region as it is. Prints a table and writes bench/results/rectify_real.json (or --json).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from mate_engine.evaluation.report import EvalSample, load_eval_samples
from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.photo_plane import estimate_plane, predicted_residual, region_grid, region_pixels
from mate_engine.geometry.planarity import cloud, fit_plane, subsample

RESULTS = Path(__file__).parent / "results" / "rectify_real.json"
DEFAULT_DATA = "data/eval512"  # the held-out renders of docs/TRAINING.md


def true_normal(sample: EvalSample, intrinsics: Intrinsics) -> tuple[np.ndarray, float]:
    """The region's best plane through the rendered depth (`planarity.fit_plane` of its unprojected points): (unit
    normal facing away from the camera, the surface's bend as the RMS distance to that plane over the RMS distance
    of the points from their centroid)."""
    ys, xs = np.nonzero(sample.mask & (sample.depth > 0))
    pick = subsample(len(xs))
    xn, yn = (xs[pick] - intrinsics.cx) / intrinsics.fx, (ys[pick] - intrinsics.cy) / intrinsics.fy
    points = cloud(sample.depth[ys[pick], xs[pick]].astype(np.float64), xn, yn, "metric", 0.0)
    plane = fit_plane(points)
    offsets = points - plane.origin
    bend = math.sqrt(float(np.mean((offsets @ plane.normal) ** 2)) / float(np.mean(np.sum(offsets**2, axis=1))))
    return plane.normal, bend


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def measure(sample: EvalSample) -> dict[str, Any]:
    h, w = sample.mask.shape
    intrinsics = Intrinsics.from_fov(w, h, sample.fov_deg)
    truth, bend = true_normal(sample, intrinsics)
    start = time.perf_counter()
    est = estimate_plane(sample.image, sample.mask, intrinsics)
    estimate_ms = (time.perf_counter() - start) * 1e3
    pix = region_pixels(sample.mask)
    grid = region_grid(sample.mask, pix, truth, intrinsics)
    none = predicted_residual(grid, truth, None, intrinsics)
    estimated = None if est.normal is None else est.normal if est.normal[2] > 0 else -est.normal
    plane = None if estimated is None else predicted_residual(grid, truth, estimated, intrinsics)
    return {
        "sample": sample.name,
        "material": sample.material,
        "tilt_deg": math.degrees(math.acos(min(1.0, float(truth[2])))),
        "bend": bend,
        "cue": est.cue,
        "trusted": est.trusted,
        "reason": est.reason,
        "tilt_error_deg": None if estimated is None else angle_deg(estimated, truth),
        "none": none,
        "plane": plane,
        "default": plane if est.trusted else none,
        "estimate_ms": estimate_ms,
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per cue that decided (and for the fallbacks): photos, tilt errors, and how often the result beat none."""
    out: dict[str, Any] = {"photos": len(rows)}
    for cue in sorted({str(r["cue"]) for r in rows if r["trusted"]}):
        sel = [r for r in rows if r["trusted"] and str(r["cue"]) == cue]
        errors = [r["tilt_error_deg"] for r in sel]
        out[cue] = {
            "rectified": len(sel),
            "median_tilt_error_deg": float(np.median(errors)),
            "max_tilt_error_deg": float(np.max(errors)),
            "better_than_none": sum(r["default"] < r["none"] for r in sel),
            "median_residual_share_of_none": float(np.median([r["default"] / r["none"] for r in sel])),
        }
    fallbacks = [r for r in rows if not r["trusted"]]
    out["none"] = {"left": len(fallbacks), "median_none_residual": float(np.median([r["none"] for r in fallbacks]))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--data", default=None, help=f"a mate synth folder (default: {DEFAULT_DATA}; skipped when absent)"
    )
    parser.add_argument("--limit", type=int, default=48, help="its first photos of real materials under HDRIs")
    parser.add_argument("--json", type=Path, default=RESULTS, help="where the rows and summary go")
    args = parser.parse_args()
    if args.data is None:
        if not Path(DEFAULT_DATA).is_dir():  # `make bench` on a machine without the renders
            print(f"skipped: no {DEFAULT_DATA} (render it as docs/TRAINING.md says, or give --data)")
            return
        args.data = DEFAULT_DATA
    if not Path(args.data).is_dir():
        parser.error(f"--data: {args.data} is not a folder")
    rows = [measure(sample) for sample in load_eval_samples(args.data, limit=args.limit)]
    print(f"{'sample':>7} {'material':>20} {'tilt':>5} {'bend':>6} {'cue':>8} {'rect':>5} {'err':>5} "
          f"{'none':>6} {'default':>7}")  # fmt: skip
    for r in rows:
        err = "-" if r["tilt_error_deg"] is None else f"{r['tilt_error_deg']:.1f}"
        print(
            f"{r['sample']:>7} {r['material'][:20]:>20} {r['tilt_deg']:5.1f} {r['bend']:6.3f} {r['cue']!s:>8} "
            f"{'yes' if r['trusted'] else 'no':>5} {err:>5} {r['none']:6.3f} {r['default']:7.3f}"
        )
    summary = summarise(rows)
    print(json.dumps(summary, indent=1))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    command = f"python bench/rectify_real.py --data {args.data} --limit {args.limit}"
    args.json.write_text(json.dumps({"command": command, "rows": rows, "summary": summary}, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
