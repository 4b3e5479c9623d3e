"""Tiny in-memory data for the training tests (no synth folder, no real data)."""

from __future__ import annotations

import pytest
import torch

from mate_engine.training.data import TensorBank

# The CI machine has 2 shared cores: one thread per test process avoids oversubscription (measured 8x faster).
torch.set_num_threads(1)


def textured_planes(n: int, size: int, seed: int = 0) -> TensorBank:
    """n tilted planes carrying a stripe texture: image, depth (the plane), mask, and matching material maps."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
    rows: dict[str, list[torch.Tensor]] = {
        k: [] for k in ("image", "depth", "mask", "albedo", "normal", "roughness", "height")
    }
    for _ in range(n):
        a, b, f = (
            torch.rand(3, generator=g) * torch.tensor([1.6, 1.6, 8.0]) + torch.tensor([-0.8, -0.8, 4.0])
        ).tolist()
        depth = 1.5 + a * xx + b * yy
        height = 0.5 + 0.5 * torch.sin(xx * f * 6.28) * torch.sin(yy * f * 6.28)
        color = torch.rand(3, 1, 1, generator=g)
        albedo = (0.3 + 0.6 * color * height).clamp(0, 1)
        rows["image"].append((albedo / depth * 1.2).clamp(0, 1))
        rows["depth"].append(depth[None])
        rows["mask"].append(torch.ones(1, size, size))
        rows["albedo"].append(albedo)
        normal = torch.stack([-(height - height.roll(1, 1)), height - height.roll(1, 0), torch.ones_like(height)])
        rows["normal"].append(torch.nn.functional.normalize(normal, dim=0))
        rows["roughness"].append((0.3 + 0.4 * height)[None])
        rows["height"].append(height[None])
    return TensorBank({k: torch.stack(v) for k, v in rows.items()})


@pytest.fixture()
def planes() -> TensorBank:
    return textured_planes(6, 32)
