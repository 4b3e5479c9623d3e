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
from service.schemas import ExtractionSpec, TrainingSpec, api_field
from service.settings import Settings

if TYPE_CHECKING:
    from mate_engine.geometry.depth import DepthProvider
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
            loaded = ExtractionPipeline.load(
                settings.checkpoint, device=settings.device, depth_model=_depth_model(settings)
            )
            log.info(
                "pipeline loaded on %s in %.1f s (pid %d)", loaded.device, time.perf_counter() - started, os.getpid()
            )
            _loaded = (os.getpid(), loaded)
        return _loaded[1]


def _depth_model(settings: Settings) -> str:
    """MATE_DEPTH_MODEL, else the built-in network (as `mate extract --depth-model`)."""
    return str(settings.depth_model or "builtin")


_depth: tuple[int, DepthProvider | None] | None = None  # (pid, provider) of the classical engine


def depth_provider(settings: Settings) -> DepthProvider | None:
    """The classical engine's depth provider: the loaded pipeline's when there is one (one depth model a worker),
    else loaded alone on first use, so a classical job never loads the diffusion model."""
    global _depth
    with _lock:
        if _loaded is not None and _loaded[0] == os.getpid():
            return _loaded[1].depth_provider
        if _depth is None or _depth[0] != os.getpid():
            from mate_engine.models.depth_net import load_depth_provider

            _depth = (os.getpid(), load_depth_provider(_depth_model(settings)))
        return _depth[1]


def api_worded(error: InputError) -> InputError:
    """An engine InputError in the API's words (the field as problem+json names it, e.g. options.size), for the
    job's error record."""
    return InputError(error.worded(api_field), field=api_field(error.field) if error.field else None)


def extract(
    settings: Settings,
    inputs: Path,
    spec: ExtractionSpec,
    out_zip: Path,
    progress: ProgressCallback,
    should_cancel: Callable[[], bool],
) -> dict[str, Any]:
    """Run one extraction from a job's inputs folder and write its zip to `out_zip`; material.json's content.

    Raises InputError (in the API's words) for inputs the engine refuses and Canceled when `should_cancel` said
    stop."""
    try:
        return _extract(settings, inputs, spec, out_zip, progress, should_cancel)
    except InputError as e:
        raise api_worded(e) from e


def _extract(
    settings: Settings,
    inputs: Path,
    spec: ExtractionSpec,
    out_zip: Path,
    progress: ProgressCallback,
    should_cancel: Callable[[], bool],
) -> dict[str, Any]:
    from mate_engine.evaluation.baselines import run_classical
    from mate_engine.extraction import ExtractOptions
    from mate_engine.geometry.inputs import load_inputs
    from mate_engine.maps import write_material_zip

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
        fov_deg=spec.options.fov,
    )
    options = spec.options
    extract_options = ExtractOptions(
        size=options.size,
        steps=options.steps,
        seed=options.seed,
        tileable=options.tileable,
        fill_highlights=options.fill_highlights,
        normal_convention=options.normal_convention,
        guidance=options.guidance,
        strength=options.strength,
        scheduler=options.scheduler,
    )
    # The hash of the uploaded file's bytes (the gateway's, of the stored file), as `mate extract` records the file's.
    if options.engine == "classical":
        result = run_classical(
            request,
            extract_options,
            depth_provider=depth_provider(settings) if _needs_depth(request) else None,
            progress=progress,
            image_sha256=spec.image_sha256,
        )
    else:
        result = pipeline(settings).run(
            request, extract_options, progress=progress, should_cancel=should_cancel, image_sha256=spec.image_sha256
        )
    info = result.info
    info.normal_bits, info.normal_strength, info.height_scale = (
        options.normal_bits,
        options.normal_strength,
        options.height_scale,
    )
    progress("packaging", 0, 1)
    write_material_zip(out_zip, result.maps, result.rectified.rgba(), result.info)
    progress("packaging", 1, 1)
    with zipfile.ZipFile(out_zip) as zf:
        material: dict[str, Any] = json.loads(zf.read("material.json"))
    return material


def _needs_depth(request: Any) -> bool:
    """Depth rectification without a depth map or a quad: what a depth provider is for (as in `mate extract`)."""
    return bool(request.depth is None and request.quad is None and request.mode in ("auto", "depth"))


def train(spec: TrainingSpec, settings: Settings) -> dict[str, Any]:
    """One training run through the engine's typed entry point, `run_training` (what `mate train` calls too), in
    this process; the run's summary. Raises InputError for a refused spec, RuntimeError when the run fails."""
    from mate_engine.training.presets import get_preset
    from mate_engine.training.runner import run_training

    data = Path(spec.data)
    if not data.is_absolute() and settings.training_data_dir is not None:
        data = settings.training_data_dir / data
    try:  # before the run folder is made: a refused preset leaves nothing behind
        get_preset(spec.target, spec.preset)
    except ValueError as e:
        raise InputError(str(e), field="preset") from None
    try:
        return run_training(
            spec.target, spec.preset, str(data), spec.out, steps=spec.steps, resume=spec.resume, progress=False
        )
    except InputError:
        raise
    except Exception as e:
        raise RuntimeError(f"training failed: {type(e).__name__}: {e}") from e
