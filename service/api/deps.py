"""The gateway's typed dependencies: its state, the caller (API key), and the job a path names."""

from __future__ import annotations

import functools
import hmac
import threading
from typing import TYPE_CHECKING, Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.api.problems import ApiProblem
from service.jobs import JobRecord, Jobs, is_job_id, open_jobs, owner_of
from service.settings import Settings

if TYPE_CHECKING:
    from celery import Celery


class ServiceState:
    """What the routes share. The store and the broker connection open on first use, so building the app (for
    the OpenAPI export, say) touches neither."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._lock = threading.Lock()

    @functools.cached_property
    def jobs(self) -> Jobs:
        with self._lock:
            return open_jobs(self.settings)

    @functools.cached_property
    def celery(self) -> Celery:
        from service.worker.celery_config import make_celery

        with self._lock:
            return make_celery(self.settings, with_tasks=False)

    def close(self) -> None:
        if "jobs" in self.__dict__:
            self.jobs.store.close()


async def get_state(request: Request) -> ServiceState:
    state: ServiceState = request.app.state.service
    return state


State = Annotated[ServiceState, Depends(get_state)]

_bearer = HTTPBearer(auto_error=False, description="An API key from MATE_API_KEYS (only when it is set).")


async def get_owner(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> str:
    """The caller's owner id; 401 when keys are configured and the request has none of them."""
    keys = request.app.state.service.settings.api_keys
    if not keys:
        return owner_of(None)
    presented = credentials.credentials if credentials is not None else ""
    # Compare against every key in constant time, so timing says nothing about which prefix matched.
    matched = [key for key in keys if hmac.compare_digest(presented.encode(), key.encode())]
    if not presented or not matched:
        raise ApiProblem(
            "unauthorized",
            "send Authorization: Bearer <key> with one of the service's API keys",
            headers={"WWW-Authenticate": 'Bearer realm="mate"'},
        )
    return owner_of(matched[0])


Owner = Annotated[str, Depends(get_owner)]


async def get_job(job_id: str, request: Request, owner: Owner) -> JobRecord:
    """The job named by the path, if it exists and is the caller's; 404 otherwise, whatever the id's form."""
    # request.app.state rather than the State dependency: one level less to solve on the hottest route.
    state: ServiceState = request.app.state.service
    record = await state.jobs.avisible(job_id, owner) if is_job_id(job_id) else None
    if record is None:
        raise ApiProblem("not-found", f"no extraction {job_id!r}")
    return record


JobDep = Annotated[JobRecord, Depends(get_job)]
