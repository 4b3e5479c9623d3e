"""Pinhole intrinsics (from a field of view or an EXIF 35 mm-equivalent focal length) and photo loading.

Pixel convention: pixel (u, v) is the integer column/row index and its centre lies at (u, v); the principal point of a
W x H image is ((W - 1) / 2, (H - 1) / 2). The camera looks along +Z, +X is right, +Y is down (OpenCV).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from mate_engine.errors import InputError
from mate_engine.options import FOV_FALLBACK_DEG  # the field of view when neither the user nor EXIF says

FULL_FRAME_DIAGONAL_MM = 43.2666  # 36 x 24 mm; "35 mm equivalent" focal lengths refer to this diagonal
MAX_PIXELS = 40_000_000  # refuse larger photos before decoding them (decompression bombs)

EXIF_IFD = 0x8769  # the Exif sub-IFD, where FocalLengthIn35mmFilm lives
TAG_FOCAL_35MM = 0xA405  # FocalLengthIn35mmFilm


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera for a W x H image (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 camera matrix (pixels from camera rays)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view in degrees."""
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx)))

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float = FOV_FALLBACK_DEG) -> Intrinsics:
        """Square pixels, centred principal point, the given horizontal field of view."""
        f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @classmethod
    def from_focal_35mm(cls, width: int, height: int, focal_35mm: float) -> Intrinsics:
        """From a 35 mm-equivalent focal length: the image diagonal plays the full-frame diagonal's part."""
        f = focal_35mm / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @classmethod
    def resolve(
        cls, width: int, height: int, fov_deg: float | None = None, focal_35mm: float | None = None
    ) -> Intrinsics:
        """The user's field of view if given, else the EXIF focal length if known, else the default field of view."""
        return cls.resolve_with_source(width, height, fov_deg, focal_35mm)[0]

    @classmethod
    def resolve_with_source(
        cls, width: int, height: int, fov_deg: float | None = None, focal_35mm: float | None = None
    ) -> tuple[Intrinsics, str]:
        """`resolve`, and where its field of view came from: "given", "exif" or "default" (for material.json)."""
        if fov_deg is not None:
            return cls.from_fov(width, height, fov_deg), "given"
        if focal_35mm is not None and focal_35mm > 0:
            return cls.from_focal_35mm(width, height, focal_35mm), "exif"
        return cls.from_fov(width, height, FOV_FALLBACK_DEG), "default"


@dataclass
class Photo:
    """A decoded photo, upright."""

    rgb: np.ndarray  # HxWx3 uint8, EXIF orientation applied
    focal_35mm: float | None  # EXIF FocalLengthIn35mmFilm, when present and positive
    opaque: np.ndarray | None = None  # HxW bool, alpha nonzero, for a cut-out (`cut_out`); else None


def opaque_part(alpha: np.ndarray) -> np.ndarray | None:
    """HxW bool: the pixels of nonzero `alpha` (HxW), when it is not the same everywhere, as a cut-out's is (`mate
    rectify`'s output: alpha = its region); None when it is (an opaque image). A photo's alpha and a mask file's
    alpha are read by this one rule (`cut_out`, `region.mask_from_file`)."""
    return alpha > 0 if bool((alpha < alpha.max()).any()) else None


def cut_out(img: Image.Image) -> np.ndarray | None:
    """`opaque_part` of `img`'s alpha channel (or its transparent palette entry); None without one."""
    if img.mode not in ("RGBA", "LA", "PA", "RGBa", "La") and not (img.mode == "P" and "transparency" in img.info):
        return None
    return opaque_part(np.asarray(img.convert("RGBA"), dtype=np.uint8)[..., 3])


def _exif_focal_35mm(img: Image.Image) -> float | None:
    exif = img.getexif()
    value = exif.get_ifd(EXIF_IFD).get(TAG_FOCAL_35MM, exif.get(TAG_FOCAL_35MM))
    try:
        focal = float(value) if value is not None else None
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return focal if focal is not None and math.isfinite(focal) and focal > 0 else None


def _to_rgb_uint8(img: Image.Image) -> np.ndarray:
    """Any Pillow mode -> HxWx3 uint8 (16-bit and float gray are scaled, not clipped)."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=np.float64)
        peak = 65535.0 if img.mode.startswith("I;16") or arr.max() > 255 else 255.0
        gray = np.clip(np.round(arr / peak * 255.0), 0, 255).astype(np.uint8)
        return np.repeat(gray[..., None], 3, axis=2)
    if img.mode == "F":
        gray = np.clip(np.round(np.asarray(img, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
        return np.repeat(gray[..., None], 3, axis=2)
    return np.asarray(img.convert("RGB"), dtype=np.uint8).copy()


def load_photo(data: bytes, field: str = "image", max_pixels: int = MAX_PIXELS) -> Photo:
    """Decode photo bytes (any format Pillow reads), refuse over `max_pixels`, apply the EXIF orientation."""
    try:
        img = Image.open(io.BytesIO(data))
    except (UnidentifiedImageError, OSError, ValueError):
        raise InputError("not a readable image file (use PNG, JPEG, TIFF, WebP or BMP)", field=field) from None
    w, h = img.size
    if w * h > max_pixels:
        raise InputError(
            f"{w}x{h} = {w * h / 1e6:.1f} MP is over the {max_pixels / 1e6:.0f} MP limit; downscale it", field=field
        )
    if w < 8 or h < 8:
        raise InputError(f"{w}x{h} is too small; it must be at least 8x8 pixels", field=field)
    try:
        focal = _exif_focal_35mm(img)
        upright = ImageOps.exif_transpose(img)
        shown = upright if upright is not None else img
        rgb = _to_rgb_uint8(shown)
        opaque = cut_out(shown)
    except (OSError, ValueError, SyntaxError):
        raise InputError("could not decode it (truncated or corrupt file)", field=field) from None
    return Photo(rgb=rgb, focal_35mm=focal, opaque=opaque)
