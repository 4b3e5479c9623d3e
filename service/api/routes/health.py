"""Liveness, readiness and metrics."""

from __future__ import annotations

import os
import time

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.api.deps import ServiceState, State
from service.api.problems import PROBLEM_MEDIA_TYPE, problem_type, responses
from service.schemas import Liveness, Readiness, WorkerInfo
from service.settings import EXTRACT_QUEUE
from service.worker.celery_config import broker_folders

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=Liveness, summary="The process answers")
async def livez() -> Liveness:
    return Liveness()


def broker_reachable(state: ServiceState) -> bool:
    settings = state.settings
    if settings.embedded:
        queue = broker_folders(settings)["queue"]
        return queue.is_dir() and os.access(queue, os.W_OK)
    return state.jobs.store.ping()  # scaled out, the job store lives on the broker's Redis


@router.get(
    "/readyz",
    response_model=Readiness,
    summary="Ready to take jobs: the broker answers and a worker has a fresh heartbeat",
    responses=responses(503),
)
def readyz(state: State, request: Request) -> Response | Readiness:
    settings = state.settings
    state.celery  # noqa: B018 - builds the broker's folders in embedded mode
    store_ok = state.jobs.store.ping()
    broker_ok = broker_reachable(state)
    workers = []
    if store_ok:
        max_age = 3 * settings.heartbeat_interval_s
        workers = [
            WorkerInfo(name=w.name, queues=w.queues, seen_at=w.seen_at)  # type: ignore[arg-type]
            for w in state.jobs.store.live_workers(time.time(), max_age)
            if EXTRACT_QUEUE in w.queues
        ]
    ready = store_ok and broker_ok and bool(workers)
    body = Readiness(status="ready" if ready else "unready", broker=broker_ok, store=store_ok, workers=workers)
    if ready:
        return body
    checks = (("broker", broker_ok), ("job store", store_ok), ("worker", bool(workers)))
    missing = [name for name, ok in checks if not ok]
    problem = {
        "type": problem_type("unavailable"),
        "title": "Service unavailable",
        "status": 503,
        "detail": f"not ready: no {', no '.join(missing)}",
        "instance": request.url.path,
        **body.model_dump(mode="json", exclude={"status"}),
    }
    return JSONResponse(problem, status_code=503, media_type=PROBLEM_MEDIA_TYPE)


@router.get(
    "/metrics",
    response_class=Response,
    summary="Prometheus metrics",
    responses={200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {}}, "description": "Prometheus text format."}},
)
def metrics(request: Request) -> Response:
    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
