"""One extraction's or rectification's inputs, read and checked: the image, its region and its depth.

Interface fixed by the foundations (issue 2 implements `load_inputs`); the CLI, the pipeline and the service worker
all go through it, so every bad input gets the same one-line InputError.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

DepthMode = Literal["relative", "metric", "disparity"]
RectifyMode = Literal["auto", "depth", "quad", "none"]


@dataclass
class RectifyRequest:
    """Everything rectification needs, in memory and validated."""

    image: np.ndarray  # HxWx3 uint8 RGB, EXIF orientation applied
    mask: np.ndarray  # HxW bool: the material region (the whole image when none was given)
    quad: np.ndarray | None = None  # 4x2 float64 pixel corners (TL, TR, BR, BL), or None
    depth: np.ndarray | None = None  # HxW float32 as given (see depth_mode), or None: use the depth provider
    depth_mode: DepthMode = "relative"
    mode: RectifyMode = "auto"
    d_shift: float | Literal["auto"] = "auto"
    sample_scale: float = 1.0  # target grid scale relative to the region's size (the paper's s_x, s_y)
    fov_deg: float | None = None  # horizontal field of view; None: EXIF focal length, else the default
    focal_35mm: float | None = None  # from EXIF when present
    notes: list[str] = field(default_factory=list)  # things the user should hear (fallbacks), printed to stderr


def load_inputs(
    image: str | os.PathLike[str] | bytes,
    *,
    mask: str | os.PathLike[str] | bytes | None = None,
    quad: str | list[float] | None = None,
    box: str | list[float] | None = None,
    depth: str | os.PathLike[str] | bytes | None = None,
    depth_filename: str | None = None,
    depth_mode: DepthMode = "relative",
    mode: RectifyMode = "auto",
    d_shift: float | Literal["auto"] = "auto",
    sample_scale: float = 1.0,
    fov_deg: float | None = None,
) -> RectifyRequest:
    """Read and validate the inputs (files or bytes) into a RectifyRequest; any problem is an InputError with its
    field ("image", "mask", "quad", "box", "depth", "d_shift", ...).

    `depth_filename` names the format of depth given as bytes."""
    raise NotImplementedError("issue 2")
