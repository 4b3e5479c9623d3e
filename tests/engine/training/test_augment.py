"""Augmentation keeps (photo, maps) a true pair: the normals turn with the grid, colours swap in photo and albedo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mate_engine.maps import normal_from_height
from mate_engine.models.codec import SpaceToDepthCodec
from mate_engine.training.augment import MapAugment, augment_batch, dihedral, dihedral_normals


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
