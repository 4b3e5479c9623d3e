"""Latent codecs and the material convention around them."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from diffusers import AutoencoderKL

from mate_engine.checkpoint import load_codec
from mate_engine.errors import InputError
from mate_engine.models.codec import (
    MapTensors,
    SDVAECodec,
    SmallAutoencoder,
    SpaceToDepthCodec,
    codec_preset,
    decode_maps,
    encode_condition,
    encode_maps,
)


def tiny_vae_folder(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    vae = AutoencoderKL(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * 2,
        up_block_types=("UpDecoderBlock2D",) * 2,
        block_out_channels=(8, 16),
        layers_per_block=1,
        latent_channels=4,
        norm_num_groups=4,
        scaling_factor=0.5,
    )
    folder = tmp_path / "sd" / "vae"
    vae.save_pretrained(folder)
    return folder


def test_sd_vae_codec_loads_local_folder_and_scales(tmp_path: Path) -> None:
    folder = tiny_vae_folder(tmp_path)
    codec = SDVAECodec.from_folder(folder.parent)  # the SD root with a vae/ subfolder works too
    assert (codec.latent_channels, codec.downsample_factor, codec.scaling_factor) == (4, 2, 0.5)
    x = torch.rand(1, 3, 16, 16) * 2 - 1
    with torch.no_grad():
        z = codec.encode(x)
        raw = codec.vae.encode(x).latent_dist.mode()
        assert z.shape == (1, 4, 8, 8)
        assert torch.allclose(z, raw * 0.5)  # scaled by the folder's scaling_factor
        assert torch.equal(z, codec.encode(x))  # deterministic
        assert codec.decode(z).shape == (1, 3, 16, 16)
    assert codec.reference() == {"kind": "sd_vae", "path": str(folder)}


def test_sd_vae_codec_refuses_a_folder_without_config(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="AutoencoderKL"):
        SDVAECodec.from_folder(tmp_path)


@pytest.mark.parametrize(("preset", "factor"), [("tiny", 4), ("wide8", 8)])
def test_small_autoencoder_shapes(preset: str, factor: int) -> None:
    codec = SmallAutoencoder(codec_preset(preset)).eval()
    assert codec.downsample_factor == factor and codec.latent_channels == 4
    with torch.no_grad():
        z = codec.encode(torch.zeros(2, 3, 32, 32))
        assert z.shape == (2, 4, 32 // factor, 32 // factor)
        assert codec.decode(z).shape == (2, 3, 32, 32)
    with pytest.raises(ValueError, match="multiple"):
        codec.encode(torch.zeros(1, 3, 30, 32))


def test_maps_encode_to_four_latents_and_decode_to_conventions() -> None:
    torch.manual_seed(0)
    codec = SmallAutoencoder(codec_preset("tiny")).eval()
    maps = MapTensors(
        albedo=torch.rand(1, 3, 32, 32),
        normal=torch.nn.functional.normalize(torch.randn(1, 3, 32, 32), dim=1),
        roughness=torch.rand(1, 1, 32, 32),
        height=torch.rand(1, 1, 32, 32),
    )
    with torch.no_grad():
        z = encode_maps(codec, maps)
        assert z.shape == (1, 16, 8, 8)
        # Each map is encoded on its own: the albedo's latent is the codec's latent of the albedo alone.
        assert torch.allclose(z[:, :4], codec.encode(maps.albedo * 2 - 1))
        out = decode_maps(codec, z)
    assert out.albedo.shape == (1, 3, 32, 32) and out.roughness.shape == (1, 1, 32, 32)
    assert torch.allclose(out.normal.norm(dim=1), torch.ones(1, 32, 32), atol=1e-4)
    for scalar in (out.albedo, out.roughness, out.height):
        assert scalar.min() >= 0 and scalar.max() <= 1


def test_condition_ignores_pixels_outside_the_mask() -> None:
    torch.manual_seed(0)
    codec = SmallAutoencoder(codec_preset("tiny")).eval()
    image = torch.rand(1, 3, 32, 32)
    mask = torch.zeros(1, 1, 32, 32)
    mask[..., 8:24, 8:24] = 1
    other = image.clone()
    other[..., :4, :] = torch.rand(1, 3, 4, 32)  # changed only where mask is 0
    with torch.no_grad():
        z1, m1 = encode_condition(codec, image, mask)
        z2, _ = encode_condition(codec, other, mask)
        z3, _ = encode_condition(codec, image, torch.ones_like(mask))
    assert torch.equal(z1, z2) and not torch.allclose(z1, z3)
    assert m1.shape == (1, 1, 8, 8) and m1[0, 0, 4, 4] == 1 and m1[0, 0, 0, 0] == 0


def test_space_to_depth_codec_is_exact_and_named_in_checkpoints() -> None:
    codec = SpaceToDepthCodec(4)
    x = torch.rand(2, 3, 16, 24) * 2 - 1
    z = codec.encode(x)
    assert z.shape == (2, 48, 4, 6) and codec.latent_channels == 48 and codec.downsample_factor == 4
    assert torch.equal(codec.decode(z), x)  # lossless, bit for bit
    # a latent cell holds exactly its 4x4 pixel block: moving one pixel changes one cell only
    y = x.clone()
    y[0, 1, 5, 9] += 0.5
    changed = (codec.encode(y) != z).any(dim=1)  # 2x4x6
    assert changed.sum() == 1 and bool(changed[0, 1, 2])
    loaded, identity = load_codec(codec.reference())
    assert isinstance(loaded, SpaceToDepthCodec) and loaded.factor == 4 and identity == "space_to_depth:4"
    with pytest.raises(ValueError, match="multiple"):
        codec.encode(torch.zeros(1, 3, 18, 16))
