"""/v1/extractions: submit, look at, stream, download and cancel jobs (docs/DESIGN.md section 3)."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from service.api.deps import JobDep, Owner, ServiceState, State
from service.api.problems import ApiProblem, responses
from service.api.uploads import read_extraction_form
from service.api.validation import validate_submission
from service.jobs import JobRecord, QueueFull, Submission, to_schema
from service.schemas import MAP_NAMES, Job, JobList, JobStatus
from service.settings import EXTRACT_QUEUE
from service.worker.celery_config import EXTRACT_TASK

log = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/extractions", tags=["extractions"])


def _part(description: str, binary: bool = False, example: str | None = None) -> dict[str, str]:
    part = {"type": "string", "description": description}
    if binary:
        part["format"] = "binary"
    if example is not None:
        part["example"] = example
    return part


_MULTIPART_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["image"],
                    "additionalProperties": False,  # other fields are refused (422)
                    "properties": {
                        "image": _part("The photo: PNG, JPEG, WebP, TIFF or BMP.", binary=True),
                        "mask": _part("The region: image-sized, nonzero = material.", binary=True),
                        "depth": _part("Depth at the image's size: 16-bit PNG, float TIFF or .npy.", binary=True),
                        "quad": _part("X1,Y1,...,X4,Y4: corners TL, TR, BR, BL of a planar rectangle.",
                                      example="10,12,200,8,210,190,5,200"),
                        "box": _part("X0,Y0,X1,Y1: a rectangle refined into a mask.", example="10,10,200,180"),
                        "options": _part("ExtractionOptions as JSON.", example='{"size": 512, "steps": 20}'),
                    },
                }
            }
        },
    }
}  # fmt: skip


# Where the new job's id leads (OpenAPI links: generated clients and stateful API tests follow them).
_JOB_LINKS = {
    name: {"operationRef": f"#/paths/~1v1~1extractions~1{{job_id}}{suffix}/{method}",
           "parameters": {"job_id": "$response.body#/id"}}
    for name, suffix, method in [("GetExtraction", "", "get"), ("GetResult", "~1result", "get"),
                                 ("GetEvents", "~1events", "get"), ("DeleteExtraction", "", "delete")]
}  # fmt: skip


def _location(job_id: str) -> str:
    return f"/v1/extractions/{job_id}"


def _queue_full(state: ServiceState) -> ApiProblem:
    limit = state.settings.queue_limit
    return ApiProblem(
        "queue-full",
        f"{limit} jobs are queued already (the limit); retry later",
        headers={"Retry-After": str(state.settings.retry_after_s)},
    )


@router.post(
    "",
    status_code=202,
    response_model=Job,
    summary="Submit an extraction",
    description="Multipart upload of a photo and its region; answers 202 with the queued job and its Location. "
    "With an Idempotency-Key already used by this caller for the same request, answers with that job instead of "
    "making another; the same key with a different request is a 422.",
    responses={
        202: {"description": "The queued job.", "links": _JOB_LINKS},
        **responses(400, 401, 413, 415, 422, 429, 503),
    },
    openapi_extra=_MULTIPART_BODY,
)
async def create_extraction(
    request: Request,
    response: Response,
    state: State,
    owner: Owner,
    idempotency_key: Annotated[str | None, Header(description="Same key, same job (for safe retries).")] = None,
) -> Job:
    jobs = state.jobs
    existing = await run_in_threadpool(jobs.find_idempotent, owner, idempotency_key) if idempotency_key else None
    if existing is None:
        counts = await run_in_threadpool(jobs.store.counts)
        if counts[JobStatus.queued] >= state.settings.queue_limit:  # before reading a large body for nothing
            raise _queue_full(state)
    form = await read_extraction_form(request, state.settings.max_upload_bytes)
    submission = await run_in_threadpool(
        validate_submission,
        form.image,
        form.mask,
        form.depth,
        form.quad,
        form.box,
        form.options,
        owner,
        idempotency_key,
        state.settings,
    )
    if existing is not None:
        return _replay(response, existing, submission)
    try:
        record, created = await run_in_threadpool(jobs.submit, submission, state.settings.queue_limit)
    except QueueFull:
        raise _queue_full(state) from None
    if not created:  # the same key won a race a moment ago
        return _replay(response, record, submission)
    try:
        await run_in_threadpool(
            state.celery.send_task, EXTRACT_TASK, args=[record.id], task_id=record.id, queue=EXTRACT_QUEUE
        )
    except Exception as e:
        log.exception("broker refused job %s", record.id)
        await run_in_threadpool(jobs.abandon, record.id, f"the broker refused the job: {type(e).__name__}")
        raise ApiProblem("unavailable", "the job queue is unreachable; retry later") from None
    return _accepted(response, record, replayed=False)


def _replay(response: Response, record: JobRecord, submission: Submission) -> Job:
    """The job an Idempotency-Key made, if this is the same request again (a retry); a different request under a
    used key is refused, never answered with the other request's job."""
    if record.request_sha256 and record.request_sha256 != submission.fingerprint():
        raise ApiProblem.field(
            "invalid-input", "Idempotency-Key", "was used for a different request; send a new key for a new one"
        )
    return _accepted(response, record, replayed=True)


def _accepted(response: Response, record: JobRecord, replayed: bool) -> Job:
    response.headers["Location"] = _location(record.id)
    if replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return to_schema(record)


@router.get(
    "",
    response_model=JobList,
    summary="The caller's recent extractions",
    description="Newest first; only the jobs of the caller's API key.",
    responses=responses(401),
)
def list_extractions(
    state: State, owner: Owner, limit: Annotated[int, Query(ge=1, le=100, description="How many.")] = 20
) -> JobList:
    return JobList(jobs=[to_schema(r) for r in state.jobs.store.list_owner(owner, limit)])


@router.get(
    "/{job_id}",
    response_model=Job,
    summary="An extraction's status, progress and result links",
    responses=responses(401, 404),
)
async def get_extraction(record: JobDep) -> Response:
    # Serialised once, here: returning the model would have FastAPI validate it a second time (status polls are
    # the hottest route).
    return Response(to_schema(record).model_dump_json(), media_type="application/json")


def _artifact(record: JobRecord, path: Path) -> Path:
    """The file of a succeeded job, or the problem that says why there is none."""
    if record.status != JobStatus.succeeded:
        if record.status.terminal:
            raise ApiProblem("not-finished", f"the job {record.status.value}; it has no result")
        raise ApiProblem("not-finished", f"the job is {record.status.value}; wait until it has succeeded")
    if record.artifacts_removed or not path.is_file():
        raise ApiProblem("gone", "the result expired or was deleted; submit the extraction again")
    return path


@router.get(
    "/{job_id}/result",
    response_class=FileResponse,
    summary="The result zip",
    description="albedo, normal, roughness, height, rectified PNGs, material.json and material.gltf (docs/DESIGN.md "
    "section 4).",
    responses={200: {"content": {"application/zip": {}}, "description": "The zip."}, **responses(401, 404, 409, 410)},
)
async def get_result(record: JobDep, state: State) -> FileResponse:
    path = _artifact(record, state.jobs.artifacts.result_zip(record.id))
    return FileResponse(path, media_type="application/zip", filename=f"mate-{record.id}.zip")


@router.get(
    "/{job_id}/maps/{name}.png",
    response_class=FileResponse,
    summary="One map as PNG, for previews",
    description=f"name: one of {', '.join(MAP_NAMES)}.",
    responses={200: {"content": {"image/png": {}}, "description": "The PNG."}, **responses(401, 404, 409, 410)},
)
async def get_map(record: JobDep, state: State, name: str) -> FileResponse:
    if name not in MAP_NAMES:
        raise ApiProblem("not-found", f"no map {name!r}; the maps are {', '.join(MAP_NAMES)}")
    path = _artifact(record, state.jobs.artifacts.map_png(record.id, name))
    return FileResponse(path, media_type="image/png")


async def job_events(state: ServiceState, record: JobRecord, owner: str) -> AsyncIterator[str]:
    """`event: job` with the whole job as data whenever it changes; the stream ends after the final status.
    Comment lines keep an idle connection open through proxies."""
    settings = state.settings
    yield "retry: 2000\n\n"
    last_body = ""
    last_sent = time.monotonic()
    sequence = 0
    current: JobRecord | None = record
    while current is not None:
        body = to_schema(current).model_dump_json()
        now = time.monotonic()
        if body != last_body:
            sequence += 1
            yield f"event: job\nid: {sequence}\ndata: {body}\n\n"
            last_body, last_sent = body, now
        elif now - last_sent >= settings.sse_heartbeat_s:
            yield ": keep-alive\n\n"
            last_sent = now
        if current.status.terminal:
            return
        await asyncio.sleep(settings.sse_poll_interval_s)
        current = await state.jobs.avisible(record.id, owner)
    yield "event: gone\ndata: {}\n\n"  # the record was purged while we watched


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    summary="Progress as Server-Sent Events",
    description="`event: job` messages, each the whole job as JSON, whenever it changes; the stream ends after the "
    "job reaches succeeded, failed or canceled. `: keep-alive` comments while nothing changes.",
    responses={200: {"content": {"text/event-stream": {}}, "description": "The event stream."}, **responses(401, 404)},
)
async def get_events(record: JobDep, state: State, owner: Owner) -> StreamingResponse:
    return StreamingResponse(
        job_events(state, record, owner),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.delete(
    "/{job_id}",
    status_code=202,
    response_model=Job,
    summary="Cancel an extraction and remove its artefacts",
    description="202 with the job when it was queued (now canceled) or running (asked to stop at its next step); "
    "204 when it had finished already (its files are removed, so its result is 410 from then on). Idempotent.",
    responses={204: {"description": "Nothing was running; the artefacts are gone."}, **responses(401, 404)},
)
def delete_extraction(record: JobDep, state: State) -> Response | Job:
    was_active = not record.status.terminal
    updated = state.jobs.cancel(record)
    if record.status == JobStatus.queued and not state.settings.embedded:
        _revoke(state, record.id)
    if not was_active:
        return Response(status_code=204)
    return to_schema(updated)


def _revoke(state: ServiceState, job_id: str) -> None:
    """Tell the workers to drop the message too; if this is lost, the worker still skips the canceled job."""
    try:
        state.celery.control.revoke(job_id)
    except Exception:
        log.warning("revoke of %s failed; the worker will skip it on arrival", job_id, exc_info=True)
