"""The job logic, written once for both deployments: what submitting, cancelling, starting, finishing and expiring
a job do to its record and its folder.

The gateway calls the first half (submit, cancel, sweep), a worker the second (begin, progress, succeed, fail,
finish_canceled). Every status change is a compare-and-set on the store (see record.TRANSITIONS), so a DELETE racing
a worker's start ends in exactly one of the two outcomes.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import socket
import time
from dataclasses import dataclass

from service.jobs.artifacts import ArtifactStore
from service.jobs.record import JobRecord, flat_fields, may_follow, new_job_id
from service.jobs.store import JobStore
from service.schemas import ExtractionSpec, JobError, JobStatus, Stage

log = logging.getLogger(__name__)


def owner_of(api_key: str | None) -> str:
    """The owner recorded on a job: a hash of its API key ("" without auth), so keys never sit in the store."""
    return hashlib.sha256(api_key.encode()).hexdigest()[:32] if api_key else ""


def idempotency_hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()[:32]


@dataclass
class Submission:
    """A validated request, ready to become a job."""

    owner: str
    spec: ExtractionSpec
    files: dict[str, bytes]  # input file name -> bytes
    region: str
    idempotency_key: str | None = None

    def fingerprint(self) -> str:
        """What makes two submissions the same request: the spec (options, region, file names) and the files' bytes."""
        digest = hashlib.sha256(self.spec.model_dump_json().encode())
        for name in sorted(self.files):
            digest.update(name.encode() + hashlib.sha256(self.files[name]).digest())
        return digest.hexdigest()


class Jobs:
    def __init__(self, store: JobStore, artifacts: ArtifactStore, retention_s: int, max_deliveries: int) -> None:
        self.store = store
        self.artifacts = artifacts
        self.retention_s = retention_s
        self.max_deliveries = max_deliveries

    # ------------------------------------------------------------------------------------------------------------
    # Gateway side

    def find_idempotent(self, owner: str, key: str) -> JobRecord | None:
        job_id = self.store.find_idempotent(owner, idempotency_hash(key))
        return self.store.get(job_id) if job_id else None

    def submit(self, submission: Submission, queue_limit: int) -> tuple[JobRecord, bool]:
        """Write the inputs, then create the queued record; (record, True) for a new job, (existing, False) when the
        idempotency key was used already. Raises QueueFull, leaving nothing behind."""
        record = JobRecord(
            id=new_job_id(),
            owner=submission.owner,
            status=JobStatus.queued,
            options=submission.spec.options.model_dump(mode="json"),
            region=submission.region,
            created_at=time.time(),
            request_sha256=submission.fingerprint(),
        )
        self.artifacts.write_inputs(record.id, submission.files, submission.spec)
        key = idempotency_hash(submission.idempotency_key) if submission.idempotency_key else None
        try:
            stored, created = self.store.create(record, key, queue_limit, idempotency_ttl_s=self.retention_s)
        except BaseException:
            self.artifacts.remove(record.id)
            raise
        if not created:
            self.artifacts.remove(record.id)
        return stored, created

    def visible(self, job_id: str, owner: str) -> JobRecord | None:
        """The job if it exists and belongs to `owner`; others' jobs look exactly like missing ones."""
        record = self.store.get(job_id)
        if record is None or record.owner != owner:
            return None
        return record

    async def avisible(self, job_id: str, owner: str) -> JobRecord | None:
        """`visible` for the gateway's event loop."""
        record = await self.store.aget(job_id)
        if record is None or record.owner != owner:
            return None
        return record

    def cancel(self, record: JobRecord) -> JobRecord:
        """DELETE: a queued job is canceled at once; a running one is asked to stop at its next step; a finished
        one loses its artefacts. Repeating it changes nothing more."""
        if record.status == JobStatus.queued:
            canceled = self.finish_canceled(record.id, allowed=frozenset({JobStatus.queued}))
            if canceled is not None:
                return canceled
            record = self.store.get(record.id) or record  # a worker took it meanwhile: cancel it as running
        if record.status == JobStatus.running:
            self.store.update(record.id, flat_fields(cancel_requested=True))
            return self.store.get(record.id) or record
        if not record.artifacts_removed:
            self.artifacts.remove(record.id)
            self.store.update(record.id, flat_fields(artifacts_removed=True))
        return self.store.get(record.id) or record

    def abandon(self, job_id: str, message: str) -> None:
        """The broker refused the job after its record was made: fail it and remove its folder."""
        self.fail(job_id, JobError(code="internal", message=message))

    def sweep(self, now: float | None = None) -> list[str]:
        """Remove the artefacts of jobs past their retention time; the records stay a while longer (410)."""
        now = time.time() if now is None else now
        swept = []
        for job_id in self.store.due_for_sweep(now):
            self.artifacts.remove(job_id)
            self.store.update(job_id, flat_fields(artifacts_removed=True))
            self.store.swept(job_id)
            swept.append(job_id)
        self._remove_stale_staging(now)
        return swept

    def _remove_stale_staging(self, now: float, age_s: float = 3600.0) -> None:
        root = self.artifacts.root
        if not root.is_dir():
            return
        for path in root.glob(".staging-*"):
            try:
                if now - path.stat().st_mtime > age_s:
                    shutil.rmtree(path, ignore_errors=True)
            except FileNotFoundError:
                pass

    # ------------------------------------------------------------------------------------------------------------
    # Worker side

    def begin(self, job_id: str) -> JobRecord | None:
        """Take a delivered job: the running record, or None when it must not run (gone, finished, canceled, or
        delivered more often than `max_deliveries`: its worker died each time, so it is failed, not retried)."""
        deliveries = self.store.increment_deliveries(job_id)
        record = self.store.get(job_id)
        if record is None or record.status.terminal:
            return None
        if record.cancel_requested:
            self.finish_canceled(job_id)
            return None
        if deliveries > self.max_deliveries:
            self.fail(
                job_id,
                JobError(
                    code="worker_lost",
                    message=f"gave up after {deliveries - 1} deliveries: the job's worker died each time",
                ),
            )
            return None
        return self.store.transition(
            job_id,
            frozenset({JobStatus.queued, JobStatus.running}),
            JobStatus.running,
            flat_fields(
                started_at=time.time(),
                stage=None,
                step=0,
                total=0,
                fraction=0.0,
                extra={"worker": f"{socket.gethostname()}:{os.getpid()}"},  # who runs it (logs, debugging)
            ),
        )

    def progress(self, job_id: str, stage: Stage, step: int, total: int, fraction: float) -> None:
        self.store.update(job_id, flat_fields(stage=stage, step=step, total=total, fraction=round(fraction, 4)))

    def cancel_requested(self, job_id: str) -> bool:
        record = self.store.get(job_id)
        return record is None or record.cancel_requested or record.status.terminal

    def succeed(self, job_id: str, result: dict[str, object]) -> JobRecord | None:
        now = time.time()
        record = self.store.transition(
            job_id,
            may_follow(JobStatus.succeeded),
            JobStatus.succeeded,
            flat_fields(finished_at=now, expires_at=now + self.retention_s, result=result, fraction=1.0),
        )
        if record is None:  # canceled or removed while packaging: its files must not linger
            self.artifacts.remove(job_id)
            return None
        self._schedule_expiry(job_id, now)
        return record

    def fail(self, job_id: str, error: JobError) -> JobRecord | None:
        now = time.time()
        record = self.store.transition(
            job_id,
            may_follow(JobStatus.failed),
            JobStatus.failed,
            flat_fields(finished_at=now, expires_at=now + self.retention_s, error=error.model_dump(mode="json")),
        )
        # A failed job has no result to keep; its inputs are only useful to whoever debugs it, for the same time.
        if record is not None:
            self._schedule_expiry(job_id, now)
        return record

    def finish_canceled(self, job_id: str, allowed: frozenset[JobStatus] | None = None) -> JobRecord | None:
        now = time.time()
        record = self.store.transition(
            job_id,
            may_follow(JobStatus.canceled) if allowed is None else allowed,
            JobStatus.canceled,
            flat_fields(finished_at=now, cancel_requested=True, artifacts_removed=True),
        )
        if record is not None:
            self.artifacts.remove(job_id)
            self._schedule_expiry(job_id, now)
        return record

    def _schedule_expiry(self, job_id: str, finished_at: float) -> None:
        self.store.keep_until(
            job_id, sweep_at=finished_at + self.retention_s, purge_at=finished_at + 2 * self.retention_s
        )
