"""Schemathesis against the running API: every check (not_a_server_error, the conformance checks, positive and
negative data, auth, unsupported methods, missing headers, resource availability...), all four phases (examples,
coverage, fuzzing, stateful through the OpenAPI links of POST's 202), at least 500 requests, 0 server errors, and
every error an RFC 9457 problem (the `problem_details` check of schemathesis_hooks.py).

The deployment is real: gateway + one worker + Redis, with API keys and limits that keep each generated job small
(64 px, at most 2 steps), so event streams end and valid submissions finish in seconds.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import redis

from tests.service.conftest import AUTH_A, KEY_A, KEY_B, RedisServer
from tests.service.helpers import ROOT, Process, service_env, start_gateway, start_worker, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

DB = 9  # a Redis database of its own
HERE = Path(__file__).resolve().parent
MAX_EXAMPLES = 50
MIN_REQUESTS = 500
_COUNTER = re.compile(r'^mate_http_requests_total\{method="([A-Z]+)",route="([^"]*)",status="(\d+)"\} ([0-9.e+]+)$')


@pytest.fixture(scope="module")
def fuzzed_url(
    redis_server: RedisServer, tiny_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    root = tmp_path_factory.mktemp("schemathesis")
    env = service_env(
        MATE_BROKER_URL=redis_server.db_url(DB),
        MATE_ARTIFACT_DIR=str(root / "artifacts"),
        MATE_API_KEYS=f"{KEY_A},{KEY_B}",
        MATE_CHECKPOINT=str(tiny_checkpoint),
        MATE_DEVICE="cpu",
        MATE_DEFAULT_SIZE="64",
        MATE_MAX_SIZE="64",
        MATE_DEFAULT_STEPS="1",
        MATE_MAX_STEPS="2",
        MATE_QUEUE_LIMIT="4",
        MATE_HEARTBEAT_INTERVAL_S="1",
    )
    store = redis.Redis.from_url(redis_server.db_url(DB))
    store.flushdb()
    processes: list[Process] = []
    try:
        gateway, url = start_gateway(env, root / "gateway.log")
        processes.append(gateway)
        processes.append(start_worker(env, root / "worker.log"))
        wait_for(lambda: httpx.get(url + "/readyz", timeout=5).status_code == 200, 90, "a ready worker", 0.2)
        yield url
    finally:
        for process in reversed(processes):
            process.stop()
        store.flushdb()
        store.close()


def served(url: str) -> Counter[tuple[str, str, int]]:
    """Requests the gateway has answered, by (method, route template, status), from its own /metrics."""
    counts: Counter[tuple[str, str, int]] = Counter()
    for line in httpx.get(url + "/metrics", timeout=10).text.splitlines():
        match = _COUNTER.match(line)
        if match and match.group(2) != "/metrics":
            counts[(match.group(1), match.group(2), int(match.group(3)))] += int(float(match.group(4)))
    return counts


def test_schemathesis_all_checks_all_phases(fuzzed_url: str, tmp_path: Path) -> None:
    before = served(fuzzed_url)
    report = tmp_path / "report.json"
    argv = [str(ROOT / ".venv" / "bin" / "schemathesis"), "--config-file", str(HERE / "schemathesis.toml"), "run",
            f"{fuzzed_url}/openapi.json", "--checks", "all", "--header", f"Authorization: {AUTH_A['Authorization']}",
            # use_after_free wants 404 after a DELETE; here DELETE cancels the job and removes its files, and the
            # record stays readable (status canceled, or the result 410), as docs/DESIGN.md section 3 says.
            "--exclude-checks", "use_after_free",
            "--phases", "examples,coverage,fuzzing,stateful", "--max-examples", str(MAX_EXAMPLES), "--seed", "1",
            "--workers", "2", "--request-timeout", "30", "--no-color",
            "--report", "json", "--report-json-path", str(report)]  # fmt: skip
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "tests.service.reliability.schemathesis_hooks", "PYTHONPATH": str(ROOT)}
    # cwd: schemathesis keeps a cache folder where it runs.
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=540, check=False)
    (tmp_path / "schemathesis.txt").write_text(done.stdout + done.stderr)  # the whole run, for whoever debugs it
    output = done.stdout[-6000:] + done.stderr[-2000:]
    summary = json.loads(report.read_text())
    counts = served(fuzzed_url) - before

    by_status = Counter({status: n for (_, _, status), n in counts.items()})
    print(f"schemathesis: {summary['test_cases']['generated']} test cases, {sum(counts.values())} requests served, "
          f"by status {dict(sorted(by_status.items()))}")  # fmt: skip
    assert done.returncode == 0, output
    assert summary["complete"] and summary["test_cases"]["with_failures"] == 0, output
    assert all(phase["status"] == "success" for phase in summary["phases"].values()), summary["phases"]
    assert summary["test_cases"]["generated"] >= MIN_REQUESTS, summary["test_cases"]
    assert sum(counts.values()) >= MIN_REQUESTS, counts
    assert not [key for key in counts if key[2] >= 500], counts  # not one server error, by the server's own count
    assert counts[("POST", "/v1/extractions", 202)] > 0  # some submissions were jobs, so the links led somewhere
