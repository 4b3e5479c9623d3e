"""The job logic on both stores it ships with: Redis (scaled out) and SQLite (`mate serve`), same behaviour."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.jobs import ArtifactStore, Jobs, QueueFull, Submission, to_schema
from service.jobs.redis_store import RedisJobStore
from service.jobs.sqlite_store import SqliteJobStore
from service.jobs.store import JobStore
from service.schemas import ExtractionSpec, JobError, JobStatus, ResolvedOptions, Stage
from tests.service.conftest import RedisServer

DB = 5  # a Redis database of its own, flushed per test


@pytest.fixture(params=["redis", "sqlite"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[JobStore]:
    if request.param == "redis":
        server: RedisServer = request.getfixturevalue("redis_server")
        redis_store = RedisJobStore(server.db_url(DB), prefix="t")
        redis_store.redis.flushdb()
        yield redis_store
        redis_store.redis.flushdb()
        redis_store.close()
    else:
        sqlite_store = SqliteJobStore(tmp_path / "jobs.sqlite3")
        yield sqlite_store
        sqlite_store.close()


@pytest.fixture
def jobs(store: JobStore, tmp_path: Path) -> Jobs:
    return Jobs(store, ArtifactStore(tmp_path / "artifacts"), retention_s=60, max_deliveries=2)


def submission(owner: str = "o1", key: str | None = None) -> Submission:
    spec = ExtractionSpec(
        image="image.png", image_sha256="0" * 64, options=ResolvedOptions(size=64, steps=2), quad=[0.0] * 8
    )
    return Submission(owner=owner, spec=spec, files={"image.png": b"png bytes"}, region="quad", idempotency_key=key)


def test_submit_writes_inputs_and_a_queued_record(jobs: Jobs) -> None:
    record, created = jobs.submit(submission(), queue_limit=10)
    assert created and record.status == JobStatus.queued
    assert (jobs.artifacts.inputs_dir(record.id) / "image.png").read_bytes() == b"png bytes"
    assert jobs.artifacts.read_spec(record.id).options.steps == 2
    stored = jobs.store.get(record.id)
    assert stored is not None and stored.region == "quad" and stored.owner == "o1"
    job = to_schema(stored)
    assert job.status == JobStatus.queued and job.options.size == 64 and job.result is None
    assert jobs.store.counts()[JobStatus.queued] == 1


def test_queue_limit_leaves_nothing_behind(jobs: Jobs) -> None:
    jobs.submit(submission(), queue_limit=2)
    jobs.submit(submission(), queue_limit=2)
    with pytest.raises(QueueFull):
        jobs.submit(submission(), queue_limit=2)
    assert len(jobs.artifacts.job_ids()) == 2
    assert not list(jobs.artifacts.root.glob(".staging-*"))


def test_idempotency_key_returns_the_same_job_per_owner(jobs: Jobs) -> None:
    first, created = jobs.submit(submission(key="k1"), queue_limit=10)
    again, created_again = jobs.submit(submission(key="k1"), queue_limit=10)
    assert created and not created_again and again.id == first.id
    other, other_created = jobs.submit(submission(owner="o2", key="k1"), queue_limit=10)
    assert other_created and other.id != first.id
    assert set(jobs.artifacts.job_ids()) == {first.id, other.id}  # the replay's inputs were removed
    found = jobs.find_idempotent("o1", "k1")
    assert found is not None and found.id == first.id
    assert jobs.find_idempotent("o1", "k2") is None


def test_owners_see_only_their_jobs(jobs: Jobs) -> None:
    mine, _ = jobs.submit(submission(owner="me"), queue_limit=10)
    time.sleep(0.01)
    second, _ = jobs.submit(submission(owner="me"), queue_limit=10)
    assert jobs.visible(mine.id, "me") is not None
    assert jobs.visible(mine.id, "you") is None
    assert [r.id for r in jobs.store.list_owner("me", 10)] == [second.id, mine.id]
    assert jobs.store.list_owner("you", 10) == []


def test_a_run_from_start_to_success(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    running = jobs.begin(record.id)
    assert running is not None and running.status == JobStatus.running and running.deliveries == 1
    assert running.started_at is not None
    jobs.progress(record.id, Stage.sampling, 1, 2, 0.5)
    mid = jobs.store.get(record.id)
    assert mid is not None and (mid.stage, mid.step, mid.total, mid.fraction) == ("sampling", 1, 2, 0.5)
    done = jobs.succeed(record.id, {"zip": "z", "maps": {}, "size": [64, 64], "bytes": 1, "sha256": "s"})
    assert done is not None and done.status == JobStatus.succeeded and done.fraction == 1.0
    assert done.expires_at is not None and done.finished_at is not None
    assert done.expires_at == pytest.approx(done.finished_at + 60)
    counts = jobs.store.counts()
    assert counts[JobStatus.succeeded] == 1 and counts[JobStatus.queued] == 0 and counts[JobStatus.running] == 0
    # Finished jobs cannot start again, and a late cancel only removes the files.
    assert jobs.begin(record.id) is None
    after = jobs.cancel(done)
    assert after.status == JobStatus.succeeded and after.artifacts_removed
    assert not jobs.artifacts.exists(record.id)


def test_cancel_of_a_queued_job_is_immediate_and_the_worker_skips_it(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    canceled = jobs.cancel(record)
    assert canceled.status == JobStatus.canceled and canceled.finished_at is not None
    assert not jobs.artifacts.exists(record.id)
    assert jobs.begin(record.id) is None  # the message arrives later: nothing runs
    stored = jobs.store.get(record.id)
    assert stored is not None and stored.status == JobStatus.canceled and stored.started_at is None
    assert jobs.cancel(stored).status == JobStatus.canceled  # idempotent


def test_cancel_of_a_running_job_asks_the_worker(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    running = jobs.begin(record.id)
    assert running is not None
    assert not jobs.cancel_requested(record.id)
    asked = jobs.cancel(running)
    assert asked.status == JobStatus.running and asked.cancel_requested
    assert jobs.cancel_requested(record.id)
    final = jobs.finish_canceled(record.id)
    assert final is not None and final.status == JobStatus.canceled
    assert not jobs.artifacts.exists(record.id)
    # A success reported after the cancel does not resurrect it.
    assert jobs.succeed(record.id, {}) is None


def test_a_poisonous_job_fails_after_max_deliveries(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    assert jobs.begin(record.id) is not None  # delivery 1: the worker dies
    assert jobs.begin(record.id) is not None  # delivery 2 (redelivered while running): dies again
    assert jobs.begin(record.id) is None  # delivery 3 > max_deliveries=2: failed, not run
    failed = jobs.store.get(record.id)
    assert failed is not None and failed.status == JobStatus.failed
    assert failed.error is not None and failed.error["code"] == "worker_lost"


def test_failure_keeps_the_error(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    jobs.begin(record.id)
    failed = jobs.fail(record.id, JobError(code="invalid_input", message="quad: is degenerate", field="quad"))
    assert failed is not None
    job = to_schema(failed)
    assert job.status == JobStatus.failed and job.error is not None and job.error.field == "quad"


def test_sweep_removes_expired_artefacts_and_keeps_the_record(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    jobs.begin(record.id)
    jobs.succeed(record.id, {"zip": "z", "maps": {}, "size": [64, 64], "bytes": 1, "sha256": "s"})
    assert jobs.sweep(now=time.time() + 30) == []  # not yet
    assert jobs.artifacts.exists(record.id)
    assert jobs.sweep(now=time.time() + 61) == [record.id]
    assert not jobs.artifacts.exists(record.id)
    stored = jobs.store.get(record.id)
    assert stored is not None and stored.artifacts_removed and to_schema(stored).result is None
    assert jobs.sweep(now=time.time() + 62) == []  # swept once


def test_heartbeats_and_stage_histogram(store: JobStore) -> None:
    now = time.time()
    store.heartbeat("w1", ["extractions"], now)
    store.heartbeat("w2", ["training"], now - 100)
    assert [w.name for w in store.live_workers(now, 15)] == ["w1"]
    assert store.live_workers(now, 15)[0].queues == ["extractions"]
    store.forget_worker("w1")
    assert store.live_workers(now, 15) == []
    store.record_stage("sampling", 0.3)
    store.record_stage("sampling", 7.0)
    stats = store.stage_stats()["sampling"]
    assert stats.count == 2 and stats.total_s == pytest.approx(7.3)
    cumulative = dict(stats.buckets)
    assert cumulative[0.25] == 0 and cumulative[0.5] == 1 and cumulative[10.0] == 2


def test_compare_and_set_refuses_stale_transitions(jobs: Jobs) -> None:
    record, _ = jobs.submit(submission(), queue_limit=10)
    jobs.cancel(record)
    # A worker that read "queued" before the cancel cannot move it to running now.
    assert (
        jobs.store.transition(record.id, frozenset({JobStatus.queued}), JobStatus.running, {"started_at": "1"}) is None
    )
    assert not jobs.store.update("f" * 32, {"stage": "sampling"})  # a missing job is never created by an update
    assert jobs.store.get("f" * 32) is None
