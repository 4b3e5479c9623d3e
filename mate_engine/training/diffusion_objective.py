"""`mate train --target diffusion`: the noise loss of the dual-branch model (and, in predict-and-refine, the
predictor's L1 and structure losses), with condition dropout for guidance.

The frozen codec encodes the data once, before the first step: the four maps' latents (Bx4Cxhxw), the condition
`z_c = E(I_rect * m)` at the maps' grid with its mask pooled to it (what the main U-Net and the predictor read, cropped
with the maps), and the whole condition at the reference's edge (what the reference U-Net reads, never cropped, as at
inference). Each step then only noises latents and runs the U-Nets, which on a CPU is several times cheaper than
encoding as we go.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mate_engine.models.codec import Codec, MapTensors, decode_maps, encode_condition, encode_maps
from mate_engine.models.dual_unet import DualUNet, DualUNetConfig
from mate_engine.training.augment import CROP_ORIGIN_KEY, FRAME_KEY, augment_batch
from mate_engine.training.data import TensorBank
from mate_engine.training.loop import Batch, Objective
from mate_engine.training.losses import epsilon_loss, structure_loss
from mate_engine.training.presets import TrainPreset, check_foreshortening
from mate_engine.training.sheets import grid, to_rgb_uint8, training_card

# What the diffusion data holds before encoding: the maps and the coarse rectified photo with its mask.
DIFFUSION_KEYS = ("albedo", "normal", "roughness", "height", "rectified", "rectified_mask")
CROPPED_KEYS = ("latents", "cond", "cond_mask")  # aligned with the maps; the reference's keys stay whole
SHEET_STEPS = 12
BANK_DTYPE = torch.float16  # latents in [-1, 1] from 8-bit data: half precision loses nothing that was there


@torch.no_grad()
def encode_bank(codec: Codec, bank: TensorBank, reference_edge: int, batch_size: int = 16) -> TensorBank:
    """Maps and condition of every sample through the frozen codec: {"latents": Nx4Cxhxw, "cond": NxCxhxw,
    "cond_mask": Nx1xhxw, "ref": NxCxh'xw', "ref_mask": Nx1xh'xw'}, h' = reference_edge / codec factor."""
    from tqdm import tqdm

    codec.eval()
    first = next(codec.parameters(), None)  # a weightless codec (space_to_depth) runs where the data is
    device = first.device if first is not None else torch.device("cpu")
    t = bank.tensors
    out: dict[str, list[torch.Tensor]] = {k: [] for k in (*CROPPED_KEYS, "ref", "ref_mask")}
    for i in tqdm(range(0, len(bank), batch_size), desc="encode latents", leave=False):
        sl = slice(i, i + batch_size)
        maps = MapTensors(
            albedo=t["albedo"][sl].to(device),
            normal=t["normal"][sl].to(device),
            roughness=t["roughness"][sl].to(device),
            height=t["height"][sl].to(device),
        )
        out["latents"].append(encode_maps(codec, maps).cpu())
        image, mask = t["rectified"][sl].to(device), t["rectified_mask"][sl].to(device)
        z_c, m = encode_condition(codec, image, mask)
        out["cond"].append(z_c.cpu())
        out["cond_mask"].append(m.cpu())
        if reference_edge != image.shape[-1]:
            image = F.interpolate(image, size=(reference_edge,) * 2, mode="area")
            mask = F.interpolate(mask, size=(reference_edge,) * 2, mode="area")
        z_r, m_r = encode_condition(codec, image, mask)
        out["ref"].append(z_r.cpu())
        out["ref_mask"].append(m_r.cpu())
    return TensorBank({k: torch.cat(v).to(BANK_DTYPE) for k, v in out.items()})


def draw_crops(bank: TensorBank, batch_size: int, size: int, generator: torch.Generator, device: str) -> Batch:
    """A batch of `batch_size` samples drawn uniformly (with replacement), each cut to one random size x size
    window shared by its CROPPED_KEYS tensors (maps, condition, mask stay aligned); the reference's keys whole.
    size 0 or at least the latent's edge: whole frames. Cut before the copy to float32, so a step touches only its
    windows of a large half-precision bank. Tensors BxCxhxw float32 on `device`, and where each window lies
    (augment.CROP_ORIGIN_KEY: Bx2 its top-left cell; augment.FRAME_KEY: Bx2 the frame's cells)."""
    t = bank.tensors
    n, _, h, w = t["latents"].shape
    index = torch.randint(n, (batch_size,), generator=generator)
    size_y, size_x = (h, w) if size <= 0 else (min(size, h), min(size, w))
    ys = torch.randint(h - size_y + 1, (batch_size,), generator=generator).tolist()
    xs = torch.randint(w - size_x + 1, (batch_size,), generator=generator).tolist()
    out: Batch = {}
    for key, x in t.items():
        if key in CROPPED_KEYS:
            windows = [
                x[i, :, y : y + size_y, x0 : x0 + size_x] for i, y, x0 in zip(index.tolist(), ys, xs, strict=True)
            ]
            out[key] = torch.stack(windows).to(device).float()
        else:
            out[key] = x[index].to(device).float()
    out[CROP_ORIGIN_KEY] = torch.tensor(list(zip(ys, xs, strict=True)), dtype=torch.long, device=device)
    out[FRAME_KEY] = torch.tensor([[h, w]] * batch_size, dtype=torch.long, device=device)
    return out


class DiffusionObjective(Objective):
    """With a predictor, it maps the aligned condition to the maps (L1) and the diffusion part learns the residual;
    without, the maps themselves. The residual is noised at a random timestep and the main U-Net, reading the
    reference's features and the aligned condition, predicts the noise (or velocity). A `cond_dropout` fraction of
    samples sees a zeroed reference (the unconditional branch)."""

    model: DualUNet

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
        self.predictor_only = preset.train_parts == "predictor"
        self.refiner_only = preset.train_parts == "refiner"
        if preset.train_parts != "all" and not config.has_predictor:
            raise ValueError(f"training parts {preset.train_parts!r} needs a layout with a predictor")
        # Frozen parts stay as initialised (see --init-from); the loop skips frozen weights.
        if self.predictor_only:
            for part in (self.model.main, self.model.reference):
                part.requires_grad_(False)
        if self.refiner_only:
            assert self.model.predictor is not None
            self.model.predictor.requires_grad_(False)
            if self.model.context_encoder is not None:
                self.model.context_encoder.requires_grad_(False)
        check_foreshortening(preset, min(latents.tensors["latents"].shape[-2:]))
        self.codec = codec.eval().requires_grad_(False)
        preview = torch.arange(min(3, len(pixels)))
        self.preview_pixels = pixels.take(preview)
        self.preview_latents = latents.take(preview)

    def setup(self, device: str) -> None:
        self.codec.to(device)

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        crop, augment = self.preset.latent_crop, self.preset.augment
        window = augment.source_cells(crop)
        crops = draw_crops(self.latents, self.preset.batch_size, window, generator, device)
        return augment_batch(crops, self.codec, augment, generator, crop_cells=crop)

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        x0 = batch["latents"]
        if self.predictor_only:
            # No noise is drawn and no U-Net of the dual branch runs: `noise` and `timesteps` are placeholders.
            out = model(
                x0, torch.zeros_like(x0), torch.zeros(x0.shape[0], dtype=torch.long, device=x0.device), batch["ref"],
                batch["ref_mask"], condition=batch["cond"], condition_mask=batch["cond_mask"], predictor_only=True,
            )  # fmt: skip
            assert out.prediction is not None
            return self._predictor_loss(out.prediction, x0, torch.zeros((), device=x0.device), {})
        b = x0.shape[0]
        device = x0.device
        config = self.model.config
        t = torch.randint(config.schedule.num_train_timesteps, (b,), generator=generator).to(device)
        noise = torch.randn(x0.shape, generator=generator).to(device)
        drop = (torch.rand(b, generator=generator) < self.preset.cond_dropout).to(device).view(-1, 1, 1, 1)
        reference = torch.where(drop, torch.zeros_like(batch["ref"]), batch["ref"])
        ref_mask = torch.where(drop, torch.ones_like(batch["ref_mask"]), batch["ref_mask"])
        out = model(x0, noise, t, reference, ref_mask, batch["cond"], batch["cond_mask"])
        v_prediction = config.schedule.prediction_type == "v_prediction"
        target = self.model.velocity(out.residual, noise, t) if v_prediction else noise
        assert out.output is not None
        noise_loss = epsilon_loss(out.output, target)
        metrics = {"dropped": float(drop.float().mean()), "noise_loss": noise_loss.item()}
        if out.prediction is None or self.refiner_only:
            return noise_loss, metrics
        return self._predictor_loss(out.prediction, x0, noise_loss, metrics)

    def _predictor_loss(
        self, prediction: torch.Tensor, x0: torch.Tensor, loss: torch.Tensor, metrics: dict[str, float]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """`loss` plus the predictor's weighted L1 and structure terms (prediction and x0 Bx(4C)xhxw)."""
        predictor_loss = (prediction.float() - x0.float()).abs().mean()
        metrics["predictor_l1"] = predictor_loss.item()
        loss = loss + self.preset.predictor_weight * predictor_loss
        if self.preset.structure_weight > 0:
            structure, ncc = structure_loss(
                self._codec_images(prediction), self._codec_images(x0), self.preset.normal_relief_std
            )
            metrics.update(ncc)
            loss = loss + self.preset.structure_weight * structure
        return loss, metrics

    def _codec_images(self, latents: torch.Tensor) -> list[torch.Tensor]:
        """Bx(4C)xhxw -> the four decoded Bx3xHxW codec images, unclamped (so gradients reach every value)."""
        return [self.codec.decode(z) for z in torch.split(latents, self.codec.latent_channels, dim=1)]

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray | None:
        """Per preview sample: the condition and the true maps; the condition and the maps the inference sampler
        gives (sampling.sampler.sample, the loop inference runs); with a predictor, its maps alone too."""
        from mate_engine.sampling.sampler import SamplerSettings, sample

        assert isinstance(model, DualUNet)
        lat = {k: v.to(device).float() for k, v in self.preview_latents.items()}
        settings = SamplerSettings(steps=SHEET_STEPS, tileable=False, window=None)
        rows = []
        px = self.preview_pixels
        for i in range(lat["latents"].shape[0]):
            one = {k: v[i : i + 1] for k, v in lat.items()}
            h, w = one["latents"].shape[-2:]
            sampled = sample(
                model, one["ref"], one["ref_mask"], (int(h), int(w)), settings,
                torch.Generator().manual_seed(i), concat_latent=one["cond"], concat_mask=one["cond_mask"],
            )  # fmt: skip
            cond = to_rgb_uint8(px["rectified"][i] * px["rectified_mask"][i])
            true = [px["albedo"][i], px["normal"][i] * 0.5 + 0.5, px["roughness"][i], px["height"][i]]
            rows.append([cond, *[to_rgb_uint8(x) for x in true]])
            rows.append([cond, *self._decoded(sampled)])
            if model.config.has_predictor:
                context = model.predictor_context(one["ref"], one["ref_mask"])
                rows.append([cond, *self._decoded(model.predict(one["cond"], one["cond_mask"], context))])
        return grid(rows)

    def _decoded(self, latents: torch.Tensor) -> list[np.ndarray]:
        maps = decode_maps(self.codec, latents.float())
        return [to_rgb_uint8(x[0]) for x in (maps.albedo, maps.normal * 0.5 + 0.5, maps.roughness, maps.height)]

    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        from mate_engine import checkpoint

        assert isinstance(model, DualUNet)
        checkpoint.save_diffusion_checkpoint(
            directory,
            model,
            codec=self.codec_reference,
            name=f"mate-diffusion-{self.preset.name}",
            version=f"step{info.get('steps', 0)}",
            reference_size=self.preset.reference_edge,
            card=training_card(info),
            extra={"training": info},
        )
