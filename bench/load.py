"""Load test: many concurrent clients submit small real jobs and poll them, against the gateway and two workers.

    .venv/bin/python bench/load.py [--seconds 120] [--clients 24] [--poll-s 0.2]

Starts its own redis-server (append-only file on, as in docker/compose.yaml), one gateway (`mate api`) and two
workers (`mate worker --concurrency 1`) with the engine's tiny random-init checkpoint, all on 127.0.0.1, and stops
them by their pids when done. Each client loops: submit a 96x80 photo with a box (size 64, 2 steps, its own seed),
poll GET /v1/extractions/{id} every --poll-s until the job ends, download the zip and check its sha256 against the
job's, submit the next. After --seconds no new job is submitted and the ones in flight are waited for, so every
submitted job is accounted for: a job that does not succeed, or whose zip is missing or wrong, is lost.

Reports errors (any answer but 202 to a submit, 200 to a poll or a download), lost jobs, jobs per minute, p50/p99
latency of status polls and of submits, and the resident memory (RSS) of every process (gateway, each worker's main
and pool process, Redis) after start-up, after the warm-up (each worker's first job loads the model) and at the
end. Writes bench/results/load.json.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import os
import platform
import random
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.helpers import (  # noqa: E402
    Process,
    free_port,
    multipart,
    photo_png,
    service_env,
    start_gateway,
    start_worker,
    wait_for,
)

TERMINAL = ("succeeded", "failed", "canceled")
OPTIONS = {"size": 64, "steps": 2}
PHOTOS = [photo_png(96, 80, seed=s) for s in range(8)]  # a few different uploads, so the cache of nothing helps


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# ---------------------------------------------------------------------------------------------------------------
# Memory of the processes


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def memory(processes: dict[str, int]) -> dict[str, float | None]:
    """RSS in MiB of each named process and of each worker's pool processes (its children)."""
    out: dict[str, float | None] = {}
    for name, pid in processes.items():
        out[name] = rss_mib(pid)
        if name.startswith("worker"):
            for i, child in enumerate(children(pid)):
                out[f"{name} pool {i + 1}"] = rss_mib(child)
    return out


# ---------------------------------------------------------------------------------------------------------------
# The clients


@dataclass
class Tally:
    submitted: list[str] = field(default_factory=list)
    succeeded: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)  # ended otherwise, never ended, or a zip that is not the job's
    errors: list[str] = field(default_factory=list)  # unexpected HTTP answers or transport errors
    poll_s: list[float] = field(default_factory=list)
    submit_s: list[float] = field(default_factory=list)
    done_at: list[float] = field(default_factory=list)


async def one_job(
    client: httpx.AsyncClient, rng: random.Random, tally: Tally, poll_s: float, give_up_at: float
) -> None:
    files, data = multipart(rng.choice(PHOTOS), box="8,8,88,72", options={**OPTIONS, "seed": rng.randrange(2**32)})
    started = time.perf_counter()
    created = await client.post("/v1/extractions", files=files, data=data)
    tally.submit_s.append(time.perf_counter() - started)
    if created.status_code != 202:
        tally.errors.append(f"POST {created.status_code}: {created.text[:200]}")
        return
    job_id = str(created.json()["id"])
    tally.submitted.append(job_id)
    while True:
        await asyncio.sleep(poll_s)
        started = time.perf_counter()
        polled = await client.get(f"/v1/extractions/{job_id}")
        tally.poll_s.append(time.perf_counter() - started)
        if polled.status_code != 200:
            tally.errors.append(f"GET {job_id} {polled.status_code}: {polled.text[:200]}")
            tally.lost.append(job_id)
            return
        job = polled.json()
        if job["status"] in TERMINAL:
            break
        if time.monotonic() > give_up_at:
            tally.lost.append(job_id)  # never ended
            return
    if job["status"] != "succeeded":
        tally.lost.append(job_id)
        tally.errors.append(f"job {job_id} {job['status']}: {job['error']}")
        return
    zipped = await client.get(f"/v1/extractions/{job_id}/result")
    if zipped.status_code != 200 or hashlib.sha256(zipped.content).hexdigest() != job["result"]["sha256"]:
        tally.lost.append(job_id)
        tally.errors.append(f"result of {job_id}: {zipped.status_code}")
        return
    tally.succeeded.append(job_id)
    tally.done_at.append(time.monotonic())


async def client_loop(url: str, index: int, stop_at: float, give_up_at: float, poll_s: float, tally: Tally) -> None:
    rng = random.Random(index)
    async with httpx.AsyncClient(base_url=url, timeout=60) as client:
        await asyncio.sleep(rng.random() * poll_s)  # the clients do not move in lockstep
        while time.monotonic() < stop_at:
            try:
                await one_job(client, rng, tally, poll_s, give_up_at)
            except httpx.HTTPError as e:
                tally.errors.append(f"{type(e).__name__}: {e}"[:200])


async def warm_up(url: str, jobs: int, poll_s: float) -> Tally:
    tally = Tally()
    async with httpx.AsyncClient(base_url=url, timeout=60) as client:
        give_up_at = time.monotonic() + 180
        await asyncio.gather(*(one_job(client, random.Random(-i), tally, poll_s, give_up_at) for i in range(jobs)))
    return tally


async def sample_memory(pids: dict[str, int], every_s: float, series: list[dict[str, Any]]) -> None:
    started = time.monotonic()
    while True:
        series.append({"t_s": round(time.monotonic() - started, 1), **memory(pids)})
        await asyncio.sleep(every_s)


async def run_load(
    url: str, clients: int, seconds: float, poll_s: float, drain_s: float, pids: dict[str, int]
) -> tuple[Tally, float, list[dict[str, Any]]]:
    """The clients, and the processes' RSS every 10 s while they run."""
    tally, series = Tally(), list[dict[str, Any]]()
    sampler = asyncio.create_task(sample_memory(pids, 10.0, series))
    started = time.monotonic()
    stop_at, give_up_at = started + seconds, started + seconds + drain_s
    await asyncio.gather(*(client_loop(url, i, stop_at, give_up_at, poll_s, tally) for i in range(clients)))
    sampler.cancel()
    return tally, started, series


# ---------------------------------------------------------------------------------------------------------------


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="how long new jobs are submitted")
    parser.add_argument("--clients", type=int, default=24, help="concurrent clients, one job in flight each")
    parser.add_argument("--poll-s", type=float, default=0.2, help="each client's status poll interval")
    parser.add_argument("--drain-s", type=float, default=300.0, help="how long in-flight jobs may take after that")
    args = parser.parse_args()

    from mate_engine.checkpoint import save_random_checkpoint

    work = Path(tempfile.mkdtemp(prefix="mate-bench-load-"))
    checkpoint = save_random_checkpoint(work / "checkpoint", preset="tiny", seed=0)
    port = free_port()
    processes: list[Process] = []
    results: dict[str, Any] = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_at_start": round(os.getloadavg()[0], 2),
        "clients": args.clients,
        "seconds": args.seconds,
        "poll_s": args.poll_s,
        "job": {**OPTIONS, "image": "96x80 PNG", "region": "box", "checkpoint": "tiny preset, random init"},
        "command": " ".join(["bench/load.py", *sys.argv[1:]]),
    }
    try:
        redis_server = Process(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--appendonly", "yes",
                         "--save", "", "--dir", str(work)], os.environ.copy(), work / "redis.log")  # fmt: skip
        processes.append(redis_server)
        env = service_env(
            MATE_BROKER_URL=f"redis://127.0.0.1:{port}/0",
            MATE_ARTIFACT_DIR=str(work / "artifacts"),
            MATE_CHECKPOINT=str(checkpoint),
            MATE_DEVICE="cpu",
            MATE_QUEUE_LIMIT=str(max(100, 2 * args.clients)),
            OMP_NUM_THREADS="1",  # two workers on a small machine: a thread each
        )
        gateway, url = start_gateway(env, work / "gateway.log")
        processes.append(gateway)
        workers = [start_worker(env, work / f"worker-{i + 1}.log") for i in range(2)]
        processes += workers
        ready = lambda: len(httpx.get(url + "/readyz", timeout=10).json().get("workers") or []) == 2  # noqa: E731
        wait_for(ready, 120, "two workers on /readyz", interval_s=0.5)
        pids = {"gateway": gateway.popen.pid, "redis": redis_server.popen.pid}
        pids.update({f"worker {i + 1}": w.popen.pid for i, w in enumerate(workers)})
        rss: dict[str, dict[str, float | None]] = {"after start-up": memory(pids)}

        # Warm-up: two jobs at once, one per worker (prefetch 1), load the model in each pool process.
        warm = asyncio.run(warm_up(url, 2, args.poll_s))
        if len(warm.succeeded) != 2:
            raise RuntimeError(f"warm-up failed: {warm.errors}")
        rss["after warm-up"] = memory(pids)

        tally, started, series = asyncio.run(run_load(url, args.clients, args.seconds, args.poll_s, args.drain_s, pids))
        finished = max(tally.done_at, default=time.monotonic())
        rss["half-way"] = {k: v for k, v in min(series, key=lambda x: abs(x["t_s"] - args.seconds / 2)).items()
                           if k != "t_s"}  # fmt: skip
        rss["at the end"] = memory(pids)

        # What the deployment itself says: every job succeeded, nothing waits in the broker.
        import redis as redis_client

        store = redis_client.Redis(port=port, decode_responses=True)
        statuses = [store.hget(f"mate:job:{job_id}", "status") for job_id in tally.submitted]
        backlog = {"queued": store.scard("mate:state:queued"), "running": store.scard("mate:state:running"),
                   "broker_list": store.llen("extractions"), "unacked": store.hlen("unacked")}  # fmt: skip
        store.close()
        minutes = (finished - started) / 60
        results.update(
            {
                "submitted": len(tally.submitted),
                "succeeded": len(tally.succeeded),
                "lost": len(set(tally.lost)),
                "errors": len(tally.errors),
                "error_samples": tally.errors[:10],
                "store_says_succeeded": sum(s == "succeeded" for s in statuses),
                "backlog_at_end": backlog,
                "wall_s": round(finished - started, 1),
                "jobs_per_minute": round(len(tally.succeeded) / minutes, 1) if minutes > 0 else 0.0,
                "status_polls": len(tally.poll_s),
                "status_p50_ms": round(percentile(tally.poll_s, 50) * 1e3, 2),
                "status_p99_ms": round(percentile(tally.poll_s, 99) * 1e3, 2),
                "submit_p50_ms": round(percentile(tally.submit_s, 50) * 1e3, 2),
                "submit_p99_ms": round(percentile(tally.submit_s, 99) * 1e3, 2),
                "rss_mib": rss,
                "rss_mib_every_10_s": series,
                "load_average_at_end": round(os.getloadavg()[0], 2),
            }
        )
    finally:
        for process in reversed(processes):
            process.stop()

    print_table(results)
    out = ROOT / "bench" / "results" / "load.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {out.relative_to(ROOT)}")
    clean = results["errors"] == 0 and results["lost"] == 0 and results["succeeded"] == results["submitted"]
    return 0 if clean else 1


def print_table(r: dict[str, Any]) -> None:
    print(f"\nMatE load: {r['clients']} clients for {r['seconds']:.0f} s against gateway + 2 workers "
          f"({r['machine']}, load average {r['load_average_at_start']} at start)\n")  # fmt: skip
    rows = [
        ("jobs submitted", r["submitted"]),
        ("jobs succeeded (zip checked)", r["succeeded"]),
        ("jobs lost", r["lost"]),
        ("errors", r["errors"]),
        ("jobs per minute", r["jobs_per_minute"]),
        ("status polls", r["status_polls"]),
        ("status poll p50 / p99 ms", f"{r['status_p50_ms']} / {r['status_p99_ms']}"),
        ("submit p50 / p99 ms", f"{r['submit_p50_ms']} / {r['submit_p99_ms']}"),
        ("wall time incl. drain s", r["wall_s"]),
    ]
    for name, value in rows:
        print(f"{name:<34} {value!s:>16}")
    stages = list(r["rss_mib"])
    print(f"\n{'RSS MiB':<22}" + "".join(f"{s:>16}" for s in stages) + f"{'since warm':>12}{'since half':>12}")
    for name in r["rss_mib"][stages[-1]]:
        values = [r["rss_mib"][s].get(name) for s in stages]
        cells = "".join(f"{v:>16.1f}" if v is not None else f"{'-':>16}" for v in values)
        growths = ""
        for base in (values[1], values[2]):
            end = values[-1]
            growths += f"{end - base:>+12.1f}" if base is not None and end is not None else f"{'-':>12}"
        print(f"{name:<22}{cells}{growths}")
    print("(the end minus after the warm-up, when each pool process has loaded the model; the end minus half-way)")


if __name__ == "__main__":
    sys.exit(main())
