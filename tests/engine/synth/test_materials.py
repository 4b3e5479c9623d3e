"""Procedural materials: conventions, tileability, consistency of normal and height, determinism, rotation."""

from __future__ import annotations

import math

import pytest
import torch

from mate_engine.synth import noise
from mate_engine.synth.materials import FAMILIES, procedural_material, rotate_material
from mate_engine.synth.random import SampleRng

from .helpers import smooth_material

torch.set_num_threads(1)
N = 64


@pytest.fixture(scope="module", params=sorted(FAMILIES))
def family_material(request: pytest.FixtureRequest):
    return request.param, procedural_material(SampleRng(11, sorted(FAMILIES).index(request.param)), N, request.param)


def test_there_are_at_least_eight_families() -> None:
    assert len(FAMILIES) >= 8


def test_maps_follow_the_conventions(family_material) -> None:
    family, mat = family_material
    assert mat.family == family and mat.name.startswith(family)
    assert mat.albedo.shape == (3, N, N) and mat.normal.shape == (3, N, N)
    assert mat.roughness.shape == (1, N, N) and mat.height.shape == (1, N, N)
    for t in (mat.albedo, mat.roughness, mat.height):
        assert float(t.min()) >= 0 and float(t.max()) <= 1
    assert float(mat.height.min()) == 0 and float(mat.height.max()) == pytest.approx(1.0)
    assert torch.allclose(mat.normal.norm(dim=0), torch.ones(N, N), atol=1e-5)
    assert float(mat.normal[2].min()) > 0
    maps = mat.to_maps()  # MaterialMaps validates the shapes
    assert maps.albedo.shape == (N, N, 3)
    if family == "metal":
        assert mat.metalness is not None


def test_every_family_tiles(family_material) -> None:
    """The step across the seam is no bigger than the biggest step between neighbouring interior rows (or
    columns): structure may line up with the seam, a discontinuity may not."""
    _, mat = family_material
    for t in (mat.albedo, mat.height, mat.roughness):
        for dim in (-1, -2):
            steps = (t - torch.roll(t, 1, dims=dim)).abs()  # the roll puts the seam at index 0
            other = -2 if dim == -1 else -1
            per_line = steps.mean(dim=(0, other))  # one value per row boundary (or column boundary)
            assert float(per_line[0]) <= 1.1 * float(per_line[1:].max()) + 1e-3


def test_a_texture_that_does_not_tile_fails_the_seam_check() -> None:
    """The check above can fail: a crop of a larger noise field has a visible seam."""
    gen = torch.Generator().manual_seed(0)
    big = noise.value_noise(gen, 128, 8)
    crop = big[:, :48, :48]
    steps = (crop - torch.roll(crop, 1, dims=-1)).abs().mean(dim=(0, 1))
    assert float(steps[0]) > 1.1 * float(steps[1:].max())


def test_normals_come_from_the_height(family_material) -> None:
    """Height and normal agree: the normal's slope points downhill, as derived from the height field."""
    _, mat = family_material
    h = mat.height[0]
    dx = (torch.roll(h, -1, 1) - torch.roll(h, 1, 1)) * 0.5
    dy = (torch.roll(h, -1, 0) - torch.roll(h, 1, 0)) * 0.5
    nx, ny = mat.normal[0], mat.normal[1]
    slope = (dx.abs() + dy.abs()) > 1e-3
    if int(slope.sum()) < 10:
        return
    # OpenGL: n_x opposes d/dx, n_y follows d/drow (rows grow downward, +Y up).
    agreement = (-dx * nx + dy * ny)[slope]
    assert float((agreement > 0).float().mean()) > 0.95


def test_the_same_rng_gives_the_same_material() -> None:
    for family in ("bricks", "metal", "weave"):
        a = procedural_material(SampleRng(3, 4), N, family)
        b = procedural_material(SampleRng(3, 4), N, family)
        c = procedural_material(SampleRng(3, 5), N, family)
        assert torch.equal(a.albedo, b.albedo) and torch.equal(a.height, b.height)
        assert not torch.equal(a.height, c.height)


def test_periodic_noise_wraps_exactly() -> None:
    """Interpolating a lattice tiled twice over twice the texels gives the single tile twice: no seam."""
    lattice = torch.randn(5, 5, generator=torch.Generator().manual_seed(0))
    m1, m2 = noise._bspline_matrix(40, 5, "cpu"), noise._bspline_matrix(80, 10, "cpu")
    once = m1 @ lattice @ m1.T
    twice = m2 @ lattice.repeat(2, 2) @ m2.T
    assert torch.allclose(twice, once.repeat(2, 2), atol=1e-5)
    field = noise.value_noise(torch.Generator().manual_seed(1), 32, 4)[0]
    assert float(field.mean().abs()) < 1e-5 and abs(float(field.std()) - 1) < 1e-4


def test_rotating_by_quarter_turns_permutes_texels_and_turns_normals() -> None:
    mat = smooth_material(16)
    turned = rotate_material(mat, 90.0)
    assert torch.equal(turned.albedo, torch.rot90(mat.albedo, 1, dims=(-2, -1)))
    # A normal that pointed to +X (right) points to +Y (up) after a counter-clockwise quarter turn.
    src = torch.rot90(mat.normal, 1, dims=(-2, -1))
    assert torch.allclose(turned.normal[0], -src[1], atol=1e-6)
    assert torch.allclose(turned.normal[1], src[0], atol=1e-6)
    back = rotate_material(rotate_material(mat, 90.0), -90.0)
    assert torch.allclose(back.normal, mat.normal, atol=1e-6)
    full = rotate_material(mat, 360.0)
    assert torch.allclose(full.albedo, mat.albedo)


def test_a_general_rotation_turns_the_normal_field_with_the_content() -> None:
    mat = smooth_material(64)
    theta = 30.0
    turned = rotate_material(mat, theta)
    # Re-derive normals from the turned height: they must agree with the turned normals.
    derived = noise.height_to_normal(turned.height, 0.08)
    cos = (derived * turned.normal).sum(0)
    inner = cos[8:-8, 8:-8]  # away from the tile border, where the turned tile no longer wraps
    assert float(inner.mean()) > math.cos(math.radians(3))
