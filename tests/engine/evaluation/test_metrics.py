"""The evaluation measures behave as their definitions say."""

from __future__ import annotations

import numpy as np

from mate_engine.evaluation.metrics import (
    compare_maps,
    normal_angular_error,
    radial_log_spectrum,
    spectrum_distance,
    ssim,
    stats_distance,
    structure_ncc,
)
from mate_engine.maps import MaterialMaps, normal_from_height


def texture(seed: int, size: int = 64, smooth: float = 2.0) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    x = gaussian_filter(np.random.default_rng(seed).random((size, size)), smooth, mode="wrap")
    return ((x - x.min()) / (x.max() - x.min())).astype(np.float32)


def material(seed: int) -> MaterialMaps:
    h = texture(seed)
    return MaterialMaps(
        albedo=np.stack([h, 0.5 * h, 1 - h], -1),
        normal=normal_from_height(h, 3.0),
        roughness=0.2 + 0.6 * texture(seed + 1),
        height=h,
    )


def test_identical_maps_score_perfectly() -> None:
    m = material(0)
    scores = compare_maps(m, m)
    for name, row in scores.items():
        assert abs(row["ssim"] - 1) < 1e-6 and row["stats"] < 1e-9 and row["spectrum"] < 1e-9, name
    assert scores["normal"]["angular_deg"] < 1e-3


def test_shift_leaves_distribution_measures_but_not_ssim() -> None:
    a = texture(1)[..., None]
    shifted = np.roll(a, (17, 9), axis=(0, 1))
    assert stats_distance(shifted, a) < 1e-9
    assert spectrum_distance(shifted, a) < 0.2  # the window changes a little, the spectrum's shape stays
    assert ssim(shifted, a) < 0.5
    other = texture(2)[..., None]
    assert spectrum_distance(other, a) < 0.3  # same process, another draw
    coarse = texture(3, smooth=6.0)[..., None]
    assert spectrum_distance(coarse, a) > 1.0  # another scale of detail


def test_stats_distance_sees_brightness_and_contrast() -> None:
    a = texture(4)[..., None]
    assert abs(stats_distance(a * 0.5, a) - np.mean([0.5 * a.mean(), 0.5 * a.std(), 0.5 * a.mean()])) < 0.01
    assert stats_distance(np.full_like(a, a.mean()), a) > 0.05


def test_spectrum_is_size_independent_and_flat_maps_are_far() -> None:
    small, large = texture(5, 64, 1.0), texture(5, 128, 2.0)
    assert radial_log_spectrum(small).shape == radial_log_spectrum(large).shape
    flat = np.full((64, 64, 1), 0.5, np.float32)
    assert spectrum_distance(flat, small[..., None]) > 2.0


def test_normal_angular_error_in_degrees() -> None:
    up = np.zeros((4, 4, 3), np.float32)
    up[..., 2] = 1
    tilted = np.zeros_like(up)
    tilted[..., 0], tilted[..., 2] = np.sin(np.radians(30)), np.cos(np.radians(30))
    assert abs(normal_angular_error(tilted, up) - 30.0) < 1e-3


def test_compare_resizes_prediction_to_truth() -> None:
    truth = material(6)
    pred = MaterialMaps.flat(32, 32)
    scores = compare_maps(pred, truth)
    assert set(scores) == {"albedo", "normal", "roughness", "height"}
    assert scores["normal"]["angular_deg"] > 1.0


def test_structure_ncc_needs_the_right_things_in_the_right_place() -> None:
    truth = material(3)
    same = compare_maps(truth, truth)
    assert all(same[name]["ncc"] > 0.999 for name in ("albedo", "normal", "roughness", "height"))
    flat = np.full((64, 64, 1), 0.4, np.float32)
    assert structure_ncc(flat, truth.height[..., None]) == 0.0  # a constant has no structure
    # A texture of the same kind and grain, elsewhere: statistics near perfect, structure near none.
    other = texture(11)[..., None]
    assert abs(structure_ncc(other, truth.height[..., None])) < 0.2
    assert stats_distance(other, truth.height[..., None]) < 0.1
    shifted = np.roll(truth.height, 16, axis=1)[..., None]
    assert (
        abs(structure_ncc(shifted, truth.height[..., None]))
        < 0.2
        < structure_ncc(truth.height[..., None] * 0.5, truth.height[..., None])
    )
    # Normals: only X and Y are compared (Z of a bumpy normal is nearly constant).
    normal = truth.normal * 0.5 + 0.5
    assert structure_ncc(normal, normal, (0, 1)) > 0.999
