"""Gateway benchmark: status polls per second and their latency at 64 concurrent clients, submit latency with a
1 MP PNG, and the time the gateway adds to a job.

    .venv/bin/python bench/api.py [--clients 64] [--seconds 5] [--jobs 8]

Starts its own redis-server, a gateway (`mate api`, one uvicorn process) and, for the last part, one worker with a
tiny random-init checkpoint, all on 127.0.0.1, and stops them when done. The baseline beside the status polls is
/livez on the same server (the framework's floor: no store, no schema). Targets (issue 6): >= 1000 polls/s with
p99 < 50 ms; gateway time added to a job < 100 ms. Writes bench/results/api.json.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.helpers import Process, free_port, service_env, start_gateway, start_worker, wait_for  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


async def _one_connection(host: str, port: int, path: str, stop_at: float, latencies: list[float]) -> int:
    """Keep-alive GETs on one connection until `stop_at`; a raw HTTP/1.1 client so the client costs little CPU."""
    reader, writer = await asyncio.open_connection(host, port)
    request = f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()
    done = 0
    try:
        while time.perf_counter() < stop_at:
            started = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(head.decode(errors="replace"))
            latencies.append(time.perf_counter() - started)
            done += 1
    finally:
        writer.close()
    return done


async def _load(host: str, port: int, path: str, clients: int, seconds: float) -> dict[str, float]:
    warm: list[float] = []
    await asyncio.gather(*(_one_connection(host, port, path, time.perf_counter() + 0.5, warm) for _ in range(clients)))
    latencies: list[float] = []
    started = time.perf_counter()
    stop_at = started + seconds
    counts = await asyncio.gather(*(_one_connection(host, port, path, stop_at, latencies) for _ in range(clients)))
    elapsed = time.perf_counter() - started
    return {
        "requests": float(sum(counts)),
        "per_s": sum(counts) / elapsed,
        "p50_ms": percentile(latencies, 50) * 1e3,
        "p99_ms": percentile(latencies, 99) * 1e3,
    }


def photo_png(width: int, height: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    base = (((x // 40 + y // 25) % 2) * 70 + 90)[..., None]
    rgb = np.clip(base + rng.integers(0, 50, (height, width, 3)), 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def submit(client: httpx.Client, image: bytes, options: dict[str, Any]) -> httpx.Response:
    files = {"image": ("photo.png", image, "image/png")}
    data = {"options": json.dumps(options)}
    response = client.post("/v1/extractions", files=files, data=data)
    if response.status_code != 202:
        raise RuntimeError(response.text)
    return response


def submit_latency(url: str, n: int) -> dict[str, Any]:
    """Sequential submits of a 1 MP PNG (1000 x 1000), beside a 96 x 80 one: what validation and the write cost."""
    out: dict[str, Any] = {}
    with httpx.Client(base_url=url, timeout=60) as client:
        for name, image in (("1mp_png", photo_png(1000, 1000)), ("small_png", photo_png(96, 80))):
            submit(client, image, {"size": 64, "steps": 1})  # warm-up
            times = []
            for _ in range(n):
                started = time.perf_counter()
                job = submit(client, image, {"size": 64, "steps": 1}).json()
                times.append(time.perf_counter() - started)
                client.delete(f"/v1/extractions/{job['id']}")
            out[name] = {
                "bytes": len(image),
                "p50_ms": percentile(times, 50) * 1e3,
                "p99_ms": percentile(times, 99) * 1e3,
            }
    return out


def job_overhead(url: str, n: int) -> dict[str, Any]:
    """Client-observed time of whole jobs (POST to downloaded zip) minus the worker's own time on each
    (started_at to finished_at in its record): broker hand-off, record writes, polling and download."""
    image = photo_png(256, 256)
    totals, engine, overhead = [], [], []
    with httpx.Client(base_url=url, timeout=120) as client:
        for i in range(n + 1):
            started = time.perf_counter()
            job_id = submit(client, image, {"size": 64, "steps": 2, "seed": i}).json()["id"]
            while True:
                job = client.get(f"/v1/extractions/{job_id}").json()
                if job["status"] in ("succeeded", "failed", "canceled"):
                    break
                time.sleep(0.002)
            if job["status"] != "succeeded":
                raise RuntimeError(f"job {job_id} {job['status']}: {job['error']}")
            client.get(f"/v1/extractions/{job_id}/result").raise_for_status()
            total = time.perf_counter() - started
            from datetime import datetime

            run = (
                datetime.fromisoformat(job["finished_at"]) - datetime.fromisoformat(job["started_at"])
            ).total_seconds()
            if i == 0:
                continue  # the first job loads the model in the worker process
            totals.append(total)
            engine.append(run)
            overhead.append(total - run)
    return {
        "jobs": n,
        "total_ms_mean": statistics.mean(totals) * 1e3,
        "worker_ms_mean": statistics.mean(engine) * 1e3,
        "added_ms_mean": statistics.mean(overhead) * 1e3,
        "added_ms_p50": percentile(overhead, 50) * 1e3,
        "added_ms_max": max(overhead) * 1e3,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--submits", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=8, help="jobs for the gateway-time part (0: skip it)")
    parser.add_argument("--gateway-workers", type=int, default=1, help="uvicorn processes (mate api --workers)")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="mate-bench-api-"))
    port = free_port()
    redis_proc = subprocess.Popen(
        ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
        stdout=subprocess.DEVNULL,
    )
    processes: list[Process] = []
    results: dict[str, Any] = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}",
        "clients": args.clients,
        "gateway_workers": args.gateway_workers,
    }
    try:
        env = service_env(
            MATE_BROKER_URL=f"redis://127.0.0.1:{port}/0",
            MATE_ARTIFACT_DIR=str(work / "artifacts"),
            MATE_QUEUE_LIMIT="100000",
            MATE_DEVICE="cpu",
            MATE_HEARTBEAT_INTERVAL_S="1",
            MATE_PROGRESS_INTERVAL_S="0.25",
        )
        gateway, url = start_gateway(env, work / "gateway.log", workers=args.gateway_workers)
        processes.append(gateway)
        with httpx.Client(base_url=url) as client:
            job_id = submit(client, photo_png(96, 80), {"size": 64, "steps": 1}).json()["id"]  # stays queued
        host, gateway_port = "127.0.0.1", int(url.rsplit(":", 1)[1])
        results["livez"] = asyncio.run(_load(host, gateway_port, "/livez", args.clients, args.seconds))
        results["status_poll"] = asyncio.run(
            _load(host, gateway_port, f"/v1/extractions/{job_id}", args.clients, args.seconds)
        )
        results["submit"] = submit_latency(url, args.submits)

        # The last part needs a worker and the engine's tiny random-init checkpoint.
        try:
            if args.jobs <= 0:
                raise RuntimeError("skipped (--jobs 0)")
            from mate_engine.checkpoint import save_random_checkpoint

            checkpoint = save_random_checkpoint(work / "checkpoint", preset="tiny", seed=0)
            env["MATE_CHECKPOINT"] = str(checkpoint)
            subprocess.run(["redis-cli", "-p", str(port), "FLUSHDB"], check=True, stdout=subprocess.DEVNULL)
            gateway.stop()
            processes.remove(gateway)
            gateway, url = start_gateway(env, work / "gateway2.log")
            processes.append(gateway)
            worker = start_worker(env, work / "worker.log")
            processes.append(worker)
            wait_for(lambda: httpx.get(url + "/readyz").status_code == 200, 60, "the worker")
            results["job"] = job_overhead(url, args.jobs)
        except Exception as e:  # reported, not hidden: the table says why the row is missing
            results["job"] = {"error": f"{type(e).__name__}: {e}"[:300]}
    finally:
        for process in processes:
            process.stop()
        redis_proc.terminate()
        redis_proc.wait()

    print_table(results)
    out = ROOT / "bench" / "results" / "api.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {out.relative_to(ROOT)}")
    return 0


def print_table(r: dict[str, Any]) -> None:
    workers = r["gateway_workers"]
    print(f"\nMatE gateway, {r['machine']}, {r['clients']} keep-alive clients, {workers} uvicorn process(es)\n")
    print(f"{'measure':<44} {'value':>12} {'p50 ms':>9} {'p99 ms':>9}")
    for name, key in (("GET /livez (baseline) per s", "livez"), ("GET /v1/extractions/{id} per s", "status_poll")):
        row = r[key]
        print(f"{name:<44} {row['per_s']:>12.0f} {row['p50_ms']:>9.2f} {row['p99_ms']:>9.2f}")
    ratio = r["status_poll"]["per_s"] / r["livez"]["per_s"]
    print(f"{'status polls / baseline':<44} {ratio:>12.2f}")
    for name, key in (("POST 1 MP PNG (validate, write, enqueue)", "1mp_png"), ("POST 96x80 PNG", "small_png")):
        row = r["submit"][key]
        print(f"{name:<44} {row['bytes']:>10} B {row['p50_ms']:>9.2f} {row['p99_ms']:>9.2f}")
    job = r["job"]
    if "error" in job:
        print(f"{'gateway time added to a job':<44} {'n/a':>12}  ({job['error']})")
    else:
        print(f"{'job: client total, mean ms':<44} {job['total_ms_mean']:>12.1f}")
        print(f"{'job: worker (started..finished), mean ms':<44} {job['worker_ms_mean']:>12.1f}")
        print(f"{'gateway time added to a job, mean ms':<44} {job['added_ms_mean']:>12.1f} {job['added_ms_p50']:>9.1f}")


if __name__ == "__main__":
    sys.exit(main())
