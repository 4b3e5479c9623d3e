"""The job store: the few atomic operations the job logic needs, with two implementations.

`RedisJobStore` (service.jobs.redis_store) serves scaled-out deployments: every gateway and worker on every host
shares one Redis. `SqliteJobStore` (service.jobs.sqlite_store) serves `mate serve`, one machine with no Redis. The
job logic above them (service.jobs.lifecycle) is written once against this protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from service.jobs.record import JobRecord
from service.schemas import JobStatus

if TYPE_CHECKING:
    from service.settings import Settings

# Upper bounds (seconds) of the stage-duration histogram /metrics shows.
STAGE_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0)


class QueueFull(Exception):
    """More jobs are queued than the queue limit allows (HTTP 429)."""


@dataclass
class WorkerBeat:
    name: str
    queues: list[str]
    seen_at: float  # Unix seconds of the last heartbeat


@dataclass
class StageStats:
    """A cumulative histogram of one stage's durations across every worker."""

    count: int
    total_s: float
    buckets: list[tuple[float, int]]  # (upper bound, cumulative count), STAGE_BUCKETS order


def stage_stats_from_flat(raw: dict[str, str]) -> dict[str, StageStats]:
    """`<stage>:count`, `<stage>:sum`, `<stage>:le:<bound>` (non-cumulative per bound is never stored: each
    observation increments every bound it fits under, so the counts are already cumulative)."""
    stages = {key.split(":", 1)[0] for key in raw}
    out = {}
    for stage in sorted(stages):
        out[stage] = StageStats(
            count=int(raw.get(f"{stage}:count", 0)),
            total_s=float(raw.get(f"{stage}:sum", 0.0)),
            buckets=[(bound, int(raw.get(f"{stage}:le:{bound}", 0))) for bound in STAGE_BUCKETS],
        )
    return out


class JobStore(Protocol):
    def ping(self) -> bool:
        """True when the store answers."""

    def create(
        self, record: JobRecord, idempotency_key: str | None, queue_limit: int, idempotency_ttl_s: int
    ) -> tuple[JobRecord, bool]:
        """Insert a queued job atomically. With an idempotency key already used by this owner, return that job and
        False instead; past `queue_limit` queued jobs, raise QueueFull."""

    def find_idempotent(self, owner: str, idempotency_key: str) -> str | None:
        """The job id an owner's idempotency key names, if any."""

    def get(self, job_id: str) -> JobRecord | None: ...

    async def aget(self, job_id: str) -> JobRecord | None:
        """`get` for the gateway's event loop (the hot path of status polls and event streams)."""

    def transition(
        self, job_id: str, allowed: frozenset[JobStatus], to: JobStatus, fields: dict[str, str]
    ) -> JobRecord | None:
        """Compare-and-set: move to `to` (and set `fields`) only if the status is in `allowed`; the new record, or
        None when the job is missing or in another status."""

    def update(self, job_id: str, fields: dict[str, str]) -> bool:
        """Set fields of an existing job (never recreates a removed one); False when it is missing."""

    def increment_deliveries(self, job_id: str) -> int:
        """Count one more delivery to a worker; the new count (0 when the job is missing)."""

    def keep_until(self, job_id: str, sweep_at: float, purge_at: float) -> None:
        """Artefacts are due for removal at `sweep_at`; the record itself is forgotten at `purge_at`."""

    def due_for_sweep(self, now: float, limit: int = 100) -> list[str]: ...

    def swept(self, job_id: str) -> None:
        """The job's artefacts are gone: it leaves the sweep schedule."""

    def list_owner(self, owner: str, limit: int) -> list[JobRecord]:
        """An owner's jobs, newest first."""

    def counts(self) -> dict[JobStatus, int]:
        """Jobs now queued and running; jobs finished since the store began (succeeded, failed, canceled)."""

    def heartbeat(self, name: str, queues: list[str], now: float) -> None: ...

    def forget_worker(self, name: str) -> None: ...

    def live_workers(self, now: float, max_age_s: float) -> list[WorkerBeat]: ...

    def record_stage(self, stage: str, seconds: float) -> None:
        """Add one observation to the stage's histogram."""

    def stage_stats(self) -> dict[str, StageStats]: ...

    def close(self) -> None: ...


def open_store(settings: Settings) -> JobStore:
    """The store of this deployment: Redis when a broker URL is set, else the embedded SQLite file."""
    if settings.broker_url:
        from service.jobs.redis_store import RedisJobStore

        return RedisJobStore(settings.broker_url, prefix=settings.redis_prefix)
    from service.jobs.sqlite_store import SqliteJobStore

    return SqliteJobStore(settings.state_dir / "jobs.sqlite3")
