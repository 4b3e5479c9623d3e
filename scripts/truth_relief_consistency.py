"""Do a data set's true height and true normal maps describe one relief? Per material, the normals made from the
true height (`maps.normal_from_height`, the steepness that fits best) against the true normals: their blurred NCC
(`metrics.structure_ncc`, X and Y) and angular error, beside the flat normal's; and the blurred NCC of the true
height with the true albedo's log luminance (its sign: whether darker means lower).

    .venv/bin/python scripts/truth_relief_consistency.py [--data data/eval512] [--limit 120]

A material whose two maps disagree (NCC near 0) caps what any method with consistent height and normals can
score on both at once; materials whose height runs with their albedo's darkness in opposite senses cannot both be
read from a photo's brightness by one rule (docs/TRAINING.md, "What would close the gap").
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from mate_engine.evaluation.metrics import NORMAL_NCC_CHANNELS, normal_angular_error, structure_ncc
from mate_engine.evaluation.report import load_eval_samples
from mate_engine.maps import normal_from_height, srgb_to_linear
from mate_engine.relief import log_luminance

STRENGTHS = (0.1, 0.3, 1.0, 3.0)  # height range in width/100 px units (normal_from_height)


def best_fit(height: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """(NCC, angle in degrees) of the normals made from HxW `height` against HxWx3 `normal`, at the strength of
    STRENGTHS whose angle is smallest."""
    fits = []
    for strength in STRENGTHS:
        made = normal_from_height(height, strength, wrap=False)
        ncc = structure_ncc(made * 0.5 + 0.5, normal * 0.5 + 0.5, NORMAL_NCC_CHANNELS)
        fits.append((normal_angular_error(made, normal), ncc))
    angle, ncc = min(fits)
    return ncc, angle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--limit", type=int, default=120)
    args = parser.parse_args()
    rows: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    for sample in load_eval_samples(args.data, limit=args.limit):
        truth = sample.truth
        flat = normal_from_height(np.zeros_like(truth.height), wrap=False)
        ncc, angle = best_fit(truth.height, truth.normal)
        with_albedo = structure_ncc(truth.height[..., None], log_luminance(srgb_to_linear(truth.albedo))[..., None])
        rows[sample.material].append((ncc, angle, normal_angular_error(flat, truth.normal), with_albedo))
    print(
        "| material | photos | NCC (normals of the true height, true normals) | their angle (deg) | flat's angle "
        "| NCC (true height, true albedo's log luminance) |"
    )
    print("|---|---|---|---|---|---|")
    for material, values in sorted(rows.items()):
        ncc, angle, flat_angle, with_albedo = np.mean(values, axis=0)
        print(f"| {material} | {len(values)} | {ncc:.3f} | {angle:.2f} | {flat_angle:.2f} | {with_albedo:+.3f} |")


if __name__ == "__main__":
    main()
