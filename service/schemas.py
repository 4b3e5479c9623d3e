"""The HTTP and task contract (DESIGN section 3) as pydantic models.

The gateway answers with these, the worker reads `ExtractionSpec` from the job's folder, and `openapi/openapi.json`
is generated from them. Light on purpose: no torch, no engine.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

MAP_NAMES = ("albedo", "normal", "roughness", "height", "rectified")  # the previews of GET .../maps/{name}.png


class JobStatus(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    canceled = "canceled"

    @property
    def terminal(self) -> bool:
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.canceled)


class Stage(StrEnum):
    """What a running job is doing, in order."""

    rectifying = "rectifying"
    encoding = "encoding"
    sampling = "sampling"
    decoding = "decoding"
    packaging = "packaging"


class ExtractionOptions(BaseModel):
    """The `options` JSON of POST /v1/extractions; every field may be left out."""

    model_config = ConfigDict(extra="forbid")

    size: int | None = Field(default=None, ge=64, le=8192, description="Output edge in pixels, a multiple of 32.")
    steps: int | None = Field(default=None, ge=1, le=1000, description="Denoising steps.")
    seed: int = Field(default=0, ge=0, le=2**32 - 1, description="Seed of the sampler's noise; same seed, same maps.")
    tileable: bool = Field(default=True, description="Seamless output: noise rolling and a circular decode.")
    rectify: Literal["auto", "depth", "quad", "none"] = Field(
        default="auto", description="auto: quad if given, else depth if available, else none."
    )
    depth_mode: Literal["relative", "metric", "disparity"] = Field(
        default="relative", description="How to read the uploaded depth: larger = farther, metric, or disparity."
    )
    d_shift: float | Literal["auto"] = Field(default="auto", description="Depth shift of the unprojection, or auto.")
    normal_convention: Literal["opengl", "directx"] = Field(default="opengl", description="Green channel up or down.")
    guidance: float = Field(default=1.0, ge=1.0, le=20.0, description="Classifier-free guidance scale; 1 = none.")

    @field_validator("size")
    @classmethod
    def _multiple_of_32(cls, size: int | None) -> int | None:
        if size is not None and size % 32:
            raise ValueError(f"size must be a multiple of 32 (for example {max(64, size // 32 * 32)})")
        return size

    @field_validator("d_shift")
    @classmethod
    def _positive_shift(cls, d_shift: float | str) -> float | str:
        if isinstance(d_shift, float | int) and not 0.0 <= float(d_shift) <= 100.0:
            raise ValueError("d_shift must lie in [0, 100] or be 'auto'")
        return d_shift


class ResolvedOptions(ExtractionOptions):
    """Options with the service's defaults filled in: what the worker runs and the job echoes."""

    size: int = Field(..., ge=64, le=8192)  # type: ignore[assignment]
    steps: int = Field(..., ge=1, le=1000)  # type: ignore[assignment]


class ExtractionSpec(BaseModel):
    """Everything a worker needs for one job, written beside its inputs as `inputs/request.json`."""

    image: str  # file name inside the job's inputs/ folder
    image_sha256: str
    mask: str | None = None
    depth: str | None = None
    quad: list[float] | None = None  # 8 numbers: TL, TR, BR, BL pixel corners
    box: list[float] | None = None  # 4 numbers: x0, y0, x1, y1
    options: ResolvedOptions


class Progress(BaseModel):
    stage: Stage | None = Field(default=None, description="What the job is doing; null before it starts.")
    step: int = Field(default=0, ge=0, description="Steps done in this stage.")
    total: int = Field(default=0, ge=0, description="Steps of this stage (0 when it has no steps).")
    fraction: float = Field(default=0.0, ge=0.0, le=1.0, description="Of the whole job, for a progress bar.")


class JobError(BaseModel):
    code: Literal["invalid_input", "timeout", "worker_lost", "internal"]
    message: str
    field: str | None = None


class JobResult(BaseModel):
    zip: str = Field(..., description="Path of the result zip (GET it).")
    maps: dict[str, str] = Field(..., description="Preview PNG paths by map name.")
    size: list[int] = Field(..., description="[width, height] of the maps.")
    bytes: int = Field(..., description="Size of the zip.")
    sha256: str
    material: dict[str, Any] = Field(default_factory=dict, description="The zip's material.json.")


class Job(BaseModel):
    """One extraction as GET /v1/extractions/{id} shows it."""

    id: str = Field(..., pattern="^[0-9a-f]{32}$")
    status: JobStatus
    progress: Progress
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    expires_at: datetime | None = Field(default=None, description="When the artefacts of a finished job are removed.")
    cancel_requested: bool = False
    error: JobError | None = None
    result: JobResult | None = None
    options: ResolvedOptions
    region: Literal["mask", "quad", "box", "none"] = "none"


class JobList(BaseModel):
    jobs: list[Job]


class FieldProblem(BaseModel):
    field: str = Field(..., description="The offending input: image, mask, depth, quad, box, options.steps, ...")
    message: str


class Problem(BaseModel):
    """RFC 9457 problem details: every error of the API has this body (application/problem+json)."""

    type: str = Field(..., description="A URI identifying the kind of problem.")
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[FieldProblem] | None = None


class Liveness(BaseModel):
    status: Literal["ok"] = "ok"


class WorkerInfo(BaseModel):
    name: str
    queues: list[str]
    seen_at: datetime


class Readiness(BaseModel):
    status: Literal["ready", "unready"]
    broker: bool
    store: bool
    workers: list[WorkerInfo]


class TrainingSpec(BaseModel):
    """The payload of the training task (queue `training`), the same knobs as `mate train`."""

    target: Literal["diffusion", "codec", "depth"] = "diffusion"
    preset: str = "tiny"
    data: str
    out: str
    steps: int | None = Field(default=None, ge=1)
    resume: bool = False
