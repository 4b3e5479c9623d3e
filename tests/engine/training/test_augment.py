"""Augmentation keeps (photo, maps) a true pair: the normals turn with the grid, colours swap in photo and albedo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mate_engine.maps import normal_from_height
from mate_engine.models.codec import SpaceToDepthCodec
from mate_engine.training.augment import (
    CROP_ORIGIN_KEY,
    FRAME_KEY,
    MapAugment,
    augment_batch,
    dihedral,
    dihedral_normals,
)


def _normals(height: torch.Tensor) -> torch.Tensor:
    """HxW height -> 1x3xHxW normals by the project's own height-to-normal rule."""
    n = normal_from_height(height.numpy(), strength=4.0, wrap=True)
    return torch.from_numpy(n).permute(2, 0, 1)[None]


@pytest.mark.parametrize("code", range(8))
def test_dihedral_normals_are_the_normals_of_the_turned_height(code: int) -> None:
    rng = np.random.default_rng(code)
    height = torch.from_numpy(rng.random((16, 16)).astype(np.float32))
    turned_then_normals = _normals(dihedral(height, code))
    normals_then_turned = dihedral_normals(_normals(height), code)
    assert torch.allclose(turned_then_normals, normals_then_turned, atol=1e-5)


def test_dihedral_codes_are_the_eight_distinct_symmetries() -> None:
    x = torch.arange(9.0).reshape(3, 3)
    seen = {tuple(dihedral(x, c).flatten().tolist()) for c in range(8)}
    assert len(seen) == 8 and tuple(dihedral(x, 0).flatten().tolist()) == tuple(range(9))


def test_augment_batch_moves_photo_and_maps_together() -> None:
    codec = SpaceToDepthCodec(4)
    gen = torch.Generator().manual_seed(0)
    b, edge = 6, 32
    albedo = torch.rand(b, 3, edge, edge) * 0.5 + 0.5
    shading = torch.rand(b, 1, edge, edge) * 0.5 + 0.5
    photo = albedo * shading  # a photo whose pixels are its albedo's, darkened in place
    height = torch.rand(b, 3, edge, edge) * 2 - 1
    normal = torch.nn.functional.normalize(torch.randn(b, 3, edge, edge), dim=1)
    maps = [albedo * 2 - 1, normal, torch.zeros(b, 3, edge, edge), height]
    mask = torch.ones(b, 1, edge // 4, edge // 4)
    mask[:, :, :2] = 0  # an asymmetric mask shows whether it turns with the photo
    batch = {
        "latents": torch.cat([codec.encode(m) for m in maps], dim=1),
        "cond": codec.encode(photo * 2 - 1),
        "cond_mask": mask,
        "ref": codec.encode(photo * 2 - 1),
        "ref_mask": mask.clone(),
        "other": torch.ones(b),
    }
    out = augment_batch(batch, codec, MapAugment(dihedral=True, colour_swap=True), gen)
    c = codec.latent_channels
    new_albedo = (codec.decode(out["latents"][:, :c]) + 1) / 2
    new_photo = (codec.decode(out["cond"]) + 1) / 2
    ratio = new_photo / new_albedo.clamp_min(1e-6)
    # Every channel of a pixel is still its albedo times one shading: the colours and places moved together.
    assert torch.allclose(ratio, ratio[:, :1].expand_as(ratio), atol=1e-4)
    assert torch.equal(out["cond"], out["ref"]) and torch.equal(out["other"], batch["other"])
    assert not torch.equal(out["latents"], batch["latents"])  # six samples: some were turned or swapped
    for i in range(b):  # the mask turned as the height did: find the code from the height, check the mask
        height_i = codec.decode(out["latents"][i : i + 1, 3 * c :])
        code = next(k for k in range(8) if torch.allclose(dihedral(height[i : i + 1], k), height_i, atol=1e-6))
        assert torch.equal(out["cond_mask"][i : i + 1], dihedral(mask[i : i + 1], code))


def _varied_frame_batch(spread: float) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """Crops of 8 cells cut at known places from 16-cell frames whose photo is its albedo times a shading, in
    linear light; the reference the whole frame. Returns the batch, the frames' shading and the crops' origins."""
    from mate_engine.synth.film import linear_to_srgb

    codec = SpaceToDepthCodec(4)
    gen = torch.Generator().manual_seed(1)
    b, frame, crop = 8, 64, 32
    albedo = torch.rand(b, 3, frame, frame, generator=gen) * 0.3 + 0.1  # linear, far from clipping
    shading = torch.rand(b, 1, frame, frame, generator=gen) * 0.5 + 0.5
    mask = torch.ones(b, 1, frame // 4, frame // 4)
    mask[:, :, :, :3] = 0  # a masked-out strip, zero in the condition
    pixel_mask = torch.nn.functional.interpolate(mask, scale_factor=4)
    photo = (linear_to_srgb(albedo * shading) * 2 - 1) * pixel_mask
    origins = torch.tensor([[(i * 3) % 9, (i * 5) % 9] for i in range(b)])
    maps = [linear_to_srgb(albedo) * 2 - 1] + [torch.zeros(b, 3, frame, frame)] * 3
    latents, cond, cond_mask = [], [], []
    for i, (y, x) in enumerate(origins.tolist()):
        px = (slice(i, i + 1), slice(None), slice(4 * y, 4 * y + crop), slice(4 * x, 4 * x + crop))
        latents.append(torch.cat([codec.encode(m[px]) for m in maps], dim=1))
        cond.append(codec.encode(photo[px]))
        cond_mask.append(mask[i : i + 1, :, y : y + crop // 4, x : x + crop // 4])
    batch = {
        "latents": torch.cat(latents),
        "cond": torch.cat(cond),
        "cond_mask": torch.cat(cond_mask),
        "ref": codec.encode(photo),
        "ref_mask": mask,
        CROP_ORIGIN_KEY: origins,
        FRAME_KEY: torch.tensor([[frame // 4] * 2] * b),
    }
    return batch, shading, origins


def test_albedo_variation_keeps_the_photo_its_albedo_times_its_light() -> None:
    from mate_engine.synth.film import srgb_to_linear

    codec = SpaceToDepthCodec(4)
    batch, shading, origins = _varied_frame_batch(0.3)
    out = augment_batch(batch, codec, MapAugment(albedo_variation=0.3), torch.Generator().manual_seed(2))
    c = codec.latent_channels
    lin = lambda z: srgb_to_linear((codec.decode(z) + 1) / 2)  # noqa: E731
    albedo_before, albedo = lin(batch["latents"][:, :c]), lin(out["latents"][:, :c])
    cond, ref = codec.decode(out["cond"]), codec.decode(out["ref"])
    varied = [not torch.allclose(albedo[i], albedo_before[i], atol=1e-4) for i in range(len(origins))]
    assert 0 < sum(varied) < len(varied)  # about half the samples vary
    for i, (y, x) in enumerate(origins.tolist()):
        light = shading[i, :, 4 * y : 4 * y + 32, 4 * x : 4 * x + 32]
        masked_px = 4 * max(0, 3 - x)  # the frame's masked-out strip (3 cells) within this crop
        inside = (slice(None), slice(None), slice(masked_px, None))
        photo = srgb_to_linear((cond[i] + 1) / 2)
        # The photo is still the (varied) albedo times the same light: the variation is in the material.
        assert torch.allclose((photo / albedo[i])[inside], light.expand(3, -1, -1)[inside], rtol=2e-3, atol=2e-3)
        assert (cond[i][:, :, :masked_px] == 0).all()  # and zero where it is masked out
        # The reference's whole frame got the same field: its window is the crop's photo.
        window = ref[i][:, 4 * y : 4 * y + 32, 4 * x : 4 * x + 32]
        assert torch.allclose(window[inside], cond[i][inside], atol=1e-4)
        if varied[i]:
            gain = (albedo[i] / albedo_before[i]).log()
            step = float((gain[:, 1:] - gain[:, :-1]).abs().mean())
            # Smooth: patches, not grain (a pixel-wise noise would step 1.13 std between neighbours).
            assert 0.02 < float(gain.std()) < 1.0 and step < float(gain.std()) / 2
    assert (ref[:, :, :, :12] == 0).all()  # the masked-out strip stays zero


def test_the_augmentation_strengths_override_the_preset_or_the_given_augmentation() -> None:
    from mate_engine.training.augment import FULL_AUGMENT, NO_AUGMENT
    from mate_engine.training.presets import get_preset

    assert get_preset("diffusion", "tiny").augment == FULL_AUGMENT
    tiny = get_preset("diffusion", "tiny", foreshorten=0.3)
    assert tiny.augment == MapAugment(dihedral=True, colour_swap=True, foreshorten=0.3)  # the preset's, plus it
    plain = get_preset("diffusion", "tiny", augment=NO_AUGMENT, albedo_variation=0.2, foreshorten=None)
    assert plain.augment == MapAugment(albedo_variation=0.2)  # --no-augment, plus the variation alone
