"""The built-in depth network: a small U-Net from an RGB photo to relative depth (docs/DESIGN.md section 5, Geometry).

Trained by `mate train --target depth` on synthetic renders with a scale-and-shift-invariant loss, so its raw output
is depth up to an unknown affine map; `DepthNet.estimate` normalises it to [0, 1], larger = farther (the
`relative` depth mode of the CLI). It is the fallback depth provider when the user gives no depth and no Depth
Anything folder is configured; small enough to run in well under a second on a CPU.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from mate_engine.geometry.depth import DepthProvider, make_depth_provider, register_depth_provider
from mate_engine.geometry.inputs import DepthMode

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
MODEL_TYPE = "mate-depth-net"


@dataclass
class DepthNetConfig:
    """Shape of the network; saved as config.json beside the weights."""

    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 96])  # feature width per resolution level
    blocks_per_level: int = 2  # conv blocks per level on the way down (and up)
    input_size: int = 128  # photos are resized to this square before the network (depth is smooth; it is enough)
    groups: int = 8  # GroupNorm groups (must divide every width)


class ConvBlock(nn.Module):
    """3x3 conv, GroupNorm, SiLU, with a residual path when the width does not change."""

    def __init__(self, c_in: int, c_out: int, groups: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, padding=1)
        self.norm = nn.GroupNorm(groups, c_out)
        self.residual = c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # BxCxHxW -> BxC'xHxW
        y = F.silu(self.norm(self.conv(x)))
        return x + y if self.residual else y


class DepthNet(nn.Module):
    """U-Net: Bx3xHxW image in [0, 1] -> Bx1xHxW depth up to scale and shift (H, W divisible by 2^(levels-1))."""

    def __init__(self, config: DepthNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or DepthNetConfig()
        ch, g, n = self.config.channels, self.config.groups, self.config.blocks_per_level
        self.stem = nn.Conv2d(3, ch[0], 3, padding=1)
        self.down = nn.ModuleList()
        self.pool = nn.ModuleList()
        for i, c in enumerate(ch):
            c_prev = ch[max(i - 1, 0)]
            self.down.append(nn.Sequential(ConvBlock(c_prev, c, g), *[ConvBlock(c, c, g) for _ in range(n - 1)]))
            if i < len(ch) - 1:
                self.pool.append(nn.Conv2d(c, c, 3, stride=2, padding=1))
        self.up = nn.ModuleList()
        for i in range(len(ch) - 2, -1, -1):
            c = ch[i]
            self.up.append(nn.Sequential(ConvBlock(ch[i + 1] + c, c, g), *[ConvBlock(c, c, g) for _ in range(n - 1)]))
        self.head = nn.Conv2d(ch[0], 1, 3, padding=1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:  # Bx3xHxW -> Bx1xHxW
        x = self.stem(image * 2.0 - 1.0)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.pool):
                skips.append(x)
                x = self.pool[i](x)
        for block in self.up:
            skip = skips.pop()
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return self.head(x)

    @torch.no_grad()
    def estimate(self, image: np.ndarray) -> np.ndarray:
        """Relative depth of one photo: HxWx3 (uint8, uint16 or float [0, 1]) -> HxW float32 in [0, 1], larger =
        farther, at the photo's own size."""
        if image.ndim != 3 or image.shape[2] < 3:
            raise ValueError(f"image must be HxWx3, got {image.shape}")
        scale = 255.0 if image.dtype == np.uint8 else 65535.0 if image.dtype == np.uint16 else 1.0
        h, w = image.shape[:2]
        param = next(self.parameters())
        x = torch.from_numpy(np.ascontiguousarray(image[..., :3], dtype=np.float32) / scale)
        x = x.permute(2, 0, 1)[None].to(param.device, param.dtype)  # 1x3xHxW
        size = self.config.input_size
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
        was_training = self.training
        self.eval()
        depth = self(x.clamp(0, 1))
        self.train(was_training)
        depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False)[0, 0].float().cpu().numpy()
        lo, hi = np.percentile(depth, [0.5, 99.5])
        return np.clip((depth - lo) / max(float(hi - lo), 1e-6), 0.0, 1.0).astype(np.float32)


def save_depth_net(model: DepthNet, directory: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
    """Write config.json and model.safetensors into `directory` (created); `extra` goes into config.json."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    config = {"model_type": MODEL_TYPE, **asdict(model.config), **(extra or {})}
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = out / f".{WEIGHTS_NAME}.tmp"
    save_file(state, str(tmp))
    os.replace(tmp, out / WEIGHTS_NAME)
    (out / CONFIG_NAME).write_text(json.dumps(config, indent=2) + "\n")
    return out


def load_depth_net(directory: str | os.PathLike[str], device: str = "cpu") -> DepthNet:
    """Load a network saved by `save_depth_net` (eval mode)."""
    d = Path(directory)
    raw = json.loads((d / CONFIG_NAME).read_text())
    if raw.get("format") == "mate-checkpoint/1":  # written by mate_engine.checkpoint.write_checkpoint
        raw = raw.get("model", {})
    if raw.get("model_type") != MODEL_TYPE:
        raise ValueError(f"{d} holds a {raw.get('model_type')!r}, not a {MODEL_TYPE}")
    known = DepthNetConfig.__dataclass_fields__
    model = DepthNet(DepthNetConfig(**{k: v for k, v in raw.items() if k in known}))
    model.load_state_dict(load_file(str(d / WEIGHTS_NAME), device=device))
    return model.to(device).eval()


def default_depth_net_dir() -> Path:
    """Where the shipped depth network lives (mate_engine/weights/depth)."""
    return Path(__file__).resolve().parents[1] / "weights" / "depth"


class BuiltinDepthProvider:
    """The shipped depth network as a geometry depth provider (`make_depth_provider("builtin")`)."""

    name = "builtin"
    depth_mode: DepthMode = "relative"

    def __init__(self, directory: str | os.PathLike[str] | None = None, device: str = "cpu") -> None:
        folder = Path(directory) if directory is not None else default_depth_net_dir()
        if not (folder / WEIGHTS_NAME).is_file():
            raise FileNotFoundError(f"no depth network weights in {folder} (train one: mate train --target depth)")
        self.net = load_depth_net(folder, device=device)

    def estimate(self, image: np.ndarray) -> np.ndarray:
        """HxWx3 uint8 RGB -> HxW float32 relative depth in [0, 1], larger = farther."""
        return self.net.estimate(image)


def register_builtin_depth_provider() -> None:
    """Register "builtin" with geometry's provider registry (geometry sits below models and cannot import this)."""
    register_depth_provider("builtin", BuiltinDepthProvider)


register_builtin_depth_provider()


def load_depth_provider(spec: str | os.PathLike[str] | None) -> DepthProvider | None:
    """The depth provider that --depth-model / MATE_DEPTH_MODEL names: "builtin" (this network), a folder with a
    transformers depth model (Depth Anything V2, ...), any other registered name; None, "" or "none": no provider.

    The one loader for the CLI, the pipeline and the evaluation: importing this module is what registers "builtin",
    so going through here is what makes the name always resolve. Bad names and unusable models are InputErrors."""
    return make_depth_provider(spec)
