"""Foreshortening squeezes photo, mask and maps alike, by the drawn scale along the drawn direction."""

from __future__ import annotations

import math

import pytest
import torch

from mate_engine.models.codec import SpaceToDepthCodec
from mate_engine.training import foreshorten as fs
from mate_engine.training.augment import MapAugment, augment_batch


def _ramp(edge: int) -> torch.Tensor:
    """1x2xExE: channel 0 the pixel's x, channel 1 its y (pixel centres from the window's centre)."""
    t = torch.arange(edge, dtype=torch.float32) + 0.5 - edge / 2
    yy, xx = torch.meshgrid(t, t, indexing="ij")
    return torch.stack([xx, yy])[None]


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, math.pi / 4])
def test_a_squeeze_reads_the_window_through_its_matrix(theta: float) -> None:
    crop, source, scale = 32, fs.source_cells(8, 0.5) * 4, 0.5
    matrix = fs.squeeze_matrix(scale, theta)
    out = fs.squeeze(_ramp(source), fs.squeeze_grid(matrix, crop, source))
    expected = (_ramp(crop)[0].permute(1, 2, 0) @ matrix.T).permute(2, 0, 1)[None]
    assert out.shape == (1, 2, crop, crop)
    assert torch.allclose(out, expected, atol=1e-3)  # a linear image is read exactly where M sends each pixel
    direction = torch.tensor([math.cos(theta), math.sin(theta)])
    assert torch.allclose(matrix @ direction, direction / scale, atol=1e-6)  # twice the material along theta
    normal = torch.tensor([-math.sin(theta), math.cos(theta)])
    assert torch.allclose(matrix @ normal, normal, atol=1e-6)  # and as much across it


def test_the_window_holds_every_point_a_squeeze_reads() -> None:
    crop_cells, strongest = 24, 0.5
    source = fs.source_cells(crop_cells, strongest)
    for theta in torch.linspace(0, math.pi, 13).tolist():
        grid = fs.squeeze_grid(fs.squeeze_matrix(1 - strongest, theta), crop_cells * 4, source * 4)
        assert float(grid.abs().max()) <= 1.0  # inside the window: no border padding is ever read


def test_foreshortened_batches_keep_photo_mask_and_maps_together() -> None:
    codec = SpaceToDepthCodec(4)
    gen = torch.Generator().manual_seed(0)
    crop_cells, strongest = 8, 0.5
    augment = MapAugment(foreshorten=strongest)
    source = augment.source_cells(crop_cells)
    b, edge = 8, source * 4
    albedo = torch.rand(b, 3, edge // 8, edge // 8, generator=gen).repeat_interleave(8, -1).repeat_interleave(8, -2)
    mask = torch.ones(b, 1, source, source)
    mask[:, :, :, : source // 2] = 0  # the left half masked out
    pixel_mask = torch.nn.functional.interpolate(mask, scale_factor=4)
    photo = (albedo * 2 - 1) * pixel_mask  # the photo is its albedo where the region is
    maps = [albedo * 2 - 1, torch.nn.functional.normalize(torch.randn(b, 3, edge, edge), dim=1)]
    maps += [torch.zeros(b, 3, edge, edge), torch.zeros(b, 3, edge, edge)]
    batch = {
        "latents": torch.cat([codec.encode(m) for m in maps], dim=1),
        "cond": codec.encode(photo),
        "cond_mask": mask,
        "ref": codec.encode(photo),
        "ref_mask": mask,
    }
    out = augment_batch(batch, codec, augment, torch.Generator().manual_seed(1), crop_cells=crop_cells)
    c = codec.latent_channels
    new_albedo, new_photo = codec.decode(out["latents"][:, :c]), codec.decode(out["cond"])
    new_mask = torch.nn.functional.interpolate(out["cond_mask"], scale_factor=4)
    assert out["latents"].shape[-1] == crop_cells and out["cond_mask"].shape[-1] == crop_cells
    assert torch.equal(out["ref"], batch["ref"])  # the whole photo is left as it is
    inside = new_mask == 1
    assert torch.allclose(new_photo[inside.expand_as(new_photo)], new_albedo[inside.expand_as(new_albedo)], atol=1e-5)
    normals = codec.decode(out["latents"][:, c : 2 * c])
    assert torch.allclose(normals.norm(dim=1), torch.ones(1), atol=1e-4)
    centred = [torch.equal(new_albedo[i], fs.centre(maps[0][i], crop_cells * 4)) for i in range(b)]
    assert 0 < sum(centred) < b  # about half are squeezed, the others the window's centre as it was
    for i in range(b):
        # The mask's edge moved with the photo's: the region's share of the crop is the same in both.
        region = (new_photo[i].abs().sum(0) > 0).float().mean()
        assert abs(float(region) - float(out["cond_mask"][i].mean())) < 0.08
