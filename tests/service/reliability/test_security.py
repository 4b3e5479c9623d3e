"""Security over real HTTP: API keys on every /v1 route, per-key isolation (404, never 403), no client-named paths on
disk, no URL fetched for a client, CORS only for configured origins, keys never in logs, Redis or the volume.

Uses the service tests' session deployment (tests/service/conftest.py: gateway with KEY_A and KEY_B + one worker);
the routes are read from the running gateway's own OpenAPI spec, so a route added later is covered too.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from tests.service.conftest import AUTH_A, AUTH_B, KEY_A, KEY_B, Deployment, RedisServer
from tests.service.helpers import Process, mask_png, multipart, photo_png, service_env, start_gateway, wait_for

pytestmark = pytest.mark.integration

W, H = 96, 80
PHOTO = photo_png(W, H)
OPTIONS = {"size": 64, "steps": 1}
BAD_CREDENTIALS: list[dict[str, str]] = [
    {},
    {"Authorization": "Bearer"},
    {"Authorization": "Bearer wrong-key"},
    {"Authorization": f"Bearer {KEY_A}x"},
    {"Authorization": f"Bearer {KEY_A[:-1]}"},
    {"Authorization": f"Basic {KEY_A}"},
    {"Authorization": KEY_A},
    {"X-API-Key": KEY_A},
    {"Cookie": f"api_key={KEY_A}"},
]


def submit(client: httpx.Client, headers: dict[str, str], **parts: Any) -> httpx.Response:
    files, data = multipart(PHOTO, **{"box": "8,8,88,72", "options": OPTIONS, **parts})
    return client.post("/v1/extractions", files=files, data=data, headers=headers)


@pytest.fixture(scope="module")
def finished_job(deployment: Deployment) -> str:
    """A job of KEY_A that has succeeded, so its result and maps exist."""
    with deployment.client() as client:
        created = submit(client, AUTH_A)
        assert created.status_code == 202, created.text
        job_id = str(created.json()["id"])
        wait_for(
            lambda: client.get(f"/v1/extractions/{job_id}", headers=AUTH_A).json()["status"] == "succeeded",
            120,
            "the job to succeed",
            0.1,
        )
    return job_id


def v1_calls(deployment: Deployment, job_id: str) -> list[tuple[str, str]]:
    """(method, concrete path) of every /v1 operation in the gateway's spec."""
    spec = httpx.get(deployment.url + "/openapi.json", timeout=10).json()
    calls = []
    for template, operations in spec["paths"].items():
        if not template.startswith("/v1/"):
            continue
        path = template.replace("{job_id}", job_id).replace("{name}", "albedo")
        calls += [(method.upper(), path) for method in operations if method in ("get", "post", "put", "delete")]
    assert len(calls) >= 7, calls
    return calls


def assert_problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, (response.request.method, response.request.url, response.text[:300])
    assert response.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    return body


def test_no_v1_route_works_without_a_valid_key(deployment: Deployment, finished_job: str) -> None:
    calls = v1_calls(deployment, finished_job)
    with deployment.client() as client:
        for method, path in calls:
            for headers in BAD_CREDENTIALS:
                response = client.request(method, path, headers=headers)
                assert_problem(response, 401)
                assert response.headers["www-authenticate"].startswith("Bearer")
        # The same calls with the key get through (so the 401s above were about the key); DELETE on a job of its own.
        for method, path in calls:
            if method == "GET":
                assert client.request(method, path, headers=AUTH_A).status_code == 200, path
        throwaway = submit(client, AUTH_A)
        assert throwaway.status_code == 202
        assert client.delete(f"/v1/extractions/{throwaway.json()['id']}", headers=AUTH_A).status_code in (202, 204)


def test_a_key_never_sees_another_keys_job(deployment: Deployment, finished_job: str) -> None:
    unknown = "0" * 32
    with deployment.client() as client:
        created = submit(client, AUTH_A)
        assert created.status_code == 202
        own = [finished_job, created.json()["id"]]  # one finished, one queued or running
        for method, path in v1_calls(deployment, finished_job):
            if "{" in path or finished_job not in path:
                continue
            for job_id in own:
                theirs = client.request(method, path.replace(finished_job, job_id), headers=AUTH_B)
                missing = client.request(method, path.replace(finished_job, unknown), headers=AUTH_B)
                body, other = assert_problem(theirs, 404), assert_problem(missing, 404)
                # Indistinguishable from an id that does not exist (only the id itself differs in the text).
                assert body["type"] == other["type"] and body["title"] == other["title"]
                assert body["detail"].replace(job_id, unknown) == other["detail"]
        listed = client.get("/v1/extractions", headers=AUTH_B).json()["jobs"]
        assert not set(own) & {j["id"] for j in listed}
        # B's DELETE changed nothing: A's jobs are as they were.
        assert client.get(f"/v1/extractions/{finished_job}/result", headers=AUTH_A).status_code == 200
        assert client.get(f"/v1/extractions/{own[1]}", headers=AUTH_A).json()["cancel_requested"] is False
        client.delete(f"/v1/extractions/{own[1]}", headers=AUTH_A)


HOSTILE_NAMES = ["../../escaped.png", "/etc/passwd", "..\\..\\escaped.png", "x/../../escaped.png",
                 "escaped\x00.png", "~/.ssh/authorized_keys", "a" * 1000 + ".png", "%2e%2e%2fescaped.png"]  # fmt: skip


def test_client_file_names_never_name_a_path_on_disk(deployment: Deployment, tmp_path: Path) -> None:
    root = deployment.artifact_dir
    with deployment.client() as client:
        for name in HOSTILE_NAMES:
            files = {
                "image": (name, PHOTO, "image/png"),
                "mask": (name, mask_png(W, H, (8, 8, 88, 72)), "image/png"),
            }
            response = client.post("/v1/extractions", files=files, data={"options": '{"size": 64, "steps": 1}'},
                                   headers=AUTH_A)  # fmt: skip
            assert response.status_code == 202, (name, response.text)
            job_id = response.json()["id"]
            inputs = sorted(p.relative_to(root).as_posix() for p in (root / job_id).rglob("*") if p.is_file())
            assert inputs == [f"{job_id}/inputs/image.png", f"{job_id}/inputs/mask.png",
                              f"{job_id}/inputs/request.json"], inputs  # fmt: skip
            assert name not in (root / job_id / "inputs" / "request.json").read_text()
            client.delete(f"/v1/extractions/{job_id}", headers=AUTH_A)
        # Options cannot point the engine at files either.
        for option in ({"checkpoint": "/etc"}, {"depth_model": "/tmp"}, {"output": "/tmp/x.zip"}):
            assert_problem(submit(client, AUTH_A, options={**OPTIONS, **option}), 422)
        # Nor can a path in the URL reach outside a job's folder.
        for path in ("/v1/extractions/..%2F..%2Fetc/result", "/v1/extractions/%2e%2e/maps/albedo.png",
                     f"/v1/extractions/{'0' * 32}/maps/..%2Finputs%2Fimage.png"):  # fmt: skip
            assert client.get(path, headers=AUTH_A).status_code == 404, path
    for parent in (root, root.parent, root.parent.parent):
        assert not [p for p in parent.iterdir() if p.name.startswith("escaped")]


class Listener:
    """A TCP server that counts connections: any fetch of a URL naming it shows up here."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            self.connections += 1
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


@pytest.fixture
def listener() -> Iterator[Listener]:
    server = Listener()
    yield server
    server.close()


def test_no_url_is_fetched_on_a_clients_behalf(deployment: Deployment, listener: Listener) -> None:
    url = f"http://127.0.0.1:{listener.port}/x.png"
    svg = f"<svg xmlns='http://www.w3.org/2000/svg'><image href='{url}'/></svg>".encode()
    with deployment.client() as client:
        attempts = [
            submit(client, AUTH_A, quad=url, box=None),
            submit(client, AUTH_A, box=url),
            submit(client, AUTH_A, options={**OPTIONS, "checkpoint": url}),
            submit(client, AUTH_A, options=url),
            client.post("/v1/extractions", files={"image": ("x.png", url.encode(), "text/uri-list")}, headers=AUTH_A),
            client.post("/v1/extractions", files={"image": ("x.svg", svg, "image/svg+xml")}, headers=AUTH_A),
            client.post(
                "/v1/extractions",
                files={"image": (url, PHOTO, "image/png")},
                data={"options": '{"size": 64, "steps": 1}'},
                headers={**AUTH_A, "Idempotency-Key": url, "Referer": url},
            ),
            client.get(f"/v1/extractions/{'0' * 32}", headers={**AUTH_A, "Forwarded": f"host={url}"}),
        ]
        assert [r.status_code for r in attempts] == [422, 422, 422, 400, 415, 415, 202, 404], [
            (r.status_code, r.text[:200]) for r in attempts
        ]
        # The accepted one runs to the end: the worker fetches nothing either.
        job_id = attempts[6].json()["id"]
        wait_for(lambda: client.get(f"/v1/extractions/{job_id}", headers=AUTH_A).json()["status"] == "succeeded",
                 120, "the job to succeed", 0.1)  # fmt: skip
    assert listener.connections == 0


@pytest.fixture(scope="module")
def cors_gateway(redis_server: RedisServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A gateway (no worker needed) allowing one origin, on a Redis database of its own."""
    root = tmp_path_factory.mktemp("cors")
    env = service_env(MATE_BROKER_URL=redis_server.db_url(10), MATE_ARTIFACT_DIR=str(root / "artifacts"),
                      MATE_API_KEYS=KEY_A, MATE_CORS_ORIGINS="https://app.example")  # fmt: skip
    process: Process | None = None
    try:
        process, url = start_gateway(env, root / "gateway.log")
        yield url
    finally:
        if process is not None:
            process.stop()
        redis.Redis.from_url(redis_server.db_url(10)).flushdb()


def preflight(url: str, origin: str, method: str = "POST") -> httpx.Response:
    headers = {"Origin": origin, "Access-Control-Request-Method": method,
               "Access-Control-Request-Headers": "authorization"}  # fmt: skip
    return httpx.options(url + "/v1/extractions", headers=headers, timeout=10)


def test_cors_only_for_the_configured_origins(cors_gateway: str, deployment: Deployment) -> None:
    allowed = preflight(cors_gateway, "https://app.example")
    assert allowed.status_code == 200
    assert allowed.headers["access-control-allow-origin"] == "https://app.example"
    assert "authorization" in allowed.headers["access-control-allow-headers"].lower()
    simple = httpx.get(cors_gateway + "/v1/extractions", headers={"Origin": "https://app.example", **AUTH_A})
    assert simple.headers["access-control-allow-origin"] == "https://app.example"
    for origin in ("https://evil.example", "https://app.example.evil.example", "http://app.example", "null"):
        refused = preflight(cors_gateway, origin)
        assert refused.status_code == 400 and "access-control-allow-origin" not in refused.headers, origin
        answer = httpx.get(cors_gateway + "/v1/extractions", headers={"Origin": origin, **AUTH_A})
        assert "access-control-allow-origin" not in answer.headers, origin
    # A deployment that configured no origin allows none.
    for origin in ("https://app.example", "https://evil.example"):
        assert "access-control-allow-origin" not in preflight(deployment.url, origin).headers
        answer = httpx.get(deployment.url + "/livez", headers={"Origin": origin})
        assert "access-control-allow-origin" not in answer.headers


def redis_contents(store: redis.Redis) -> str:
    """Every key and value of the database as text."""
    out = []
    for key in store.scan_iter(count=1000):
        kind = store.type(key)
        value: Any = ""
        if kind == "string":
            value = store.get(key)
        elif kind == "hash":
            value = store.hgetall(key)
        elif kind == "set":
            value = store.smembers(key)
        elif kind == "zset":
            value = store.zrange(key, 0, -1, withscores=True)
        elif kind == "list":
            value = store.lrange(key, 0, -1)
        out.append(f"{key} {value}")
    return "\n".join(out)


def test_keys_are_never_logged_or_stored(deployment: Deployment, finished_job: str) -> None:
    """After jobs that succeeded, failed and were refused, with right and wrong keys: the keys appear in no log of
    the gateway or the worker, nowhere in Redis, in no file on the artefact volume."""
    with deployment.client() as client:
        for headers in BAD_CREDENTIALS[3:6]:
            client.get("/v1/extractions", headers=headers)
        assert_problem(submit(client, AUTH_B, mask=mask_png(W, H, None), box=None), 422)
        assert_problem(client.get(f"/v1/extractions/{finished_job}", headers=AUTH_B), 404)
    secrets = [KEY_A, KEY_B]
    logs = {p.log.name: p.log.read_text(errors="replace") for p in [deployment.gateway, *deployment.workers]}
    assert all(logs.values()) and any("succeeded" in text for text in logs.values())  # the logs are not empty
    for name, text in logs.items():
        for secret in secrets:
            assert secret not in text, name
    stored = redis_contents(deployment.redis)
    assert finished_job in stored
    assert not [secret for secret in secrets if secret in stored]
    for path in deployment.artifact_dir.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert not [s for s in secrets if s.encode() in data], path
