"""create_app: the gateway as one FastAPI application, built from settings."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from PIL import Image
from starlette.concurrency import run_in_threadpool

from service.api.deps import ServiceState
from service.api.metrics import Metrics, MetricsMiddleware
from service.api.problems import PROBLEM_MEDIA_TYPE, install_problem_handlers
from service.api.routes import extractions, health, limits, options, web
from service.schemas import ExtractionOptions, FieldProblem, Problem
from service.settings import Settings, get_settings

log = logging.getLogger(__name__)

API_VERSION = "1.0.0"
DESCRIPTION = """Tileable PBR materials (albedo, normal, roughness, height) from one photo and a region of it.

Submit with `POST /v1/extractions`, follow with `GET /v1/extractions/{id}` or its `/events` stream, download
`/result`. Every error is an RFC 9457 problem (`application/problem+json`). With API keys configured, send
`Authorization: Bearer <key>`; each key sees only its own jobs."""


async def _sweep_forever(state: ServiceState) -> None:
    """Remove expired artefacts now and then (every gateway replica may do it: removal is idempotent)."""
    while True:
        try:
            swept = await run_in_threadpool(state.jobs.sweep)
            if swept:
                log.info("removed the artefacts of %d expired jobs", len(swept))
        except Exception:
            log.warning("sweep failed; retrying later", exc_info=True)
        await asyncio.sleep(state.settings.sweep_interval_s)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    # Pillow's own decompression-bomb guard, at the service's limit (validation checks the header first anyway).
    Image.MAX_IMAGE_PIXELS = settings.max_pixels
    state = ServiceState(settings)
    metrics = Metrics()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        metrics.watch_jobs(state.jobs, 3 * settings.heartbeat_interval_s)
        sweeper = asyncio.create_task(_sweep_forever(state))
        try:
            yield
        finally:
            sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sweeper
            state.close()

    app = FastAPI(
        title="MatE",
        version=API_VERSION,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.service = state
    app.state.metrics = metrics
    install_problem_handlers(app)
    app.include_router(extractions.router)
    app.include_router(options.router)
    app.include_router(limits.router)
    app.include_router(health.router)
    app.include_router(web.router)
    web.mount_static(app)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
            expose_headers=["Location", "Retry-After", "Idempotent-Replayed"],
        )
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's spec, with every error response a Problem in application/problem+json (FastAPI would list its
    own 422 shape, which this API never sends)."""
    if app.openapi_schema:
        return app.openapi_schema
    spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    schemas = spec.setdefault("components", {}).setdefault("schemas", {})
    for model in (Problem, FieldProblem, ExtractionOptions):
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        schema.pop("$defs", None)
        schemas[model.__name__] = schema
    problem = {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}}
    for path in spec.get("paths", {}).values():
        for operation in path.values():
            params = operation.get("parameters", [])
            if "requestBody" not in operation and all(p.get("in") != "query" for p in params):
                operation["responses"].pop("422", None)  # path and header strings only: nothing to be invalid
            for status, response in operation.get("responses", {}).items():
                if status.isdigit() and int(status) >= 400:
                    response["content"] = problem
                    if status == "422":
                        response["description"] = "Invalid input"
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    app.openapi_schema = spec
    return spec
