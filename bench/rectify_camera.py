"""The default geometry path through a camera: bench/rectify.py's planes, each photo developed as a camera would.

    .venv/bin/python bench/rectify_camera.py [--fovs 40,55,70] [--json OUT.json]

`bench/rectify.py` measures the default path on clean renders: the material's albedo seen through a pinhole, each
pixel the mean of 3x3 rays. A user's photo has been through a camera. Here every default-path case (six materials,
tilts 0 to 75 degrees, the fields of view asked, by default bench/rectify.py's three) is rendered as there, and
its photo then developed by `synth.film.develop`, the synthetic data's camera, with one effect at a time at the top
of the range the synthetic data draws from, and all of them together:

- `tone`: auto-exposure and the ACES tone curve alone (every other effect is applied on top of it);
- `blur`: a Gaussian of 0.9 px (slight defocus);
- `noise`: shot and read noise (variance 0.004 per unit signal, read 0.006), the most the synthetic data draws;
- `vignette`: 35% darker in the corners;
- `jpeg`: JPEG at quality 55;
- `all`: all of the above.

The plane is estimated on the developed photo; the dot grid that measures the residual is rendered clean through
the same camera, as in bench/rectify.py. Prints, per effect, how many cases up to 70 degrees the default path
leaves within 0.05, how many it leaves worse than no rectification, and every case whose verdict moved against the
clean render; writes bench/results/rectify_camera.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rectify import (  # the sibling benchmark's cases and measures
    DEFAULT_FOVS,
    DEFAULT_SIZE,
    DEFAULT_TILTS,
    DOTS_ACROSS,
    MATERIALS,
    YAWS,
    default_decision,
    material_texture,
    region_mask,
    residual_of,
    tilt_error_deg,
)

from mate_engine.geometry.plane_scene import Texture, dot_texture, framed_rectangle, render_plane
from mate_engine.geometry.rectify import rectify_none
from mate_engine.synth.film import FilmSettings, redevelop

RESULTS = Path(__file__).resolve().parent / "results" / "rectify_camera.json"
EFFECTS: dict[str, dict[str, Any] | None] = {
    "clean": None,
    "tone": {},
    "blur": {"blur_sigma": 0.9},
    "noise": {"read_noise": 0.006, "shot_noise": 0.004},
    "vignette": {"vignette": 0.35},
    "jpeg": {"jpeg_quality": 55},
    "all": {"blur_sigma": 0.9, "read_noise": 0.006, "shot_noise": 0.004, "vignette": 0.35, "jpeg_quality": 55},
}
SEED = 1000


def developed(image: np.ndarray, mask: np.ndarray, effect: dict[str, Any] | None, seed: int) -> np.ndarray:
    """HxWx3 uint8 photo through the camera (`synth.film.develop`, the ACES curve), or as rendered when None."""
    return image if effect is None else redevelop(image, mask, FilmSettings(tone_curve="aces", **effect), seed)


def case(name: str, texture: Texture, fov: float, index: int) -> dict[str, dict[str, Any]]:
    """One plane, rendered once, its photo developed with each of EFFECTS: effect -> the default path's row."""
    tilt, yaw = DEFAULT_TILTS[index], YAWS[index % len(YAWS)]
    scene = render_plane(*DEFAULT_SIZE, texture, tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov, distance=3.0)
    half, quad = framed_rectangle(scene)
    mask = region_mask(quad, DEFAULT_SIZE)
    grid = render_plane(*DEFAULT_SIZE, dot_texture(2 * half / DOTS_ACROSS), tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov)
    none = residual_of(rectify_none(grid.image, mask))
    rows = {}
    for effect, settings in EFFECTS.items():
        photo = developed(scene.image, mask, settings, SEED + index)
        default, est, _ = default_decision(photo, mask, grid, scene.intrinsics)
        rows[effect] = {
            "material": name,
            "fov_deg": fov,
            "tilt_deg": tilt,
            "default": default,
            "none": none,
            "trusted": est.trusted,
            "cue": est.cue,
            "tilt_error_deg": None if est.normal is None else tilt_error_deg(est.normal, grid),
            "reason": est.reason,
        }
    return rows


def within(row: dict[str, Any]) -> bool:
    return row["default"] is not None and row["default"] <= 0.05


def worse(row: dict[str, Any]) -> bool:
    return row["none"] is not None and (row["default"] is None or row["default"] > row["none"] + 1e-4)


def summary(rows: list[dict[str, Any]]) -> dict[str, int]:
    upto = [r for r in rows if r["tilt_deg"] <= 70.0]
    return {
        "cases_up_to_70": len(upto),
        "within_0.05_up_to_70": sum(within(r) for r in upto),
        "worse_than_none": sum(worse(r) for r in rows),
        "rectified": sum(r["trusted"] for r in rows),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fovs", default=",".join(f"{f:g}" for f in DEFAULT_FOVS), help="comma-separated fields of view"
    )
    parser.add_argument("--json", type=Path, default=RESULTS, help="where the rows and summaries go")
    args = parser.parse_args()
    fovs = [float(f) for f in args.fovs.split(",")]
    rows: dict[str, list[dict[str, Any]]] = {effect: [] for effect in EFFECTS}
    with tqdm(total=len(MATERIALS) * len(fovs) * len(DEFAULT_TILTS), desc="planes", unit="plane") as bar:
        for name in MATERIALS:
            texture = material_texture(name)
            for fov in fovs:
                for i in range(len(DEFAULT_TILTS)):
                    for effect, row in case(name, texture, fov, i).items():
                        rows[effect].append(row)
                    bar.update()
    print(f"{'effect':>8} {'within 0.05 up to 70':>21} {'worse than none':>16} {'rectified':>10}")
    for effect, effect_rows in rows.items():
        counts = summary(effect_rows)
        print(
            f"{effect:>8} {counts['within_0.05_up_to_70']:>14} of {counts['cases_up_to_70']:<4}"
            f" {counts['worse_than_none']:>16} {counts['rectified']:>10}"
        )
    clean = {(r["material"], r["fov_deg"], r["tilt_deg"]): r for r in rows["clean"]}
    for effect in list(EFFECTS)[1:]:
        for r in rows[effect]:
            c = clean[(r["material"], r["fov_deg"], r["tilt_deg"])]
            if within(c) != within(r) or worse(r) or c["trusted"] != r["trusted"]:
                got = "destroyed" if r["default"] is None else f"{r['default']:.3f}"
                print(
                    f"{effect:>8} {r['material']:>9} {r['fov_deg']:3.0f}/{r['tilt_deg']:2.0f}: clean {c['default']:.3f}"
                    f" -> {got}{' WORSE THAN NONE' if worse(r) else ''} | {r['reason'][:90]}"
                )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "command": "python bench/rectify_camera.py --fovs " + args.fovs,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "effects": {name: settings for name, settings in EFFECTS.items()},
        "summary": {effect: summary(r) for effect, r in rows.items()},
        "rows": rows,
    }
    args.json.write_text(json.dumps(record, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
