"""Depth: reading an uploaded depth file, turning any of the three depth modes into camera Z, and depth providers.

Modes (docs/DESIGN.md section 2):
- `relative`: any affine-normalised depth, larger = farther. True Z = a * D + b is known only up to the affine pair,
  so Z is taken as D' + shift, with D' the map normalised to [0, 1] over the region (the paper's d_shift).
- `metric`: true depth up to one global scale (positive), used as Z directly.
- `disparity`: inverse depth up to an affine pair, larger = nearer (Depth Anything's output). 1 / Z = a * disp + b,
  so Z is taken as 1 / (disp' + shift), disp' normalised to [0, 1] over the region: the shift sits where the
  ambiguity is, in disparity.

Providers estimate a map from the photo. `make_depth_provider(spec)` selects one: a folder holding any transformers
`AutoModelForDepthEstimation`, or a name registered with `register_depth_provider` (the built-in depth network
registers itself as "builtin" from mate_engine.models.depth_net; geometry sits below models and cannot import it).
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import cv2
import numpy as np

from mate_engine.errors import InputError

if TYPE_CHECKING:  # inputs.py imports this module to read depth files
    from mate_engine.geometry.inputs import DepthMode

NPY_MAGIC = b"\x93NUMPY"


# ---------------------------------------------------------------------------------------------------------------
# Reading a depth file


def decode_depth(data: bytes, filename: str | None = None) -> np.ndarray:
    """Depth bytes (16-bit or 8-bit PNG, 32-bit float TIFF, .npy) -> HxW float32 as stored (channel 0 if several)."""
    if data[:6] == NPY_MAGIC or (filename or "").lower().endswith(".npy"):
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError):
            raise InputError("not a readable .npy array", field="depth") from None
    else:
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if arr is None:
            raise InputError("not a readable depth file (use a 16-bit PNG, a float TIFF or .npy)", field="depth")
    arr = np.asarray(arr)
    if arr.ndim == 3:
        arr = arr[..., 0]
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"depth must be a 2-D numeric map, got shape {arr.shape} ({arr.dtype})", field="depth")
    return arr.astype(np.float32)


def read_depth(source: str | os.PathLike[str] | bytes, filename: str | None = None) -> np.ndarray:
    """A depth file from a path or from bytes (+ its filename for the format) -> HxW float32."""
    if isinstance(source, bytes):
        return decode_depth(source, filename)
    path = Path(source)
    if not path.is_file():
        raise InputError(f"file {str(path)!r} does not exist", field="depth")
    return decode_depth(path.read_bytes(), filename or path.name)


def check_depth(depth: np.ndarray, mode: DepthMode, region: np.ndarray) -> None:
    """Refuse depth that cannot be used inside the region: NaN/inf, constant, or non-positive metric depth.

    depth: HxW float32; region: HxW bool."""
    values = depth[region]
    if not np.all(np.isfinite(values)):
        raise InputError("has NaN or infinite values inside the region; fill or mask them", field="depth")
    lo, hi = float(values.min()), float(values.max())
    if hi - lo <= 1e-6 * max(abs(hi), abs(lo), 1e-12):
        raise InputError("is constant over the region, so it carries no geometry; give a real depth map", field="depth")
    if mode == "metric" and lo <= 0:
        raise InputError(
            "metric depth must be positive inside the region (did you mean `depth_mode` relative or disparity?)",
            field="depth",
        )


# ---------------------------------------------------------------------------------------------------------------
# Depth modes -> camera Z


def normalize01(values: np.ndarray) -> np.ndarray:
    """Affine-normalise to [0, 1] (N float32)."""
    lo, hi = float(values.min()), float(values.max())
    out = np.subtract(values, np.float32(lo), dtype=np.float32)
    out *= np.float32(1.0 / max(hi - lo, 1e-12))
    return out


def z_from_depth(values: np.ndarray, mode: DepthMode, shift: float) -> np.ndarray:
    """Camera Z (up to scale) from region depth values (N float32, already normalised for relative/disparity).

    relative: Z = D' + shift; disparity: Z = 1 / (disp' + shift); metric: Z = D (shift unused)."""
    if mode == "metric":
        return values
    z = np.add(values, np.float32(shift), dtype=np.float32)
    if mode == "disparity":
        np.reciprocal(z, out=z)
    return z


def prepare_depth_values(values: np.ndarray, mode: DepthMode) -> np.ndarray:
    """Region depth values as given (N) -> what `z_from_depth` takes: normalised to [0, 1] unless metric."""
    return values.astype(np.float32) if mode == "metric" else normalize01(values)


# ---------------------------------------------------------------------------------------------------------------
# Providers


@runtime_checkable
class DepthProvider(Protocol):
    """Estimates a depth map from a photo."""

    name: str
    depth_mode: DepthMode  # how to read what `estimate` returns

    def estimate(self, image: np.ndarray) -> np.ndarray:
        """HxWx3 uint8 RGB -> HxW float32 depth of the image's size, in `depth_mode`."""
        ...


DepthProviderFactory = Callable[[], DepthProvider]
_REGISTRY: dict[str, DepthProviderFactory] = {}


def register_depth_provider(name: str, factory: DepthProviderFactory) -> None:
    """Make `make_depth_provider(name)` build a provider (the built-in network registers "builtin")."""
    _REGISTRY[name] = factory


def registered_depth_providers() -> list[str]:
    return sorted(_REGISTRY)


def make_depth_provider(spec: str | os.PathLike[str] | None) -> DepthProvider | None:
    """None/"" -> None; a registered name -> that provider; a folder -> TransformersDepthProvider(folder)."""
    if spec is None or str(spec) == "" or str(spec).lower() == "none":
        return None
    text = str(spec)
    if text in _REGISTRY:
        try:
            return _REGISTRY[text]()
        except OSError as e:  # e.g. a registered network whose weights are not installed
            raise InputError(f"depth provider {text!r} is not usable: {e}".splitlines()[0], field="depth_model") from e
    if Path(text).is_dir():
        return TransformersDepthProvider(text)
    known = ", ".join(registered_depth_providers()) or "none registered"
    raise InputError(
        f"{text!r} is neither a depth model folder nor a registered provider ({known})", field="depth_model"
    )


def resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """hxw -> HxW float32 (bilinear), for providers that predict at their own resolution."""
    if depth.shape == (height, width):
        return depth.astype(np.float32)
    return cv2.resize(depth.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)


class TransformersDepthProvider:
    """Any transformers `AutoModelForDepthEstimation` (+ its `AutoImageProcessor`) from a local folder.

    Depth Anything V2 (relative), DPT and MiDaS predict relative disparity; models whose config says
    `depth_estimation_type = "metric"` (Depth Anything metric, ZoeDepth-like) predict metric depth."""

    def __init__(self, folder: str | os.PathLike[str], device: str = "cpu", depth_mode: DepthMode | None = None):
        path = Path(folder)
        if not path.is_dir():
            raise InputError(f"depth model folder {str(path)!r} does not exist", field="depth_model")
        try:
            from transformers import AutoImageProcessor, AutoModelForDepthEstimation
        except ImportError:  # an optional extra: only this loader needs it
            raise InputError(
                f"{str(path)!r} is a transformers depth model, and transformers is not installed: "
                "pip install 'mate[depth-anything]' (or use --depth-model builtin)",
                field="depth_model",
            ) from None
        try:
            self.processor: Any = AutoImageProcessor.from_pretrained(str(path), local_files_only=True)
            self.model: Any = AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError, KeyError) as e:
            message = f"cannot load a depth model from {str(path)!r}: {e}".splitlines()[0]
            raise InputError(message, field="depth_model") from e
        self.model.eval().to(device)
        self.device = device
        self.name = f"transformers:{path.name}"
        kind = getattr(self.model.config, "depth_estimation_type", "relative")
        self.depth_mode: DepthMode = depth_mode or ("metric" if kind == "metric" else "disparity")

    def estimate(self, image: np.ndarray) -> np.ndarray:
        """HxWx3 uint8 -> HxW float32 in `self.depth_mode`."""
        import torch

        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected HxWx3 uint8, got {image.shape} {image.dtype}")
        inputs = self.processor(images=image, return_tensors="pt")
        with torch.inference_mode():
            out = self.model(**{k: v.to(self.device) for k, v in inputs.items()})
        pred = out.predicted_depth  # Bxhxw (or Bx1xhxw)
        pred = pred.reshape(pred.shape[0], -1, pred.shape[-2], pred.shape[-1])[0, 0]
        depth = pred.float().cpu().numpy()
        return resize_depth(depth, image.shape[1], image.shape[0])
