"""What one extraction takes and gives, whichever engine makes it: its options, its result, its notes, and the
callbacks it reports through.

Both engines share these: the diffusion pipeline (`mate_engine.pipeline`) and the classical baseline
(`mate_engine.evaluation.baselines.run_classical`). They live apart from the pipeline so that the classical engine,
the CLI and the service can name them without importing the model stack (torch's U-Nets and diffusers, seconds of
start-up that `mate extract --engine classical` does not need).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from mate_engine.geometry.rectify import Rectified
from mate_engine.maps import MaterialInfo, MaterialMaps
from mate_engine.options import DEFAULTS, NormalConvention, Scheduler

# progress(stage, step, total): stage is one of rectifying, encoding, sampling, decoding, packaging (the classical
# engine reports rectifying and decoding only).
ProgressCallback = Callable[[str, int, int], None]
# should_cancel() is polled between diffusion steps; True raises mate_engine.errors.Canceled.
CancelCheck = Callable[[], bool]


@dataclass
class ExtractOptions:
    """The user-facing knobs of one extraction (the CLI flags and the HTTP `options` JSON); their ranges and defaults
    are the contract's, in mate_engine.options."""

    size: int = DEFAULTS["size"]  # output edge in pixels
    steps: int = DEFAULTS["steps"]
    seed: int = DEFAULTS["seed"]
    tileable: bool = DEFAULTS["tileable"]
    fill_highlights: bool = DEFAULTS["fill_highlights"]  # mate_engine/highlights.py; False keeps the photo as it is
    normal_convention: NormalConvention = DEFAULTS["normal_convention"]
    guidance: float = DEFAULTS["guidance"]  # classifier-free guidance scale; 1 = no unconditional pass
    strength: float = DEFAULTS["strength"]  # share of the schedule that refines the prediction (options.py)
    scheduler: Scheduler = DEFAULTS["scheduler"]  # each implemented by mate_engine.sampling.sampler.SCHEDULERS
    reference_size: int | None = None  # condition image's longest edge in pixels; None: the checkpoint's
    window: int | None = 512  # outputs larger than this (pixels) are denoised and decoded in overlapping windows


@dataclass
class ExtractionResult:
    maps: MaterialMaps
    rectified: Rectified
    info: MaterialInfo  # ready for maps.write_material_zip(path, maps, rectified.rgba(), info)
    notes: list[str] = dataclasses.field(default_factory=list)  # for the user: the rectification's, then the maps'


def extraction_notes(rectified: Rectified, highlight_note: str | None, tile_note: str | None) -> list[str]:
    """What an extraction tells its user, in order: the inputs' and the rectification's notes, the highlights', the
    tile's. The CLI prints them; material.json keeps them as `engine.notes` (both engines)."""
    return [*rectified.notes, *([highlight_note] if highlight_note else []), *([tile_note] if tile_note else [])]
