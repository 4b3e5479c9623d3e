"""The material region: a mask file, a quad (four corners of a planar rectangle) or a box refined by GrabCut.

Every function takes the image's size and returns an HxW bool mask (or the checked quad); bad input is an
InputError naming its field.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from mate_engine.errors import InputError
from mate_engine.geometry.camera import opaque_part
from mate_engine.maps import decode_image
from mate_engine.options import MIN_BOX_SIDE, MIN_QUAD_AREA, QUAD_MARGIN  # the contract's, shared with the gateway

GRABCUT_MAX_EDGE = 512  # GrabCut runs on a copy downscaled to this edge (it is slow and needs no more)
GRABCUT_MIN_FRACTION = 0.05  # below this share of the box, GrabCut has collapsed: keep the rectangle


def parse_number_list(value: str | Sequence[float], count: int, field: str) -> list[float]:
    """'1,2,3,4' or a sequence -> exactly `count` finite floats, else an InputError naming `field`."""
    if isinstance(value, str):
        parts = [p.strip() for p in value.replace(";", ",").split(",") if p.strip() != ""]
        try:
            numbers = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"expected {count} comma-separated numbers, got {value!r}", field=field) from None
    else:
        try:
            numbers = [float(v) for v in value]
        except (TypeError, ValueError):
            raise InputError(f"expected {count} numbers, got {value!r}", field=field) from None
    if len(numbers) != count:
        raise InputError(f"expected {count} comma-separated numbers, got {len(numbers)}", field=field)
    if not all(np.isfinite(numbers)):
        raise InputError("values must be finite numbers", field=field)
    return numbers


def mask_from_file(source: str | os.PathLike[str] | bytes, width: int, height: int) -> np.ndarray:
    """A mask image (nonzero = material; RGBA: alpha when it is used) -> HxW bool of the image's size."""
    if isinstance(source, bytes):
        data = source
    else:
        path = Path(source)
        if not path.is_file():
            raise InputError(f"file {str(path)!r} does not exist", field="mask")
        data = path.read_bytes()
    arr = decode_image(data, what="mask")
    h, w = arr.shape[:2]
    if (w, h) != (width, height):
        raise InputError(
            f"is {w}x{h} but the image is {width}x{height}; draw the mask at the image's size", field="mask"
        )
    mask: np.ndarray
    if arr.ndim == 2:
        mask = arr > 0
    elif arr.shape[2] == 4 and (opaque := opaque_part(arr[..., 3])) is not None:
        mask = opaque  # a cut-out: transparency marks what is not material
    else:
        mask = np.asarray((arr[..., :3] > 0).any(axis=2))
    if not mask.any():
        raise InputError("is empty (no nonzero pixel); paint the material region white", field="mask")
    return mask


def checked_quad(value: str | Sequence[float], width: int, height: int) -> np.ndarray:
    """8 numbers (TL, TR, BR, BL corners in pixels) -> 4x2 float64, convex, clockwise on screen, inside-ish."""
    quad = np.array(parse_number_list(value, 8, "quad"), dtype=np.float64).reshape(4, 2)
    mx, my = QUAD_MARGIN * width, QUAD_MARGIN * height
    inside = (
        (quad[:, 0] >= -mx) & (quad[:, 0] <= width - 1 + mx) & (quad[:, 1] >= -my) & (quad[:, 1] <= height - 1 + my)
    )
    if not inside.all():
        raise InputError(f"corners must lie inside the {width}x{height} image", field="quad")
    edges = np.roll(quad, -1, axis=0) - quad  # 4x2: corner i -> i+1
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    area = 0.5 * float(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1]))
    if (turns < 0).any() and (turns > 0).any():
        raise InputError("is not convex (or its corners are out of order: TL, TR, BR, BL)", field="quad")
    if abs(area) < MIN_QUAD_AREA:
        raise InputError(f"is degenerate (area {abs(area):.1f} px^2); give four distinct corners", field="quad")
    if area < 0:
        raise InputError(
            "corners go counter-clockwise; give them as top-left, top-right, bottom-right, bottom-left", field="quad"
        )
    return quad


def mask_from_quad(quad: np.ndarray, width: int, height: int) -> np.ndarray:
    """4x2 corners -> HxW bool, the filled polygon (clipped to the image)."""
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [np.round(quad * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    if not mask.any():
        raise InputError("covers no pixel of the image", field="quad")
    return mask.astype(bool)


def checked_box(value: str | Sequence[float], width: int, height: int) -> tuple[int, int, int, int]:
    """4 numbers X0,Y0,X1,Y1 -> integer (x0, y0, x1, y1), x1/y1 exclusive, inside the image, positive area."""
    x0, y0, x1, y1 = parse_number_list(value, 4, "box")
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise InputError(
            f"must satisfy 0 <= X0 < X1 <= {width} and 0 <= Y0 < Y1 <= {height} (the image's size)", field="box"
        )
    box = (round(x0), round(y0), round(x1), round(y1))
    if box[2] - box[0] < MIN_BOX_SIDE or box[3] - box[1] < MIN_BOX_SIDE:
        raise InputError(f"is too small; each side must be at least {MIN_BOX_SIDE} pixels", field="box")
    return box


def mask_from_box(image: np.ndarray, box: tuple[int, int, int, int], notes: list[str] | None = None) -> np.ndarray:
    """Refine a rectangle into the material's mask with GrabCut (on a downscaled copy); the rectangle itself when
    GrabCut collapses or cannot run (a box covering the whole image leaves it no background).

    image: HxWx3 uint8 RGB -> HxW bool."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box
    rect_mask = np.zeros((h, w), bool)
    rect_mask[y0:y1, x0:x1] = True
    scale = min(1.0, GRABCUT_MAX_EDGE / max(h, w))
    small = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    sx0, sy0 = int(x0 * scale), int(y0 * scale)
    sw, sh = max(1, round((x1 - x0) * scale)), max(1, round((y1 - y0) * scale))
    touches_all = sx0 <= 0 and sy0 <= 0 and sx0 + sw >= small.shape[1] and sy0 + sh >= small.shape[0]
    if touches_all or sw < 3 or sh < 3:
        if notes is not None:
            notes.append("box: GrabCut needs background around the box; used the rectangle as the mask")
        return rect_mask
    gc = np.zeros(small.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), gc, (sx0, sy0, sw, sh), bgd, fgd, 3, cv2.GC_INIT_WITH_RECT)
    except cv2.error:
        gc[:] = 0
    fg_small = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = cv2.resize(fg_small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool) & rect_mask
    if fg.sum() < GRABCUT_MIN_FRACTION * rect_mask.sum():
        if notes is not None:
            notes.append("box: GrabCut found no distinct foreground; used the rectangle as the mask")
        return rect_mask
    return fg


# A tileable output of a region that fills its bounding box's centred square to this share (a quad or a box, once
# rectified) is that square (models/codec.py:output_square): letterboxing it would leave a flat band that repeats as
# a stripe when tiled. An irregular region keeps the letterbox, and a note says so (`flat_fill_note`): the largest
# square inside it would hold material only, but less of it, and every engine's held-out NCC fell with it
# (docs/EXTRACT.md, "How it works").
FILLED_SHARE = 0.97


def centred_square(mask: np.ndarray) -> tuple[int, int, int]:
    """(top, left, side) of the centred square of the HxW mask's bounding box (its shorter side a side); the mask
    must not be empty."""
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    side = min(y1 - y0, x1 - x0)
    return (y0 + y1 - side) // 2, (x0 + x1 - side) // 2, side


def flat_fill_note(share: float, tileable: bool) -> str | None:
    """For a tileable output whose frame the region fills to `share` (below FILLED_SHARE), what share of the tile is
    the region's and how to get a tile of material only; None when there is nothing to say."""
    if not tileable or share >= FILLED_SHARE:
        return None
    return (
        f"the region covers {share:.0%} of the tile; the rest is a flat fill of the region's mean that repeats when "
        "tiled (mark a box or four corners inside the surface for a tile of material only)"
    )
