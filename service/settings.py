"""The service's settings (docs/DESIGN.md section 6, a contract): environment variables with the prefix MATE_.

One validated class, read once per process through `get_settings()`. The gateway, the workers and `mate serve` all
build themselves from it, so one set of variables configures a whole deployment.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

EXTRACT_QUEUE = "extractions"
TRAINING_QUEUE = "training"


def _comma_list(value: object) -> object:
    """'a, b,,c' -> ['a', 'b', 'c'] (environment variables are comma-separated lists, not JSON)."""
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    return value


def _blank_to_none(value: object) -> object:
    """MATE_CHECKPOINT= (set but empty, as compose passes an unset variable) means unset, not the current folder."""
    return None if isinstance(value, str) and not value.strip() else value


class FaultInjection(BaseModel):
    """Faults a worker injects into its own jobs, for the reliability and speed-independent tests only.

    Read from MATE_FAULT_INJECTION as JSON, for example '{"step_delay_s": 0.2, "crash_seed": 4242}'. Unset (the
    default) injects nothing; a worker that has it set says so in its log. Never set it in a deployment.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    # Every diffusion step of every job sleeps this long first: a job of N steps takes at least N times it on any
    # machine, so a test can count on a job still running (or running past a time limit) however fast the device.
    step_delay_s: float = Field(default=0.0, ge=0.0, le=60.0)
    # A job whose options.seed is this SIGKILLs its own worker process, as the kernel's OOM killer would.
    crash_seed: int | None = None


class Settings(BaseSettings):
    """Every knob of the service. Field names map to MATE_<NAME> (for example MATE_BROKER_URL)."""

    model_config = SettingsConfigDict(env_prefix="MATE_", extra="ignore")

    # --- The contract of docs/DESIGN.md section 6
    broker_url: str | None = None  # redis://host:6379/0; unset = embedded mode (`mate serve`, no Redis)
    artifact_dir: Path = Path("data/service")  # <job id>/ folders: inputs, result.zip, map previews
    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)  # comma-separated; empty = no auth
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)  # comma-separated; "*" allows all
    # a transformers depth model folder (Depth Anything V2, ...), "builtin" or "none"; unset = "builtin"
    depth_model: Path | None = None
    checkpoint: Path | None = None  # a local checkpoint folder; None = the shipped default weights

    # --- Limits that keep bad input away from the workers
    max_upload_bytes: int = Field(default=32 * 1024 * 1024, ge=1024)  # the whole multipart body
    max_pixels: int = Field(
        default=36_000_000, ge=64 * 64
    )  # image width x height, checked from the header before decoding
    queue_limit: int = Field(default=100, ge=1)  # queued jobs beyond this get 429 with Retry-After
    retry_after_s: int = Field(default=30, ge=1)  # the Retry-After hint of a 429
    default_size: int = Field(default=512, ge=32, le=4096)  # options.size when the request gives none
    default_steps: int = Field(default=20, ge=1, le=1000)
    max_size: int = Field(default=2048, ge=32, le=8192)  # the largest options.size accepted
    max_steps: int = Field(default=200, ge=1, le=1000)

    # --- Job lifetime
    retention_s: int = Field(default=24 * 3600, ge=1)  # artefacts of a finished job are removed this long after it ends
    job_time_limit_s: int = Field(default=1800, ge=10)  # hard limit of one extraction; the soft limit is a bit earlier
    visibility_timeout_s: int = Field(default=7200, ge=20)  # broker redelivers an unacked job after this; > time limit
    max_deliveries: int = Field(default=3, ge=1)  # a job whose worker died this many times is failed, not retried again
    sweep_interval_s: float = Field(default=60.0, gt=0)  # how often the gateway removes expired artefacts

    # --- Workers
    device: str = "auto"  # cpu, cuda, cuda:1 ... ; auto = cuda when available
    concurrency: int = Field(default=1, ge=1)  # worker processes per `mate worker` (one per GPU is the usual choice)
    preload_engine: bool = True  # import torch and the engine in the worker's parent (code only, never weights)
    heartbeat_interval_s: float = Field(default=5.0, gt=0)  # how often a worker says it is alive
    progress_interval_s: float = Field(default=0.25, gt=0)  # progress is written at most this often
    training_data_dir: Path | None = None  # where `mate trainer` reads data sets named by relative path
    # Test-only faults (JSON, see FaultInjection); unset = off, and no deployment sets it.
    fault_injection: FaultInjection | None = None

    # --- Gateway
    sse_poll_interval_s: float = Field(default=0.1, gt=0)  # how often an event stream looks at its job
    sse_heartbeat_s: float = Field(default=15.0, gt=0)  # comment lines that keep idle proxies from closing a stream
    redis_prefix: str = "mate"  # key prefix in Redis, so several deployments can share one server

    _split_lists = field_validator("api_keys", "cors_origins", mode="before")(_comma_list)
    _blank_is_unset = field_validator(
        "broker_url", "depth_model", "checkpoint", "training_data_dir", "fault_injection", mode="before"
    )(_blank_to_none)

    @model_validator(mode="after")
    def _time_limit_below_visibility(self) -> Settings:
        # A job still running when the broker's visibility timeout passes would be handed to a second worker.
        if self.job_time_limit_s >= self.visibility_timeout_s:
            raise ValueError(
                f"MATE_JOB_TIME_LIMIT_S ({self.job_time_limit_s}) must be below "
                f"MATE_VISIBILITY_TIMEOUT_S ({self.visibility_timeout_s})"
            )
        if self.default_size > self.max_size or self.default_steps > self.max_steps:
            raise ValueError("MATE_DEFAULT_SIZE/STEPS must not exceed MATE_MAX_SIZE/STEPS")
        return self

    @property
    def embedded(self) -> bool:
        """No broker URL: the single-machine deployment of `mate serve` (filesystem broker, SQLite job store)."""
        return not self.broker_url

    @property
    def state_dir(self) -> Path:
        """Embedded mode's broker folders and job database; a dot name, so it never collides with a job id."""
        return self.artifact_dir / ".mate"

    @property
    def soft_time_limit_s(self) -> int:
        """The in-task limit that lets a job fail cleanly before the hard kill."""
        return max(5, self.job_time_limit_s - max(5, self.job_time_limit_s // 20))


@functools.lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read from the environment once."""
    return Settings()
