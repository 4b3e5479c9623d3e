"""Fixtures of the reliability tests: a Redis server with its append-only file on that a test may kill and restart,
and a fault deployment (gateway + two real `celery worker` processes) whose workers a test may kill.

Built from the service tests' own pieces (tests/service/helpers.py: Process, service_env, start_gateway,
start_worker, wait_for; tests/service/conftest.py: tiny_checkpoint, the API keys); every process started here is
stopped by its own pid (or process group) at the end of the module.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from tests.service.conftest import AUTH_A, KEY_A, KEY_B
from tests.service.helpers import Process, free_port, multipart, photo_png, service_env, start_gateway, start_worker
from tests.service.helpers import wait_for as _wait_for

PHOTO = photo_png(96, 80)
BOX = "8,8,88,72"
CRASH_SEED = 4242  # a job with this seed SIGKILLs its worker process (MATE_FAULT_INJECTION's crash_seed)
# Every diffusion step of the fault workers sleeps this long (MATE_FAULT_INJECTION's step_delay_s): a 20-step job
# samples for at least 4 s and a 1000-step one runs far past the soft time limit, however fast the machine.
STEP_DELAY_S = 0.2
MAX_DELIVERIES = 2
VISIBILITY_TIMEOUT_S = 20  # the smallest the settings allow: a dead worker's job comes back this long after delivery
JOB_TIME_LIMIT_S = 19  # below the visibility timeout, as the settings demand; the soft limit is 14 s
SOFT_TIME_LIMIT_S = 14


def wait_for(predicate: Any, timeout_s: float, what: str, interval_s: float = 0.05) -> Any:
    return _wait_for(predicate, timeout_s, what, interval_s)


# ---------------------------------------------------------------------------------------------------------------
# Redis with the append-only file on, restartable on the same port and folder


class AofRedis:
    """A private redis-server (appendonly yes, appendfsync always): kill -9 loses no acknowledged write."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.port = free_port()
        self.process: Process | None = None
        self.starts = 0

    def url(self, db: int = 0) -> str:
        return f"redis://127.0.0.1:{self.port}/{db}"

    def client(self, db: int = 0) -> redis.Redis:
        return redis.Redis(port=self.port, db=db, decode_responses=True, socket_timeout=5)

    def start(self) -> None:
        self.starts += 1
        argv = ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--appendonly", "yes",
                "--appendfsync", "always", "--save", "", "--dir", str(self.folder)]  # fmt: skip
        self.process = Process(argv, os.environ.copy(), self.folder / f"redis-{self.starts}.log")
        client = self.client()
        wait_for(lambda: _answers(client), 20, "redis-server to answer PING")

    def kill(self) -> None:
        """SIGKILL: no shutdown, no final save; only what the append-only file already holds survives."""
        assert self.process is not None
        os.killpg(self.process.popen.pid, signal.SIGKILL)
        self.process.popen.wait(timeout=10)
        self.process.stop()  # closes its log

    def stop(self) -> None:
        if self.process is not None:
            self.process.stop()


def _answers(client: redis.Redis) -> bool:
    try:
        return bool(client.ping())
    except redis.RedisError:
        return False


# ---------------------------------------------------------------------------------------------------------------
# The artefact volume: a tmpfs of its own when this machine lets us mount, so a test can make it refuse writes


# Mounting needs root and mount(8); CI and `make test` run as root here.
CAN_MOUNT = os.geteuid() == 0 and shutil.which("mount") is not None


def mount_tmpfs(path: Path, size: str = "64m") -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if not CAN_MOUNT:
        return False
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(path)],
                          capture_output=True, check=False)  # fmt: skip
    return done.returncode == 0


def remount(path: Path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(path)], check=True, capture_output=True)


def unmount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], check=False, capture_output=True)


# ---------------------------------------------------------------------------------------------------------------
# The fault deployment


@dataclass
class FaultDeployment:
    """Gateway + two workers (concurrency 1 each) on an AofRedis, artefacts on their own volume."""

    url: str
    aof: AofRedis
    artifact_dir: Path
    tmpfs: bool  # the artefact folder is a tmpfs mount this deployment may remount read-only
    env: dict[str, str]
    logs: Path
    gateway: Process
    workers: list[Process] = field(default_factory=list)
    started: int = 0

    def add_worker(self) -> Process:
        self.started += 1
        worker = start_worker(self.env, self.logs / f"worker-{self.started}.log")
        self.workers.append(worker)
        return worker

    def kill_worker(self, worker: Process) -> None:
        """kill -9 of the whole worker (its main process and its pool child), as when its host dies."""
        os.killpg(worker.popen.pid, signal.SIGKILL)
        worker.popen.wait(timeout=10)
        worker.stop()
        self.workers.remove(worker)

    def worker_of(self, job_id: str) -> Process | None:
        """The live worker that received the job (Celery logs `Task mate.extract[<id>] received`)."""
        for worker in self.workers:
            if f"[{job_id}] received" in worker.log.read_text(errors="replace"):
                return worker
        return None

    def all_logs(self) -> str:
        return "".join(p.read_text(errors="replace") for p in sorted(self.logs.glob("*.log")))

    def live_worker_count(self) -> int:
        try:
            body = httpx.get(self.url + "/readyz", timeout=10).json()
        except httpx.HTTPError:
            return 0
        return len(body.get("workers") or [])

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=30.0, headers=AUTH_A)

    def store(self) -> redis.Redis:
        return self.aof.client(0)

    def record(self, job_id: str) -> dict[str, str]:
        return self.store().hgetall(f"mate:job:{job_id}")  # type: ignore[return-value]

    def finished(self) -> dict[str, int]:
        raw: dict[str, str] = self.store().hgetall("mate:finished")  # type: ignore[assignment]
        return {k: int(v) for k, v in raw.items()}

    def broker_backlog(self) -> tuple[int, int]:
        """(messages waiting in the extractions list, messages delivered but not acknowledged)."""
        store = self.store()
        return int(store.llen("extractions")), int(store.hlen("unacked"))

    def stop(self) -> None:
        for process in [*self.workers, self.gateway]:
            process.stop()
        self.workers.clear()


def submit(client: httpx.Client, steps: int, seed: int = 0, size: int = 64) -> str:
    files, data = multipart(PHOTO, box=BOX, options={"size": size, "steps": steps, "seed": seed})
    response = client.post("/v1/extractions", files=files, data=data)
    assert response.status_code == 202, response.text
    return str(response.json()["id"])


def job(client: httpx.Client, job_id: str) -> dict[str, Any]:
    response = client.get(f"/v1/extractions/{job_id}")
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    return body


def wait_job(client: httpx.Client, job_id: str, statuses: set[str], timeout_s: float) -> dict[str, Any]:
    def reached() -> dict[str, Any] | None:
        body = job(client, job_id)
        return body if body["status"] in statuses else None

    result: dict[str, Any] = wait_for(reached, timeout_s, f"job {job_id} to reach {statuses}", interval_s=0.1)
    return result


def wait_sampling(client: httpx.Client, job_id: str, timeout_s: float = 60) -> dict[str, Any]:
    """Until the job reports a diffusion step done (stage sampling, step >= 1)."""

    def sampling() -> dict[str, Any] | None:
        body = job(client, job_id)
        assert body["status"] in ("queued", "running"), body
        progress = body["progress"]
        return body if progress["stage"] == "sampling" and progress["step"] >= 1 else None

    result: dict[str, Any] = wait_for(sampling, timeout_s, f"job {job_id} to be sampling", interval_s=0.02)
    return result


@pytest.fixture(scope="module")
def fault_deployment(tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint: Path) -> Iterator[FaultDeployment]:
    root = tmp_path_factory.mktemp("faults")
    logs = root / "logs"
    logs.mkdir()
    (root / "redis").mkdir()
    aof = AofRedis(root / "redis")
    aof.start()
    artifact_dir = root / "artifacts"
    tmpfs = mount_tmpfs(artifact_dir)
    env = service_env(
        MATE_BROKER_URL=aof.url(0),
        MATE_ARTIFACT_DIR=str(artifact_dir),
        MATE_API_KEYS=f"{KEY_A},{KEY_B}",
        MATE_CHECKPOINT=str(tiny_checkpoint),
        MATE_DEVICE="cpu",
        MATE_MAX_STEPS="1000",
        MATE_QUEUE_LIMIT="50",
        MATE_HEARTBEAT_INTERVAL_S="0.5",
        MATE_PROGRESS_INTERVAL_S="0.05",
        MATE_VISIBILITY_TIMEOUT_S=str(VISIBILITY_TIMEOUT_S),
        MATE_JOB_TIME_LIMIT_S=str(JOB_TIME_LIMIT_S),
        MATE_MAX_DELIVERIES=str(MAX_DELIVERIES),
        MATE_FAULT_INJECTION=json.dumps({"crash_seed": CRASH_SEED, "step_delay_s": STEP_DELAY_S}),
        OMP_NUM_THREADS="1",  # two workers on a 2-core machine: one thread each
    )
    gateway: Process | None = None
    deployment: FaultDeployment | None = None
    try:
        gateway, url = start_gateway(env, logs / "gateway.log")
        deployment = FaultDeployment(url, aof, artifact_dir, tmpfs, env, logs, gateway)
        for _ in range(2):
            deployment.add_worker()
        wait_for(lambda: deployment.live_worker_count() == 2, 90, "two worker heartbeats on /readyz", 0.2)
        yield deployment
    finally:
        if deployment is not None:
            deployment.stop()
        elif gateway is not None:
            gateway.stop()
        aof.stop()
        if tmpfs:
            with contextlib.suppress(subprocess.CalledProcessError):
                remount(artifact_dir, "rw")
            unmount(artifact_dir)


def dump(value: object) -> str:
    return json.dumps(value, indent=1, default=str)


def sleep(seconds: float) -> None:
    time.sleep(seconds)
