"""Material maps, their conventions, and the files they travel in (DESIGN section 4, a contract).

In memory every map is float32 NumPy, H x W (x C), with one convention each:

- albedo     HxWx3 in [0, 1], sRGB-encoded (display values, as a photo stores them)
- normal     HxWx3 unit tangent-space vectors in [-1, 1], OpenGL convention (+Y up); DirectX only on disk, on request
- roughness  HxW in [0, 1], linear
- height     HxW in [0, 1], 0 = lowest (relative height, no physical scale)
- metalness  HxW in [0, 1] or None

On disk: 8-bit sRGB albedo, 8-bit `n * 0.5 + 0.5` normal, 8-bit linear roughness, 16-bit height. Every file is
written to a temporary name beside its target and renamed, so a reader never sees half a file.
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

NormalConvention = Literal["opengl", "directx"]
MAP_NAMES = ("albedo", "normal", "roughness", "height")
MATERIAL_FORMAT = "mate-material/1"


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


def encode_normal(n: np.ndarray) -> np.ndarray:
    """Unit vectors (HxWx3, [-1, 1]) -> 8-bit RGB `n * 0.5 + 0.5`."""
    return np.round((np.clip(n, -1, 1) * 0.5 + 0.5) * 255).astype(np.uint8)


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


def encode_maps(maps: MaterialMaps, normal_convention: NormalConvention = "opengl") -> dict[str, np.ndarray]:
    """The on-disk arrays of the zip contract: {"albedo": HxWx3 u8, "normal": HxWx3 u8, "roughness": HxW u8,
    "height": HxW u16}, plus "metalness" (HxW u8) when the material has one."""
    out = {
        "albedo": quantize8(maps.albedo),
        "normal": encode_normal(convert_normal_convention(maps.normal, "opengl", normal_convention)),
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
    """glTF's packed texture (HxWx3 u8): G = roughness, B = metalness, R unused (0)."""
    h, w = maps.roughness.shape
    out = np.zeros((h, w, 3), np.uint8)
    out[..., 1] = quantize8(maps.roughness)
    if maps.metalness is not None:
        out[..., 2] = quantize8(maps.metalness)
    return out


# ---------------------------------------------------------------------------------------------------------------
# glTF 2.0: a unit quad carrying the material


def gltf_document(normal_file: str, has_metalness: bool) -> dict[str, Any]:
    """A glTF 2.0 scene with one 1 x 1 quad in the XY plane facing +Z, textured by the maps of the zip.

    The geometry lives in an embedded base64 buffer so the .gltf opens with no other file than the PNGs.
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
        "normalTexture": {"index": 2},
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
        "images": [{"uri": "albedo.png"}, {"uri": "metallic_roughness.png"}, {"uri": normal_file}],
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
    """What material.json records beside the maps (DESIGN section 4)."""

    seed: int | None = None
    steps: int | None = None
    tileable: bool = True
    normal_convention: NormalConvention = "opengl"
    model: dict[str, str] = field(default_factory=lambda: {"name": "none", "version": "0", "sha256": ""})
    timings_ms: dict[str, float] = field(default_factory=dict)
    image_sha256: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def material_zip_bytes(maps: MaterialMaps, rectified_rgba: np.ndarray, info: MaterialInfo) -> bytes:
    """The whole result zip in memory: the four maps, rectified.png (RGBA), material.json, material.gltf and
    metallic_roughness.png (plus metalness.png when the material has one, and normal_opengl.png for glTF when the
    DirectX convention was asked, since glTF expects OpenGL normals)."""
    if rectified_rgba.ndim != 3 or rectified_rgba.shape[2] != 4 or rectified_rgba.dtype != np.uint8:
        raise ValueError(f"rectified must be HxWx4 uint8, got {rectified_rgba.shape} {rectified_rgba.dtype}")
    encoded = encode_maps(maps, info.normal_convention)
    files: dict[str, bytes] = {f"{name}.png": png_bytes(arr) for name, arr in encoded.items()}
    files["rectified.png"] = png_bytes(rectified_rgba)
    files["metallic_roughness.png"] = png_bytes(metallic_roughness_texture(maps))
    gltf_normal = "normal.png"
    if info.normal_convention != "opengl":
        gltf_normal = "normal_opengl.png"
        files[gltf_normal] = png_bytes(encode_normal(maps.normal))
    files["material.gltf"] = json.dumps(gltf_document(gltf_normal, maps.metalness is not None), indent=1).encode()

    map_files = {name: f"{name}.png" for name in encoded}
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
