"""The HTTP and task contract (docs/DESIGN.md section 3) as pydantic models.

The gateway answers with these, the worker reads `ExtractionSpec` from the job's folder, and `openapi/openapi.json`
is generated from them. Light on purpose: no torch, no engine.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from mate_engine import options
from mate_engine.options import DepthMode, Engine, NormalConvention, RectifyMode, Scheduler

# The previews of GET .../maps/{name}.png (ao: the ambient occlusion the zip computes from the height).
MAP_NAMES = ("albedo", "normal", "roughness", "height", "ao", "rectified")


def api_field(name: str) -> str:
    """How the API names an input of the extraction contract: an option by its JSON path (options.size), an
    upload or form field as sent (image, quad)."""
    return f"options.{name}" if name in options.OPTION_NAMES else name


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


def _bounds(minimum: float, maximum: float, multiple_of: int | None = None) -> dict[str, Any]:
    """The contract's range in the JSON schema (openapi.json). The gateway enforces it with the contract's own
    function (validation.parse_options), so the CLI and the API refuse alike and word alike."""
    bounds: dict[str, Any] = {"minimum": minimum, "maximum": maximum}
    if multiple_of is not None:
        bounds["multipleOf"] = multiple_of
    return bounds


class ExtractionOptions(BaseModel):
    """The `options` JSON of POST /v1/extractions; every field may be left out. Types and choices are checked here,
    ranges by the extraction contract (mate_engine.options, also GET /v1/options), as `mate extract` checks them."""

    model_config = ConfigDict(extra="forbid")

    engine: Engine = Field(
        default=options.DEFAULTS["engine"],
        description="diffusion: the model; classical: the hand-made method (no model; honours size and tileable).",
    )
    size: int | None = Field(
        default=None,
        description=f"Output edge in pixels, a multiple of {options.SIZE_MULTIPLE} "
        f"(of a coarser model's granularity when the worker's model has one); at most MATE_MAX_SIZE.",
        json_schema_extra=_bounds(options.SIZE_MIN, options.SIZE_MAX, options.SIZE_MULTIPLE),
    )
    steps: int | None = Field(
        default=None,
        description="Denoising steps; at most MATE_MAX_STEPS.",
        json_schema_extra=_bounds(options.STEPS_MIN, options.STEPS_MAX),
    )
    seed: int = Field(
        default=options.DEFAULTS["seed"],
        description="Seed of the sampler's noise; same seed, same maps.",
        json_schema_extra=_bounds(options.SEED_MIN, options.SEED_MAX),
    )
    tileable: bool = Field(default=options.DEFAULTS["tileable"], description="Seamless, wrap-around maps.")
    fill_highlights: bool = Field(
        default=options.DEFAULTS["fill_highlights"],
        description="Fill clipped specular highlights from elsewhere in the region before the maps are read; false "
        "keeps the photo as it is.",
    )
    rectify: RectifyMode = Field(default=options.DEFAULTS["rectify"], description=options.RECTIFY_AUTO)
    depth_mode: DepthMode = Field(
        default=options.DEFAULTS["depth_mode"],
        description="How to read the uploaded depth: larger = farther, metric, or disparity.",
    )
    d_shift: float | Literal["auto"] = Field(
        default=options.DEFAULTS["d_shift"],
        description="Depth shift of the unprojection, or auto.",
        json_schema_extra=_bounds(options.D_SHIFT_MIN, options.D_SHIFT_MAX),
    )
    fov: float | Literal["auto"] = Field(
        default=options.DEFAULTS["fov"],
        description=f"The camera's horizontal field of view in degrees, or {options.FOV_AUTO}.",
        json_schema_extra={"exclusiveMinimum": options.FOV_MIN, "exclusiveMaximum": options.FOV_MAX},
    )
    normal_convention: NormalConvention = Field(
        default=options.DEFAULTS["normal_convention"], description="Green channel up or down."
    )
    guidance: float = Field(
        default=options.DEFAULTS["guidance"],
        description="Classifier-free guidance scale; 1 = none.",
        json_schema_extra=_bounds(options.GUIDANCE_MIN, options.GUIDANCE_MAX),
    )
    strength: float = Field(
        default=options.DEFAULTS["strength"],
        description="How much the diffusion refines the model's prediction: 1 = from pure noise, 0 = the prediction "
        "alone.",
        json_schema_extra=_bounds(options.STRENGTH_MIN, options.STRENGTH_MAX),
    )
    scheduler: Scheduler = Field(default=options.DEFAULTS["scheduler"], description="The diffusion sampler.")
    normal_bits: int = Field(
        default=options.DEFAULTS["normal_bits"],
        description="normal.png's bit depth: 8 or 16.",
        json_schema_extra={"enum": list(options.NORMAL_BITS)},
    )
    normal_strength: float = Field(
        default=options.DEFAULTS["normal_strength"],
        description="How strongly viewers apply the normal map (material.json, glTF normalTexture.scale); 1 = as made.",
        json_schema_extra=_bounds(options.NORMAL_STRENGTH_MIN, options.NORMAL_STRENGTH_MAX),
    )
    height_scale: float = Field(
        default=options.DEFAULTS["height_scale"],
        description="Relief of height 0 to 1 in material widths (material.json, viewers' displacement); shapes ao.png.",
        json_schema_extra=_bounds(options.HEIGHT_SCALE_MIN, options.HEIGHT_SCALE_MAX),
    )


class ResolvedOptions(ExtractionOptions):
    """Options with the service's defaults filled in: what the worker runs and the job echoes."""

    size: int = Field(..., json_schema_extra=_bounds(options.SIZE_MIN, options.SIZE_MAX, options.SIZE_MULTIPLE))  # type: ignore[assignment]
    steps: int = Field(..., json_schema_extra=_bounds(options.STEPS_MIN, options.STEPS_MAX))  # type: ignore[assignment]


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


class OptionRule(BaseModel):
    """One option of the extraction contract: its JSON type, default, and range or choices."""

    type: str
    description: str | None = None  # what a value means where the type does not say (fov's "auto")
    default: Any = None
    minimum: int | float | None = None
    maximum: int | float | None = None
    multiple_of: int | None = None
    exclusive_minimum: int | float | None = None  # fov: both ends excluded
    exclusive_maximum: int | float | None = None
    choices: list[str | int] | None = None  # int: normal_bits (8 or 16)


class OptionsContract(BaseModel):
    """GET /v1/options: the `options` this service takes, with its caps and defaults applied (what the page reads)."""

    options: dict[str, OptionRule]


class UploadLimits(BaseModel):
    """GET /v1/limits: how large an upload this service takes, so a client can downsize a photo before sending it."""

    max_pixels: int = Field(..., description="Width x height of the image (and mask, depth) at most (MATE_MAX_PIXELS).")
    max_upload_bytes: int = Field(..., description="The whole multipart body at most (MATE_MAX_UPLOAD_BYTES).")
