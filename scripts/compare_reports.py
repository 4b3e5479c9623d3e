"""Pair two `mate eval --json` reports photo by photo: one engine's measures in the second minus the first.

    .venv/bin/python scripts/compare_reports.py runs/eval_default120.json runs/relief_default120.json \\
        [--engine diffusion]

For two checkpoints evaluated apart (each `mate eval --checkpoint ... --json`), on the same photos: per map and
measure, both means and the mean per-photo difference with its 90% interval from resampling the photos
(`EvalReport.paired_difference`), as `scripts/compare_checkpoints.py` gives for checkpoints run side by side.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mate_engine.evaluation.metrics import MEASURE_NAMES
from mate_engine.evaluation.report import EvalReport
from mate_engine.maps import MAP_NAMES


def paired(first: dict[str, Any], second: dict[str, Any], engine: str) -> EvalReport:
    """A report whose engines "first" and "second" are `engine` in each, over the photos both scored."""
    by_name = {row["name"]: row for row in second["samples"]}
    rows = [
        {"name": row["name"], "material": row["material"], "first": row[engine], "second": by_name[row["name"]][engine]}
        for row in first["samples"]
        if row["name"] in by_name
    ]
    if not rows:
        raise SystemExit("the two reports share no photos")
    return EvalReport(engines={"first": {}, "second": {}}, rectification={}, depth={}, samples=rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    parser.add_argument("--engine", default="diffusion")
    args = parser.parse_args()
    report = paired(json.loads(args.first.read_text()), json.loads(args.second.read_text()), args.engine)
    print(f"{len(report.samples)} photos; {args.engine} in {args.second} minus in {args.first}\n")
    print("| map | measure | first | second | difference (90% interval) |\n|---|---|---|---|---|")
    for name in MAP_NAMES:
        for measure in MEASURE_NAMES:
            if measure not in report.samples[0]["first"][name]:
                continue
            means = [
                sum(r[e][name][measure] for r in report.samples) / len(report.samples) for e in ("first", "second")
            ]
            diff, low, high = report.paired_difference("second", "first", name, measure)
            print(f"| {name} | {measure} | {means[0]:.3f} | {means[1]:.3f} | {diff:+.3f} ({low:+.3f} to {high:+.3f}) |")


if __name__ == "__main__":
    main()
