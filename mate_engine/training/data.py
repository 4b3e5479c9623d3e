"""Training data: samples from a `mate synth` folder or rendered on the fly, held in memory as stacked tensors.

A sample is the synth dataset's dict (mate_engine.synth, docs/SYNTH.md): image 3xHxW [0, 1], mask 1xHxW,
depth 1xHxW, albedo 3xHxW, normal 3xHxW [-1, 1], roughness 1xHxW, height 1xHxW, K 3x3, world_from_camera 4x4,
azimuth. On a CPU the data set of a tiny run fits in memory many times over, so it is loaded (or rendered) once,
resized to the preset's resolution and stacked; every step then draws a batch by index with the step's generator,
which is what makes a resumed run identical to an uninterrupted one.

`--data` forms: a folder written by `mate synth` (or several, comma-separated), or `render:N` to render N samples
in memory first (with the `--materials` and `--hdri` folders when given).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch.utils.data import ConcatDataset
from tqdm import tqdm

from mate_engine.errors import InputError

IMAGE_KEYS = ("image", "albedo", "normal")  # resized bilinearly (normals renormalised)
SCALAR_KEYS = ("roughness", "height", "depth")  # resized bilinearly
MASK_KEYS = ("mask",)  # resized by area and thresholded


@dataclass
class TensorBank:
    """Stacked samples: `tensors[key]` is NxCxRxR (float32) for every key loaded."""

    tensors: dict[str, torch.Tensor]

    def __len__(self) -> int:
        return int(next(iter(self.tensors.values())).shape[0])

    def take(self, index: torch.Tensor, device: str = "cpu") -> dict[str, torch.Tensor]:
        """The samples at `index` (B int64), on `device`."""
        # Half-precision banks (large pre-encoded latents) come out in float32, what the models compute in.
        return {k: _as_float32(v[index].to(device)) for k, v in self.tensors.items()}

    def draw(self, batch_size: int, generator: torch.Generator, device: str = "cpu") -> dict[str, torch.Tensor]:
        """A batch of `batch_size` samples drawn uniformly (with replacement) by `generator`."""
        index = torch.randint(len(self), (batch_size,), generator=generator)
        return self.take(index, device)

    def split(self, holdout: int) -> tuple[TensorBank, TensorBank]:
        """(all but the last `holdout`, the last `holdout`)."""
        n = len(self)
        holdout = max(0, min(holdout, n - 1))
        return (
            TensorBank({k: v[: n - holdout] for k, v in self.tensors.items()}),
            TensorBank({k: v[n - holdout :] for k, v in self.tensors.items()}),
        )

    def to(self, device: str) -> TensorBank:
        return TensorBank({k: v.to(device) for k, v in self.tensors.items()})


def _as_float32(x: torch.Tensor) -> torch.Tensor:
    return x.float() if x.dtype == torch.float16 else x


def resize_sample(sample: dict[str, Any], resolution: int, keys: Iterable[str]) -> dict[str, torch.Tensor]:
    """The sample's CxHxW tensors in `keys`, resized to CxRxR (the whole frame; synth frames are square)."""
    out: dict[str, torch.Tensor] = {}
    for key in keys:
        if key not in sample:
            raise KeyError(f"sample has no {key!r} (has {sorted(sample)})")
        x = torch.as_tensor(sample[key]).float()
        if x.ndim == 2:
            x = x[None]
        x = x[None]  # 1xCxHxW
        if x.shape[-2:] != (resolution, resolution):
            if key in MASK_KEYS:
                x = (F.interpolate(x, size=(resolution, resolution), mode="area") > 0.5).float()
            else:
                x = F.interpolate(x, size=(resolution,) * 2, mode="bilinear", align_corners=False, antialias=True)
        if key == "normal":
            x = F.normalize(x, dim=1)
        out[key] = x[0]
    return out


def stack_samples(samples: Iterable[dict[str, Any]], resolution: int, keys: Sequence[str], total: int) -> TensorBank:
    """Resize and stack an iterable of samples into a TensorBank (with a progress bar on stderr)."""
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    for sample in tqdm(samples, total=total, desc="load data", file=sys.stderr):
        for k, v in resize_sample(sample, resolution, keys).items():
            rows[k].append(v)
    if not rows[keys[0]]:
        raise InputError("the training data holds no samples", field="data")
    return TensorBank({k: torch.stack(v) for k, v in rows.items()})


def open_samples(
    data: str,
    *,
    size: int,
    seed: int = 0,
    materials: str | None = None,
    hdri: str | None = None,
) -> tuple[Any, int]:
    """The synth samples named by `--data` (a `mate synth` folder, or `render:N`) and how many there are."""
    from mate_engine.synth import dataset as synth_dataset

    if data.startswith("render:"):
        try:
            count = int(data.split(":", 1)[1])
        except ValueError:
            raise InputError("use render:N with N a number of samples, for example render:512", field="data") from None
        if count < 1:
            raise InputError("render:N needs N >= 1", field="data")
        ds = synth_dataset.RenderedDataset(size=size, seed=seed, materials_dir=materials, hdri_dir=hdri, length=count)
        return ds, count
    parts = []
    for folder in data.split(","):
        path = Path(folder)
        if not path.is_dir():
            raise InputError(f"{folder!r} is not a folder written by `mate synth` (or use render:N)", field="data")
        parts.append(synth_dataset.SynthDataset(os.fspath(path)))
    joined: Any = parts[0] if len(parts) == 1 else ConcatDataset(parts)
    return joined, len(joined)


def load_bank(
    data: str,
    resolution: int,
    keys: Sequence[str],
    *,
    seed: int = 0,
    materials: str | None = None,
    hdri: str | None = None,
    render_size: int | None = None,
) -> TensorBank:
    """`open_samples` then `stack_samples` at `resolution`."""
    samples, n = open_samples(data, size=render_size or resolution, seed=seed, materials=materials, hdri=hdri)
    return stack_samples((samples[i] for i in range(n)), resolution, keys, n)


def random_flip(batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Mirror each sample left-right with probability 1/2, consistently across keys (normals: negate X)."""
    any_key = next(iter(batch))
    b = batch[any_key].shape[0]
    flip = torch.rand(b, generator=generator) < 0.5
    if not flip.any():
        return batch
    out = {}
    for k, v in batch.items():
        f = v.clone()
        f[flip] = v[flip].flip(-1)
        if k == "normal":
            f[flip, 0] = -f[flip, 0]
        out[k] = f
    return out


MAP_FILE_STEMS = {
    "albedo": ("albedo", "basecolor", "base_color", "color", "diffuse", "diff"),
    "normal": ("normal", "normal_gl", "nor_gl", "normalgl"),
    "roughness": ("roughness", "rough"),
    "height": ("height", "displacement", "disp"),
}


def _find_map(folder: Path, name: str) -> Path | None:
    files = {p.stem.lower(): p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif")}
    for stem in MAP_FILE_STEMS[name]:
        for s, p in files.items():
            if s == stem or s.endswith("_" + stem):
                return p
    return None


def read_material_folder(folder: str | os.PathLike[str], size: int) -> dict[str, torch.Tensor]:
    """One folder of real maps (albedo, normal (OpenGL), roughness, height; ambientCG / Poly Haven names) resized to
    SxS: {"albedo": 3xSxS, "normal": 3xSxS [-1, 1], "roughness": 1xSxS, "height": 1xSxS}."""
    import cv2

    from mate_engine.maps import decode_normal, read_image, to_rgb01, to_scalar01

    d = Path(folder)
    out: dict[str, torch.Tensor] = {}
    for name in MAP_FILE_STEMS:
        path = _find_map(d, name)
        if path is None:
            raise InputError(f"material folder {str(d)!r} has no {name} map", field="materials")
        raw = read_image(path, "materials")
        if name == "normal":
            arr = decode_normal(raw[..., :3])
        elif name == "albedo":
            arr = to_rgb01(raw)
        else:
            arr = to_scalar01(raw)
        arr = cv2.resize(arr, (size, size), interpolation=cv2.INTER_AREA)
        t = torch.from_numpy(arr).float()
        out[name] = t.permute(2, 0, 1) if t.ndim == 3 else t[None]
    out["normal"] = F.normalize(out["normal"], dim=0)
    return out


def material_folder_bank(root: str | os.PathLike[str], size: int) -> TensorBank:
    """Every material folder under `root` (or `root` itself when it holds maps), resized to SxS, stacked."""
    base = Path(root)
    folders = [p for p in sorted(base.iterdir()) if p.is_dir()] if base.is_dir() else []
    if not folders and base.is_dir():
        folders = [base]
    if not folders:
        raise InputError(f"{str(base)!r} holds no material folders", field="materials")
    rows = [read_material_folder(f, size) for f in folders]
    return TensorBank({k: torch.stack([r[k] for r in rows]) for k in rows[0]})
