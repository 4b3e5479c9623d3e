"""identity and classical: valid maps in the conventions, and the classical one does what it claims."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from mate_engine.evaluation.baselines import classical_maps, identity_maps
from mate_engine.maps import SEAM_MIN_PX, SEAM_REACH, make_seamless, srgb_to_linear


def lit_bumps(size: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bumpy grey surface (height) lit by a strong left-to-right ramp: (photo HxWx3 sRGB, height, ramp)."""
    rng = np.random.default_rng(0)
    height = gaussian_filter(rng.random((size, size)), 2.0)
    height = (height - height.min()) / (height.max() - height.min())
    ramp = np.linspace(0.3, 1.0, size)[None, :].repeat(size, 0)
    albedo_linear = 0.25 + 0.5 * height  # cavities (low) are darker, as shadowing makes them
    photo_linear = np.clip(albedo_linear * ramp, 0, 1)
    photo = np.where(photo_linear <= 0.0031308, photo_linear * 12.92, 1.055 * photo_linear ** (1 / 2.4) - 0.055)
    return np.repeat(photo[..., None], 3, -1).astype(np.float32), height.astype(np.float32), ramp


def test_identity_is_the_crop_and_flat_maps() -> None:
    photo, _, _ = lit_bumps(32)
    mask = np.zeros((32, 32), bool)
    mask[4:28, 4:28] = True
    maps = identity_maps(photo, mask)
    np.testing.assert_allclose(maps.albedo[mask], photo[mask])
    np.testing.assert_allclose(maps.albedo[~mask], np.broadcast_to(photo[mask].mean(0), maps.albedo[~mask].shape))
    assert np.all(maps.normal[..., 2] == 1) and np.all(maps.roughness == 0.5) and np.all(maps.height == 0)


def test_classical_removes_the_lighting_ramp() -> None:
    photo, _, _ = lit_bumps()
    maps = classical_maps(photo)
    lum_in = srgb_to_linear(photo)[..., 0]
    lum_out = srgb_to_linear(maps.albedo)[..., 0]
    # left/right brightness ratio: the ramp makes it ~0.3 in the photo; de-lit it should be near 1
    ratio_in = lum_in[:, :16].mean() / lum_in[:, -16:].mean()
    ratio_out = lum_out[:, :16].mean() / lum_out[:, -16:].mean()
    assert ratio_in < 0.45 and 0.7 < ratio_out < 1.3


def test_classical_height_follows_the_relief_and_maps_are_valid() -> None:
    photo, height, _ = lit_bumps()
    maps = classical_maps(photo)
    corr = np.corrcoef(maps.height.ravel(), height.ravel())[0, 1]
    assert corr > 0.5
    assert np.allclose(np.linalg.norm(maps.normal, axis=-1), 1, atol=1e-4)
    assert maps.roughness.min() >= 0 and maps.roughness.max() <= 1
    assert maps.height.min() >= 0 and maps.height.max() <= 1
    assert maps.normal[..., :2].std() > 0.01  # not flat


def test_classical_accepts_an_empty_mask_and_a_partial_one() -> None:
    photo, _, _ = lit_bumps(40)
    assert classical_maps(photo, np.zeros((40, 40), bool)).albedo.shape == (40, 40, 3)
    mask = np.zeros((40, 40), bool)
    mask[10:30, 5:35] = True
    assert np.isfinite(classical_maps(photo, mask).albedo).all()


def test_classical_fills_outside_the_region_with_its_mean() -> None:
    # the photo under a ramp, a region that leaves a band: outside it every map is the region's mean (a flat
    # normal), not the fill divided by light extrapolated from the region; inside, the ramp is still taken out
    photo, _, _ = lit_bumps(48)
    mask = np.zeros((48, 48), bool)
    mask[8:40, 4:44] = True
    maps = classical_maps(photo, mask)
    for name in ("albedo", "roughness", "height"):
        x = getattr(maps, name)
        np.testing.assert_allclose(x[~mask], np.broadcast_to(x[mask].mean(0), x[~mask].shape), atol=1e-6)
        assert float(np.ptp(x[mask])) > 0.05, name
    np.testing.assert_array_equal(maps.normal[~mask], np.broadcast_to((0.0, 0.0, 1.0), maps.normal[~mask].shape))
    lum = srgb_to_linear(maps.albedo)[..., 0]
    assert 0.7 < lum[8:40, 4:18].mean() / lum[8:40, 30:44].mean() < 1.3


def seam_and_rows(x: np.ndarray, axis: int) -> tuple[float, np.ndarray]:
    """(mean step across the wrap-around between the last and the first line, mean step between neighbouring lines)
    along `axis` of an HxW(xC) map."""
    lines = np.moveaxis(np.asarray(x, np.float64), axis, 0).reshape(x.shape[axis], -1)
    return float(np.abs(lines[0] - lines[-1]).mean()), np.abs(np.diff(lines, axis=0)).mean(axis=1)


def lit_texture() -> np.ndarray:
    """A 150x200 random texture under a ramp in both directions: far from tileable as it is."""
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:150, 0:200]
    texture = gaussian_filter(rng.random((150, 200)), 2.0)
    texture = (texture - texture.min()) / np.ptp(texture)
    photo = (0.2 + 0.6 * texture) * (0.4 + 0.6 * x / 200) * (0.6 + 0.4 * y / 150)
    return np.repeat(photo[..., None], 3, -1).astype(np.float32)


def test_classical_honours_size_and_tileable() -> None:
    photo = lit_texture()
    mask = np.zeros((150, 200), bool)
    mask[10:140, 20:190] = True
    tiled = classical_maps(photo, mask, size=96, tileable=True)
    plain = classical_maps(photo, mask, size=96, tileable=False)
    for maps in (tiled, plain):
        assert maps.size == (96, 96) and maps.albedo.shape == (96, 96, 3)
    for name in ("albedo", "normal", "roughness", "height"):
        for axis in (0, 1):
            seam, rows = seam_and_rows(getattr(tiled, name), axis)
            # Opposite edges continue each other: the step across the seam is an ordinary step of the map.
            assert seam <= rows.max() and seam <= 1.5 * np.median(rows), (name, axis, seam, np.median(rows))
            seam, rows = seam_and_rows(getattr(plain, name), axis)
            assert seam > 1.5 * np.median(rows), (name, axis)  # the measure sees the seam of the untreated maps
    assert tiled.albedo.std() > 0.5 * plain.albedo.std()  # the blend keeps the texture's contrast


def test_classical_tileable_maps_are_its_untiled_maps_made_seamless_near_the_ends() -> None:
    """As the diffusion engine's: an irregular region's flat fill is not taken for material, so away from the ends
    (beyond the seam step's reach) the tileable maps are the untiled ones."""
    photo = lit_texture()
    mask = np.hypot(*(np.mgrid[0:150, 0:200] - np.array([75, 100])[:, None, None])) < 70  # a disc: letterboxed
    mask[:, :40] = True  # and a band from the top edge to the bottom one: the columns wrap, so get a seam step
    tiled = classical_maps(photo, mask, tileable=True)
    plain = classical_maps(photo, mask, tileable=False)
    reach = int(max(SEAM_MIN_PX, SEAM_REACH * 200)) + 1
    inner = np.zeros_like(mask)
    inner[reach:-reach, reach:-reach] = True
    inner &= mask  # the fill outside is the region's mean, which the seam step moves a little
    for name in ("albedo", "normal", "roughness", "height"):
        np.testing.assert_allclose(getattr(tiled, name)[inner], getattr(plain, name)[inner], atol=1e-5, err_msg=name)
        seam, rows = seam_and_rows(getattr(tiled, name)[:, :40], 0)
        assert seam <= 1.5 * np.median(rows), (name, seam, np.median(rows))


def test_make_seamless_wraps_without_a_step() -> None:
    photo = lit_texture()
    out = make_seamless(photo)
    assert out.shape == photo.shape and out.dtype == np.float32
    for axis in (0, 1):
        seam, rows = seam_and_rows(out, axis)
        assert seam <= 1.5 * np.median(rows)


def test_the_classical_engine_notes_a_tile_its_region_does_not_fill() -> None:
    """The classical engine works on the centred square of the region's bounding box: an irregular region leaves
    flat fill in a tileable tile, and the result says so as the diffusion engine's does; a full region does not."""
    from mate_engine.evaluation.baselines import run_classical
    from mate_engine.extraction import ExtractOptions
    from mate_engine.geometry.inputs import RectifyRequest

    rng = np.random.default_rng(5)
    photo = (rng.random((40, 40, 3)) * 255).astype(np.uint8)
    disc = np.hypot(*np.mgrid[-20:20, -20:20]) < 18
    result = run_classical(RectifyRequest(image=photo, mask=disc, mode="none"), ExtractOptions(size=32))
    engine = result.info.extra["engine"]
    assert 0.75 < engine["region_share"] < 0.9 and engine["tile_note"] in result.notes
    full = run_classical(RectifyRequest(image=photo, mask=np.ones_like(disc), mode="none"), ExtractOptions(size=32))
    assert full.info.extra["engine"]["region_share"] == 1.0 and full.info.extra["engine"]["tile_note"] is None
    assert not any("of the tile" in n for n in full.notes)
