"""The synthetic data set on disk (format "mate-synth/1"), its writer, and two torch Datasets over it.

Layout::

    DIR/manifest.json          {"format": "mate-synth/1", "count", "size", "seed", "materials", "hdris",
                                "material_names", "hdri_names", "config": {...}, "keys": [...]}
    DIR/samples/000000/        one folder per sample, written to a temporary name and renamed when complete
        image.png              SxSx3 8-bit sRGB: the photo
        mask.png               SxS 8-bit, 255 = material the sample is about (visible surface, or a blob of it)
        depth.npy              SxS float32: camera z of the surface (OpenCV camera), 0 where there is none
        albedo.png             SxS 8-bit sRGB         \
        normal.png             SxS 8-bit n*0.5+0.5, OpenGL, XY in the GT frame (see render.py)
        roughness.png          SxS 8-bit linear        > ground truth, rotated into the camera's frame
        height.png             SxS 16-bit, h * 65535 (h: the material's [0, 1] height, not re-stretched)
        metalness.png          SxS 8-bit, only for metallic materials
        meta.json              intrinsics {fx, fy, cx, cy}, world_from_camera (4x4), azimuth_deg,
                               gt_rotation_deg, material {name, family}, hdri, exposure, uv {scale,
                               rotation_deg, offset}, camera, surface, film, gt_region, ...

Writing is resumable: a sample folder exists only once all its files are written (rename is atomic), so a rerun
skips the complete ones. `SynthDataset` reads the folder; `RenderedDataset` renders the same samples on the fly
(and quantises them the way the files do, so sample i is the same tensor either way). Both return::

    image 3xSxS [0, 1] sRGB   mask 1xSxS {0, 1}   depth 1xSxS   albedo 3xSxS [0, 1]   normal 3xSxS [-1, 1]
    roughness 1xSxS   height 1xSxS   K 3x3   world_from_camera 4x4   azimuth () radians, atan2(v_y, v_x)
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mate_engine.errors import InputError
from mate_engine.maps import atomic_path, decode_normal, encode_normal, png_bytes, quantize8
from mate_engine.synth.render import Sample, SynthConfig, SynthRenderer

FORMAT = "mate-synth/1"
KEYS = ("image", "mask", "depth", "albedo", "normal", "roughness", "height", "K", "world_from_camera", "azimuth")
MIN_SIZE, MAX_SIZE = 32, 2048


def sample_name(index: int) -> str:
    return f"{index:06d}"


# ---------------------------------------------------------------------------------------------------------------
# Encoding: one function each way, shared by the writer and by RenderedDataset


def encode_sample(sample: Sample) -> dict[str, bytes]:
    """The files of one sample folder, as bytes."""
    maps = sample.maps
    files = {
        "image.png": png_bytes(sample.image),
        "mask.png": png_bytes(np.where(sample.mask, 255, 0).astype(np.uint8)),
        "albedo.png": png_bytes(quantize8(maps.albedo)),
        "normal.png": png_bytes(encode_normal(maps.normal)),
        "roughness.png": png_bytes(quantize8(maps.roughness)),
        "height.png": png_bytes(np.round(np.clip(maps.height, 0, 1) * 65535).astype(np.uint16)),
    }
    if maps.metalness is not None:
        files["metalness.png"] = png_bytes(quantize8(maps.metalness))
    buf = _npy_bytes(sample.depth.astype(np.float32))
    files["depth.npy"] = buf
    files["meta.json"] = json.dumps(_jsonable(sample.meta), indent=1).encode()
    return files


def _npy_bytes(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def tensors_from_arrays(
    image: np.ndarray,
    mask: np.ndarray,
    depth: np.ndarray,
    albedo8: np.ndarray,
    normal8: np.ndarray,
    rough8: np.ndarray,
    height16: np.ndarray,
    meta: dict[str, Any],
) -> dict[str, torch.Tensor]:
    """The Dataset dict (module docstring) from the stored arrays (uint8 / uint16 / float32, HxW(xC))."""

    def chw(a: np.ndarray) -> torch.Tensor:
        a = a[..., None] if a.ndim == 2 else a
        return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))

    k = meta["intrinsics"]
    intrinsics = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], np.float32)
    return {
        "image": chw(image.astype(np.float32) / 255.0),
        "mask": chw((mask > 127).astype(np.float32)),
        "depth": chw(depth.astype(np.float32)),
        "albedo": chw(albedo8.astype(np.float32) / 255.0),
        "normal": chw(decode_normal(normal8)),
        "roughness": chw(rough8.astype(np.float32) / 255.0),
        "height": chw(height16.astype(np.float32) / 65535.0),
        "K": torch.from_numpy(intrinsics),
        "world_from_camera": torch.tensor(meta["world_from_camera"], dtype=torch.float32),
        "azimuth": torch.tensor(np.deg2rad(meta["azimuth_deg"]), dtype=torch.float32),
    }


def sample_tensors(sample: Sample) -> dict[str, torch.Tensor]:
    """What SynthDataset would read back for this sample (same quantisation), without touching the disk."""
    maps = sample.maps
    return tensors_from_arrays(
        sample.image,
        np.where(sample.mask, 255, 0).astype(np.uint8),
        sample.depth,
        quantize8(maps.albedo),
        encode_normal(maps.normal),
        quantize8(maps.roughness),
        np.round(np.clip(maps.height, 0, 1) * 65535).astype(np.uint16),
        json.loads(json.dumps(_jsonable(sample.meta))),
    )


# ---------------------------------------------------------------------------------------------------------------
# Writing


def write_sample(root: str | os.PathLike[str], index: int, sample: Sample) -> Path:
    """Write DIR/samples/<index>/ atomically: into a temporary folder beside it, renamed when every file is there."""
    samples = Path(root) / "samples"
    samples.mkdir(parents=True, exist_ok=True)
    final = samples / sample_name(index)
    tmp = Path(tempfile.mkdtemp(prefix=f".{sample_name(index)}.", suffix=".tmp", dir=samples))
    try:
        for name, data in encode_sample(sample).items():
            (tmp / name).write_bytes(data)  # no fsync per file: the rename below is what readers rely on
        if final.exists():  # an incomplete leftover cannot exist (rename is atomic); a complete one is replaced
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def is_complete(root: str | os.PathLike[str], index: int) -> bool:
    return (Path(root) / "samples" / sample_name(index) / "meta.json").is_file()


def check_size(size: int) -> None:
    if not MIN_SIZE <= size <= MAX_SIZE:
        raise InputError(f"size must be between {MIN_SIZE} and {MAX_SIZE} pixels, got {size}", field="size")


def _manifest(
    count: int, seed: int, renderer: SynthRenderer, materials: str | None, hdris: str | None
) -> dict[str, Any]:
    cfg = asdict(renderer.config)
    return {
        "format": FORMAT,
        "count": count,
        "size": renderer.config.size,
        "seed": seed,
        "materials": materials,
        "hdris": hdris,
        "material_names": renderer.library.names if renderer.library is not None else [],
        "hdri_names": [p.name for p in renderer.hdri_files],
        "config": cfg,
        "keys": list(KEYS),
    }


def _check_existing(out: Path, manifest: dict[str, Any]) -> None:
    path = out / "manifest.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise InputError(f"{str(path)!r} is not a readable manifest; choose an empty --out", field="out") from None
    manifest = json.loads(json.dumps(manifest))  # tuples -> lists, as the file has them
    same = ("format", "size", "seed", "materials", "hdris", "config")
    differs = [k for k in same if old.get(k) != manifest.get(k)]
    if differs:
        raise InputError(
            f"{str(out)!r} holds a data set made with other settings ({', '.join(differs)}); choose another --out",
            field="out",
        )


def write_dataset(
    out: str | os.PathLike[str],
    count: int,
    size: int = 256,
    seed: int = 0,
    materials_dir: str | os.PathLike[str] | None = None,
    hdri_dir: str | os.PathLike[str] | None = None,
    batch: int = 4,
    device: str = "cpu",
    config: SynthConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Render samples 0..count-1 into `out` (skipping complete ones); returns how many were rendered now.

    `progress(n)` is called after each batch with the number of samples it finished (written or skipped).
    Bad input (count < 1, size out of range, a bad materials or HDRI folder, a folder of another data set) is an
    InputError before anything is written.
    """
    if count < 1:
        raise InputError(f"count must be at least 1, got {count}", field="count")
    check_size(size)
    cfg = config or SynthConfig()
    cfg.size = size
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise InputError(f"{str(root)!r} exists and is not a folder", field="out")
    materials = str(Path(materials_dir).resolve()) if materials_dir is not None else None
    hdris = str(Path(hdri_dir).resolve()) if hdri_dir is not None else None
    renderer = SynthRenderer(cfg, seed, materials, hdris, device)
    manifest = _manifest(count, seed, renderer, materials, hdris)
    _check_existing(root, manifest)
    root.mkdir(parents=True, exist_ok=True)
    old_count = 0
    if (root / "manifest.json").is_file():
        old_count = int(json.loads((root / "manifest.json").read_text()).get("count", 0))
    manifest["count"] = max(count, old_count)
    with atomic_path(root / "manifest.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))

    todo = [i for i in range(count) if not is_complete(root, i)]
    if progress is not None and count - len(todo):
        progress(count - len(todo))
    for start in range(0, len(todo), max(1, batch)):
        chunk = todo[start : start + max(1, batch)]
        for index, sample in zip(chunk, renderer.render(chunk), strict=True):
            write_sample(root, index, sample)
        if progress is not None:
            progress(len(chunk))
    return len(todo)


# ---------------------------------------------------------------------------------------------------------------
# Reading


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any]:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise InputError(f"{str(root)!r} is not a synthetic data set (no manifest.json); make one with mate synth")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != FORMAT:
        raise InputError(f"{str(path)!r} has format {manifest.get('format')!r}, expected {FORMAT!r}")
    return manifest


def _read_png(path: Path) -> np.ndarray:
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"{str(path)!r} is missing or not a readable PNG")
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    return arr


def read_sample(folder: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """One sample folder -> the Dataset dict."""
    d = Path(folder)
    meta = json.loads((d / "meta.json").read_text())
    return tensors_from_arrays(
        _read_png(d / "image.png"),
        _read_png(d / "mask.png"),
        np.load(d / "depth.npy", allow_pickle=False),
        _read_png(d / "albedo.png"),
        _read_png(d / "normal.png"),
        _read_png(d / "roughness.png"),
        _read_png(d / "height.png"),
        meta,
    )


class SynthDataset(Dataset[dict[str, torch.Tensor]]):
    """The complete samples of a data set folder written by `mate synth` (or `write_dataset`)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(root)
        samples = self.root / "samples"
        self.folders = sorted(p for p in samples.iterdir() if p.is_dir() and not p.name.startswith(".")) if (
            samples.is_dir()
        ) else []  # fmt: skip
        self.folders = [p for p in self.folders if (p / "meta.json").is_file()]

    def __len__(self) -> int:
        return len(self.folders)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return read_sample(self.folders[index])

    def meta(self, index: int) -> dict[str, Any]:
        return json.loads((self.folders[index] / "meta.json").read_text())


class RenderedDataset(Dataset[dict[str, torch.Tensor]]):
    """Samples rendered on demand: item i is sample i of the data set `mate synth` would write with these settings.

    The renderer is built lazily in the process that first reads an item, so the Dataset pickles cheaply into
    DataLoader workers (each worker keeps its own caches of materials and prefiltered environments).
    """

    def __init__(
        self,
        size: int,
        seed: int = 0,
        materials_dir: str | os.PathLike[str] | None = None,
        hdri_dir: str | os.PathLike[str] | None = None,
        length: int = 100_000,
        config: SynthConfig | None = None,
        device: str = "cpu",
    ) -> None:
        check_size(size)
        if length < 1:
            raise InputError(f"length must be at least 1, got {length}", field="length")
        self.size, self.seed, self.length, self.device = size, seed, length, device
        self.materials_dir = str(Path(materials_dir).resolve()) if materials_dir is not None else None
        self.hdri_dir = str(Path(hdri_dir).resolve()) if hdri_dir is not None else None
        self.config = config or SynthConfig()
        self.config.size = size
        self._renderer: SynthRenderer | None = None
        if self.materials_dir is not None or self.hdri_dir is not None:
            self._get_renderer()  # check the folders now, where the caller can see the error

    def _get_renderer(self) -> SynthRenderer:
        if self._renderer is None:
            self._renderer = SynthRenderer(self.config, self.seed, self.materials_dir, self.hdri_dir, self.device)
        return self._renderer

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_renderer"] = None
        return state

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < self.length:
            raise IndexError(index)
        return sample_tensors(self._get_renderer().render([index])[0])
