"""One job's record and the state machine it moves through.

The record is stored flat (every value a string), which is what a Redis hash holds and what SQLite keeps as JSON;
`JobRecord` is the typed view of it, and `to_schema` turns it into the API's `Job`.
"""

from __future__ import annotations

import json
import re
import uuid
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any

from service.schemas import Job, JobError, JobResult, JobStatus, Progress, ResolvedOptions, Stage

JOB_ID = re.compile(r"^[0-9a-f]{32}$")  # uuid4 hex; anything else is 404 without a store look-up

# Which status may follow which. running -> running is a redelivery after a worker died.
TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.queued: frozenset({JobStatus.running, JobStatus.canceled, JobStatus.failed}),
    JobStatus.running: frozenset({JobStatus.running, JobStatus.succeeded, JobStatus.failed, JobStatus.canceled}),
    JobStatus.succeeded: frozenset(),
    JobStatus.failed: frozenset(),
    JobStatus.canceled: frozenset(),
}


def may_follow(to: JobStatus) -> frozenset[JobStatus]:
    """The statuses from which a job may move to `to`."""
    return frozenset(src for src, targets in TRANSITIONS.items() if to in targets)


def new_job_id() -> str:
    return uuid.uuid4().hex


def is_job_id(text: str) -> bool:
    return bool(JOB_ID.match(text))


@dataclass
class JobRecord:
    """A job as stored. Times are Unix seconds (float), None until they happen."""

    id: str
    owner: str  # a hash of the API key that made it ("" without auth); never the key itself
    status: JobStatus
    options: dict[str, Any]  # ResolvedOptions as JSON
    region: str = "none"  # mask, quad, box or none
    created_at: float = 0.0
    started_at: float | None = None
    finished_at: float | None = None
    expires_at: float | None = None  # artefacts are removed then
    stage: str | None = None
    step: int = 0
    total: int = 0
    fraction: float = 0.0
    cancel_requested: bool = False
    deliveries: int = 0  # how many times a worker has taken it
    artifacts_removed: bool = False  # by DELETE or by the retention sweep: the result is gone (410)
    request_sha256: str = ""  # Submission.fingerprint(): an Idempotency-Key replay must be the same request
    error: dict[str, Any] | None = None
    result: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # room for later fields without a schema change

    # Stored as JSON text; the rest as plain strings.
    _JSON_FIELDS = ("options", "error", "result", "extra")

    def to_flat(self) -> dict[str, str]:
        """Every field as a string ("" for None), the shape of a Redis hash."""
        flat: dict[str, str] = {}
        for name, value in asdict(self).items():
            if name in self._JSON_FIELDS:
                flat[name] = "" if value is None else json.dumps(value, separators=(",", ":"))
            elif isinstance(value, bool):
                flat[name] = "1" if value else "0"
            elif value is None:
                flat[name] = ""
            else:
                flat[name] = str(value)
        return flat

    @classmethod
    def from_flat(cls, flat: dict[str, str]) -> JobRecord:
        def opt_float(name: str) -> float | None:
            text = flat.get(name, "")
            return float(text) if text else None

        def opt_json(name: str) -> Any:
            text = flat.get(name, "")
            return json.loads(text) if text else None

        return cls(
            id=flat["id"],
            owner=flat.get("owner", ""),
            status=JobStatus(flat["status"]),
            options=opt_json("options") or {},
            region=flat.get("region", "none") or "none",
            created_at=float(flat.get("created_at") or 0.0),
            started_at=opt_float("started_at"),
            finished_at=opt_float("finished_at"),
            expires_at=opt_float("expires_at"),
            stage=flat.get("stage") or None,
            step=int(flat.get("step") or 0),
            total=int(flat.get("total") or 0),
            fraction=float(flat.get("fraction") or 0.0),
            cancel_requested=flat.get("cancel_requested") == "1",
            deliveries=int(flat.get("deliveries") or 0),
            artifacts_removed=flat.get("artifacts_removed") == "1",
            request_sha256=flat.get("request_sha256", ""),
            error=opt_json("error"),
            result=opt_json("result"),
            extra=opt_json("extra") or {},
        )


def flat_fields(**values: Any) -> dict[str, str]:
    """Encode a few fields the way `to_flat` does, for partial updates."""
    out: dict[str, str] = {}
    for name, value in values.items():
        if name in JobRecord._JSON_FIELDS:
            out[name] = "" if value is None else json.dumps(value, separators=(",", ":"))
        elif isinstance(value, bool):
            out[name] = "1" if value else "0"
        elif value is None:
            out[name] = ""
        elif isinstance(value, JobStatus | Stage):
            out[name] = value.value
        else:
            out[name] = str(value)
    return out


def _when(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, UTC)


def to_schema(record: JobRecord) -> Job:
    """The API's view of a record."""
    created = _when(record.created_at)
    assert created is not None
    return Job(
        id=record.id,
        status=record.status,
        progress=Progress(
            stage=Stage(record.stage) if record.stage else None,
            step=record.step,
            total=record.total,
            fraction=min(1.0, max(0.0, record.fraction)),
        ),
        created_at=created,
        started_at=_when(record.started_at),
        finished_at=_when(record.finished_at),
        expires_at=_when(record.expires_at),
        cancel_requested=record.cancel_requested,
        error=JobError.model_validate(record.error) if record.error else None,
        result=JobResult.model_validate(record.result) if record.result and not record.artifacts_removed else None,
        options=ResolvedOptions.model_validate(record.options),
        region=record.region,  # type: ignore[arg-type]
    )
