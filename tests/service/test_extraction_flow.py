"""Whole jobs through the scaled-out deployment: real gateway, real Redis, a real `celery worker` running the real
pipeline on a tiny random-init checkpoint, over HTTP."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from mate_engine.maps import read_material_zip
from tests.service.conftest import AUTH_A, STEP_DELAY_S, Deployment, wait_status
from tests.service.helpers import multipart, photo_png, sse_events, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

PHOTO = photo_png(96, 80)
QUAD = "8,8,88,10,86,72,10,70"
ZIP_FILES = {"albedo.png", "normal.png", "roughness.png", "height.png", "rectified.png", "material.json",
             "material.gltf", "metallic_roughness.png"}  # fmt: skip
LONG = {"size": 64, "steps": 400}  # samples for 400 x STEP_DELAY_S = 20 s at least: still running while a test acts
assert LONG["steps"] * STEP_DELAY_S >= 20


def submit(client: httpx.Client, options: dict, **headers: str) -> dict:
    files, data = multipart(PHOTO, quad=QUAD, options=options)
    response = client.post("/v1/extractions", files=files, data=data, headers={**AUTH_A, **headers})
    assert response.status_code == 202, response.text
    assert response.headers["location"] == f"/v1/extractions/{response.json()['id']}"
    return response.json()


def check_zip(data: bytes, tmp_path: Path, size: int, steps: int, seed: int) -> None:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert set(zf.namelist()) >= ZIP_FILES
        height = np.asarray(Image.open(io.BytesIO(zf.read("height.png"))))
        assert height.dtype == np.uint16 and height.shape == (size, size)
        rectified = Image.open(io.BytesIO(zf.read("rectified.png")))
        assert rectified.mode == "RGBA"
        gltf = json.loads(zf.read("material.gltf"))
        assert gltf["asset"]["version"] == "2.0"
    path = tmp_path / "result.zip"
    path.write_bytes(data)
    maps, meta = read_material_zip(path)
    assert maps.size == (size, size)
    assert np.allclose(np.linalg.norm(maps.normal, axis=-1), 1.0, atol=1e-3)
    assert meta["format"] == "mate-material/1" and meta["size"] == [size, size]
    assert meta["steps"] == steps and meta["seed"] == seed and meta["tileable"] is True
    assert meta["normal_convention"] == "opengl"
    assert set(meta["model"]) >= {"name", "version", "sha256"}
    assert len(meta["source"]["image_sha256"]) == 64


def test_submit_stream_and_download(client: httpx.Client, deployment: Deployment, tmp_path: Path) -> None:
    job = submit(client, {"size": 64, "steps": 2, "seed": 7})
    assert job["status"] == "queued" and job["options"]["size"] == 64 and job["region"] == "quad"
    events = [
        json.loads(data)
        for event, data in sse_events(client, f"/v1/extractions/{job['id']}/events", AUTH_A, timeout_s=120)
        if event == "job"
    ]
    statuses = [e["status"] for e in events]
    assert statuses[-1] == "succeeded", events[-1]
    assert "running" in statuses
    stages = {e["progress"]["stage"] for e in events if e["status"] == "running"}
    assert "sampling" in stages or "decoding" in stages, stages
    fractions = [e["progress"]["fraction"] for e in events]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0

    final = client.get(f"/v1/extractions/{job['id']}", headers=AUTH_A).json()
    assert final["started_at"] and final["finished_at"] and final["expires_at"] and final["error"] is None
    result = final["result"]
    assert result["zip"] == f"/v1/extractions/{job['id']}/result" and result["size"] == [64, 64]
    download = client.get(result["zip"], headers=AUTH_A)
    assert download.status_code == 200 and download.headers["content-type"] == "application/zip"
    assert len(download.content) == result["bytes"]
    check_zip(download.content, tmp_path, size=64, steps=2, seed=7)

    for name, url in result["maps"].items():
        png = client.get(url, headers=AUTH_A)
        assert png.status_code == 200 and png.headers["content-type"] == "image/png", name
        image = Image.open(io.BytesIO(png.content))
        if name != "rectified":
            assert image.size == (64, 64), name
    assert client.get(f"/v1/extractions/{job['id']}/maps/metalness.png", headers=AUTH_A).status_code == 404

    metrics = client.get("/metrics").text
    assert 'mate_stage_duration_seconds_count{stage="sampling"}' in metrics
    assert 'mate_jobs_finished{state="succeeded"}' in metrics

    # DELETE of a finished job removes its files: 204, and the result is gone (410) while the record stays.
    assert client.delete(f"/v1/extractions/{job['id']}", headers=AUTH_A).status_code == 204
    assert not (deployment.artifact_dir / job["id"]).exists()
    gone = client.get(result["zip"], headers=AUTH_A)
    assert gone.status_code == 410 and gone.headers["content-type"].startswith("application/problem+json")
    assert client.get(result["maps"]["albedo"], headers=AUTH_A).status_code == 410
    after = client.get(f"/v1/extractions/{job['id']}", headers=AUTH_A).json()
    assert after["status"] == "succeeded" and after["result"] is None
    assert client.delete(f"/v1/extractions/{job['id']}", headers=AUTH_A).status_code == 204  # idempotent


def test_cancel_running_and_queued_jobs(client: httpx.Client, deployment: Deployment) -> None:
    """One worker, concurrency 1: a long job runs, a second waits in the queue; both are canceled."""
    running = submit(client, LONG)
    wait_for(
        lambda: (
            client.get(f"/v1/extractions/{running['id']}", headers=AUTH_A).json()["progress"]["stage"] == "sampling"
        ),
        120,
        "the long job to be sampling",
    )
    queued = submit(client, {"size": 64, "steps": 2})
    assert client.get(f"/v1/extractions/{queued['id']}", headers=AUTH_A).json()["status"] == "queued"
    assert (deployment.artifact_dir / queued["id"] / "inputs").is_dir()
    assert client.get(f"/v1/extractions/{queued['id']}/result", headers=AUTH_A).status_code == 409

    # The queued one is canceled at once and its folder removed.
    response = client.delete(f"/v1/extractions/{queued['id']}", headers=AUTH_A)
    assert response.status_code == 202 and response.json()["status"] == "canceled"
    assert not (deployment.artifact_dir / queued["id"]).exists()

    # The running one is asked to stop, and stops at its next step.
    response = client.delete(f"/v1/extractions/{running['id']}", headers=AUTH_A)
    assert response.status_code == 202 and response.json()["cancel_requested"] is True
    final = wait_status(client, running["id"], AUTH_A, {"canceled", "succeeded", "failed"}, timeout_s=60)
    assert final["status"] == "canceled", final
    assert final["progress"]["step"] < 400
    wait_for(lambda: not (deployment.artifact_dir / running["id"]).exists(), 10, "the canceled job's folder to go")
    assert client.get(f"/v1/extractions/{running['id']}/result", headers=AUTH_A).status_code == 409
    assert client.delete(f"/v1/extractions/{running['id']}", headers=AUTH_A).status_code == 204

    # The worker then gets the queued job's message and skips it: it never starts.
    probe = submit(client, {"size": 64, "steps": 1})  # behind it in the queue: once this one runs, it was skipped
    wait_status(client, probe["id"], AUTH_A, {"running", "succeeded", "failed"}, timeout_s=120)
    skipped = client.get(f"/v1/extractions/{queued['id']}", headers=AUTH_A).json()
    assert skipped["status"] == "canceled" and skipped["started_at"] is None
    client.delete(f"/v1/extractions/{probe['id']}", headers=AUTH_A)


def test_a_job_whose_worker_process_dies_is_delivered_again(client: httpx.Client, deployment: Deployment) -> None:
    """Late acks + reject on worker lost: SIGKILL the pool process running a job and the job comes back to a
    fresh pool process, its delivery counter up by one (a job that kills every worker fails after N)."""
    import os
    import signal

    job = submit(client, LONG)
    key = f"mate:job:{job['id']}"
    wait_for(lambda: deployment.redis.hget(key, "stage") == "sampling", 120, "the job to be sampling")
    assert deployment.redis.hget(key, "deliveries") == "1"
    worker = json.loads(deployment.redis.hget(key, "extra"))["worker"]
    pid = int(worker.rsplit(":", 1)[1])
    assert pid != deployment.workers[0].popen.pid  # a pool child, not the Celery parent
    first_start = deployment.redis.hget(key, "started_at")
    os.kill(pid, signal.SIGKILL)
    wait_for(lambda: deployment.redis.hget(key, "deliveries") == "2", 60, "the job to be delivered again")
    # the counter goes up before the new delivery records its start (and its worker): wait for that record, since
    # the status reads "running" from the first delivery all along
    wait_for(lambda: deployment.redis.hget(key, "started_at") != first_start, 30, "the second delivery to start")
    wait_for(lambda: deployment.redis.hget(key, "status") == "running", 30, "the job to run again")
    new_pid = int(json.loads(deployment.redis.hget(key, "extra"))["worker"].rsplit(":", 1)[1])
    assert new_pid != pid
    assert client.delete(f"/v1/extractions/{job['id']}", headers=AUTH_A).status_code == 202
    assert wait_status(client, job["id"], AUTH_A, {"canceled", "failed", "succeeded"})["status"] == "canceled"
