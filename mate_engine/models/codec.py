"""Latent codecs: images in [-1, 1] to latents and back (paper sec. 3.2: each map is encoded on its own).

`Codec` is the interface; three implementations:

- `SDVAECodec`: a diffusers `AutoencoderKL` loaded from a local folder (the paper's frozen SD v1.4 VAE: 8x, 4 channels),
  deterministic (the posterior's mode), scaled by the folder's `scaling_factor`.
- `SmallAutoencoder`: ours, a plain convolutional autoencoder (diffusers' `Encoder` / `Decoder` blocks, no attention so
  memory grows linearly with the image), 4x or 8x, deterministic; trained by `mate train --target codec`.
- `SpaceToDepthCodec`: lossless and weightless, each f x f pixel block folded into channels (3 f^2 of them); the
  `tiny` diffusion preset's codec, because a CPU-trained autoencoder blurs away the detail the maps are judged on
  (docs/TRAINING.md).

The material convention shared by training and inference lives here too: `encode_maps` / `decode_maps` (albedo 3
channels, normal 3, roughness and height replicated to 3; the four latents concatenated on channels, 4 x C) and
`encode_condition` (z_c = E(I * m) and the mask pooled to the latent grid).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mate_engine.errors import InputError
from mate_engine.geometry.region import FILLED_SHARE, centred_square
from mate_engine.models.config_io import config_from_dict, config_to_dict

# ---------------------------------------------------------------------------------------------------------------
# The interface


class Codec(nn.Module, ABC):
    """An image <-> latent map. Shapes: images Bx3xHxW in [-1, 1]; latents BxCx(H/f)x(W/f), f = downsample_factor.

    Latents are scaled to roughly unit variance (what the diffusion model is trained on)."""

    latent_channels: int
    downsample_factor: int

    @abstractmethod
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Bx3xHxW in [-1, 1] -> BxCxhxw (H, W multiples of downsample_factor)."""

    @abstractmethod
    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """BxCxhxw -> Bx3x(h*f)x(w*f), nominally in [-1, 1] (not clamped)."""

    def reference(self) -> dict[str, Any]:
        """How a checkpoint's config.json names this codec (see checkpoint.load_codec)."""
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------------------------
# Stable Diffusion's VAE, from a local folder


class SDVAECodec(Codec):
    """A diffusers AutoencoderKL from a local folder (config.json + weights), frozen and deterministic."""

    def __init__(self, vae: Any, path: str | None = None) -> None:
        super().__init__()
        self.vae: Any = vae.eval().requires_grad_(False)  # an AutoencoderKL (typed Any: diffusers' mixins)
        config = vae.config
        self.path = path
        self.latent_channels = int(config.latent_channels)
        self.downsample_factor = 2 ** (len(config.block_out_channels) - 1)
        self.scaling_factor = float(config.scaling_factor)
        self.shift_factor = float(getattr(config, "shift_factor", None) or 0.0)

    @classmethod
    def from_folder(cls, path: str | os.PathLike[str]) -> SDVAECodec:
        """Load `path` (an AutoencoderKL `save_pretrained` folder, or one with a `vae/` subfolder). No downloads."""
        from diffusers import AutoencoderKL

        folder = Path(path)
        if (folder / "vae" / "config.json").is_file():
            folder = folder / "vae"
        if not (folder / "config.json").is_file():
            raise InputError(
                f"{str(folder)!r} is not a diffusers AutoencoderKL folder (no config.json); "
                "point at the 'vae' folder of a Stable Diffusion checkpoint on disk",
                field="codec",
            )
        vae = AutoencoderKL.from_pretrained(str(folder), local_files_only=True)
        return cls(vae, str(folder))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        posterior = self.vae.encode(x.to(self.vae.dtype)).latent_dist
        z: torch.Tensor = (posterior.mode() - self.shift_factor) * self.scaling_factor
        return z

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.vae.decode(z.to(self.vae.dtype) / self.scaling_factor + self.shift_factor).sample
        return out

    def reference(self) -> dict[str, Any]:
        return {"kind": "sd_vae", "path": self.path}


# ---------------------------------------------------------------------------------------------------------------
# Our small autoencoder


@dataclass
class SmallAutoencoderConfig:
    """A deterministic convolutional autoencoder. Saved as `model` in a codec checkpoint's config.json."""

    latent_channels: int = 4  # C
    block_out_channels: tuple[int, ...] = (32, 64, 128)  # one level each; len - 1 halvings: (a, b, c) = 4x
    layers_per_block: int = 1  # resnets per level (the decoder gets one more, as diffusers does)
    norm_num_groups: int = 8  # must divide every width
    scaling_factor: float = 1.0  # latents are multiplied by it; set after training so they have unit variance
    shift_factor: float = 0.0  # subtracted before scaling (the latents' mean)

    def __post_init__(self) -> None:
        self.block_out_channels = tuple(int(c) for c in self.block_out_channels)

    @property
    def downsample_factor(self) -> int:
        return 2 ** (len(self.block_out_channels) - 1)

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SmallAutoencoderConfig:
        return config_from_dict(cls, data)


def codec_preset(name: str) -> SmallAutoencoderConfig:
    """`tiny`: 4x, narrow (trains on the CPU); `small`: 4x, wider; `wide8`: 8x like the SD VAE."""
    presets = {
        "tiny": SmallAutoencoderConfig(block_out_channels=(32, 64, 128)),
        "small": SmallAutoencoderConfig(block_out_channels=(64, 128, 256), layers_per_block=2, norm_num_groups=32),
        "wide8": SmallAutoencoderConfig(block_out_channels=(64, 128, 256, 256), layers_per_block=2, norm_num_groups=32),
    }
    if name not in presets:
        raise ValueError(f"unknown codec preset {name!r}; choose one of {sorted(presets)}")
    return presets[name]


class SmallAutoencoder(Codec):
    """Encoder and decoder from diffusers' VAE blocks without attention; the latent is the encoder's output itself."""

    def __init__(self, config: SmallAutoencoderConfig | None = None) -> None:
        super().__init__()
        from diffusers.models.autoencoders.vae import Decoder, Encoder

        self.config = config = config or SmallAutoencoderConfig()
        levels = len(config.block_out_channels)
        self.latent_channels = config.latent_channels
        self.downsample_factor = config.downsample_factor
        self.encoder = Encoder(
            in_channels=3,
            out_channels=config.latent_channels,
            down_block_types=("DownEncoderBlock2D",) * levels,
            block_out_channels=config.block_out_channels,
            layers_per_block=config.layers_per_block,
            norm_num_groups=config.norm_num_groups,
            double_z=False,  # deterministic: no posterior variance
            mid_block_add_attention=False,
        )
        self.decoder = Decoder(
            in_channels=config.latent_channels,
            out_channels=3,
            up_block_types=("UpDecoderBlock2D",) * levels,
            block_out_channels=config.block_out_channels,
            layers_per_block=config.layers_per_block,
            norm_num_groups=config.norm_num_groups,
            mid_block_add_attention=False,
        )

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        _check_image(x, self.downsample_factor)
        z: torch.Tensor = self.encoder(x)
        return (z - self.config.shift_factor) * self.config.scaling_factor

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.decoder(z / self.config.scaling_factor + self.config.shift_factor)
        return out

    def reference(self) -> dict[str, Any]:
        return {"kind": "small_autoencoder"}


# ---------------------------------------------------------------------------------------------------------------
# The lossless codec


class SpaceToDepthCodec(Codec):
    """Bx3xHxW -> Bx(3 f^2)x(H/f)x(W/f) by `pixel_unshuffle`, and back by `pixel_shuffle`: exact, no weights.

    The diffusion model on it is a pixel-space model that runs at 1/f of the resolution; values stay in [-1, 1]
    (the usual scale of pixel-space diffusion), so there is no shift or scale to fit."""

    def __init__(self, factor: int = 4) -> None:
        super().__init__()
        if factor < 1:
            raise ValueError(f"space_to_depth factor must be >= 1, got {factor}")
        self.factor = factor
        self.downsample_factor = factor
        self.latent_channels = 3 * factor * factor

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        _check_image(x, self.factor)
        return F.pixel_unshuffle(x, self.factor)  # Bx(3f^2)x(H/f)x(W/f)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return F.pixel_shuffle(z, self.factor)  # Bx3xHxW

    def reference(self) -> dict[str, Any]:
        return {"kind": "space_to_depth", "factor": self.factor}


def _check_image(x: torch.Tensor, factor: int) -> None:
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"expected Bx3xHxW images, got {tuple(x.shape)}")
    if x.shape[-1] % factor or x.shape[-2] % factor:
        raise ValueError(f"image size {tuple(x.shape[-2:])} must be a multiple of {factor}")


# ---------------------------------------------------------------------------------------------------------------
# The material convention (shared by training and inference)


@dataclass
class MapTensors:
    """The four maps as tensors, in maps.py's conventions: albedo Bx3xHxW sRGB [0, 1], normal Bx3xHxW [-1, 1]
    (OpenGL), roughness Bx1xHxW [0, 1], height Bx1xHxW [0, 1]."""

    albedo: torch.Tensor
    normal: torch.Tensor
    roughness: torch.Tensor
    height: torch.Tensor

    def as_codec_images(self) -> list[torch.Tensor]:
        """The four Bx3xHxW images in [-1, 1] the codec sees, in channel order albedo, normal, roughness, height."""
        return [
            self.albedo * 2 - 1,
            self.normal,
            (self.roughness * 2 - 1).expand(-1, 3, -1, -1),
            (self.height * 2 - 1).expand(-1, 3, -1, -1),
        ]

    @classmethod
    def from_codec_images(cls, images: list[torch.Tensor]) -> MapTensors:
        """Inverse of `as_codec_images`, with the conventions enforced: values clamped, normals unit length,
        scalar maps the mean of their three channels."""
        albedo, normal, roughness, height = images
        normal = F.normalize(normal.float(), dim=1, eps=1e-6)
        return cls(
            albedo=((albedo.float() + 1) / 2).clamp(0, 1),
            normal=normal,
            roughness=((roughness.float().mean(1, keepdim=True) + 1) / 2).clamp(0, 1),
            height=((height.float().mean(1, keepdim=True) + 1) / 2).clamp(0, 1),
        )


def encode_maps(codec: Codec, maps: MapTensors) -> torch.Tensor:
    """Each map encoded on its own, the latents concatenated on channels: Bx(4C)xhxw (paper eq. 1)."""
    return torch.cat([codec.encode(img) for img in maps.as_codec_images()], dim=1)


def decode_maps(
    codec: Codec, latents: torch.Tensor, decode: Callable[[torch.Tensor], torch.Tensor] | None = None
) -> MapTensors:
    """Bx(4C)xhxw -> the four maps. `decode` replaces `codec.decode` (for example a seamless, tiled decode)."""
    decode = decode or codec.decode
    chunks = torch.split(latents, codec.latent_channels, dim=1)
    if len(chunks) != 4:
        raise ValueError(f"expected 4 x {codec.latent_channels} latent channels, got {latents.shape[1]}")
    return MapTensors.from_codec_images([decode(z) for z in chunks])


def letterbox_square(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pad a rectified hxwx3 image and hxw mask to a centred square, the padding masked out (aspect kept).

    The synthetic ground truth covers the bounding square of the masked surface, centred on it (synth/render.py);
    training letterboxes the rectified photo the same way, so the condition lines up with the maps."""
    h, w = mask.shape
    side = max(h, w)
    y0, x0 = (side - h) // 2, (side - w) // 2
    square = np.zeros((side, side, 3), np.float32)
    square_mask = np.zeros((side, side), bool)
    square[y0 : y0 + h, x0 : x0 + w] = image
    square_mask[y0 : y0 + h, x0 : x0 + w] = mask
    return square, square_mask


def output_square(image: np.ndarray, mask: np.ndarray, tileable: bool) -> tuple[np.ndarray, np.ndarray]:
    """The output's frame of a rectified hxwx3 image and hxw mask, as an sxsx3 image and sxs mask: the letterboxed
    square (`letterbox_square`), or, for a tileable output of a region that fills the centred square of its bounding
    box (FILLED_SHARE), that square cut out (the same frame `square_crop` gives the classical engine)."""
    if tileable and mask.any():
        cy, cx, side = centred_square(mask)
        square_mask = mask[cy : cy + side, cx : cx + side]
        if float(square_mask.mean()) >= FILLED_SHARE:
            return image[cy : cy + side, cx : cx + side].astype(np.float32), square_mask.astype(bool)
    return letterbox_square(image, mask)


def encode_condition(
    codec: Codec,
    image: torch.Tensor,  # Bx3xHxW sRGB in [0, 1]: the rectified photo
    mask: torch.Tensor,  # Bx1xHxW in [0, 1]: the material region
) -> tuple[torch.Tensor, torch.Tensor]:
    """z_c = E(I * m) (masked-out pixels black) and the mask pooled to the latent grid.

    Returns (BxCxhxw, Bx1xhxw in [0, 1])."""
    masked = image * mask * 2 - 1  # Bx3xHxW in [-1, 1]
    z_c = codec.encode(masked)
    latent_mask = F.adaptive_avg_pool2d(mask.float(), (int(z_c.shape[-2]), int(z_c.shape[-1])))
    return z_c, latent_mask
