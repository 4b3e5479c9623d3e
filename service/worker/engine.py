"""The one bridge between the service and the engine.

The pipeline is loaded lazily, once per worker process, on that process's first job: never in the Celery parent
before it forks (CUDA and big weights do not survive a fork), never in `worker_process_init` (killed after 4 s).
Only the error types are imported at the top: they are plain Python, and the task needs them to classify failures.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mate_engine.errors import Canceled, InputError
from service.schemas import ExtractionSpec, TrainingSpec
from service.settings import Settings

if TYPE_CHECKING:
    from mate_engine.pipeline import ExtractionPipeline

log = logging.getLogger(__name__)

__all__ = ["Canceled", "InputError", "extract", "preload", "train"]

ProgressCallback = Callable[[str, int, int], None]

_lock = threading.Lock()
_loaded: tuple[int, ExtractionPipeline] | None = None  # (pid, pipeline): a forked child never reuses its parent's


def preload() -> None:
    """Import the pipeline's modules (no weights, no CUDA): what the Celery parent may do before it forks."""
    import mate_engine.geometry.inputs
    import mate_engine.maps
    import mate_engine.pipeline  # noqa: F401


def pipeline(settings: Settings) -> ExtractionPipeline:
    """This process's pipeline, loaded on first use."""
    global _loaded
    with _lock:
        if _loaded is None or _loaded[0] != os.getpid():
            from mate_engine.pipeline import ExtractionPipeline

            started = time.perf_counter()
            # MATE_DEVICE (cpu, cuda, cuda:N, auto) is resolved by the engine's one resolve_device.
            loaded = ExtractionPipeline.load(settings.checkpoint, device=settings.device, **_depth_kwargs(settings))
            log.info(
                "pipeline loaded on %s in %.1f s (pid %d)", loaded.device, time.perf_counter() - started, os.getpid()
            )
            _loaded = (os.getpid(), loaded)
        return _loaded[1]


def _depth_kwargs(settings: Settings) -> dict[str, Any]:
    """The depth provider (MATE_DEPTH_MODEL, else the built-in network), when the pipeline's `load` takes one."""
    import inspect

    from mate_engine.pipeline import ExtractionPipeline

    if "depth_model" in inspect.signature(ExtractionPipeline.load).parameters:
        return {"depth_model": settings.depth_model or "builtin"}
    if settings.depth_model is None:
        return {}
    log.warning("MATE_DEPTH_MODEL is set but this engine's pipeline takes no depth model; ignored")
    return {}


def extract(
    settings: Settings,
    inputs: Path,
    spec: ExtractionSpec,
    out_zip: Path,
    progress: ProgressCallback,
    should_cancel: Callable[[], bool],
) -> dict[str, Any]:
    """Run one extraction from a job's inputs folder and write its zip to `out_zip`; material.json's content.

    Raises InputError for inputs the engine refuses and Canceled when `should_cancel` said stop."""
    from mate_engine.geometry.inputs import load_inputs
    from mate_engine.maps import write_material_zip
    from mate_engine.pipeline import ExtractOptions

    request = load_inputs(
        inputs / spec.image,
        mask=inputs / spec.mask if spec.mask else None,
        quad=list(spec.quad) if spec.quad else None,
        box=list(spec.box) if spec.box else None,
        depth=inputs / spec.depth if spec.depth else None,
        depth_filename=spec.depth,
        depth_mode=spec.options.depth_mode,
        mode=spec.options.rectify,
        d_shift=spec.options.d_shift,
    )
    options = spec.options
    result = pipeline(settings).run(
        request,
        ExtractOptions(
            size=options.size,
            steps=options.steps,
            seed=options.seed,
            tileable=options.tileable,
            normal_convention=options.normal_convention,
            guidance=options.guidance,
        ),
        progress=progress,
        should_cancel=should_cancel,
    )
    if not result.info.image_sha256:
        result.info.image_sha256 = spec.image_sha256
    progress("packaging", 0, 1)
    write_material_zip(out_zip, result.maps, result.rectified.rgba(), result.info)
    progress("packaging", 1, 1)
    with zipfile.ZipFile(out_zip) as zf:
        material: dict[str, Any] = json.loads(zf.read("material.json"))
    return material


def train(spec: TrainingSpec, settings: Settings) -> None:
    """One training run through the engine's `mate train` command (DESIGN section 2 is its contract), in this
    process. Raises InputError for a refused spec, RuntimeError when the run fails."""
    from mate_engine.cli.train import train_command

    data = Path(spec.data)
    if not data.is_absolute() and settings.training_data_dir is not None:
        data = settings.training_data_dir / data
    args = ["--target", spec.target, "--preset", spec.preset, "--data", str(data), "--out", spec.out]
    if spec.steps is not None:
        args += ["--steps", str(spec.steps)]
    if spec.resume:
        args.append("--resume")
    import click

    try:
        train_command.main(args=args, prog_name="mate train", standalone_mode=False)
    except SystemExit as e:  # the CLI's exit-2 contract for bad input
        if e.code not in (0, None):
            raise InputError(f"mate train {' '.join(args)} exited {e.code}", field="spec") from None
    except click.ClickException as e:  # an option the command refuses (click's own checks)
        raise InputError(e.format_message(), field="spec") from None
    except InputError:
        raise
    except Exception as e:
        raise RuntimeError(f"training failed: {type(e).__name__}: {e}") from e
