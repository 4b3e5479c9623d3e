"""Jobs: the record and its state machine (record), the store behind them (store: Redis or SQLite), the artefact
folders (artifacts), and the job logic both the gateway and the workers run (lifecycle).

Light on purpose: no torch, no engine (an import-linter contract checks it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from service.jobs.artifacts import ArtifactStore
from service.jobs.lifecycle import Jobs, Submission, owner_of
from service.jobs.record import JobRecord, is_job_id, to_schema
from service.jobs.store import JobStore, QueueFull, open_store

if TYPE_CHECKING:
    from service.settings import Settings


def open_jobs(settings: Settings) -> Jobs:
    """The job logic over this deployment's store and artefact volume."""
    return Jobs(
        open_store(settings),
        ArtifactStore(settings.artifact_dir),
        retention_s=settings.retention_s,
        max_deliveries=settings.max_deliveries,
    )


__all__ = [
    "ArtifactStore",
    "JobRecord",
    "JobStore",
    "Jobs",
    "QueueFull",
    "Submission",
    "is_job_id",
    "open_jobs",
    "open_store",
    "owner_of",
    "to_schema",
]
