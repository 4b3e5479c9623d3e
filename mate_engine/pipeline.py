"""ExtractionPipeline: image + region -> rectified -> latents -> sampled -> MaterialMaps.

Interface fixed by the foundations (the CLI and the service worker call it); issue 4 implements it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import Rectified
from mate_engine.maps import MaterialInfo, MaterialMaps

# progress(stage, step, total): stage is one of rectifying, encoding, sampling, decoding, packaging.
ProgressCallback = Callable[[str, int, int], None]
# should_cancel() is polled between diffusion steps; True raises mate_engine.errors.Canceled.
CancelCheck = Callable[[], bool]


@dataclass
class ExtractOptions:
    """The user-facing knobs of one extraction (the CLI flags and the HTTP `options` JSON)."""

    size: int = 512  # output edge in pixels
    steps: int = 20
    seed: int = 0
    tileable: bool = True
    normal_convention: Literal["opengl", "directx"] = "opengl"
    guidance: float = 1.0  # classifier-free guidance scale; 1 = no unconditional pass


@dataclass
class ExtractionResult:
    maps: MaterialMaps
    rectified: Rectified
    info: MaterialInfo  # ready for maps.write_material_zip(path, maps, rectified.rgba(), info)


class ExtractionPipeline:
    """Loads a checkpoint once; `run` serves many extractions."""

    @classmethod
    def load(cls, checkpoint: str | os.PathLike[str] | None = None, device: str = "cpu") -> ExtractionPipeline:
        """Load from a checkpoint folder (None: the shipped default under mate_engine/weights/)."""
        raise NotImplementedError("issue 4")

    def run(
        self,
        request: RectifyRequest,
        options: ExtractOptions,
        progress: ProgressCallback | None = None,
        should_cancel: CancelCheck | None = None,
    ) -> ExtractionResult:
        raise NotImplementedError("issue 4")
