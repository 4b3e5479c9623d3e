"""The Celery tasks: one extraction (queue `extractions`) and one training run (queue `training`).

A task carries only a job id; everything else is in the job's record and folder, so a redelivered message runs the
same job and a message of a canceled or expired job is skipped on arrival.
"""

from __future__ import annotations

import contextlib
import logging
import time
from typing import Any

import redis.exceptions
from celery import Task
from celery.exceptions import Reject, SoftTimeLimitExceeded, TimeLimitExceeded
from celery.signals import task_failure

from service.jobs import Jobs, open_jobs
from service.jobs.artifacts import refused_by_volume
from service.schemas import MAP_NAMES, JobError, TrainingSpec
from service.settings import get_settings
from service.worker import engine, faults
from service.worker.celery_app import app
from service.worker.celery_config import EXTRACT_TASK, TRAIN_TASK
from service.worker.progress import CancelPoll, ProgressReporter

log = logging.getLogger(__name__)

_jobs: Jobs | None = None

# The job store (Redis) went away: an outage of the deployment, not a failure of the job.
STORE_UNREACHABLE = (redis.exceptions.ConnectionError, redis.exceptions.TimeoutError)


def worker_jobs() -> Jobs:
    """This process's job logic and store connection, opened on first use (after the fork)."""
    global _jobs
    if _jobs is None:
        settings = get_settings()
        faults.announce(settings.fault_injection)
        _jobs = open_jobs(settings)
    return _jobs


def result_summary(job_id: str, material: dict[str, Any], zip_bytes: int, zip_sha256: str) -> dict[str, Any]:
    base = f"/v1/extractions/{job_id}"
    return {
        "zip": f"{base}/result",
        "maps": {name: f"{base}/maps/{name}.png" for name in MAP_NAMES},
        "size": list(material.get("size", [])),
        "bytes": zip_bytes,
        "sha256": zip_sha256,
        "material": material,
    }


def run_extraction(job_id: str) -> str:
    """One extraction, start to finish; the job's final status (or "skipped")."""
    import hashlib

    settings = get_settings()
    jobs = worker_jobs()
    record = jobs.begin(job_id)
    if record is None:
        log.info("job %s skipped (canceled, finished, gone or out of deliveries)", job_id)
        return "skipped"
    reporter = ProgressReporter(jobs, job_id, settings.progress_interval_s)
    scratch = jobs.artifacts.scratch_zip(job_id)
    started = time.perf_counter()
    try:
        spec = jobs.artifacts.read_spec(job_id)
        faults.crash_if_poisoned(settings.fault_injection, spec.options.seed)
        progress = faults.slowed(settings.fault_injection, reporter)
        material = engine.extract(
            settings, jobs.artifacts.inputs_dir(job_id), spec, scratch, progress, CancelPoll(jobs, job_id)
        )
        data = scratch.read_bytes()
        jobs.artifacts.publish_result(job_id, scratch)
        jobs.succeed(job_id, result_summary(job_id, material, len(data), hashlib.sha256(data).hexdigest()))
        outcome = "succeeded"
    except engine.Canceled:
        jobs.finish_canceled(job_id)
        outcome = "canceled"
    except engine.InputError as e:
        jobs.fail(job_id, JobError(code="invalid_input", message=e.message, field=e.field))
        outcome = "failed"
    except SoftTimeLimitExceeded:
        limit = settings.soft_time_limit_s
        jobs.fail(job_id, JobError(code="timeout", message=f"the job ran past its time limit of {limit} s"))
        outcome = "failed"
    except STORE_UNREACHABLE:
        raise
    except Exception as e:
        if isinstance(e, OSError) and refused_by_volume(e):
            log.error("job %s: the artefact volume refused a write: %s", job_id, e)
            # The message names the cause, never the server's paths.
            message = f"the artefact volume refused the result ({e.strerror}); retry when it is writable again"
        else:
            log.exception("job %s failed", job_id)
            message = f"{type(e).__name__}: {e}"[:500]
        jobs.fail(job_id, JobError(code="internal", message=message))
        outcome = "failed"
    finally:
        with contextlib.suppress(OSError):  # a read-only volume refuses the unlink too
            scratch.unlink(missing_ok=True)
        reporter.finish()
    log.info("job %s %s in %.2f s", job_id, outcome, time.perf_counter() - started)
    return outcome


@app.task(name=EXTRACT_TASK, bind=True)
def extract(self: Task, job_id: str) -> str:
    try:
        return run_extraction(job_id)
    except STORE_UNREACHABLE as e:
        # Nothing could be recorded, so the message must not be acknowledged (acks_late acks failed tasks too):
        # requeued, or with the broker down as well redelivered after its visibility timeout, the job runs again
        # instead of staying `running` forever.
        log.warning("job %s: the job store is unreachable (%s); requeued", job_id, type(e).__name__)
        raise Reject(requeue=True) from e


@task_failure.connect
def _hard_time_limit(sender: Any = None, task_id: str | None = None, exception: Any = None, **_: Any) -> None:
    """A job killed by the hard time limit never got to say so itself: its record is failed from the parent."""
    if getattr(sender, "name", None) == EXTRACT_TASK and isinstance(exception, TimeLimitExceeded) and task_id:
        message = f"the job was killed at its hard time limit of {get_settings().job_time_limit_s} s"
        worker_jobs().fail(task_id, JobError(code="timeout", message=message))


@app.task(name=TRAIN_TASK, bind=True)
def train(self: Task, spec: dict[str, Any]) -> str:
    """A training run (the knobs of `mate train`) on a `mate trainer` worker; the run folder it wrote."""
    training = TrainingSpec.model_validate(spec)
    log.info("training %s/%s from %s into %s", training.target, training.preset, training.data, training.out)
    engine.train(training, get_settings())
    return training.out
