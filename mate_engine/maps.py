"""Material maps, their conventions, and the files they travel in (docs/DESIGN.md section 4, a contract).

In memory every map is float32 NumPy, H x W (x C), with one convention each:

- albedo     HxWx3 in [0, 1], sRGB-encoded (display values, as a photo stores them)
- normal     HxWx3 unit tangent-space vectors in [-1, 1], OpenGL convention (+Y up); DirectX only on disk, on request
- roughness  HxW in [0, 1], linear
- height     HxW in [0, 1], 0 = lowest (relative height, no physical scale)
- metalness  HxW in [0, 1] or None

On disk: 8-bit sRGB albedo, 8-bit (or, on request, 16-bit) `n * 0.5 + 0.5` normal, 8-bit linear roughness,
16-bit height, 8-bit ambient occlusion computed from the height (`ambient_occlusion`), and glTF's packed ORM texture
(R occlusion, G roughness, B metalness). Every file is written to a temporary name beside its target and renamed, so
a reader never sees half a file.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import struct
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from mate_engine.errors import InputError
from mate_engine.options import DEFAULTS, NORMAL_BITS, check_options

NormalConvention = Literal["opengl", "directx"]
MAP_NAMES = ("albedo", "normal", "roughness", "height")
MATERIAL_FORMAT = "mate-material/1"

# How the zip stores and a viewer shows the maps, recorded in material.json and the glTF; the contract's defaults.
DEFAULT_NORMAL_BITS: int = DEFAULTS["normal_bits"]
DEFAULT_NORMAL_STRENGTH: float = DEFAULTS["normal_strength"]
DEFAULT_HEIGHT_SCALE: float = DEFAULTS["height_scale"]  # relief of height 0 -> 1, in material widths


@dataclass
class MaterialMaps:
    """The four (or five) maps of one material, all of one size H x W, in the conventions of the module docstring."""

    albedo: np.ndarray  # HxWx3 float32, sRGB-encoded [0, 1]
    normal: np.ndarray  # HxWx3 float32, unit vectors, OpenGL (+Y up)
    roughness: np.ndarray  # HxW float32, linear [0, 1]
    height: np.ndarray  # HxW float32, [0, 1]
    metalness: np.ndarray | None = None  # HxW float32 [0, 1], or None for dielectrics

    def __post_init__(self) -> None:
        h, w = self.albedo.shape[:2]
        expected = {
            "albedo": (h, w, 3),
            "normal": (h, w, 3),
            "roughness": (h, w),
            "height": (h, w),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
            setattr(self, name, np.asarray(arr, dtype=np.float32))
        if self.metalness is not None:
            if self.metalness.shape != (h, w):
                raise ValueError(f"metalness has shape {self.metalness.shape}, expected {(h, w)}")
            self.metalness = np.asarray(self.metalness, dtype=np.float32)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, as material.json records it."""
        h, w = self.albedo.shape[:2]
        return (w, h)

    @classmethod
    def flat(cls, height: int, width: int, albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)) -> MaterialMaps:
        """A featureless material: constant albedo, normal straight up, roughness 0.5, flat height."""
        normal = np.zeros((height, width, 3), np.float32)
        normal[..., 2] = 1.0
        return cls(
            albedo=np.broadcast_to(np.asarray(albedo, np.float32), (height, width, 3)).copy(),
            normal=normal,
            roughness=np.full((height, width), 0.5, np.float32),
            height=np.zeros((height, width), np.float32),
        )


# ---------------------------------------------------------------------------------------------------------------
# Conventions


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 decoding, elementwise on [0, 1]."""
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 encoding, elementwise on [0, 1]."""
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055).astype(np.float32)


def fill_outside(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """HxW or HxWxC `x` with every pixel outside the HxW bool mask set to the mean inside it (a flat fill that adds
    no texture of its own); a copy. The mask must not be empty."""
    out = np.array(x, copy=True)
    out[~mask] = x[mask].mean(axis=0)
    return out


SEAM_REACH = 1.0 / 32.0  # of the edge: how far in from each end a tileable output's wrap correction reaches
SEAM_MIN_PX = 16.0  # and at least this many pixels, so that the correction is a gentle slope, never a line
SEAM_SPAN_SHARE = 0.5  # of the lines a region reaches at either end, the share it must reach at both to be seamed


def _smooth_part(x: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """HxWxC: the smooth part of Moisan's decomposition of HxWxC `x` along `axes`, by one FFT: the periodic
    Poisson solution whose Laplacian is each end's jump to the opposite end, with zero mean."""
    h, w = x.shape[:2]
    jumps = np.zeros_like(x)
    if 0 in axes:
        step = x[-1] - x[0]
        jumps[0] += step
        jumps[-1] -= step
    if 1 in axes:
        step = x[:, -1] - x[:, 0]
        jumps[:, 0] += step
        jumps[:, -1] -= step
    # real input: the half spectrum along the columns (rfft2) is all there is to solve
    laplacian = (2.0 * np.cos(2.0 * np.pi * np.arange(h) / h)[:, None]
                 + 2.0 * np.cos(2.0 * np.pi * np.arange(w // 2 + 1) / w)[None, :] - 4.0)  # fmt: skip
    laplacian[0, 0] = 1.0
    spectrum = np.fft.rfft2(jumps, axes=(0, 1)) / laplacian[..., None]
    spectrum[0, 0] = 0.0  # zero mean: the image's level is kept
    return np.asarray(np.fft.irfft2(spectrum, s=(h, w), axes=(0, 1)))


def _near_the_ends(shape: tuple[int, ...], axes: tuple[int, ...], reach: float, min_reach_px: float) -> np.ndarray:
    """HxW weight: 1 at the ends of `axes`, falling (smoothstep) to 0 at `reach` of the length from each end (at
    least `min_reach_px`, at most half the length)."""
    kept = np.ones(shape[:2])  # 1 where the image is left as it is
    for axis in axes:
        n = shape[axis]
        index = np.arange(n)
        span = min(max(reach * n, min_reach_px), n / 2.0)
        t = np.clip(np.minimum(index, n - 1 - index) / max(span, 1e-9), 0.0, 1.0)
        rise = t * t * (3.0 - 2.0 * t)
        kept = kept * (rise[:, None] if axis == 0 else rise[None, :])
    return 1.0 - kept


def make_seamless(
    image: np.ndarray,
    axes: tuple[int, ...] = (0, 1),
    value_range: tuple[float, float] | None = (0.0, 1.0),
    reach: float | None = SEAM_REACH,
    min_reach_px: float = SEAM_MIN_PX,
) -> np.ndarray:
    """HxW(xC) -> the same shape, wrapping around without a seam along `axes`, with the image's layout in place.

    Periodic plus smooth (Moisan, "Periodic plus smooth image decomposition", 2011): the image is the sum of a
    periodic image, which continues across its wrap as it does anywhere inside, and a smooth one whose discrete
    Laplacian is zero but at the ends of `axes`, where it is the jump across the wrap. The smooth part is
    subtracted near the ends only: faded out (smoothstep) to nothing at `reach` of the length from each end (at
    least `min_reach_px`, at most half), so the ends are the periodic part's and the rest is the image itself.
    `reach` None: subtracted everywhere (the periodic part). Unlike an offset-and-blend, nothing of another part
    of the image is mixed in: the correction is a smooth change of level. Clipped to `value_range` (None: not
    clipped); float32."""
    x = np.asarray(image, np.float64)
    flat = x.ndim == 2
    if flat:
        x = x[..., None]
    smooth = _smooth_part(x, axes)
    if reach is not None:
        smooth = smooth * _near_the_ends(x.shape[:2], axes, reach, min_reach_px)[..., None]
    out = x - smooth
    if flat:
        out = out[..., 0]
    if value_range is not None:
        out = np.clip(out, *value_range)
    return out.astype(np.float32)


def normalize_normals(n: np.ndarray) -> np.ndarray:
    """Unit-length normals (HxWx3); a zero vector becomes straight up."""
    n = np.asarray(n, np.float32)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    up = np.zeros_like(n)
    up[..., 2] = 1.0
    return np.where(length > 1e-8, n / np.maximum(length, 1e-8), up).astype(np.float32)


def convert_normal_convention(n: np.ndarray, src: NormalConvention, dst: NormalConvention) -> np.ndarray:
    """OpenGL (+Y up) and DirectX (+Y down) differ by the sign of the green channel (HxWx3)."""
    if src == dst:
        return n
    out = n.copy()
    out[..., 1] = -out[..., 1]
    return out


def encode_normal(n: np.ndarray, bits: int = 8) -> np.ndarray:
    """Unit vectors (HxWx3, [-1, 1]) -> 8- or 16-bit RGB `n * 0.5 + 0.5` (uint8 or uint16)."""
    if bits not in NORMAL_BITS:
        raise ValueError(f"normal bits must be 8 or 16, got {bits}")
    top, dtype = (255.0, np.uint8) if bits == 8 else (65535.0, np.uint16)
    return np.round((np.clip(n, -1, 1) * 0.5 + 0.5) * top).astype(dtype)


def decode_normal(rgb: np.ndarray) -> np.ndarray:
    """8- or 16-bit RGB (HxWx3) -> unit vectors; the inverse of `encode_normal`."""
    scale = 65535.0 if rgb.dtype == np.uint16 else 255.0
    return normalize_normals(rgb.astype(np.float32) / scale * 2.0 - 1.0)


def normal_from_height(height: np.ndarray, strength: float = 1.0, wrap: bool = True) -> np.ndarray:
    """Tangent-space normals (HxWx3, OpenGL) from a height field (HxW) by central differences.

    `strength` is the height range in units of the map's width over 100 pixels; `wrap` treats the map as tileable.
    """
    h = np.asarray(height, np.float32)
    dx: np.ndarray
    dy: np.ndarray
    if wrap:
        dx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * 0.5
        dy = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) * 0.5
    else:
        grad_y, grad_x = np.gradient(h)
        dy, dx = np.asarray(grad_y), np.asarray(grad_x)
    scale = strength * h.shape[1] / 100.0
    # Image rows grow downward but OpenGL +Y points up the image, hence +dy for the Y component.
    n = np.stack([-dx * scale, dy * scale, np.ones_like(h)], axis=-1)
    return normalize_normals(n)


AO_DIRECTIONS = 8
AO_RADIUS = 1.0 / 16.0  # the farthest occluder looked for, as a fraction of the map's larger side


def ambient_occlusion(
    height: np.ndarray, height_scale: float = DEFAULT_HEIGHT_SCALE, tileable: bool = True
) -> np.ndarray:
    """Ambient occlusion (HxW float32 in [0, 1], 1 = open sky) of a height field (HxW), horizon-based.

    HBAO on the height field (Bavoil, Sainz and Dimitrov 2008): along 8 directions, the highest horizon seen at radii
    1, 2, 4, ... px up to 1/16 of the map, each radius read from the height averaged over a box of about its size
    (so a far horizon is a neighbourhood's height, not one noisy pixel); occlusion is the mean sine of the horizon
    elevation, attenuated with distance. The height is stretched to [0, 1] as height.png stores it and stands
    `height_scale` times the map's width tall, the relief a viewer displaces. Flat ground and peaks get 1; pits and
    crevices less. `tileable` wraps the borders (the AO of a tileable height tiles too); otherwise edges extend.
    """
    h = np.asarray(height, np.float32)
    rows, cols = h.shape
    lo, hi = float(h.min()), float(h.max())
    if hi - lo < 1e-12 or height_scale <= 0.0:
        return np.ones((rows, cols), np.float32)
    relief = (h - lo) / (hi - lo) * np.float32(height_scale * cols)  # in pixels, so slopes are rise over run
    max_radius = max(1.0, AO_RADIUS * max(rows, cols))
    radii = [2.0**k for k in range(int(np.floor(np.log2(max_radius))) + 1)]
    boxes = [max(1, int(r) - 1) for r in radii]  # odd box widths a bit under each radius: 1, 1, 3, 7, 15, ...
    # Enough border that every sample and its box stay inside the padding.
    pad = int(np.ceil(max_radius + boxes[-1] / 2)) + 2
    padded = np.pad(relief, pad, mode="wrap" if tileable else "edge")
    blurred = [_box(padded, width) for width in boxes]
    falloff_radius = 2.0 * max_radius
    occlusion = np.zeros((rows, cols), np.float32)
    for k in range(AO_DIRECTIONS):
        angle = 2.0 * np.pi * k / AO_DIRECTIONS
        horizon = np.zeros((rows, cols), np.float32)  # the largest attenuated sine seen so far in this direction
        for r, smooth in zip(radii, blurred, strict=True):
            ahead = _shifted(smooth, pad, r * np.cos(angle), r * np.sin(angle), rows, cols)
            slope = np.maximum(ahead - relief, 0.0) / np.float32(r)
            sine = slope / np.sqrt(1.0 + slope * slope)
            np.maximum(horizon, sine * np.float32(1.0 - (r / falloff_radius) ** 2), out=horizon)
        occlusion += horizon
    return np.clip(1.0 - occlusion / AO_DIRECTIONS, 0.0, 1.0).astype(np.float32)


def _box(image: np.ndarray, width: int) -> np.ndarray:
    # A box filter costs the same at any width (a Gaussian of 100 px does not), and a mean is what a far horizon needs.
    if width <= 1:
        return image
    return np.asarray(cv2.blur(image, (width, width), borderType=cv2.BORDER_REPLICATE))


def _shifted(padded: np.ndarray, pad: int, dx: float, dy: float, rows: int, cols: int) -> np.ndarray:
    """The rows x cols window of `padded` (inner offset `pad`) read at (x + dx, y + dy), bilinearly."""
    x0, y0 = int(np.floor(dx + 1e-6)), int(np.floor(dy + 1e-6))
    fx, fy = np.float32(max(0.0, dx - x0)), np.float32(max(0.0, dy - y0))

    def window(ox: int, oy: int) -> np.ndarray:
        return padded[pad + oy : pad + oy + rows, pad + ox : pad + ox + cols]

    top = window(x0, y0) if fx < 1e-6 else (1 - fx) * window(x0, y0) + fx * window(x0 + 1, y0)
    if fy < 1e-6:
        return top
    bottom = window(x0, y0 + 1) if fx < 1e-6 else (1 - fx) * window(x0, y0 + 1) + fx * window(x0 + 1, y0 + 1)
    return (1 - fy) * top + fy * bottom


# ---------------------------------------------------------------------------------------------------------------
# Atomic files


@contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `target`; on success rename it over `target`, on failure remove it."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file user-only; give it the mode an ordinary open() would (0666 less the umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def png_bytes(image: np.ndarray) -> bytes:
    """Encode uint8 or uint16 HxW, HxWx3 (RGB) or HxWx4 (RGBA) as PNG, keeping 16 bits."""
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16, got {image.dtype}")
    bgr = image
    if image.ndim == 3 and image.shape[2] == 3:
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        bgr = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write a PNG atomically (see `png_bytes` for what it takes)."""
    data = png_bytes(image)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def decode_image(data: bytes, what: str = "image") -> np.ndarray:
    """Decode image bytes keeping bit depth: HxW, HxWx3 (RGB) or HxWx4 (RGBA), uint8 or uint16 (or float32 TIFF)."""
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"{what} is not a readable image (PNG, JPEG, TIFF, WebP or BMP)", field=what)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2RGBA)
    return arr


def read_image(path: str | os.PathLike[str], what: str = "image") -> np.ndarray:
    """Read an image file keeping bit depth (see `decode_image`); a missing or unreadable file is an InputError."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} file {str(p)!r} does not exist", field=what)
    return decode_image(p.read_bytes(), what)


def to_float01(image: np.ndarray) -> np.ndarray:
    """uint8 / uint16 / float image -> float32 in [0, 1] (same shape)."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    return np.clip(image.astype(np.float32), 0.0, 1.0)


def to_rgb01(image: np.ndarray) -> np.ndarray:
    """Any decoded image (gray, RGB, RGBA; 8/16-bit) -> HxWx3 float32 RGB in [0, 1]; alpha is dropped."""
    img = to_float01(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3].copy()


def to_scalar01(image: np.ndarray) -> np.ndarray:
    """A scalar map stored as gray, gray+alpha or RGB(A) -> HxW float32 [0, 1], from channel 0."""
    img = to_float01(image)
    return img if img.ndim == 2 else img[..., 0].copy()


# ---------------------------------------------------------------------------------------------------------------
# Encoding the maps


def quantize8(x: np.ndarray) -> np.ndarray:
    return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def height_to_uint16(height: np.ndarray) -> np.ndarray:
    """Stretch a height field to the full 16-bit range: 0 = lowest, 65535 = highest (flat -> all 0)."""
    lo, hi = float(height.min()), float(height.max())
    if hi - lo < 1e-12:
        return np.zeros(height.shape, np.uint16)
    return np.round((height - lo) / (hi - lo) * 65535.0).astype(np.uint16)


def encode_maps(
    maps: MaterialMaps, normal_convention: NormalConvention = "opengl", normal_bits: int = DEFAULT_NORMAL_BITS
) -> dict[str, np.ndarray]:
    """The on-disk arrays of the zip contract: {"albedo": HxWx3 u8, "normal": HxWx3 u8 (u16 with `normal_bits`
    16), "roughness": HxW u8, "height": HxW u16}, plus "metalness" (HxW u8) when the material has one."""
    out = {
        "albedo": quantize8(maps.albedo),
        "normal": encode_normal(convert_normal_convention(maps.normal, "opengl", normal_convention), normal_bits),
        "roughness": quantize8(maps.roughness),
        "height": height_to_uint16(maps.height),
    }
    if maps.metalness is not None:
        out["metalness"] = quantize8(maps.metalness)
    return out


def decode_maps(files: dict[str, np.ndarray], normal_convention: NormalConvention = "opengl") -> MaterialMaps:
    """Inverse of `encode_maps` (up to quantisation and the height stretch)."""
    metal = files.get("metalness")
    return MaterialMaps(
        albedo=to_rgb01(files["albedo"]),
        normal=convert_normal_convention(decode_normal(files["normal"][..., :3]), normal_convention, "opengl"),
        roughness=to_scalar01(files["roughness"]),
        height=to_scalar01(files["height"]),
        metalness=None if metal is None else to_scalar01(metal),
    )


def metallic_roughness_texture(maps: MaterialMaps) -> np.ndarray:
    """glTF's metallic-roughness texture (HxWx3 u8): G = roughness, B = metalness, R unused. R is 255 (no
    occlusion), so a tool that shares it as an ORM texture does not see the material as fully occluded."""
    return orm_texture(maps, np.ones(maps.roughness.shape, np.float32))


def orm_texture(maps: MaterialMaps, occlusion: np.ndarray) -> np.ndarray:
    """glTF's packed ORM texture (HxWx3 u8): R = occlusion (HxW, [0, 1]), G = roughness, B = metalness (0 without
    one), the channels occlusionTexture and metallicRoughnessTexture read from one image."""
    h, w = maps.roughness.shape
    if occlusion.shape != (h, w):
        raise ValueError(f"occlusion has shape {occlusion.shape}, expected {(h, w)}")
    out = np.zeros((h, w, 3), np.uint8)
    out[..., 0] = quantize8(occlusion)
    out[..., 1] = quantize8(maps.roughness)
    if maps.metalness is not None:
        out[..., 2] = quantize8(maps.metalness)
    return out


# ---------------------------------------------------------------------------------------------------------------
# glTF 2.0: a unit quad carrying the material


def gltf_document(
    normal_file: str,
    has_metalness: bool,
    normal_strength: float = DEFAULT_NORMAL_STRENGTH,
    height_scale: float = DEFAULT_HEIGHT_SCALE,
) -> dict[str, Any]:
    """A glTF 2.0 scene with one 1 x 1 quad in the XY plane facing +Z, textured by the maps of the zip.

    orm.png is both the occlusion (R) and the metallic-roughness (G, B) texture; `normal_strength` is the normal
    texture's scale. glTF has no displacement, so the height map and its scale (in quad widths, the quad being one
    unit wide) ride in the material's extras (three.js puts them in `material.userData`). The geometry lives in an
    embedded base64 buffer so the .gltf opens with no other file than the PNGs.
    """
    positions = [(-0.5, 0.5, 0.0), (0.5, 0.5, 0.0), (0.5, -0.5, 0.0), (-0.5, -0.5, 0.0)]
    normals = [(0.0, 0.0, 1.0)] * 4
    tangents = [(1.0, 0.0, 0.0, 1.0)] * 4  # bitangent = normal x tangent = +Y: image up is world up
    uvs = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]  # glTF UV origin is the image's top-left
    indices = [0, 3, 2, 0, 2, 1]  # counter-clockwise seen from +Z

    blob = b"".join(struct.pack("<3f", *p) for p in positions)
    blob += b"".join(struct.pack("<3f", *n) for n in normals)
    blob += b"".join(struct.pack("<4f", *t) for t in tangents)
    blob += b"".join(struct.pack("<2f", *uv) for uv in uvs)
    blob += struct.pack("<6H", *indices) + b"\0\0"  # pad to 4 bytes
    views = [(0, 48, 34962), (48, 48, 34962), (96, 64, 34962), (160, 32, 34962), (192, 12, 34963)]

    material: dict[str, Any] = {
        "name": "mate_material",
        "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0},
            "metallicRoughnessTexture": {"index": 1},
            "metallicFactor": 1.0 if has_metalness else 0.0,
            "roughnessFactor": 1.0,
        },
        "normalTexture": {"index": 2, "scale": float(normal_strength)},
        "occlusionTexture": {"index": 1, "strength": 1.0},
        "extras": {"height_texture": "height.png", "height_scale": float(height_scale)},
    }
    return {
        "asset": {"version": "2.0", "generator": "MatE"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "material_quad"}],
        "meshes": [
            {
                "name": "material_quad",
                "primitives": [
                    {
                        "attributes": {"POSITION": 0, "NORMAL": 1, "TANGENT": 2, "TEXCOORD_0": 3},
                        "indices": 4,
                        "material": 0,
                    }
                ],
            }
        ],
        "materials": [material],
        "textures": [{"source": 0, "sampler": 0}, {"source": 1, "sampler": 0}, {"source": 2, "sampler": 0}],
        "images": [{"uri": "albedo.png"}, {"uri": "orm.png"}, {"uri": normal_file}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}],
        "buffers": [
            {"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": off, "byteLength": n, "target": target} for off, n, target in views
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-0.5, -0.5, 0.0],
             "max": [0.5, 0.5, 0.0]},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC4"},
            {"bufferView": 3, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 4, "componentType": 5123, "count": 6, "type": "SCALAR"},
        ],
    }  # fmt: skip


# ---------------------------------------------------------------------------------------------------------------
# The result zip


@dataclass
class MaterialInfo:
    """What material.json records beside the maps (docs/DESIGN.md section 4)."""

    seed: int | None = None
    steps: int | None = None
    tileable: bool = True
    normal_convention: NormalConvention = "opengl"
    model: dict[str, str] = field(default_factory=lambda: {"name": "none", "version": "0", "sha256": ""})
    timings_ms: dict[str, float] = field(default_factory=dict)
    image_sha256: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    normal_bits: int = DEFAULT_NORMAL_BITS  # 8 or 16: normal.png's bit depth
    normal_strength: float = DEFAULT_NORMAL_STRENGTH  # how strongly a viewer applies the normal map
    height_scale: float = DEFAULT_HEIGHT_SCALE  # relief of height 0 -> 1, in material widths (also shapes the AO)


def check_export_options(normal_bits: int, normal_strength: float, height_scale: float) -> None:
    """The export options in the contract's ranges (mate_engine.options), else an InputError naming the field."""
    check_options({"normal_bits": normal_bits, "normal_strength": normal_strength, "height_scale": height_scale})


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def material_zip_bytes(maps: MaterialMaps, rectified_rgba: np.ndarray, info: MaterialInfo) -> bytes:
    """The whole result zip in memory: the four maps, ao.png (from the height), rectified.png (RGBA), material.json,
    material.gltf, orm.png (what the glTF uses) and metallic_roughness.png (plus metalness.png when the material has
    one, and normal_opengl.png for glTF when the DirectX convention was asked, since glTF expects OpenGL normals)."""
    if rectified_rgba.ndim != 3 or rectified_rgba.shape[2] != 4 or rectified_rgba.dtype != np.uint8:
        raise ValueError(f"rectified must be HxWx4 uint8, got {rectified_rgba.shape} {rectified_rgba.dtype}")
    check_export_options(info.normal_bits, info.normal_strength, info.height_scale)
    encoded = encode_maps(maps, info.normal_convention, info.normal_bits)
    files: dict[str, bytes] = {f"{name}.png": png_bytes(arr) for name, arr in encoded.items()}
    occlusion = ambient_occlusion(maps.height, info.height_scale, info.tileable)
    files["ao.png"] = png_bytes(quantize8(occlusion))
    files["orm.png"] = png_bytes(orm_texture(maps, occlusion))
    files["rectified.png"] = png_bytes(rectified_rgba)
    files["metallic_roughness.png"] = png_bytes(metallic_roughness_texture(maps))
    gltf_normal = "normal.png"
    if info.normal_convention != "opengl":
        gltf_normal = "normal_opengl.png"
        files[gltf_normal] = png_bytes(encode_normal(maps.normal, info.normal_bits))
    gltf = gltf_document(gltf_normal, maps.metalness is not None, info.normal_strength, info.height_scale)
    files["material.gltf"] = json.dumps(gltf, indent=1).encode()

    map_files = {name: f"{name}.png" for name in encoded}
    map_files["ao"] = "ao.png"
    map_files["orm"] = "orm.png"
    map_files["rectified"] = "rectified.png"
    map_files["metallic_roughness"] = "metallic_roughness.png"
    meta: dict[str, Any] = {
        "format": MATERIAL_FORMAT,
        "size": list(maps.size),
        "maps": map_files,
        "normal_convention": info.normal_convention,
        "tileable": info.tileable,
        "seed": info.seed,
        "steps": info.steps,
        "model": dict(info.model),
        "timings_ms": {k: round(float(v), 2) for k, v in info.timings_ms.items()},
        "source": {"image_sha256": info.image_sha256},
        "gltf": "material.gltf",
        "normal_bits": info.normal_bits,
        "normal_strength": float(info.normal_strength),
        "height_scale": float(info.height_scale),
    }
    meta.update(info.extra)
    files["material.json"] = json.dumps(meta, indent=2).encode()

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files):
            # PNGs are already deflated; storing them saves time for nothing lost.
            kind = zipfile.ZIP_STORED if name.endswith(".png") else zipfile.ZIP_DEFLATED
            zf.writestr(name, files[name], compress_type=kind)
    return buf.getvalue()


def write_material_zip(
    path: str | os.PathLike[str], maps: MaterialMaps, rectified_rgba: np.ndarray, info: MaterialInfo
) -> None:
    """Write the result zip atomically: a temporary file beside `path`, renamed when complete."""
    data = material_zip_bytes(maps, rectified_rgba, info)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def read_material_zip(path: str | os.PathLike[str]) -> tuple[MaterialMaps, dict[str, Any]]:
    """Read a result zip back: the maps (OpenGL in memory, whatever the file's convention) and material.json."""
    with zipfile.ZipFile(path) as zf:
        meta = json.loads(zf.read("material.json"))
        files = {}
        for name in (*MAP_NAMES, "metalness"):
            if f"{name}.png" in zf.namelist():
                files[name] = decode_image(zf.read(f"{name}.png"), name)
    return decode_maps(files, meta.get("normal_convention", "opengl")), meta


def spans(region: np.ndarray, axis: int) -> bool:
    """Whether the HxW bool `region` runs from end to end along `axis`: of the lines across that axis that it
    reaches at either end, at least SEAM_SPAN_SHARE reach both. A letterboxed region that touches the top in a few
    columns and the bottom in others does not: each of its ends meets the flat fill across the wrap."""
    first, last = region.take(0, axis=axis), region.take(-1, axis=axis)
    either = int((first | last).sum())
    return either > 0 and int((first & last).sum()) >= SEAM_SPAN_SHARE * either


def seamless_maps(maps: MaterialMaps, region: np.ndarray) -> MaterialMaps:
    """Tileable HxW maps whose opposite edges continue each other along every axis the HxW bool `region` spans
    (`spans`): each map's jump across the wrap smoothed away near the ends (`make_seamless`: periodic plus smooth,
    the correction within SEAM_REACH, at least SEAM_MIN_PX, of each end).
    Both engines read every map from the photo (the predictor's albedo is the photo plus a correction), whose
    opposite edges do not meet, so without this the photo's seam is in every map (docs/EXTRACT.md, "How it works").
    Along an axis the region does not span, its ends meet the flat fill across the wrap, as its outline meets the
    fill inside the tile: there is no jump of one material to smooth, and smoothing the jump to whatever lies
    outside the region would bend its ends' level (by 0.4 of the albedo's range on one held-out photo). The rest of
    the maps is untouched, and near the ends the photo's layout stays in place: only a smooth change of level is
    added."""
    axes = tuple(a for a in (0, 1) if spans(region, a))
    if not axes:
        return maps

    def seamless(x: np.ndarray) -> np.ndarray:
        return make_seamless(x, axes)

    return MaterialMaps(
        albedo=seamless(maps.albedo),
        normal=normalize_normals(make_seamless(maps.normal, axes, value_range=None)),
        roughness=seamless(maps.roughness),
        height=seamless(maps.height),
        metalness=None if maps.metalness is None else seamless(maps.metalness),
    )


def region_mean_fill(maps: MaterialMaps, region: np.ndarray) -> MaterialMaps:
    """The HxW maps with every pixel outside the HxW bool `region` (the letterbox's band around it) set to the
    region's mean albedo, roughness, height (and metalness) and a flat normal. What a model or a filter makes there
    is no material's (a grey, or the photo's fill divided by extrapolated light), a border the tile repeats; the
    region's mean is the flat fill the tile note promises (docs/EXTRACT.md, "How it works"). A region that fills
    the frame leaves the maps as they are."""
    if region.all() or not region.any():
        return maps
    normal = maps.normal.copy()
    normal[~region] = (0.0, 0.0, 1.0)
    return MaterialMaps(
        albedo=fill_outside(maps.albedo, region),
        normal=normal,
        roughness=fill_outside(maps.roughness, region),
        height=fill_outside(maps.height, region),
        metalness=None if maps.metalness is None else fill_outside(maps.metalness, region),
    )
