"""Compare diffusion checkpoints side by side on held-out photos: the measures `mate eval` reports, per checkpoint.

    .venv/bin/python scripts/compare_checkpoints.py --checkpoints runs/warp512/checkpoint,runs/fs50/checkpoint \\
        --start 24 --count 24 [--geometry exact|default] [--json OUT.json]

The ablations in docs/TRAINING.md choose on photos 24 to 47 of data/eval512, which the reported tables (photos 0 to
23) do not use. A training run exports its checkpoint without the shipped inference settings (the albedo's
de-lighting blur and photo detail), so every checkpoint here runs with the same ones: by default the shipped
model's (`mate_engine/weights/diffusion`), or those given. Each is `mate eval`'s engine and scoring
(`evaluation/report.py:evaluate`: on the default geometry path, registered into the truth's frame), beside the
classical baseline and the flat reference (`constant`: the region's mean colour and a flat normal, whose normal
angle is the one to beat); strength 0, seed 0, the default size. Per material it gives the albedo, normal and
height NCC and the normal angle. Each checkpoint's albedo NCC and normal angle are also given minus classical's
(the angle: minus the flat normal's) and minus the first checkpoint's, with a 90% interval from resampling the
photos (`EvalReport.paired_difference`): where the interval holds 0, the choice of photos could have decided it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mate_engine.evaluation.baselines import classical_maps
from mate_engine.evaluation.report import (
    Engine,
    EvalReport,
    baseline_engine,
    constant_engine,
    diffusion_engine,
    evaluate,
    load_eval_samples,
)
from mate_engine.models.depth_net import load_depth_provider
from mate_engine.runtime import flush_denormals

SHIPPED = Path(__file__).resolve().parents[1] / "mate_engine" / "weights" / "diffusion"
MAPS = ("albedo", "normal", "roughness", "height")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", required=True, help="checkpoint folders, comma-separated")
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--start", type=int, default=24, help="first held-out photo used")
    parser.add_argument("--count", type=int, default=24)
    parser.add_argument("--geometry", choices=("exact", "default"), default="exact")
    parser.add_argument("--albedo-shading-sigma", type=float, default=None, help="default: the shipped model's")
    parser.add_argument("--albedo-detail-sigma-px", type=float, default=None, help="default: the shipped model's")
    parser.add_argument("--json", default=None, help="write the report here")
    args = parser.parse_args()
    samples = load_eval_samples(args.data, limit=args.start + args.count)[args.start :]
    if not samples:
        parser.error(f"no held-out samples from {args.start} in {args.data}")
    shipped = json.loads((SHIPPED / "config.json").read_text()).get("inference", {})
    shading, detail = args.albedo_shading_sigma, args.albedo_detail_sigma_px
    shading = shading if shading is not None else shipped.get("albedo_shading_sigma")
    detail = detail if detail is not None else shipped.get("albedo_detail_sigma_px")
    flush_denormals()
    provider = load_depth_provider("builtin")
    checkpoints = args.checkpoints.split(",")
    engines: dict[str, Engine] = {"classical": baseline_engine(classical_maps), "constant": constant_engine}
    for checkpoint in checkpoints:
        engines[checkpoint] = diffusion_engine(checkpoint, None, None, provider, albedo_settings=(shading, detail))
    result = evaluate(samples, engines, provider, geometry=args.geometry)
    report = result.to_json()
    report["info"].update({"photos": [args.start, args.start + args.count], "albedo_shading_sigma": shading,
                           "albedo_detail_sigma_px": detail})  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    print(f"photos {args.start} to {args.start + len(samples) - 1}, geometry {args.geometry}, "
          f"albedo shading sigma {shading}, detail {detail} px")  # fmt: skip
    print("| engine | NCC albedo / normal / roughness / height | albedo SSIM | normal angle (deg) | roughness stats |")
    print("|---|---|---|---|---|")
    for name, maps in report["engines"].items():
        ncc = " / ".join(f"{maps[m]['ncc']:.3f}" for m in MAPS)
        print(f"| {name} | {ncc} | {maps['albedo']['ssim']:.3f} | {maps['normal']['angular_deg']:.2f} | "
              f"{maps['roughness']['stats']:.3f} |")  # fmt: skip
    print_per_material(report)
    for name in checkpoints:
        print_differences(result, name, "albedo", "ncc", ["classical", *checkpoints[:1]])
        print_differences(result, name, "normal", "angular_deg", ["constant", *checkpoints[:1]])


def print_per_material(report: dict[str, Any]) -> None:
    """One line per material and engine: NCC of albedo, normal, height, and the mean normal angle."""
    for material, by_engine in report["per_material_ncc"].items():
        rows = [s for s in report["samples"] if s["material"] == material]
        for name, ncc in by_engine.items():
            if name in ("identity", "unrelated"):
                continue
            angle = sum(r[name]["normal"]["angular_deg"] for r in rows) / len(rows)
            print(f"{material} ({len(rows)} photos), {name}: NCC albedo {ncc['albedo']:.3f}, normal "
                  f"{ncc['normal']:.3f}, height {ncc['height']:.3f}; normal angle {angle:.2f} deg")  # fmt: skip


def print_differences(result: EvalReport, name: str, map_name: str, measure: str, references: list[str]) -> None:
    for reference in references:
        if reference != name:
            mean, low, high = result.paired_difference(name, reference, map_name, measure)
            print(f"{map_name} {measure}, {name} minus {reference}: {mean:+.3f} (photos resampled: 90% in "
                  f"{low:+.3f} to {high:+.3f})")  # fmt: skip


if __name__ == "__main__":
    main()
