"""Noise rolling helpers, windows and their blend, circular padding, seamless decoding, the seam measure."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from mate_engine.models.codec import SmallAutoencoder, codec_preset
from mate_engine.sampling.tiling import (
    blend_windows,
    circular_padding,
    decode_latents,
    roll,
    seam_ratio,
    torus_starts,
    torus_windows,
    unroll,
    window_spans,
)


@pytest.fixture(scope="module")
def codec() -> SmallAutoencoder:
    torch.manual_seed(1)
    return SmallAutoencoder(codec_preset("tiny")).eval()


def smooth_periodic(c: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """1xCxhxw: a few low-frequency waves that wrap around exactly."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    out = torch.zeros(1, c, h, w)
    for _ in range(3):
        fy, fx = torch.randint(0, 3, (2, 1, c, 1, 1), generator=g)
        phase = torch.rand(1, c, 1, 1, generator=g) * 2 * math.pi
        out += torch.cos(2 * math.pi * (fy * yy / h + fx * xx / w) + phase)
    return out


def test_roll_and_unroll_are_inverse() -> None:
    x = torch.randn(1, 2, 6, 9)
    assert torch.equal(unroll(roll(x, (4, 7)), (4, 7)), x)
    assert torch.equal(roll(x, (1, 0))[..., 1, :], x[..., 0, :])


@pytest.mark.parametrize(("length", "window", "overlap", "align"), [(64, 32, 4, 4), (100, 30, 6, 2), (16, 32, 4, 4)])
def test_window_spans_cover_with_overlap(length: int, window: int, overlap: int, align: int) -> None:
    spans = window_spans(length, window, overlap, align)
    assert spans[0][0] == 0 and spans[-1][1] == length
    assert len(spans) == max(1, math.ceil(length / window))
    for (s0, e0), (s1, _) in itertools.pairwise(spans):
        assert e0 - s1 >= overlap - align  # neighbours share about `overlap`
        assert s1 % align == 0 and (e0 - s0) % align == 0
        assert e0 - s0 <= window + overlap + align


def test_blend_windows_reproduces_pointwise_functions() -> None:
    x = torch.randn(1, 3, 40, 56)
    whole = x * 2 + 1
    windowed = blend_windows(lambda xw, sy, sx: xw * 2 + 1, x, window=16, overlap=4, align=4)
    assert torch.allclose(windowed, whole, atol=1e-5)
    calls: list[tuple[tuple[int, int], tuple[int, int]]] = []
    blend_windows(lambda xw, sy, sx: calls.append((sy, sx)) or xw, x, window=16, overlap=4, align=4)
    assert len(calls) == 3 * 4


@pytest.mark.parametrize(("length", "window", "overlap", "align"), [(128, 24, 8, 4), (100, 30, 6, 2), (40, 16, 4, 4)])
def test_torus_starts_go_round_with_overlap(length: int, window: int, overlap: int, align: int) -> None:
    starts = torus_starts(length, window, overlap, align)
    gaps = [b - a for a, b in itertools.pairwise([*starts, starts[0] + length])]  # the last gap wraps around
    assert all(s % align == 0 for s in starts)
    assert all(0 < g <= window - overlap + align for g in gaps)


def test_torus_windows_reproduce_pointwise_functions_and_tile_without_a_seam() -> None:
    x = smooth_periodic(8, 48, 64)
    assert torch.allclose(torus_windows(lambda xw: xw * 2 + 1, x, 16, 4, 4), x * 2 + 1, atol=1e-5)
    # A zero-padded convolution, as a crop-trained network is: alone over the whole tile it breaks at the wrap;
    # over windows laid on the torus every window is an ordinary crop and the blend wraps around.
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(8, 8, 5, padding=2)
    with torch.no_grad():
        whole = conv(x)
        windowed = torus_windows(conv, x, 16, 6, 4)
    assert seam_ratio(whole) > 1.5
    assert seam_ratio(windowed) <= 1.1
    with pytest.raises(ValueError, match="larger input"):
        torus_windows(conv, x, 48, 4, 4)


def test_circular_padding_makes_convolution_roll_equivariant() -> None:
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(3, 3, 3, padding=1)
    x = torch.randn(1, 3, 12, 12)
    with circular_padding(conv):
        assert torch.allclose(conv(roll(x, (5, 3))), roll(conv(x), (5, 3)), atol=1e-6)
    assert conv.padding_mode == "zeros"  # restored
    assert not torch.allclose(conv(roll(x, (5, 3))), roll(conv(x), (5, 3)), atol=1e-3)


def test_seamless_decode_of_a_periodic_latent_is_periodic(codec: SmallAutoencoder) -> None:
    tile = torch.randn(1, 4, 8, 8)
    with torch.no_grad():
        one = decode_latents(codec, tile, seamless=True)
        two = decode_latents(codec, tile.repeat(1, 1, 2, 2), seamless=True)
    assert two.shape == (1, 3, 64, 64)
    for qy in (0, 32):
        for qx in (0, 32):
            assert torch.allclose(two[..., qy : qy + 32, qx : qx + 32], one, atol=1e-4)


def test_seamless_decode_removes_the_border_seam(codec: SmallAutoencoder) -> None:
    z = smooth_periodic(4, 16, 16)
    with torch.no_grad():
        seamless = decode_latents(codec, z, seamless=True)
        plain = decode_latents(codec, z, seamless=False)
    assert seam_ratio(seamless, period=4) <= 1.1
    assert seam_ratio(plain, period=4) >= 1.5


def test_windowed_decode_matches_shape_and_stays_seamless(codec: SmallAutoencoder) -> None:
    z = smooth_periodic(4, 40, 40, seed=2)
    with torch.no_grad():
        whole = decode_latents(codec, z, seamless=True)
        windowed = decode_latents(codec, z, seamless=True, window=48, overlap=4, margin=16)
        plain_windowed = decode_latents(codec, z, seamless=False, window=48, overlap=4, margin=16)
    assert windowed.shape == whole.shape == plain_windowed.shape == (1, 3, 160, 160)
    assert seam_ratio(windowed, period=4) <= 1.1
    assert seam_ratio(plain_windowed, period=4) >= 1.5
    # Windows see their own GroupNorm statistics, so they approximate the one-pass decode rather than equal it.
    assert (windowed - whole).abs().mean() < 0.25 * whole.abs().mean()


def test_seam_ratio_measures_the_wrap() -> None:
    periodic = smooth_periodic(64, 32, 32)  # many channels: the ratio is a mean, one wave alone is a noisy sample
    assert 0.95 <= seam_ratio(periodic) <= 1.05
    ramp = torch.linspace(0, 1, 32).expand(1, 1, 32, 32)  # jumps from 1 back to 0 across the wrap
    assert seam_ratio(ramp) > 10
