"""Folders of real PBR maps (ambientCG, Poly Haven, MatSynth or plain names) read into `MaterialTextures`.

A folder holds one material; which file is which map is read from the file name's last map keyword, so a material
called "metal_plate" keeps its "metal" out of the way:

| map       | keywords (tokens of the file stem, split at _ - . and spaces)                 |
|-----------|-------------------------------------------------------------------------------|
| albedo    | color, basecolor, albedo, diff, diffuse, col                                  |
| normal    | normal, nor, nrm, normalgl; DirectX when followed by `dx` or spelt normaldx   |
| roughness | roughness, rough, rgh                                                         |
| height    | height, displacement, disp                                                    |
| metalness | metalness, metallic, metal                                                    |

e.g. ambientCG `Bricks066_1K-JPG_Color.jpg`, `_NormalGL`, `_NormalDX`, `_Roughness`, `_Displacement`, `_Metalness`;
Poly Haven `denim_fabric_diff_1k.jpg`, `_nor_gl_1k`, `_nor_dx_1k`, `_rough_1k`, `_disp_1k`, `_metal_1k`; MatSynth
`basecolor.png`, `normal.png`, `roughness.png`, `height.png`, `metallic.png`; plain `albedo.jpg` ... `metalness.png`.
8- or 16-bit PNG/JPEG/TIFF, or EXR; scalar maps stored as RGB(A) use channel 0 (red); DirectX normals get their
green flipped to OpenGL. Only the albedo is required: a missing normal comes from the height (or is flat), a missing
roughness is 0.5, a missing height is flat. A folder without an albedo, with an unreadable file or with maps of
different sizes is an InputError that names the path.
"""

from __future__ import annotations

import os
import re
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

import cv2
import numpy as np
import torch
from PIL import Image

from mate_engine.errors import InputError
from mate_engine.synth import noise
from mate_engine.synth.hdri import quiet_imread
from mate_engine.synth.materials import MaterialTextures
from mate_engine.synth.noise import length

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")
KEYWORDS: dict[str, str] = {
    "color": "albedo",
    "basecolor": "albedo",
    "albedo": "albedo",
    "diff": "albedo",
    "diffuse": "albedo",
    "col": "albedo",
    "normal": "normal",
    "nor": "normal",
    "nrm": "normal",
    "normalgl": "normal",
    "normaldx": "normal_dx",
    "roughness": "roughness",
    "rough": "roughness",
    "rgh": "roughness",
    "height": "height",
    "displacement": "height",
    "disp": "height",
    "metalness": "metalness",
    "metallic": "metalness",
    "metal": "metalness",
}


@dataclass
class MaterialFiles:
    """The files of one material folder, by map."""

    folder: Path
    albedo: Path
    normal: Path | None = None
    normal_directx: bool = False
    roughness: Path | None = None
    height: Path | None = None
    metalness: Path | None = None

    @property
    def name(self) -> str:
        return self.folder.name


def classify(path: Path) -> str | None:
    """The map a file holds by its name ("albedo", "normal", "normal_dx", ...), or None."""
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        return None
    tokens = [t for t in re.split(r"[_\-. ]+", path.stem.lower()) if t]
    found: str | None = None
    for i, token in enumerate(tokens):
        kind = KEYWORDS.get(token)
        if kind is None:
            continue
        if kind == "normal" and i + 1 < len(tokens) and tokens[i + 1] == "dx":
            kind = "normal_dx"
        found = kind  # the last keyword wins: the map type follows the material's own name
    return found


def scan_material_folder(folder: str | os.PathLike[str]) -> MaterialFiles:
    """Find the maps of one folder and check that each opens and all share one size (InputError otherwise)."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"material folder {str(root)!r} does not exist", field="materials")
    by_kind: dict[str, list[Path]] = {}
    for p in sorted(root.iterdir()):
        kind = classify(p) if p.is_file() else None
        if kind is not None:
            by_kind.setdefault(kind, []).append(p)
    if "albedo" not in by_kind:
        raise InputError(
            f"material folder {str(root)!r} has no albedo map (name it albedo.png, *_Color.jpg, *_diff_*.jpg or "
            "basecolor.png)",
            field="materials",
        )

    def first(kind: str) -> Path | None:
        found = by_kind.get(kind)
        return found[0] if found else None

    normal_gl, normal_dx = first("normal"), first("normal_dx")
    files = MaterialFiles(
        folder=root,
        albedo=by_kind["albedo"][0],
        normal=normal_gl or normal_dx,  # OpenGL preferred when a folder has both
        normal_directx=normal_gl is None and normal_dx is not None,
        roughness=first("roughness"),
        height=first("height"),
        metalness=first("metalness"),
    )
    sizes = {p: _image_size(p) for p in _present(files)}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{p.name} {w}x{h}" for p, (w, h) in sizes.items())
        raise InputError(f"material folder {str(root)!r} has maps of different sizes ({listing})", field="materials")
    return files


def _present(files: MaterialFiles) -> list[Path]:
    return [p for p in (files.albedo, files.normal, files.roughness, files.height, files.metalness) if p is not None]


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) without decoding where the format allows; InputError when the file does not open."""
    try:
        if path.suffix.lower() != ".exr":
            with Image.open(path) as im:
                im.verify()
                return im.size
    except Exception:
        pass
    arr = quiet_imread(path, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"material map {str(path)!r} is not a readable image", field="materials")
    return arr.shape[1], arr.shape[0]


def find_material_folders(root: str | os.PathLike[str]) -> list[Path]:
    """`root` itself when it holds an albedo map, else its subfolders that hold images (sorted)."""
    base = Path(root)
    if not base.is_dir():
        raise InputError(f"materials folder {str(base)!r} does not exist", field="materials")
    if any(classify(p) == "albedo" for p in base.iterdir() if p.is_file()):
        return [base]
    folders = [
        d
        for d in sorted(base.iterdir())
        if d.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in d.iterdir() if p.is_file())
    ]
    if not folders:
        raise InputError(f"materials folder {str(base)!r} holds no material folders with images", field="materials")
    return folders


def _read(path: Path) -> np.ndarray:
    """HxW or HxWxC float32; 8/16-bit scaled to [0, 1], float (EXR) kept; colour channels in RGB order."""
    arr = quiet_imread(path, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"material map {str(path)!r} is not a readable image", field="materials")
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = cv2.cvtColor(arr[..., :3], cv2.COLOR_BGR2RGB)
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / 65535.0
    return arr.astype(np.float32)


def _scalar(arr: np.ndarray) -> np.ndarray:
    return arr if arr.ndim == 2 else arr[..., 0]


def _resize(arr: np.ndarray, n: int) -> np.ndarray:
    if arr.shape[0] == n and arr.shape[1] == n:
        return arr
    interp = cv2.INTER_AREA if n < arr.shape[0] else cv2.INTER_LINEAR
    return cv2.resize(arr, (n, n), interpolation=interp)


def load_material(files: MaterialFiles, resolution: int) -> MaterialTextures:
    """Read, convert to the conventions and resize to resolution x resolution (CPU tensors)."""
    n = resolution
    albedo = _read(files.albedo)
    if albedo.ndim == 2:
        albedo = np.repeat(albedo[..., None], 3, axis=2)
    if files.albedo.suffix.lower() == ".exr":  # float colour is scene-linear: encode like the 8-bit ones
        albedo = np.where(albedo <= 0.0031308, albedo * 12.92, 1.055 * np.maximum(albedo, 0) ** (1 / 2.4) - 0.055)
    albedo = np.clip(_resize(albedo, n), 0, 1)

    height = None
    if files.height is not None:
        h = _resize(_scalar(_read(files.height)), n).astype(np.float64)
        height = ((h - h.min()) / max(h.max() - h.min(), 1e-9)).astype(np.float32)
    if files.normal is not None:
        rgb = _read(files.normal)
        if rgb.ndim == 2:
            raise InputError(f"normal map {str(files.normal)!r} has one channel; it needs RGB", field="materials")
        # Integer files (and float files in [0, 1]) store n * 0.5 + 0.5; float files with negatives store n.
        normal = _resize(rgb, n) if float(rgb.min()) < -1e-3 else _resize(rgb, n) * 2 - 1
        if files.normal_directx:
            normal[..., 1] = -normal[..., 1]
        normal_t = torch.from_numpy(np.ascontiguousarray(normal.transpose(2, 0, 1))).float()
        normal_t = normal_t / length(normal_t, 0).clamp_min(1e-6)
    elif height is not None:
        normal_t = noise.height_to_normal(torch.from_numpy(height)[None], depth=0.01)
    else:
        normal_t = torch.zeros(3, n, n)
        normal_t[2] = 1
    rough = (
        np.clip(_resize(_scalar(_read(files.roughness)), n), 0, 1)
        if files.roughness is not None
        else np.full((n, n), 0.5, np.float32)
    )
    metal = None
    if files.metalness is not None:
        metal = torch.from_numpy(np.clip(_resize(_scalar(_read(files.metalness)), n), 0, 1)).float()[None]
    return MaterialTextures(
        albedo=torch.from_numpy(np.ascontiguousarray(albedo.transpose(2, 0, 1))).float(),
        normal=normal_t,
        roughness=torch.from_numpy(rough).float()[None],
        height=torch.zeros(1, n, n) if height is None else torch.from_numpy(height)[None],
        metalness=metal,
        name=files.name,
        family="real",
    )


class MaterialLibrary:
    """The material folders under a root, scanned (and so checked) up front, loaded on demand into a small cache."""

    def __init__(self, root: str | os.PathLike[str], resolution: int, cache_size: int = 16) -> None:
        self.root = Path(root)
        self.resolution = resolution
        self.entries = [scan_material_folder(f) for f in find_material_folders(root)]
        self._cache: OrderedDict[int, MaterialTextures] = OrderedDict()
        self._cache_size = cache_size

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.entries]

    def get(self, index: int) -> MaterialTextures:
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        mat = load_material(self.entries[index], self.resolution)
        self._cache[index] = mat
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return mat
