"""The extraction targets (docs/TRAINING.md, "Against the targets"), checked on one evaluation.

Each target is a few conditions on the engine's mean measures: above or below a baseline or a reference engine
(per photo, so the difference is paired) or a fixed bound. Every condition comes with the difference's 90% interval
from resampling the photos (`EvalReport.paired_difference`), because on a few dozen photos a lead of a hundredth
can be the choice of photos rather than the engine. A target is:

- `met`: every condition holds, and still holds at the interval's unfavourable end;
- `met on these photos`: every condition holds on the mean, but at least one interval crosses the bound;
- `not met`: a condition fails on the mean.

This module is the one home of the target list; `mate eval` prints and saves its verdicts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal

from mate_engine.evaluation.metrics import MEASURE_NAMES
from mate_engine.maps import MAP_NAMES

if TYPE_CHECKING:
    from mate_engine.evaluation.report import EvalReport

Verdict = Literal["met", "met on these photos", "not met"]


@dataclass(frozen=True)
class Condition:
    """`map_name`'s `measure` against `against`: an engine of the report (per photo) or a fixed bound.
    higher: the engine's value must be above it (else below); strict: > (else >=)."""

    map_name: str
    measure: str
    against: str | float
    higher: bool = True
    strict: bool = True

    def describe(self) -> str:
        sign = (">" if self.strict else "≥") if self.higher else ("<" if self.strict else "≤")
        against = self.against if isinstance(self.against, str) else f"{self.against:g}"
        return f"{self.map_name} {MEASURE_NAMES.get(self.measure, self.measure)} {sign} {against}"

    def holds(self, difference: float) -> bool:
        """Whether an engine-minus-reference `difference` satisfies the condition."""
        signed = difference if self.higher else -difference
        return signed > 0 if self.strict else signed >= 0


@dataclass(frozen=True)
class Target:
    name: str
    conditions: tuple[Condition, ...]


def _below_constant(measure: str) -> tuple[Condition, ...]:
    return tuple(Condition(m, measure, "constant", higher=False) for m in MAP_NAMES)


EXTRACTION_TARGETS: tuple[Target, ...] = (
    Target(
        "albedo above the rectified photo and the classical baseline",
        (
            Condition("albedo", "ncc", "identity"),
            Condition("albedo", "ncc", "classical"),
            Condition("albedo", "ssim", "identity"),
            Condition("albedo", "ssim", "classical"),
        ),
    ),
    Target(
        "normal structure: NCC at least 0.3 and above classical",
        (Condition("normal", "ncc", 0.3, strict=False), Condition("normal", "ncc", "classical")),
    ),
    Target("normal angle below the flat normal's", (Condition("normal", "angular_deg", "constant", higher=False),)),
    Target(
        "height structure: NCC at least 0.3 and above classical",
        (Condition("height", "ncc", 0.3, strict=False), Condition("height", "ncc", "classical")),
    ),
    Target(
        "roughness: NCC above 0, statistics below the constant's",
        (Condition("roughness", "ncc", 0.0), Condition("roughness", "stats", "constant", higher=False)),
    ),
    Target(
        "statistics and spectrum distances below the constant's on every map",
        _below_constant("stats") + _below_constant("spectrum"),
    ),
)


@dataclass(frozen=True)
class ConditionCheck:
    condition: str  # Condition.describe()
    value: float  # the engine's mean
    reference: float  # what it is held against: the other engine's mean, or the bound
    difference: float  # the mean of the per-photo differences (engine minus reference)
    low: float  # 5th percentile of the resampled mean difference
    high: float  # 95th percentile
    holds: bool  # on the mean
    clear: bool  # at the interval's unfavourable end too


@dataclass(frozen=True)
class TargetCheck:
    name: str
    verdict: Verdict
    conditions: tuple[ConditionCheck, ...]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "verdict": self.verdict, "conditions": [asdict(c) for c in self.conditions]}


def check_condition(report: EvalReport, engine: str, condition: Condition) -> ConditionCheck:
    difference, low, high = report.paired_difference(engine, condition.against, condition.map_name, condition.measure)
    value = float(report.engines[engine][condition.map_name][condition.measure])
    if isinstance(condition.against, str):
        reference = float(report.engines[condition.against][condition.map_name][condition.measure])
    else:
        reference = float(condition.against)
    worst = low if condition.higher else high
    return ConditionCheck(
        condition=condition.describe(),
        value=value,
        reference=reference,
        difference=difference,
        low=low,
        high=high,
        holds=condition.holds(difference),
        clear=condition.holds(worst),
    )


def check_targets(
    report: EvalReport, engine: str, targets: tuple[Target, ...] = EXTRACTION_TARGETS
) -> list[TargetCheck]:
    """Each target's verdict for `engine`; none when the report lacks the engine, a reference it names, or photos."""
    if engine not in report.engines or not report.samples:
        return []
    needed = {c.against for t in targets for c in t.conditions if isinstance(c.against, str)}
    if not needed <= set(report.engines):
        return []
    checks = []
    for target in targets:
        conditions = tuple(check_condition(report, engine, c) for c in target.conditions)
        verdict: Verdict
        if all(c.clear for c in conditions):
            verdict = "met"
        elif all(c.holds for c in conditions):
            verdict = "met on these photos"
        else:
            verdict = "not met"
        checks.append(TargetCheck(target.name, verdict, conditions))
    return checks


def markdown_lines(checks: list[TargetCheck], engine: str) -> list[str]:
    """The verdicts as a Markdown table, one row per condition, the target's verdict on its first row."""
    if not checks:
        return []
    lines = [
        f'Targets (docs/TRAINING.md, "Against the targets"): {engine} minus what it is held against, per photo, '
        'with the 90% interval of that mean from resampling the photos; "met on these photos": it holds on the '
        "mean, but the interval crosses the bound.",
        "",
        f"| target | verdict | condition | {engine} | against | difference (90% interval) |",
        "|---|---|---|---|---|---|",
    ]
    for check in checks:
        for i, c in enumerate(check.conditions):
            name, verdict = (check.name, f"**{check.verdict}**") if i == 0 else ("", "")
            mark = "" if c.holds else " ✗"
            lines.append(
                f"| {name} | {verdict} | {c.condition}{mark} | {c.value:.3f} | {c.reference:.3f} | "
                f"{c.difference:+.3f} ({c.low:+.3f} to {c.high:+.3f}) |"
            )
    return [*lines, ""]
