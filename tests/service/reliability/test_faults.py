"""Faults on real processes: a worker killed mid-sampling, Redis killed and restarted, every Redis connection cut, an
artefact volume that refuses writes, a job past its time limit, a job that kills its worker every time. Each ends
with nothing lost, nothing done twice, and the queue moving on.

One deployment for the module (tests/service/reliability/conftest.py): gateway + two `celery worker` processes on a
private redis-server with the append-only file on; visibility timeout 20 s, hard time limit 19 s (soft 14 s), at
most 2 deliveries, workers with MATE_FAULT_INJECTION set (a crash seed, and a delay before every diffusion step so
that a job is slow by construction: each test that needs a job still running, or past its time limit, gets one on
any machine).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import time
import zipfile
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import KEY_A, KEY_B
from tests.service.helpers import multipart
from tests.service.reliability.conftest import (
    BOX,
    CAN_MOUNT,
    CRASH_SEED,
    MAX_DELIVERIES,
    PHOTO,
    SOFT_TIME_LIMIT_S,
    STEP_DELAY_S,
    VISIBILITY_TIMEOUT_S,
    FaultDeployment,
    dump,
    job,
    remount,
    submit,
    wait_for,
    wait_job,
    wait_sampling,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

JOB_DONE_S = 90  # generous: two workers share two busy cores with the rest of the machine


def assert_problem(response: httpx.Response, status: int) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json"), response.headers
    body: dict = response.json()
    assert body["status"] == status and body["type"].startswith("urn:mate:problem:") and body["title"]
    return body


def assert_valid_result(client: httpx.Client, body: dict) -> bytes:
    zipped = client.get(f"/v1/extractions/{body['id']}/result")
    assert zipped.status_code == 200, zipped.text
    assert hashlib.sha256(zipped.content).hexdigest() == body["result"]["sha256"]
    with zipfile.ZipFile(io.BytesIO(zipped.content)) as zf:
        assert zf.testzip() is None
        assert {"albedo.png", "normal.png", "roughness.png", "height.png", "material.json"} <= set(zf.namelist())
    return zipped.content


def wait_drained(deployment: FaultDeployment, timeout_s: float) -> None:
    wait_for(lambda: deployment.broker_backlog() == (0, 0), timeout_s, "the broker queue to drain", 0.2)


def test_worker_killed_mid_sampling_the_job_completes_exactly_once(fault_deployment: FaultDeployment) -> None:
    deployment = fault_deployment
    with deployment.client() as client:
        job_id = submit(client, steps=20)
        sampling = wait_sampling(client, job_id)
        victim = deployment.worker_of(job_id)
        assert victim is not None, deployment.all_logs()[-3000:]
        survivor = next(w for w in deployment.workers if w is not victim)
        finished_before = deployment.finished().get("succeeded", 0)
        deployment.kill_worker(victim)  # SIGKILL to its process group: main process and pool child
        assert not victim.alive()
        killed_at = job(client, job_id)
        # It died while sampling: the record still says so (nobody has finished it).
        assert killed_at["status"] == "running" and killed_at["progress"]["stage"] == "sampling", dump(killed_at)
        assert sampling["progress"]["step"] < sampling["progress"]["total"]

        # The unacknowledged message comes back after the visibility timeout and the survivor runs it.
        done = wait_job(client, job_id, {"succeeded", "failed"}, VISIBILITY_TIMEOUT_S + 30 + JOB_DONE_S)
        assert done["status"] == "succeeded", dump(done)
        assert_valid_result(client, done)
        assert f"[{job_id}] received" in survivor.tail(10**7)
        wait_drained(deployment, 30)
        record = deployment.record(job_id)
        assert record["deliveries"] == "2", dump(record)  # delivered to the victim, then to the survivor
        assert deployment.finished().get("succeeded", 0) == finished_before + 1  # one completion, counted once
        logs = deployment.all_logs()
        assert logs.count(f"job {job_id} succeeded") == 1, logs[-4000:]
        assert job(client, job_id)["result"]["sha256"] == done["result"]["sha256"]
    # Back to two workers for the tests that follow.
    deployment.add_worker()
    wait_for(lambda: deployment.live_worker_count() == 2, 90, "the replacement worker's heartbeat", 0.2)


def test_redis_restart_loses_nothing_and_the_queue_drains(fault_deployment: FaultDeployment) -> None:
    deployment = fault_deployment
    with deployment.client() as client:
        finished_id = submit(client, steps=2)
        finished = wait_job(client, finished_id, {"succeeded"}, JOB_DONE_S)
        finished_zip = assert_valid_result(client, finished)
        pending = [submit(client, steps=20, seed=i) for i in range(4)]  # two run, two wait
        wait_for(lambda: sum(job(client, i)["status"] == "running" for i in pending) == 2, JOB_DONE_S, "two running")
        before = {i: job(client, i)["status"] for i in pending}
        assert sorted(before.values()) == ["queued", "queued", "running", "running"], before

        deployment.aof.kill()
        try:
            ready = assert_problem(client.get("/readyz"), 503)
            assert ready["store"] is False and ready["broker"] is False
            files, data = (
                {"image": ("p.png", b"\x89PNG\r\n\x1a\n", "image/png")},
                {"options": '{"steps": 2, "size": 64}'},
            )
            refused = assert_problem(client.post("/v1/extractions", files=files, data=data), 503)
            assert refused["type"] == "urn:mate:problem:unavailable"
            assert_problem(client.get(f"/v1/extractions/{finished_id}"), 503)
        finally:
            deployment.aof.start()

        # Everything that was acknowledged before the crash is there, exactly as it was.
        assert job(client, finished_id) == finished
        assert client.get(f"/v1/extractions/{finished_id}/result").content == finished_zip
        for job_id in pending:
            assert job(client, job_id)["status"] in ("queued", "running", "succeeded"), job_id
        # And the queue drains: every pending job succeeds (a running one whose worker lost Redis mid-job comes
        # back through its unacknowledged message).
        for job_id in pending:
            done = wait_job(client, job_id, {"succeeded", "failed", "canceled"}, VISIBILITY_TIMEOUT_S + 30 + JOB_DONE_S)
            assert done["status"] == "succeeded", dump(done)
            assert_valid_result(client, done)
        wait_drained(deployment, VISIBILITY_TIMEOUT_S + 30)
        wait_for(lambda: deployment.live_worker_count() == 2, 30, "both workers back on /readyz", 0.2)
        after = submit(client, steps=2)
        assert wait_job(client, after, {"succeeded", "failed"}, JOB_DONE_S)["status"] == "succeeded"


def test_dropped_redis_connections_mid_job_the_job_completes_exactly_once(fault_deployment: FaultDeployment) -> None:
    """A network blip: Redis stays up but every client connection to it is cut (CLIENT KILL), the consumers', the
    workers' store connections and the gateway's, while a job samples."""
    deployment = fault_deployment
    with deployment.client() as client:
        job_id = submit(client, steps=20)
        wait_sampling(client, job_id)
        finished_before = deployment.finished().get("succeeded", 0)
        cut = deployment.store().execute_command("CLIENT", "KILL", "TYPE", "normal")
        assert int(cut) >= 4  # two consumers, two workers' stores, the gateway, ...
        done = wait_job(client, job_id, {"succeeded", "failed"}, JOB_DONE_S)
        assert done["status"] == "succeeded", dump(done)
        assert_valid_result(client, done)
        wait_drained(deployment, VISIBILITY_TIMEOUT_S + 30)
        assert deployment.record(job_id)["deliveries"] == "1"
        assert deployment.finished().get("succeeded", 0) == finished_before + 1
        assert deployment.all_logs().count(f"job {job_id} succeeded") == 1
        wait_for(lambda: deployment.live_worker_count() == 2, 30, "both workers back on /readyz", 0.2)


def _fill(volume: Path) -> Path:
    """Take every free byte of the volume (ENOSPC from then on, for every process)."""
    filler = volume / ".filler"
    free = os.statvfs(volume).f_bavail * os.statvfs(volume).f_frsize
    with open(filler, "wb") as f, contextlib.suppress(OSError):
        block = b"\0" * (1 << 20)
        for _ in range(free // len(block) + 2):
            f.write(block)
    return filler


@pytest.mark.skipif(not CAN_MOUNT, reason="needs a tmpfs of its own for the artefact volume (root and mount(8))")
@pytest.mark.parametrize("refusal", ["read-only", "full"])
def test_artefact_volume_refusing_writes_fails_the_job_cleanly(fault_deployment: FaultDeployment, refusal: str) -> None:
    deployment = fault_deployment
    volume = deployment.artifact_dir
    assert deployment.tmpfs, "this machine may mount, but the artefact tmpfs was not mounted"
    with deployment.client() as client:
        job_id = submit(client, steps=20)
        wait_sampling(client, job_id)
        filler: Path | None = None
        try:
            if refusal == "read-only":
                remount(volume, "ro")  # what a kernel does to a volume after an I/O error
            else:
                filler = _fill(volume)
            done = wait_job(client, job_id, {"succeeded", "failed"}, JOB_DONE_S)
            assert done["status"] == "failed", dump(done)
            error = done["error"]
            assert error["code"] == "internal"
            assert "artefact volume" in error["message"], error
            assert str(volume) not in error["message"]  # no server path in what the client reads
            assert_problem(client.get(f"/v1/extractions/{job_id}/result"), 409)
            assert_problem(client.get(f"/v1/extractions/{job_id}/maps/albedo.png"), 409)
            job_dir = volume / job_id
            assert not (job_dir / "result.zip").exists()
            assert not [p.name for p in job_dir.rglob("*") if p.suffix in (".tmp", ".zip")]
            # A submit while the volume refuses writes is a 503 problem and leaves no record.
            before = set(deployment.store().keys("mate:job:*"))
            files, data = multipart(PHOTO, box=BOX, options={"steps": 2, "size": 64})
            refused = assert_problem(client.post("/v1/extractions", files=files, data=data), 503)
            assert "artefact volume" in refused["detail"]
            assert set(deployment.store().keys("mate:job:*")) == before
        finally:
            if refusal == "read-only":
                remount(volume, "rw")
            elif filler is not None:
                filler.unlink()
        assert not list(volume.glob(".staging-*"))
        # The volume is back: so is the service.
        after = submit(client, steps=2)
        assert wait_job(client, after, {"succeeded", "failed"}, JOB_DONE_S)["status"] == "succeeded"


def test_a_job_past_its_time_limit_fails_as_timeout(fault_deployment: FaultDeployment) -> None:
    steps = 1000
    assert steps * STEP_DELAY_S > 10 * SOFT_TIME_LIMIT_S  # past the limit by construction, not by a slow machine
    with fault_deployment.client() as client:
        job_id = submit(client, steps=steps)
        started = time.monotonic()
        done = wait_job(client, job_id, {"succeeded", "failed"}, SOFT_TIME_LIMIT_S + JOB_DONE_S)
        assert done["status"] == "failed", dump(done)
        assert done["error"]["code"] == "timeout", done["error"]
        assert f"{SOFT_TIME_LIMIT_S} s" in done["error"]["message"]
        assert done["progress"]["stage"] == "sampling" and done["progress"]["step"] < steps
        assert time.monotonic() - started >= SOFT_TIME_LIMIT_S - 1
        assert_problem(client.get(f"/v1/extractions/{job_id}/result"), 409)
        assert not list((fault_deployment.artifact_dir / job_id).glob(".*.tmp"))
        # The worker is free again: the next job runs.
        after = submit(client, steps=2)
        assert wait_job(client, after, {"succeeded", "failed"}, JOB_DONE_S)["status"] == "succeeded"


def test_a_job_that_kills_its_worker_every_time_is_given_up_and_the_queue_moves_on(
    fault_deployment: FaultDeployment,
) -> None:
    deployment = fault_deployment
    with deployment.client() as client:
        poison = submit(client, steps=2, seed=CRASH_SEED)
        behind = [submit(client, steps=2, seed=i) for i in range(3)]
        done = wait_job(client, poison, {"succeeded", "failed"}, 3 * JOB_DONE_S)
        assert done["status"] == "failed", dump(done)
        assert done["error"]["code"] == "worker_lost", done["error"]
        assert f"after {MAX_DELIVERIES} deliveries" in done["error"]["message"]
        record = deployment.record(poison)
        assert record["deliveries"] == str(MAX_DELIVERIES + 1)  # the last delivery only recorded the failure
        logs = deployment.all_logs()
        # It ran (and killed its worker process) exactly MAX_DELIVERIES times.
        assert logs.count("exited with 'signal 9 (SIGKILL)'") >= MAX_DELIVERIES
        assert logs.count(f"mate.extract[{poison}] received") == MAX_DELIVERIES + 1
        for job_id in behind:
            assert wait_job(client, job_id, {"succeeded", "failed"}, JOB_DONE_S)["status"] == "succeeded"
        wait_drained(deployment, 30)
        assert deployment.live_worker_count() == 2  # Celery replaced the killed pool processes


def test_no_key_in_the_logs_of_the_faults(fault_deployment: FaultDeployment) -> None:
    """Whatever the faults above made the processes log (tracebacks, lost connections, refused writes), no API key
    is in it: not the gateway's, not a worker's, not Redis's."""
    logs = fault_deployment.all_logs() + "".join(
        p.read_text(errors="replace") for p in fault_deployment.aof.folder.glob("*.log")
    )
    assert "received" in logs  # the workers' logs are there
    for secret in (KEY_A, KEY_B):
        assert secret not in logs
