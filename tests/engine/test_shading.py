"""mate_engine.shading: dividing large-scale shading out of an albedo keeps the texture and removes the light."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.ndimage import gaussian_filter

from mate_engine.maps import linear_to_srgb, srgb_to_linear
from mate_engine.shading import (
    FFT_BLUR_SIGMA,
    LUMA,
    STRUCTURE_SPREAD_FLOOR,
    blur,
    divide_out_shading,
    local_moments,
    matched_moments,
    restandardised,
)


def texture(h: int = 96, w: int = 128, seed: int = 0) -> np.ndarray:
    """HxWx3 linear albedo: blobs of a few pixels around a mid grey."""
    rng = np.random.default_rng(seed)
    blobs = gaussian_filter(rng.standard_normal((h, w, 3)), (2, 2, 0), mode="wrap")
    return np.clip(0.25 + 0.1 * blobs / blobs.std(), 0.02, 0.98).astype(np.float32)


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def column_luminance(srgb: np.ndarray) -> np.ndarray:
    return np.asarray((srgb_to_linear(srgb) @ LUMA).mean(axis=0))


def test_a_light_ramp_is_divided_out_and_the_texture_kept() -> None:
    albedo = texture()
    ramp = np.linspace(0.5, 1.5, albedo.shape[1], dtype=np.float32)[None, :, None]  # light falling off to the left
    photo = linear_to_srgb(np.clip(albedo * ramp, 0, 1))
    out = divide_out_shading(photo, None, sigma=12.0)
    assert out.shape == photo.shape and out.dtype == np.float32 and out.min() >= 0 and out.max() <= 1
    before, after = np.ptp(column_luminance(photo)), np.ptp(column_luminance(out))
    assert after < 0.35 * before  # the ramp is mostly gone
    truth = linear_to_srgb(albedo)
    assert ncc(out, truth) > ncc(photo, truth) + 0.1 and ncc(out, truth) > 0.95
    # the mean brightness stays
    assert abs(float((srgb_to_linear(out) @ LUMA).mean()) - float((srgb_to_linear(photo) @ LUMA).mean())) < 0.05


def test_only_the_region_sets_the_shading() -> None:
    """A black border outside the region is not read as shadow: the region beside it stays as it was, while the same
    photo de-lit with no mask brightens there."""
    albedo = linear_to_srgb(texture())
    mask = np.zeros(albedo.shape[:2], bool)
    mask[:, 32:] = True
    framed = albedo.copy()
    framed[~mask] = 0.0
    near, far = np.s_[:, 32:44], np.s_[:, 96:]  # the region's columns next to the border, and away from it
    with_mask = divide_out_shading(framed, mask, sigma=12.0)
    without = divide_out_shading(framed, None, sigma=12.0)
    assert float(np.abs(with_mask[near] - albedo[near]).mean()) < 0.02
    ratio = lambda m: float(m[near].mean() / m[far].mean())  # noqa: E731
    assert abs(ratio(with_mask) - ratio(albedo)) < 0.03 and ratio(without) > ratio(albedo) + 0.15


def test_wrap_keeps_a_tileable_map_tileable() -> None:
    albedo = texture()
    xx = np.arange(albedo.shape[1])[None, :]
    light = 1 + 0.5 * np.sin(2 * np.pi * xx / albedo.shape[1])[..., None]  # periodic, so the photo tiles
    photo = linear_to_srgb(np.clip(albedo * light, 0, 1).astype(np.float32))
    seam = lambda m: float(np.abs(m[:, 0] - m[:, -1]).mean())  # noqa: E731
    inner = lambda m: float(np.abs(np.diff(m, axis=1)).mean())  # noqa: E731
    wrapped = divide_out_shading(photo, None, sigma=12.0, wrap=True)
    assert seam(wrapped) < 1.5 * inner(wrapped)
    mirrored = divide_out_shading(photo, None, sigma=12.0, wrap=False)
    assert np.abs(wrapped - mirrored)[:, :4].mean() > 1e-3  # the two differ where the edges meet


def test_a_wide_blur_through_the_fft_is_the_mirrored_gaussian() -> None:
    """Above FFT_BLUR_SIGMA the blur convolves through the FFT: the same as the direct filter."""
    x = np.random.default_rng(1).random((90, 130))
    for sigma in (FFT_BLUR_SIGMA + 0.5, 30.0, 200.0):  # 200: the padding is wider than the image
        np.testing.assert_allclose(blur(x, sigma), gaussian_filter(x, sigma, mode="reflect"), atol=1e-9)


def test_far_outside_a_small_region_the_result_stays_finite() -> None:
    """Pixels beyond the blur's reach of the region (4 sigmas) have no shading to divide by: they come back finite
    and in [0, 1], with no division warning, and the region is de-lit as before."""
    albedo = linear_to_srgb(texture(160, 160))
    mask = np.zeros(albedo.shape[:2], bool)
    mask[:24, :24] = True  # the far corner is about 190 px away: beyond 4 x 12 px
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = divide_out_shading(albedo, mask, sigma=12.0)
    assert np.isfinite(out).all() and out.min() >= 0.0 and out.max() <= 1.0
    region_only = divide_out_shading(albedo[:24, :24], None, sigma=12.0)
    assert float(np.abs(out[:24, :24] - region_only).mean()) < 0.01


def test_restandardising_removes_slow_light_that_scales_or_adds() -> None:
    """Light falling off across the texture (it scales it) and a reflection brightening it from top to bottom (it
    adds to it, as a glossy surface's does): dividing the luminance out leaves the texture's contrast low where the
    reflection is bright, which costs the correlation with the albedo; restandardising takes off both."""
    rng = np.random.default_rng(0)
    blobs = gaussian_filter(rng.standard_normal((128, 128, 3)), (1, 1, 0), mode="wrap")
    albedo = np.clip(0.25 + 0.1 * blobs / blobs.std(), 0.02, 0.98)
    ramp = np.linspace(0.0, 1.0, 128)
    photo = np.clip(albedo * (0.6 + 0.6 * ramp[None, :, None]) + 0.5 * ramp[:, None, None], 0.0, 1.0)
    mask = np.ones(albedo.shape[:2], bool)
    out = restandardised(photo, mask, 8.0)
    assert out.shape == photo.shape and out.min() >= 0.0 and out.max() <= 1.0
    divided = srgb_to_linear(divide_out_shading(linear_to_srgb(photo.astype(np.float32)), None, 8.0))
    for c in range(3):
        assert ncc(out[..., c], albedo[..., c]) > 0.97
        assert ncc(out[..., c], albedo[..., c]) > ncc(divided[..., c], albedo[..., c]) + 0.02
    mean, spread = local_moments(out, mask, 8.0)
    assert float(np.ptp(mean[24:-24, 24:-24])) < 0.03 and float(np.ptp(spread[24:-24, 24:-24])) < 0.03


def test_restandardising_sets_the_level_it_is_given_and_keeps_a_plain_patch_plain() -> None:
    albedo = texture(96, 96).astype(np.float64)
    mask = np.ones(albedo.shape[:2], bool)
    plain = albedo.copy()
    plain[:, :48] = 0.3 + 0.002 * (albedo[:, :48] - albedo[:, :48].mean())  # nearly flat on the left
    out = restandardised(plain, mask, 6.0)
    # the plain half's faint spread is stretched by at most 1 / STRUCTURE_SPREAD_FLOOR, not to the texture's
    for c in range(3):
        gain = out[:, 4:24, c].std() / plain[:, 4:24, c].std()
        assert gain <= 1.05 / STRUCTURE_SPREAD_FLOOR and out[:, 4:24, c].std() < 0.1 * out[:, 72:92, c].std()
    level = (np.full_like(albedo, 0.1), np.full_like(albedo, 0.02))
    dark = restandardised(albedo, mask, 6.0, level=level)
    assert abs(float(dark.mean()) - 0.1) < 0.01 and abs(float(dark.std()) - 0.02) < 0.008
    assert ncc(dark, albedo) > 0.9


def test_matched_moments_takes_the_references_level_and_contrast_and_keeps_the_shape() -> None:
    x = texture(64, 64, seed=1).astype(np.float64)
    reference = 0.6 + 0.3 * (texture(64, 64, seed=2).astype(np.float64) - 0.25)
    mask = np.zeros(x.shape[:2], bool)
    mask[8:56, 4:40] = True
    out = matched_moments(x, reference, mask)
    for c in range(3):
        assert abs(out[..., c][mask].mean() - reference[..., c][mask].mean()) < 1e-9
        assert abs(out[..., c][mask].std() - reference[..., c][mask].std()) < 1e-9
        assert ncc(out[..., c][mask], x[..., c][mask]) > 1 - 1e-9  # one affine map: the shape is x's
    flat = matched_moments(np.full_like(x, 0.4), reference, mask)  # nothing to stretch: the reference's mean
    np.testing.assert_allclose(flat[..., 0][mask], reference[..., 0][mask].mean())
