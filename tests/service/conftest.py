"""Fixtures of the service tests: a private redis-server on a free port, a real gateway (uvicorn) and real
`celery worker` processes, all started once per session and stopped by their own pids."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import redis

from tests.service.helpers import Process, free_port, service_env, start_gateway, start_worker, wait_for

KEY_A = "key-a-0123456789"
KEY_B = "key-b-9876543210"
AUTH_A = {"Authorization": f"Bearer {KEY_A}"}
AUTH_B = {"Authorization": f"Bearer {KEY_B}"}
# The test-only fault setting of the deployments here: every diffusion step sleeps this long first, so a long job
# (hundreds of steps) is long by construction, on a fast machine or a GPU as on a loaded CPU.
STEP_DELAY_S = 0.05
SLOW_FAULTS = json.dumps({"step_delay_s": STEP_DELAY_S})


@dataclass
class RedisServer:
    url: str
    port: int
    client: redis.Redis

    def db_url(self, db: int) -> str:
        return f"redis://127.0.0.1:{self.port}/{db}"


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    if shutil.which("redis-server") is None:
        raise RuntimeError("redis-server is not installed: run `make system-deps` (scripts/system-deps.sh)")
    port = free_port()
    folder = tmp_path_factory.mktemp("redis")
    argv = ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
            "--dir", str(folder)]  # fmt: skip
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = redis.Redis(port=port, decode_responses=True)
    try:
        wait_for(lambda: _pings(client), 10, "redis-server")
        yield RedisServer(url=f"redis://127.0.0.1:{port}/0", port=port, client=client)
    finally:
        process.terminate()
        process.wait(timeout=10)


def _pings(client: redis.Redis) -> bool:
    try:
        return bool(client.ping())
    except redis.ConnectionError:
        return False


@dataclass
class Deployment:
    """One scaled-out deployment on this machine: gateway + Redis + workers sharing one artefact folder."""

    url: str
    artifact_dir: Path
    redis: redis.Redis
    env: dict[str, str]
    gateway: Process
    workers: list[Process]

    def job_keys(self) -> set[str]:
        return set(self.redis.keys("mate:job:*"))

    def job_dirs(self) -> set[str]:
        return {p.name for p in self.artifact_dir.iterdir()} if self.artifact_dir.is_dir() else set()

    def jobs(self) -> tuple[set[str], set[str]]:
        """(job keys, artifact folders) now: compare with `left_since`."""
        return self.job_keys(), self.job_dirs()

    def left_since(self, before: tuple[set[str], set[str]]) -> tuple[set[str], set[str]]:
        """The job keys and artifact folders that were not there at `before` (`jobs()`): what the requests in between
        left behind. Only new ones count: earlier tests' jobs may finish, expire or be swept meanwhile."""
        keys, dirs = self.jobs()
        return keys - before[0], dirs - before[1]

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=30.0)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A random-init tiny checkpoint made by the engine's own helper: the real pipeline, untrained weights."""
    from mate_engine.checkpoint import save_random_checkpoint

    return save_random_checkpoint(tmp_path_factory.mktemp("checkpoint") / "tiny", preset="tiny", seed=0)


@pytest.fixture(scope="session")
def deployment(
    redis_server: RedisServer, tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint: Path
) -> Iterator[Deployment]:
    """Gateway with two API keys and one worker (concurrency 1) on db 0 of the private Redis."""
    logs = tmp_path_factory.mktemp("logs")
    artifact_dir = tmp_path_factory.mktemp("artifacts")
    env = service_env(
        MATE_BROKER_URL=redis_server.db_url(0),
        MATE_ARTIFACT_DIR=str(artifact_dir),
        MATE_API_KEYS=f"{KEY_A},{KEY_B}",
        MATE_CHECKPOINT=str(tiny_checkpoint),
        MATE_QUEUE_LIMIT="50",
        MATE_MAX_STEPS="1000",
        MATE_HEARTBEAT_INTERVAL_S="0.5",
        MATE_PROGRESS_INTERVAL_S="0.05",
        MATE_SSE_POLL_INTERVAL_S="0.05",
        MATE_DEVICE="cpu",
        MATE_FAULT_INJECTION=SLOW_FAULTS,
    )
    redis_server.client.flushdb()
    gateway, url = start_gateway(env, logs / "gateway.log")
    worker = start_worker(env, logs / "worker.log")
    # A client of its own on db 0: a shared one could have been switched to another database by a test.
    store = redis.Redis.from_url(redis_server.db_url(0), decode_responses=True)
    deployment = Deployment(url, artifact_dir, store, env, gateway, [worker])
    try:
        wait_for(lambda: _ready(url, worker), 60, "a worker heartbeat on /readyz", interval_s=0.2)
        yield deployment
    finally:
        for process in [*deployment.workers, gateway]:
            process.stop()


def _ready(url: str, worker: Process) -> bool:
    if not worker.alive():
        raise RuntimeError(f"worker exited: {worker.tail()}")
    return httpx.get(url + "/readyz", timeout=5).status_code == 200


@pytest.fixture
def client(deployment: Deployment) -> Iterator[httpx.Client]:
    with deployment.client() as c:
        yield c


def wait_status(client: httpx.Client, job_id: str, headers: dict[str, str], statuses: set[str], timeout_s: float = 60):
    """Poll a job until its status is one of `statuses`; the job."""

    def done() -> dict | None:
        job = client.get(f"/v1/extractions/{job_id}", headers=headers).json()
        return job if job["status"] in statuses else None

    return wait_for(done, timeout_s, f"job {job_id} to reach {statuses}", interval_s=0.05)


def now() -> float:
    return time.time()
