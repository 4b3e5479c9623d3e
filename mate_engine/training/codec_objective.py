"""`mate train --target codec`: the small autoencoder on material maps and photos (L1 + gradient + spectral loss).

The codec sees every image the diffusion model works with: the four maps as the codec convention presents them
(albedo, normal, roughness and height replicated to 3 channels; models/codec.py `MapTensors.as_codec_images`) and
the masked photo of the condition, `I * m`. Each step draws random crops of random kinds from that pool; the network
is fully convolutional, so training on crops serves any size at inference.

After training the latents' mean and standard deviation over the pool set the codec's `shift_factor` and
`scaling_factor`, so the diffusion model sees latents of unit variance (as Stable Diffusion's 0.18215 does).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mate_engine.models.codec import MapTensors, SmallAutoencoder, codec_preset
from mate_engine.training.data import TensorBank
from mate_engine.training.loop import Batch, Objective
from mate_engine.training.losses import reconstruction_loss
from mate_engine.training.presets import TrainPreset
from mate_engine.training.sheets import grid, to_rgb_uint8, training_card

MAP_KEYS = ("albedo", "normal", "roughness", "height")
CODEC_KEYS = (*MAP_KEYS, "image", "mask")


def codec_images(bank: TensorBank) -> torch.Tensor:
    """Every picture of the bank as the codec sees it: (5N)x3xRxR in [-1, 1] (four maps, then the masked photo)."""
    t = bank.tensors
    maps = MapTensors(albedo=t["albedo"], normal=t["normal"], roughness=t["roughness"], height=t["height"])
    images = maps.as_codec_images()
    if "image" in t:
        images.append(t["image"] * t["mask"] * 2 - 1)
    return torch.cat(images)


class Reconstructor(nn.Module):
    """encode then decode: the forward the loop (and DDP) calls; the codec itself has no forward."""

    def __init__(self, codec: SmallAutoencoder) -> None:
        super().__init__()
        self.codec = codec

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # Bx3xHxW -> Bx3xHxW
        return self.codec.decode(self.codec.encode(x))


class CodecObjective(Objective):
    """Random RxR crops (R = the preset's resolution) of the image pool, reconstructed through the autoencoder."""

    def __init__(self, pool: torch.Tensor, preset: TrainPreset) -> None:
        if pool.ndim != 4 or pool.shape[1] != 3:
            raise ValueError(f"pool must be Nx3xHxW, got {tuple(pool.shape)}")
        self.pool = pool  # Nx3xHxW in [-1, 1]
        self.preset = preset
        self.model = Reconstructor(SmallAutoencoder(codec_preset(preset.model_preset)))
        crop = min(preset.resolution, pool.shape[-1], pool.shape[-2])
        factor = self.model.codec.downsample_factor
        self.crop = crop - crop % factor
        spread = torch.linspace(0, len(pool) - 1, 6).long()
        self.preview = pool[spread, :, : self.crop, : self.crop]

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        n, _, h, w = self.pool.shape
        b, c = self.preset.batch_size, self.crop
        index = torch.randint(n, (b,), generator=generator)
        ys = torch.randint(h - c + 1, (b,), generator=generator)
        xs = torch.randint(w - c + 1, (b,), generator=generator)
        picks = zip(index.tolist(), ys.tolist(), xs.tolist(), strict=True)
        crops = torch.stack([self.pool[i, :, y : y + c, x : x + c] for i, y, x in picks])
        return {"image": crops.to(device)}

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        x = batch["image"]
        recon = model(x)
        return reconstruction_loss(recon, x)

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray | None:
        """Row 1: inputs; row 2: reconstructions."""
        x = self.preview.to(device)
        recon = model(x)
        return grid([[to_rgb_uint8((v + 1) / 2) for v in x], [to_rgb_uint8((v + 1) / 2) for v in recon]])

    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        from mate_engine import checkpoint

        assert isinstance(model, Reconstructor)
        calibrate_latents(model.codec, self.pool)
        checkpoint.save_codec_checkpoint(
            directory,
            model.codec,
            name=f"mate-codec-{self.preset.name}",
            version=f"step{info.get('steps', 0)}",
            card=training_card(info),
            extra={"training": info},
        )


@torch.no_grad()
def calibrate_latents(model: SmallAutoencoder, pool: torch.Tensor, count: int = 256) -> tuple[float, float]:
    """Set shift_factor / scaling_factor so the pool's latents have zero mean and unit variance; returns them."""
    model.config.shift_factor, model.config.scaling_factor = 0.0, 1.0
    device = next(model.parameters()).device
    index = torch.linspace(0, len(pool) - 1, min(count, len(pool))).long()
    zs = torch.cat([model.encode(pool[i : i + 1].to(device)) for i in index.tolist()])
    mean, std = float(zs.mean()), float(zs.std())
    model.config.shift_factor = mean
    model.config.scaling_factor = 1.0 / max(std, 1e-6)
    return mean, model.config.scaling_factor
