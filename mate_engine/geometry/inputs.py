"""One extraction's or rectification's inputs, read and checked: the image, its region and its depth.

Interface fixed by the foundations (issue 2 implements `load_inputs`); the CLI, the pipeline and the service worker
all go through it, so every bad input gets the same one-line InputError.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from mate_engine.errors import InputError
from mate_engine.geometry.camera import MAX_PIXELS, load_photo
from mate_engine.geometry.depth import check_depth, read_depth
from mate_engine.geometry.region import checked_box, checked_quad, mask_from_box, mask_from_file, mask_from_quad
from mate_engine.options import D_SHIFT_MAX as MAX_D_SHIFT
from mate_engine.options import DepthMode, RectifyMode, check_options

MAX_SAMPLE_SCALE = 4.0
CUT_OUT_NOTE = "the region is the photo's opaque part (its alpha channel)"


@dataclass
class RectifyRequest:
    """Everything rectification needs, in memory and validated."""

    image: np.ndarray  # HxWx3 uint8 RGB, EXIF orientation applied
    mask: np.ndarray  # HxW bool: the material region (none given: the whole image, or a cut-out's opaque part)
    quad: np.ndarray | None = None  # 4x2 float64 pixel corners (TL, TR, BR, BL), or None
    depth: np.ndarray | None = None  # HxW float32 as given (see depth_mode), or None: use the depth provider
    depth_mode: DepthMode = "relative"
    mode: RectifyMode = "auto"
    d_shift: float | Literal["auto"] = "auto"
    sample_scale: float = 1.0  # target grid scale relative to the region's size (the paper's s_x, s_y)
    fov_deg: float | None = None  # horizontal field of view; None: EXIF focal length, else the default
    focal_35mm: float | None = None  # from EXIF when present
    notes: list[str] = field(default_factory=list)  # things the user should hear (fallbacks), printed to stderr


def _read_bytes(source: str | os.PathLike[str] | bytes, field_name: str) -> bytes:
    if isinstance(source, bytes):
        return source
    path = Path(source)
    if not path.is_file():
        raise InputError(f"file {str(path)!r} does not exist", field=field_name)
    return path.read_bytes()


def checked_options(
    depth_mode: str, mode: str, d_shift: float | str, sample_scale: float, fov_deg: float | str | None
) -> tuple[DepthMode, RectifyMode, float | Literal["auto"], float, float | None]:
    """Option ranges: depth_mode and mode by name, d_shift 'auto' or in [0, 100], sample_scale in (0, 4],
    fov_deg 'auto' (None) or in (5, 170)."""
    if depth_mode not in ("relative", "metric", "disparity"):
        raise InputError(f"{depth_mode!r} is not one of relative, metric, disparity", field="depth_mode")
    if mode not in ("auto", "depth", "quad", "none"):
        raise InputError(f"{mode!r} is not one of auto, depth, quad, none", field="rectify")
    shift: float | Literal["auto"]
    if isinstance(d_shift, str) and d_shift.strip().lower() == "auto":
        shift = "auto"
    else:
        try:
            shift = float(d_shift)
        except (TypeError, ValueError):
            raise InputError(f"{d_shift!r} is neither 'auto' nor a number", field="d_shift") from None
        if not (math.isfinite(shift) and 0.0 <= shift <= MAX_D_SHIFT):
            raise InputError(
                f"{d_shift} is out of range; use 'auto' or a number in [0, {MAX_D_SHIFT:g}]", field="d_shift"
            )
    try:
        scale = float(sample_scale)
    except (TypeError, ValueError):
        raise InputError(f"{sample_scale!r} is not a number", field="sample_scale") from None
    if not (math.isfinite(scale) and 0.0 < scale <= MAX_SAMPLE_SCALE):
        raise InputError(
            f"{sample_scale} is out of range; use a number in (0, {MAX_SAMPLE_SCALE:g}]", field="sample_scale"
        )
    fov: float | None = None
    if isinstance(fov_deg, str) and fov_deg.strip().lower() == "auto":
        fov_deg = None  # the contract's "auto": the EXIF focal length, else the default
    if fov_deg is not None:
        try:
            fov = float(fov_deg)
        except (TypeError, ValueError):
            raise InputError(f"{fov_deg!r} is neither 'auto' nor a number", field="fov") from None
        check_options({"fov": fov})  # the contract's range, in its words
    return depth_mode, mode, shift, scale, fov  # type: ignore[return-value]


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
    d_shift: float | str = "auto",
    sample_scale: float = 1.0,
    fov_deg: float | str | None = None,
    max_pixels: int = MAX_PIXELS,
) -> RectifyRequest:
    """Read and validate the inputs (files or bytes) into a RectifyRequest; any problem is an InputError with its
    field ("image", "mask", "quad", "box", "region", "depth", "depth_mode", "rectify", "d_shift", "sample_scale",
    "fov").

    At most one of mask, quad and box; none means the whole image, or a cut-out's opaque part (`camera.cut_out`: a
    photo whose alpha is not the same everywhere), with a note; a region given is used as given. `depth_filename`
    names the format of depth given as bytes. A box is refined into a mask by GrabCut (its notes say when the
    rectangle was kept)."""
    depth_mode, mode, d_shift, sample_scale, fov = checked_options(depth_mode, mode, d_shift, sample_scale, fov_deg)
    given = [name for name, v in (("mask", mask), ("quad", quad), ("box", box)) if v is not None and v != ""]
    if len(given) > 1:
        raise InputError(f"give one region, not {' and '.join(given)}", field="region")
    photo = load_photo(_read_bytes(image, "image"), field="image", max_pixels=max_pixels)
    h, w = photo.rgb.shape[:2]
    notes: list[str] = []
    quad_arr: np.ndarray | None = None
    if mask is not None:
        region = mask_from_file(mask, w, h)
    elif quad is not None and quad != "":
        quad_arr = checked_quad(quad, w, h)
        region = mask_from_quad(quad_arr, w, h)
    elif box is not None and box != "":
        region = mask_from_box(photo.rgb, checked_box(box, w, h), notes)
    elif photo.opaque is not None:  # a cut-out and no region: what it left opaque
        region = photo.opaque
        notes.append(CUT_OUT_NOTE)
    else:
        region = np.ones((h, w), bool)
    if mode == "quad" and quad_arr is None:
        raise InputError("`rectify` quad needs `quad` X1,Y1,...,X4,Y4", field="rectify")
    depth_map: np.ndarray | None = None
    if depth is not None:
        depth_map = read_depth(depth, depth_filename)
        dh, dw = depth_map.shape
        if (dw, dh) != (w, h):
            raise InputError(f"is {dw}x{dh} but the image is {w}x{h}; give depth at the image's size", field="depth")
        check_depth(depth_map, depth_mode, region)
    return RectifyRequest(
        image=photo.rgb,
        mask=region,
        quad=quad_arr,
        depth=depth_map,
        depth_mode=depth_mode,
        mode=mode,
        d_shift=d_shift,
        sample_scale=sample_scale,
        fov_deg=fov,
        focal_35mm=photo.focal_35mm,
        notes=notes,
    )
