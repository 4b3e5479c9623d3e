"""RFC 9457 problem details: every error the API gives is `application/problem+json` with a `type` naming it.

Routes raise `ApiProblem`; FastAPI's own errors (request validation, HTTP exceptions, unknown routes) and anything
unexpected go through the handlers registered here, so no error ever leaves in another shape.
"""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

import redis.exceptions
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from service.jobs.artifacts import refused_by_volume
from service.schemas import FieldProblem, Problem

log = logging.getLogger(__name__)

PROBLEM_MEDIA_TYPE = "application/problem+json"

# The kinds of problem, by slug; `type` is urn:mate:problem:<slug>.
KINDS: dict[str, tuple[int, str]] = {
    "malformed-request": (400, "Malformed request"),
    "unauthorized": (401, "Missing or invalid API key"),
    "not-found": (404, "Not found"),
    "method-not-allowed": (405, "Method not allowed"),
    "not-finished": (409, "The job has not succeeded"),
    "gone": (410, "The result has expired or was deleted"),
    "too-large": (413, "Upload too large"),
    "unsupported-media-type": (415, "Unsupported media type"),
    "invalid-input": (422, "Invalid input"),
    "queue-full": (429, "Too many queued jobs"),
    "internal": (500, "Internal error"),
    "unavailable": (503, "Service unavailable"),
}
_SLUG_OF_STATUS = {status: slug for slug, (status, _) in KINDS.items()}


def problem_type(slug: str) -> str:
    return f"urn:mate:problem:{slug}"


class ApiProblem(Exception):
    """Raise from a route: becomes the problem response of its kind."""

    def __init__(
        self,
        kind: str,
        detail: str | None = None,
        errors: list[FieldProblem] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail or kind)
        self.kind = kind
        self.status, self.title = KINDS[kind]
        self.detail = detail
        self.errors = errors
        self.headers = headers or {}

    @classmethod
    def field(cls, kind: str, field: str, message: str) -> ApiProblem:
        """One field's problem: the detail says it as `field: message`, and `errors` names the field."""
        return cls(kind, f"{field}: {message}", [FieldProblem(field=field, message=message)])


def problem_response(
    status: int,
    kind: str | None = None,
    detail: str | None = None,
    errors: list[FieldProblem] | None = None,
    instance: str | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    slug = kind or _SLUG_OF_STATUS.get(status)
    title = KINDS[slug][1] if slug else HTTPStatus(status).phrase
    body = Problem(
        type=problem_type(slug) if slug else "about:blank",
        title=title,
        status=status,
        detail=detail,
        instance=instance,
        errors=errors,
    )
    return JSONResponse(
        body.model_dump(exclude_none=True), status_code=status, headers=headers, media_type=PROBLEM_MEDIA_TYPE
    )


def _field_name(loc: tuple[Any, ...]) -> str:
    """FastAPI's ('body', 'options', 'steps') / ('path', 'job_id') -> 'options.steps' / 'job_id'."""
    parts = [str(p) for p in loc if p not in ("body", "query", "path", "header", "cookie")]
    return ".".join(parts) or "request"


async def _on_api_problem(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiProblem)
    return problem_response(exc.status, exc.kind, exc.detail, exc.errors, request.url.path, exc.headers)


async def _on_validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [FieldProblem(field=_field_name(tuple(e.get("loc", ()))), message=str(e.get("msg"))) for e in exc.errors()]
    if any(e.get("type") == "json_invalid" for e in exc.errors()):
        return problem_response(400, "malformed-request", "the body is not valid JSON", errors, request.url.path)
    detail = "; ".join(f"{e.field}: {e.message}" for e in errors)
    return problem_response(422, "invalid-input", detail, errors, request.url.path)


async def _on_http_exception(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) and exc.detail != HTTPStatus(exc.status_code).phrase else None
    headers = dict(exc.headers) if exc.headers else None
    if exc.status_code == 405:
        # Starlette answers from the first route matching the path, which lists only its own methods; RFC 9110
        # wants every method of the resource (GET and DELETE on /v1/extractions/{id}).
        headers = {**(headers or {}), "Allow": _allowed_methods(request)}
    return problem_response(exc.status_code, None, detail, None, request.url.path, headers)


def _allowed_methods(request: Request) -> str:
    methods = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
    routes = request.app.router.routes
    allowed = [m for m in methods if any(r.matches({**request.scope, "method": m})[0] == Match.FULL for r in routes)]
    return ", ".join(allowed)


async def _on_store_unreachable(request: Request, exc: Exception) -> JSONResponse:
    # The job store (Redis) is down or restarting: the client should retry, not report a bug.
    log.warning("job store unreachable on %s %s: %s", request.method, request.url.path, type(exc).__name__)
    detail = "the job store is unreachable; retry in a few seconds"
    return problem_response(503, "unavailable", detail, None, request.url.path, {"Retry-After": "5"})


async def _on_os_error(request: Request, exc: Exception) -> JSONResponse:
    if not refused_by_volume(exc):
        return await _on_unexpected(request, exc)
    # A full or read-only artefact volume: nothing was kept (inputs are staged, then renamed), and it is ours to mend.
    log.error("the artefact volume refused a write on %s %s: %s", request.method, request.url.path, exc)
    detail = "the artefact volume refuses writes (full or read-only); retry later"
    return problem_response(503, "unavailable", detail, None, request.url.path, {"Retry-After": "30"})


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(500, "internal", "an unexpected error happened; it has been logged", None, request.url.path)


def install_problem_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ApiProblem, _on_api_problem)
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(StarletteHTTPException, _on_http_exception)
    # ConnectionError covers BusyLoadingError (a restarted Redis still reading its append-only file).
    app.add_exception_handler(redis.exceptions.ConnectionError, _on_store_unreachable)
    app.add_exception_handler(redis.exceptions.TimeoutError, _on_store_unreachable)
    app.add_exception_handler(OSError, _on_os_error)
    app.add_exception_handler(Exception, _on_unexpected)


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI `responses` entries of these error statuses, each a Problem in application/problem+json."""
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        slug = _SLUG_OF_STATUS[status]
        out[status] = {
            "description": KINDS[slug][1],
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
    return out
