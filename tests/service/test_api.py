"""The gateway over real HTTP: auth and per-key isolation, idempotency, the queue limit, health, metrics, docs."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import AUTH_A, AUTH_B, STEP_DELAY_S, Deployment, RedisServer
from tests.service.helpers import Process, multipart, photo_png, service_env, start_gateway, wait_for

pytestmark = pytest.mark.integration

PHOTO = photo_png(96, 80)
SLOW = {"size": 64, "steps": 400}  # queued or running while a test looks: 400 x STEP_DELAY_S = 20 s at least
assert SLOW["steps"] * STEP_DELAY_S >= 20


def submit(client: httpx.Client, headers: dict[str, str], options: dict | None = None, **extra: str) -> httpx.Response:
    files, data = multipart(PHOTO, box="8,8,88,72", options=options or {"size": 64, "steps": 1})
    return client.post("/v1/extractions", files=files, data=data, headers={**headers, **extra})


def test_without_a_key_every_v1_call_is_401(client: httpx.Client) -> None:
    job = f"/v1/extractions/{'a' * 32}"
    calls = [("POST", "/v1/extractions"), ("GET", "/v1/extractions"), ("GET", job), ("DELETE", job)]
    for method, path in calls:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic a2V5LWE="}):
            response = client.request(method, path, headers=headers)
            assert response.status_code == 401, (method, path, headers, response.text)
            assert response.headers["content-type"].startswith("application/problem+json")
            assert response.headers["www-authenticate"].startswith("Bearer")
    # Health, metrics and the page stay open (probes and scrapers carry no key).
    assert client.get("/livez").status_code == 200
    assert client.get("/metrics").status_code == 200
    assert client.get("/").status_code == 200


def test_a_job_is_visible_only_to_its_key(client: httpx.Client) -> None:
    created = submit(client, AUTH_A, SLOW)
    assert created.status_code == 202, created.text
    job_id = created.json()["id"]
    try:
        assert client.get(f"/v1/extractions/{job_id}", headers=AUTH_A).status_code == 200
        for path in ("", "/result", "/maps/albedo.png", "/events"):
            other = client.get(f"/v1/extractions/{job_id}{path}", headers=AUTH_B)
            assert other.status_code == 404, (path, other.text)
        assert client.delete(f"/v1/extractions/{job_id}", headers=AUTH_B).status_code == 404
        assert job_id in [j["id"] for j in client.get("/v1/extractions", headers=AUTH_A).json()["jobs"]]
        assert job_id not in [j["id"] for j in client.get("/v1/extractions", headers=AUTH_B).json()["jobs"]]
        still = client.get(f"/v1/extractions/{job_id}", headers=AUTH_A).json()
        assert still["status"] in ("queued", "running") and not still["cancel_requested"]
    finally:
        cancel_and_settle(client, job_id, AUTH_A)


def cancel_and_settle(client: httpx.Client, job_id: str, headers: dict[str, str]) -> None:
    """Cancel the job and wait until it has ended, so that no worker still writes into the artefact folders when the
    next test looks at them (a test that counts job folders must see only its own)."""
    client.delete(f"/v1/extractions/{job_id}", headers=headers)

    def ended() -> bool:
        got = client.get(f"/v1/extractions/{job_id}", headers=headers)
        return got.status_code == 404 or got.json()["status"] in ("succeeded", "failed", "canceled")

    wait_for(ended, 60.0, f"job {job_id} to end after its cancel")


def test_idempotency_key_gives_the_same_job(client: httpx.Client, deployment: Deployment) -> None:
    first = submit(client, AUTH_A, SLOW, **{"Idempotency-Key": "order-42"})
    assert first.status_code == 202
    before = deployment.jobs()
    again = submit(client, AUTH_A, SLOW, **{"Idempotency-Key": "order-42"})
    assert again.status_code == 202
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["location"] == first.headers["location"] == f"/v1/extractions/{first.json()['id']}"
    assert again.headers["idempotent-replayed"] == "true"
    assert deployment.left_since(before) == (set(), set())  # the replay wrote nothing
    other_key = submit(client, AUTH_B, SLOW, **{"Idempotency-Key": "order-42"})
    assert other_key.status_code == 202 and other_key.json()["id"] != first.json()["id"]
    for response, headers in ((first, AUTH_A), (other_key, AUTH_B)):
        cancel_and_settle(client, response.json()["id"], headers)


@pytest.fixture
def small_queue_gateway(redis_server: RedisServer, tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """A gateway with a queue limit of 2 and no worker at all, on a Redis database of its own."""
    artifacts = tmp_path / "artifacts"
    env = service_env(MATE_BROKER_URL=redis_server.db_url(1), MATE_ARTIFACT_DIR=str(artifacts), MATE_QUEUE_LIMIT="2",
                      MATE_RETRY_AFTER_S="17")  # fmt: skip
    process: Process | None = None
    try:
        process, url = start_gateway(env, tmp_path / "gateway.log")
        yield url, artifacts
    finally:
        if process is not None:
            process.stop()
        import redis

        redis.Redis.from_url(redis_server.db_url(1)).flushdb()


def test_past_the_queue_limit_is_429_with_retry_after(small_queue_gateway: tuple[str, Path]) -> None:
    url, artifacts = small_queue_gateway
    with httpx.Client(base_url=url, timeout=30) as client:
        accepted = [submit(client, {}) for _ in range(2)]
        assert [r.status_code for r in accepted] == [202, 202]
        refused = submit(client, {})
        assert refused.status_code == 429, refused.text
        assert refused.headers["retry-after"] == "17"
        assert refused.headers["content-type"].startswith("application/problem+json")
        assert refused.json()["type"] == "urn:mate:problem:queue-full"
        assert sorted(p.name for p in artifacts.iterdir()) == sorted(r.json()["id"] for r in accepted)
        # With no worker the service is not ready, and says why.
        ready = client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["workers"] == [] and ready.json()["broker"] is True
        # Cancelling a queued job frees its place.
        client.delete(f"/v1/extractions/{accepted[0].json()['id']}")
        assert submit(client, {}).status_code == 202


def test_readyz_lists_the_live_worker(client: httpx.Client) -> None:
    ready = client.get("/readyz")
    assert ready.status_code == 200, ready.text
    body = ready.json()
    assert body["status"] == "ready" and body["broker"] and body["store"]
    assert any("extractions" in w["queues"] for w in body["workers"])


def test_metrics_count_requests_and_jobs(client: httpx.Client) -> None:
    client.get(f"/v1/extractions/{'b' * 32}", headers=AUTH_A)  # a 404 on a templated route
    text = client.get("/metrics").text
    assert 'mate_http_requests_total{method="GET",route="/v1/extractions/{job_id}",status="404"}' in text
    assert 'mate_jobs{state="queued"}' in text and 'mate_jobs{state="running"}' in text
    assert "mate_queue_depth" in text
    assert 'mate_workers{queue="extractions"} 1.0' in text
    assert "mate_http_request_duration_seconds_bucket" in text


def test_docs_page_is_served_from_local_assets(client: httpx.Client) -> None:
    page = client.get("/docs")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "http" not in page.text.split("<body>")[1].replace("/openapi.json", "")  # no CDN URL in the page
    for asset in ("/docs/assets/swagger-ui-bundle.js", "/docs/assets/swagger-ui.css"):
        response = client.get(asset)
        assert response.status_code == 200 and len(response.content) > 10_000
    spec = client.get("/openapi.json").json()
    assert "/v1/extractions" in spec["paths"]


def test_web_client_is_served(client: httpx.Client) -> None:
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    web_dir = Path(__file__).resolve().parents[2] / "service" / "web"
    if (web_dir / "style.css").is_file():
        assert client.get("/web/style.css").status_code == 200
    assert client.get("/web/missing.js").status_code == 404
