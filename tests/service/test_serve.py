"""`mate serve`: the same flow with no Redis at all (filesystem broker, SQLite job store, embedded worker)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import httpx
import pytest

from mate_engine.maps import read_material_zip
from tests.service.conftest import SLOW_FAULTS
from tests.service.helpers import Process, free_port, multipart, photo_png, service_env, sse_events, wait_for, wait_http

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_serve_runs_jobs_without_redis(tmp_path: Path, tiny_checkpoint: Path) -> None:
    artifacts = tmp_path / "artifacts"
    env = service_env(
        MATE_ARTIFACT_DIR=str(artifacts),
        MATE_CHECKPOINT=str(tiny_checkpoint),
        MATE_DEVICE="cpu",
        MATE_HEARTBEAT_INTERVAL_S="0.5",
        MATE_SSE_POLL_INTERVAL_S="0.05",
        MATE_MAX_STEPS="1000",
        MATE_FAULT_INJECTION=SLOW_FAULTS,  # the 500-step job below samples for 25 s at least, on any machine
    )
    assert "MATE_BROKER_URL" not in env
    port = free_port()
    argv = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    serve = Process(argv, env, tmp_path / "serve.log")
    url = f"http://127.0.0.1:{port}"
    try:
        wait_http(url + "/livez", serve, 60)
        wait_http(url + "/readyz", serve, 90)  # the embedded worker's heartbeat, through the SQLite store
        with httpx.Client(base_url=url, timeout=30) as client:
            ready = client.get("/readyz").json()
            assert ready["broker"] and ready["store"] and ready["workers"]

            files, data = multipart(photo_png(96, 80), box="8,8,88,72", options={"size": 64, "steps": 2})
            job = client.post("/v1/extractions", files=files, data=data).json()
            events = [json.loads(d) for e, d in sse_events(client, f"/v1/extractions/{job['id']}/events", {}, 120)
                      if e == "job"]  # fmt: skip
            assert events[-1]["status"] == "succeeded", events[-1]
            zip_path = tmp_path / "out.zip"
            zip_path.write_bytes(client.get(f"/v1/extractions/{job['id']}/result").content)
            maps, meta = read_material_zip(zip_path)
            assert maps.size == (64, 64) and meta["steps"] == 2

            # Cancel works the same way here: a long job stops at its next step.
            files, data = multipart(photo_png(96, 80), box="8,8,88,72", options={"size": 64, "steps": 500})
            long_job = client.post("/v1/extractions", files=files, data=data).json()
            wait_for(
                lambda: client.get(f"/v1/extractions/{long_job['id']}").json()["status"] == "running", 60, "running"
            )
            assert client.delete(f"/v1/extractions/{long_job['id']}").status_code == 202
            wait_for(
                lambda: client.get(f"/v1/extractions/{long_job['id']}").json()["status"] == "canceled", 60, "canceled"
            )
            assert client.get("/").status_code == 200
        # No Redis anywhere: the jobs went through the folder queue and the SQLite file.
        assert (artifacts / ".mate" / "jobs.sqlite3").is_file()
        assert (artifacts / ".mate" / "broker" / "queue").is_dir()
        assert (artifacts / job["id"] / "result.zip").is_file()
        assert not (artifacts / long_job["id"]).exists()
    finally:
        serve.stop(grace_s=30)
    assert not serve.alive()
    wait_for(lambda: not _processes_using(artifacts), 15, "the embedded worker and its pool to exit")


def _processes_using(artifacts: Path) -> list[int]:
    """Live processes whose environment names this test's artefact folder (the embedded worker, its pool)."""
    marker = f"MATE_ARTIFACT_DIR={artifacts}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found
