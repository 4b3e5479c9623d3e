"""How steep the shipped normals are against the truth, and what a fixed steepness would score instead.

    .venv/bin/python scripts/normal_steepness.py --data data/eval512 --start 24 --count 24 [--json OUT.json]

The shipped normals take their direction from the photo's relief and their mean tilt from the model's normal head
(`pipeline.photo_relief_normals`). For each photo (geometry known, so the output is in the truth's frame; the
shipped model, seed 0, the default options), this prints the model's mean tilt and the truth's over the region
(the mean angle from the flat normal), and the mean angle to the truth of the shipped normals and of the same
direction at each fixed tilt (`--tilts`, degrees: the mean slope's angle, as the pipeline sets it; 0 is the flat
normal), every variant through the pipeline's seam step and flat fill
(`ExtractionPipeline.finished_maps`). Then the means per material and over all photos. docs/TRAINING.md ("What would
close the gap") has the tables it gave.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mate_engine.evaluation.metrics import normal_angular_error
from mate_engine.evaluation.report import load_eval_samples
from mate_engine.extraction import ExtractOptions
from mate_engine.maps import MaterialMaps, normal_from_height, normalize_normals
from mate_engine.pipeline import ExtractionPipeline, OutputFrame
from mate_engine.runtime import flush_denormals


def mean_tilt_deg(normal: np.ndarray, where: np.ndarray) -> float:
    """Degrees: the mean angle of HxWx3 unit normals from the flat normal over the HxW bool `where` (robust to the
    few near-vertical normals that a mean slope would be dominated by)."""
    cos = np.clip(normal[..., 2] / np.maximum(np.linalg.norm(normal, axis=-1), 1e-9), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))[where].mean())


def at_tilt(frame: OutputFrame, tilt_deg: float) -> np.ndarray:
    """HxWx3 unit normals with the photo relief's direction (as `photo_relief_normals` reads it) at one mean tilt."""
    relief = normal_from_height(frame.relief.height, 1.0, wrap=False)
    slopes = relief[..., :2] / np.maximum(relief[..., 2:3], 1e-6)
    length = float(np.hypot(slopes[..., 0], slopes[..., 1])[frame.region].mean())
    slopes = slopes * (math.tan(math.radians(tilt_deg)) / max(length, 1e-9))
    return normalize_normals(np.concatenate([slopes, np.ones_like(slopes[..., :1])], axis=-1)).astype(np.float32)


class RecordingPipeline(ExtractionPipeline):
    """The pipeline, keeping the decoded maps and the output frame of its last extraction."""

    decoded: MaterialMaps
    frame: OutputFrame

    def finished_maps(self, maps: MaterialMaps, frame: OutputFrame, tileable: bool) -> MaterialMaps:
        self.decoded, self.frame = copy.deepcopy(maps), frame
        return super().finished_maps(maps, frame, tileable)


def fixed_tilt_maps(pipe: RecordingPipeline, tilt_deg: float, tileable: bool) -> MaterialMaps:
    """The last extraction's maps post-processed as shipped, except the normals: the relief's direction at a fixed
    mean tilt."""
    maps = copy.deepcopy(pipe.decoded)
    maps.normal = at_tilt(pipe.frame, tilt_deg)
    weight, pipe.normal_photo_weight = pipe.normal_photo_weight, None
    try:
        return ExtractionPipeline.finished_maps(pipe, maps, pipe.frame, tileable)
    finally:
        pipe.normal_photo_weight = weight


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--start", type=int, default=24)
    parser.add_argument("--count", type=int, default=24)
    parser.add_argument("--tilts", default="0,0.1,0.5,1,2,3,4", help="fixed mean tilts, degrees")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    flush_denormals()
    tilts = [float(t) for t in args.tilts.split(",")]
    base = ExtractionPipeline.load(None)
    pipe = RecordingPipeline(base.model, base.codec, base.checkpoint, base.codec_id, base.depth_provider)
    options = ExtractOptions(seed=0)
    rows: list[dict[str, Any]] = []
    for sample in load_eval_samples(args.data, limit=args.start + args.count)[args.start :]:
        shipped = pipe.run(sample.user_request("exact"), options).maps
        row: dict[str, Any] = {
            "name": sample.name,
            "material": sample.material,
            "model_tilt_deg": mean_tilt_deg(pipe.decoded.normal.astype(np.float64), pipe.frame.region),
            "true_tilt_deg": mean_tilt_deg(sample.truth.normal.astype(np.float64), sample.mask),
            "shipped_angle_deg": normal_angular_error(shipped.normal, sample.truth.normal),
            "angle_deg_at_tilt": {
                str(t): normal_angular_error(fixed_tilt_maps(pipe, t, options.tileable).normal, sample.truth.normal)
                for t in tilts
            },
        }
        rows.append(row)
        cells = " ".join(f"{t}:{a:.2f}" for t, a in row["angle_deg_at_tilt"].items())
        print(
            f"{row['name']} {row['material'][:14]:14} tilt {row['model_tilt_deg']:.1f} (truth "
            f"{row['true_tilt_deg']:.1f}) angle shipped {row['shipped_angle_deg']:.2f} | {cells}",
            flush=True,
        )
    groups: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for row in rows:
        groups[row["material"]].append(row)
    groups["all"] = rows
    print(f"\n{'material':22} {'n':>3} {'model tilt':>11} {'true tilt':>11} {'shipped':>8} " +
          " ".join(f"{t:>6g}" for t in tilts))  # fmt: skip
    for name, group in groups.items():
        model = [r["model_tilt_deg"] for r in group]
        true = [r["true_tilt_deg"] for r in group]
        angles = " ".join(f"{np.mean([r['angle_deg_at_tilt'][str(t)] for r in group]):6.3f}" for t in tilts)
        print(
            f"{name[:22]:22} {len(group):3d} {min(model):4.1f} to {max(model):4.1f} {min(true):4.1f} to "
            f"{max(true):4.1f} {np.mean([r['shipped_angle_deg'] for r in group]):8.3f} {angles}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
