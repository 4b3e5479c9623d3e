"""mate_engine.shading: dividing large-scale shading out of an albedo keeps the texture and removes the light."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from mate_engine.maps import linear_to_srgb, srgb_to_linear
from mate_engine.shading import FFT_BLUR_SIGMA, LUMA, blur, divide_out_shading


def texture(h: int = 96, w: int = 128, seed: int = 0) -> np.ndarray:
    """HxWx3 linear albedo: blobs of a few pixels around a mid grey."""
    rng = np.random.default_rng(seed)
    blobs = gaussian_filter(rng.standard_normal((h, w, 3)), (2, 2, 0), mode="wrap")
    return np.clip(0.25 + 0.1 * blobs / blobs.std(), 0.02, 0.98).astype(np.float32)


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

    def ncc(a: np.ndarray, b: np.ndarray) -> float:
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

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
