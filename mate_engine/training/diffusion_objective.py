"""`mate train --target diffusion`: epsilon loss on the dual-branch model, with condition dropout for guidance.

The frozen codec (trained first by `--target codec`) encodes the data once, before the first step: the four maps'
latents (Bx4Cxhxw) and the condition `z_c = E(I_rect * m)` with its mask pooled to the latent grid. Each step then
only noises latents and runs the two U-Nets, which on a CPU is several times cheaper than encoding as we go.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from diffusers.schedulers.scheduling_ddim import DDIMScheduler
from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
from torch import nn

from mate_engine.models.codec import Codec, MapTensors, decode_maps, encode_condition, encode_maps
from mate_engine.models.dual_unet import DualUNet, DualUNetConfig
from mate_engine.training.data import TensorBank
from mate_engine.training.loop import Batch, Objective
from mate_engine.training.losses import epsilon_loss
from mate_engine.training.presets import TrainPreset
from mate_engine.training.sheets import grid, to_rgb_uint8, training_card

# What the diffusion data holds before encoding: the maps and the coarse rectified photo with its mask.
DIFFUSION_KEYS = ("albedo", "normal", "roughness", "height", "rectified", "rectified_mask")
SHEET_STEPS = 12


def schedule_kwargs(config: DualUNetConfig) -> dict[str, Any]:
    s = config.schedule
    return {
        "num_train_timesteps": s.num_train_timesteps,
        "beta_start": s.beta_start,
        "beta_end": s.beta_end,
        "beta_schedule": s.beta_schedule,
        "prediction_type": s.prediction_type,
    }


@torch.no_grad()
def encode_bank(codec: Codec, bank: TensorBank, batch_size: int = 16) -> TensorBank:
    """Maps and condition of every sample through the frozen codec: {"latents": Nx4Cxhxw, "cond": NxCxh'xw',
    "cond_mask": Nx1xh'xw'}."""
    from tqdm import tqdm

    codec.eval()
    first = next(codec.parameters(), None)  # a weightless codec (space_to_depth) runs where the data is
    device = first.device if first is not None else torch.device("cpu")
    t = bank.tensors
    out: dict[str, list[torch.Tensor]] = {"latents": [], "cond": [], "cond_mask": []}
    for i in tqdm(range(0, len(bank), batch_size), desc="encode latents", leave=False):
        sl = slice(i, i + batch_size)
        maps = MapTensors(
            albedo=t["albedo"][sl].to(device),
            normal=t["normal"][sl].to(device),
            roughness=t["roughness"][sl].to(device),
            height=t["height"][sl].to(device),
        )
        out["latents"].append(encode_maps(codec, maps).cpu())
        z_c, m = encode_condition(codec, t["rectified"][sl].to(device), t["rectified_mask"][sl].to(device))
        out["cond"].append(z_c.cpu())
        out["cond_mask"].append(m.cpu())
    return TensorBank({k: torch.cat(v) for k, v in out.items()})


def random_crop(batch: Batch, size: int, generator: torch.Generator) -> Batch:
    """The same random size x size window of every tensor of one sample (maps, condition, mask stay aligned), a
    window per sample; size 0 or at least the latent's edge: the batch as it is. Tensors BxCxhxw."""
    h, w = batch["latents"].shape[-2:]
    if size <= 0 or (size >= h and size >= w):
        return batch
    size_y, size_x = min(size, h), min(size, w)
    b = batch["latents"].shape[0]
    ys = torch.randint(h - size_y + 1, (b,), generator=generator).tolist()
    xs = torch.randint(w - size_x + 1, (b,), generator=generator).tolist()
    return {
        key: torch.stack(
            [x[i, :, y0 : y0 + size_y, x0 : x0 + size_x] for i, (y0, x0) in enumerate(zip(ys, xs, strict=True))]
        )
        for key, x in batch.items()
    }


class DiffusionObjective(Objective):
    """Noise the maps' latents at a random timestep; the main U-Net, reading the reference's features, predicts
    the noise. A `cond_dropout` fraction of samples sees a zeroed reference (the unconditional branch)."""

    def __init__(
        self,
        latents: TensorBank,
        preset: TrainPreset,
        config: DualUNetConfig,
        codec: Codec,
        pixels: TensorBank,
        codec_reference: dict[str, Any],
    ) -> None:
        self.codec_reference = codec_reference  # what the exported checkpoint names as its codec
        self.latents = latents
        self.preset = preset
        self.model = DualUNet(config)
        self.codec = codec.eval().requires_grad_(False)
        self.noise = DDPMScheduler(**schedule_kwargs(config))
        preview = torch.arange(min(3, len(pixels)))
        self.preview_pixels = pixels.take(preview)
        self.preview_latents = latents.take(preview)

    def setup(self, device: str) -> None:
        self.codec.to(device)

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        batch = self.latents.draw(self.preset.batch_size, generator, device)
        return random_crop(batch, self.preset.latent_crop, generator)

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        x0, cond, cond_mask = batch["latents"], batch["cond"], batch["cond_mask"]
        b = x0.shape[0]
        device = x0.device
        t = torch.randint(self.noise.config.num_train_timesteps, (b,), generator=generator).to(device)
        noise = torch.randn(x0.shape, generator=generator).to(device)
        noisy = self.noise.add_noise(x0, noise, t)
        drop = (torch.rand(b, generator=generator) < self.preset.cond_dropout).to(device).view(-1, 1, 1, 1)
        reference = torch.where(drop, torch.zeros_like(cond), cond)
        ref_mask = torch.where(drop, torch.ones_like(cond_mask), cond_mask)
        pred = model(noisy, t, reference, ref_mask)
        v_prediction = self.noise.config.prediction_type == "v_prediction"
        target = self.noise.get_velocity(x0, noise, t) if v_prediction else noise
        loss = epsilon_loss(pred, target)
        return loss, {"dropped": float(drop.float().mean())}

    @torch.no_grad()
    def sample(
        self, model: DualUNet, cond: torch.Tensor, cond_mask: torch.Tensor, steps: int, seed: int
    ) -> torch.Tensor:
        """A plain DDIM loop (no guidance) for the sample sheet: Bx(4C)xhxw latents at the condition's grid."""
        scheduler = DDIMScheduler(**schedule_kwargs(model.config))
        scheduler.set_timesteps(steps)
        g = torch.Generator().manual_seed(seed)
        b, _, h, w = cond.shape
        x = torch.randn((b, model.config.map_channels, h, w), generator=g).to(cond.device)
        features = model.encode_reference(cond, cond_mask)
        for t in scheduler.timesteps:
            eps = model.denoise(x, t.to(cond.device), features)
            x = scheduler.step(eps, t, x).prev_sample
        return x

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray | None:
        """Per preview sample two rows: the condition and the true maps; the condition again and the sampled maps."""
        assert isinstance(model, DualUNet)
        lat = {k: v.to(device) for k, v in self.preview_latents.items()}
        sampled = self.sample(model, lat["cond"], lat["cond_mask"], SHEET_STEPS, seed=0)
        maps = decode_maps(self.codec, sampled)
        px = self.preview_pixels
        rows = []
        for i in range(sampled.shape[0]):
            cond = to_rgb_uint8(px["rectified"][i] * px["rectified_mask"][i])
            true = [px["albedo"][i], px["normal"][i] * 0.5 + 0.5, px["roughness"][i], px["height"][i]]
            pred = [maps.albedo[i], maps.normal[i] * 0.5 + 0.5, maps.roughness[i], maps.height[i]]
            rows.append([cond, *[to_rgb_uint8(x) for x in true]])
            rows.append([cond, *[to_rgb_uint8(x) for x in pred]])
        return grid(rows)

    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        from mate_engine import checkpoint

        assert isinstance(model, DualUNet)
        checkpoint.save_diffusion_checkpoint(
            directory,
            model,
            codec=self.codec_reference,
            name=f"mate-diffusion-{self.preset.name}",
            version=f"step{info.get('steps', 0)}",
            reference_size=self.preset.resolution,
            card=training_card(info),
            extra={"training": info},
        )
