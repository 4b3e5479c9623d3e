"""`mate train --target depth`: the built-in depth network on synthetic depth, scale-and-shift-invariant loss."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mate_engine.models.depth_net import MODEL_TYPE, DepthNet, DepthNetConfig
from mate_engine.training.data import TensorBank, random_flip
from mate_engine.training.loop import Batch, Objective
from mate_engine.training.losses import align_scale_shift, scale_shift_invariant_loss
from mate_engine.training.presets import TrainPreset
from mate_engine.training.sheets import grid, to_rgb_uint8, training_card

DEPTH_KEYS = ("image", "depth", "mask")
# Width presets of the network (the model preset of a depth TrainPreset).
DEPTH_NETS: dict[str, list[int]] = {"tiny": [16, 32, 64, 96], "small": [32, 64, 128, 256]}


def depth_net_config(preset: TrainPreset) -> DepthNetConfig:
    return DepthNetConfig(channels=DEPTH_NETS[preset.model_preset], input_size=preset.resolution)


class DepthObjective(Objective):
    """Bx3xRxR images -> Bx1xRxR depth; loss over the material mask (where synthetic depth is the surface's)."""

    def __init__(self, bank: TensorBank, preset: TrainPreset, config: DepthNetConfig | None = None) -> None:
        missing = [k for k in DEPTH_KEYS if k not in bank.tensors]
        if missing:
            raise KeyError(f"depth training needs {missing} in the data")
        self.bank = bank
        self.preset = preset
        self.model = DepthNet(config or depth_net_config(preset))
        self.preview = bank.take(torch.arange(min(4, len(bank))))

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        return random_flip(self.bank.draw(self.preset.batch_size, generator), generator)

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        device = next(model.parameters()).device
        pred = model(batch["image"].to(device))
        return scale_shift_invariant_loss(pred, batch["depth"].to(device), batch["mask"].to(device) > 0.5)

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray | None:
        """Rows: image, true depth, predicted depth (aligned to the truth by scale and shift), masked."""
        image = self.preview["image"].to(device)
        true, mask = self.preview["depth"].to(device), self.preview["mask"].to(device) > 0.5
        pred = align_scale_shift(model(image), true, mask)
        lo = torch.stack([t[m].min() if m.any() else t.min() for t, m in zip(true, mask, strict=True)])
        hi = torch.stack([t[m].max() if m.any() else t.max() for t, m in zip(true, mask, strict=True)])
        span = (hi - lo).clamp_min(1e-6).view(-1, 1, 1, 1)
        lo = lo.view(-1, 1, 1, 1)
        true_v = ((true - lo) / span).clamp(0, 1) * mask
        pred_v = ((pred - lo) / span).clamp(0, 1) * mask
        rows = [
            [to_rgb_uint8(x) for x in image],
            [to_rgb_uint8(x) for x in true_v],
            [to_rgb_uint8(x) for x in pred_v],
        ]
        return grid(rows)

    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        from mate_engine import checkpoint

        assert isinstance(model, DepthNet)
        checkpoint.write_checkpoint(
            directory,
            kind="depth",
            name=f"mate-depth-{self.preset.name}",
            version=f"step{info.get('steps', 0)}",
            weights=model.state_dict(),
            model_config={"model_type": MODEL_TYPE, **asdict(model.config)},
            extra={"training": info},
            card=training_card(info),
        )


def depth_accuracy(pred: torch.Tensor, true: torch.Tensor, mask: torch.Tensor) -> dict[str, float]:
    """Scale-and-shift-aligned AbsRel and delta < 1.25 of Bx1xHxW depth over the mask (true depth > 0)."""
    aligned = align_scale_shift(pred, true, mask)
    m = mask & (true > 0)
    t, a = true[m], aligned[m].clamp_min(1e-6)
    abs_rel = float(((a - t).abs() / t).mean())
    ratio = torch.maximum(a / t, t / a)
    return {"abs_rel": abs_rel, "delta1": float((ratio < 1.25).float().mean())}


def resize_image(image: torch.Tensor, size: int) -> torch.Tensor:
    """Bx3xHxW -> Bx3xSxS (bilinear, antialiased)."""
    return F.interpolate(image, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
