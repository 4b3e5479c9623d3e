"""Progress and cancellation as a running job reports and polls them.

The engine calls `progress(stage, step, total)` as often as it likes (every diffusion step); the record is written
at most once per `interval_s`, plus once at every change of stage, so a fast model never floods the store. The time
spent in each stage goes to the store's histogram (/metrics) when the job ends.
"""

from __future__ import annotations

import time

from service.jobs import Jobs
from service.schemas import Stage

# The share of a job each stage takes, for one overall fraction (sampling dominates every real run).
STAGE_WEIGHTS = {
    Stage.rectifying: 0.10,
    Stage.encoding: 0.05,
    Stage.sampling: 0.75,
    Stage.decoding: 0.05,
    Stage.packaging: 0.05,
}
_ORDER = list(STAGE_WEIGHTS)


def overall_fraction(stage: Stage, step: int, total: int) -> float:
    done = sum(STAGE_WEIGHTS[s] for s in _ORDER[: _ORDER.index(stage)])
    within = min(1.0, step / total) if total > 0 else 0.0
    return min(1.0, done + STAGE_WEIGHTS[stage] * within)


class ProgressReporter:
    def __init__(self, jobs: Jobs, job_id: str, interval_s: float) -> None:
        self.jobs = jobs
        self.job_id = job_id
        self.interval_s = interval_s
        self.stage: Stage | None = None
        self._stage_started = time.perf_counter()
        self._last_write = 0.0
        self._last_fraction = 0.0
        self.durations: dict[Stage, float] = {}

    def __call__(self, stage: str, step: int, total: int) -> None:
        now = time.perf_counter()
        new_stage = Stage(stage)
        changed = new_stage != self.stage
        if changed:
            self._close_stage(now)
            self.stage = new_stage
            self._stage_started = now
        if not changed and now - self._last_write < self.interval_s:
            return
        # Never let the bar run backwards (an engine may restart a stage's count).
        fraction = max(self._last_fraction, overall_fraction(new_stage, step, total))
        self.jobs.progress(self.job_id, new_stage, step, total, fraction)
        self._last_write = now
        self._last_fraction = fraction

    def _close_stage(self, now: float) -> None:
        if self.stage is not None:
            self.durations[self.stage] = self.durations.get(self.stage, 0.0) + now - self._stage_started

    def finish(self) -> dict[str, float]:
        """Close the last stage and add every stage's time to the store's histogram; seconds by stage."""
        self._close_stage(time.perf_counter())
        self.stage = None
        for stage, seconds in self.durations.items():
            self.jobs.store.record_stage(stage.value, seconds)
        return {stage.value: seconds for stage, seconds in self.durations.items()}


class CancelPoll:
    """`should_cancel` for the engine: asks the store at most once per `interval_s`."""

    def __init__(self, jobs: Jobs, job_id: str, interval_s: float = 0.1) -> None:
        self.jobs = jobs
        self.job_id = job_id
        self.interval_s = interval_s
        self._last = 0.0
        self._answer = False

    def __call__(self) -> bool:
        now = time.perf_counter()
        if not self._answer and now - self._last >= self.interval_s:
            self._answer = self.jobs.cancel_requested(self.job_id)
            self._last = now
        return self._answer
