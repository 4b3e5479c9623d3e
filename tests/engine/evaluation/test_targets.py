"""The extraction targets' verdicts on hand-made reports: met, met only on these photos, not met."""

from __future__ import annotations

from typing import Any

import pytest

from mate_engine.evaluation.report import EvalReport, markdown
from mate_engine.evaluation.targets import EXTRACTION_TARGETS, Condition, Target, check_targets

MAPS = ("albedo", "normal", "roughness", "height")


def scores(ncc: float, distance: float, angle: float) -> dict[str, dict[str, float]]:
    out = {m: {"ncc": ncc, "ssim": ncc, "stats": distance, "spectrum": distance} for m in MAPS}
    out["normal"]["angular_deg"] = angle
    return out


def report_of(rows: list[dict[str, Any]]) -> EvalReport:
    engines = [k for k in rows[0] if k != "material"]
    means = {
        e: {m: {k: sum(r[e][m][k] for r in rows) / len(rows) for k in rows[0][e][m]} for m in MAPS} for e in engines
    }
    return EvalReport(engines=means, rectification={}, depth={}, samples=rows)


def row(model: tuple[float, float, float], classical: float = 0.2) -> dict[str, Any]:
    return {
        "material": "stone",
        "diffusion": scores(*model),
        "classical": scores(classical, 0.5, 20.0),
        "identity": scores(0.1, 0.5, 4.0),
        "constant": scores(0.0, 1.0, 4.0),
    }


def test_a_model_ahead_on_every_photo_meets_every_target() -> None:
    report = report_of([row((0.5 + 0.01 * i, 0.2, 3.0)) for i in range(10)])
    checks = check_targets(report, "diffusion")
    assert [c.name for c in checks] == [t.name for t in EXTRACTION_TARGETS]
    assert all(c.verdict == "met" for c in checks)


def test_a_lead_that_one_photo_reverses_is_met_only_on_these_photos() -> None:
    target = (Target("albedo above classical", (Condition("albedo", "ncc", "classical"),)),)
    # +0.1 on nine photos, -0.5 on one: ahead on the mean (+0.04), but resampling the photos crosses zero
    rows = [row((0.3, 0.2, 3.0)) for _ in range(9)] + [row((0.2, 0.2, 3.0), classical=0.7)]
    (check,) = check_targets(report_of(rows), "diffusion", target)
    (c,) = check.conditions
    assert c.difference == pytest.approx(0.04) and c.holds and not c.clear
    assert c.low < 0 < c.high
    assert check.verdict == "met on these photos"


def test_a_fixed_bound_and_a_lower_is_better_measure() -> None:
    targets = (
        Target("normal NCC at least 0.3", (Condition("normal", "ncc", 0.3, strict=False),)),
        Target("angle below flat", (Condition("normal", "angular_deg", "constant", higher=False),)),
    )
    near = check_targets(report_of([row((0.29, 0.2, 4.5)) for _ in range(5)]), "diffusion", targets)
    assert [c.verdict for c in near] == ["not met", "not met"]  # 0.29 < 0.3; 4.5 deg above flat's 4.0
    assert near[0].conditions[0].reference == pytest.approx(0.3)
    assert near[1].conditions[0].difference == pytest.approx(0.5)
    exact = check_targets(report_of([row((0.3, 0.2, 3.5)) for _ in range(5)]), "diffusion", targets)
    assert [c.verdict for c in exact] == ["met", "met"]  # >= lets the bound itself pass; 3.5 < 4.0


def test_no_verdicts_without_the_references_and_the_report_carries_them() -> None:
    rows = [row((0.5, 0.2, 3.0)) for _ in range(4)]
    for r in rows:
        del r["constant"]
    assert check_targets(report_of(rows), "diffusion") == []
    full = report_of([row((0.05, 0.2, 5.0)) for _ in range(4)])  # below identity's albedo NCC
    verdicts = {t["name"]: t["verdict"] for t in full.to_json()["targets"]}
    assert verdicts[EXTRACTION_TARGETS[0].name] == "not met"
    assert verdicts[EXTRACTION_TARGETS[-1].name] == "met"  # its distances (0.2) are below the constant's (1.0)
    text = markdown(full)
    assert "| albedo above the rectified photo and the classical baseline | **not met** |" in text
    assert "albedo NCC > identity ✗ | 0.050 | 0.100 | -0.050 (-0.050 to -0.050) |" in text
