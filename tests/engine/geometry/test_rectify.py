"""Rectification on analytically rendered planes: the result of a regular dot grid must be an affine copy of it.

The residual is what an affine fit lattice -> dot centroids leaves, in grid spacings (plane_scene.lattice_residual).
"""

import warnings

import cv2
import numpy as np
import pytest

from mate_engine.errors import InputError
from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.plane_scene import PlaneScene, dot_centroids, lattice_residual
from mate_engine.geometry.rectify import (
    MAX_OUTPUT_EDGE,
    capped_size,
    fill_holes,
    quad_aspect,
    quad_homography,
    rectify_depth,
    rectify_quad,
    rectify_request,
    splat_nearest,
)
from tests.engine.geometry.conftest import WALL_QUAD, quad_coverage, relative_from_metric, true_relative_shift


def request_for(scene: PlaneScene, **kw) -> RectifyRequest:
    fields = {"image": scene.image, "mask": scene.hit.copy(), "fov_deg": scene.intrinsics.fov_deg}
    fields.update(kw)
    return RectifyRequest(**fields)


def lattice_axes(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """2x2: the fitted affine map's columns (pixel step per lattice step in i and in j)."""
    centroids, idx = dot_centroids(image, mask)
    design = np.c_[idx, np.ones(len(idx))]
    coef, *_ = np.linalg.lstsq(design, centroids, rcond=None)
    return coef[:2].T


def test_photo_itself_is_far_from_affine(tilted_scene: PlaneScene) -> None:
    # the measure can fail: the unrectified photo of the tilted grid is strongly non-affine
    assert lattice_residual(tilted_scene.image).rms > 0.5


def test_metric_depth_rectifies_to_a_similar_copy(tilted_scene: PlaneScene) -> None:
    result = rectify_request(request_for(tilted_scene, depth=tilted_scene.depth, depth_mode="metric"))
    assert result.method == "depth" and result.d_shift is None
    fit = lattice_residual(result.image, result.mask)
    assert fit.count >= 60
    assert fit.rms < 0.02
    # projecting onto the plane (not dropping Z) keeps the true aspect: the lattice steps are equal and orthogonal
    axes = lattice_axes(result.image, result.mask)
    ni, nj = np.linalg.norm(axes, axis=0)
    assert ni / nj == pytest.approx(1.0, abs=0.02)
    assert abs(axes[:, 0] @ axes[:, 1]) / (ni * nj) < 0.02


def test_relative_depth_with_auto_shift_finds_the_true_shift(steep_scene: PlaneScene) -> None:
    relative = relative_from_metric(steep_scene.depth, steep_scene.hit)
    result = rectify_request(request_for(steep_scene, depth=relative, depth_mode="relative", d_shift="auto"))
    truth = true_relative_shift(steep_scene.depth, steep_scene.hit)
    assert result.d_shift == pytest.approx(truth, rel=0.05)
    assert lattice_residual(result.image, result.mask).rms < 0.05


def test_paper_shift_leaves_perspective_that_auto_removes(steep_scene: PlaneScene) -> None:
    relative = relative_from_metric(steep_scene.depth, steep_scene.hit)
    fixed = rectify_request(request_for(steep_scene, depth=relative, depth_mode="relative", d_shift=0.8))
    auto = rectify_request(request_for(steep_scene, depth=relative, depth_mode="relative", d_shift="auto"))
    fixed_rms = lattice_residual(fixed.image, fixed.mask).rms
    auto_rms = lattice_residual(auto.image, auto.mask).rms
    assert fixed_rms > 0.1
    assert auto_rms < fixed_rms / 3


def test_disparity_of_a_plane_fixes_no_shift_and_says_so(tilted_scene: PlaneScene) -> None:
    disparity = np.where(tilted_scene.hit, 3.0 * tilted_scene.disparity() + 0.5, 0).astype(np.float32)
    result = rectify_request(request_for(tilted_scene, depth=disparity, depth_mode="disparity", d_shift="auto"))
    assert result.method == "depth" and result.d_shift == pytest.approx(0.8)
    assert any("d_shift auto" in n for n in result.notes)


def test_disparity_with_its_true_shift_is_exact(tilted_scene: PlaneScene) -> None:
    inv = tilted_scene.disparity()[tilted_scene.hit]
    truth = float(inv.min() / (inv.max() - inv.min()))  # 1/Z proportional to disp' + truth
    disparity = np.where(tilted_scene.hit, tilted_scene.disparity(), 0).astype(np.float32)
    result = rectify_request(request_for(tilted_scene, depth=disparity, depth_mode="disparity", d_shift=truth))
    assert lattice_residual(result.image, result.mask).rms < 0.02


def test_quad_is_exact_and_keeps_the_true_aspect(tilted_scene: PlaneScene) -> None:
    quad = tilted_scene.quad(1.0, 0.75)  # a 4:3 rectangle on the plane
    result = rectify_request(request_for(tilted_scene, quad=quad))
    assert result.method == "quad" and result.mask.all()
    h, w = result.mask.shape
    assert w / h == pytest.approx(4 / 3, rel=0.02)
    assert quad_aspect(quad, tilted_scene.intrinsics) == pytest.approx(4 / 3, rel=1e-6)
    assert lattice_residual(result.image, result.mask).rms < 0.01


def test_a_quad_on_the_materials_edge_takes_nothing_from_beyond_it() -> None:
    """A quad clicked on the outline of a dark material on a white wall, whose pixels along the outline are part
    wall: the quad less that outline fills the output to its outer corners, so the output's border rows and
    columns are the material's (a tileable output would repeat a sliver of the wall as a line along its wrap)."""
    height, width, quad = 240, 320, WALL_QUAD
    inside = quad_coverage(height, width, quad)
    photo = (255.0 - inside * (255.0 - 40.0)).repeat(3, axis=-1)  # material 40, wall 255, edges mixed
    result = rectify_quad(photo.astype(np.uint8), quad, Intrinsics.resolve(width, height, 60.0))
    material = 40.0 / 255.0
    borders = [result.image[0], result.image[-1], result.image[:, 0], result.image[:, -1]]
    # Sampled on the quad's edge the worst border is 0.43 above the material's level; with the quad's corners at
    # the output's outer corners but the outline kept, 0.18 above (its mixed pixels).
    assert max(float(np.mean(b)) for b in borders) < material + 0.02
    assert float(np.mean(result.image[2:-2, 2:-2])) == pytest.approx(material, abs=0.01)


def test_the_quad_homography_leaves_the_outline_out_and_keeps_the_aspect() -> None:
    """Every border pixel of the output is sampled at least a photo pixel inside the quad, and the map stays the
    quad's exact homography up to a scale about the output's centre (the same on both axes)."""
    quad = WALL_QUAD
    w, h = 190, 150
    to_output = quad_homography(quad, w, h)
    ys, xs = np.mgrid[0:h, 0:w]
    border = (ys == 0) | (ys == h - 1) | (xs == 0) | (xs == w - 1)
    points = np.stack([xs[border], ys[border], np.ones(border.sum())], axis=1) @ np.linalg.inv(to_output).T
    points = points[:, :2] / points[:, 2:]
    edges = np.roll(quad, -1, axis=0) - quad
    inward = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]  # clockwise
    depth = np.einsum("pkc,kc->pk", points[:, None, :] - quad[None], inward).min(axis=1)  # photo pixels inside
    assert depth.min() >= 1.0 - 1e-6 and depth.min() < 2.5
    outer = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32) - 0.5
    exact = cv2.getPerspectiveTransform(quad.astype(np.float32), outer)
    relative = to_output @ np.linalg.inv(exact)
    relative /= relative[2, 2]
    assert relative[0, 0] == pytest.approx(relative[1, 1], rel=1e-6) and abs(relative[0, 1]) < 1e-6
    assert np.abs(relative[2, :2]).max() < 1e-9


def test_quad_area_follows_sample_scale(tilted_scene: PlaneScene) -> None:
    quad = tilted_scene.quad(1.0, 0.75)
    one = rectify_quad(tilted_scene.image, quad, tilted_scene.intrinsics, 1.0)
    two = rectify_quad(tilted_scene.image, quad, tilted_scene.intrinsics, 2.0)
    assert two.mask.size / one.mask.size == pytest.approx(4.0, rel=0.05)


def test_depth_output_has_about_sample_scale_squared_pixels_per_region_pixel(tilted_scene: PlaneScene) -> None:
    for scale in (0.5, 1.0):
        result, _ = rectify_depth(
            tilted_scene.image, tilted_scene.hit, tilted_scene.depth, "metric", tilted_scene.intrinsics, "auto", scale
        )
        assert result.mask.sum() / tilted_scene.hit.sum() == pytest.approx(scale**2, rel=0.1)


def test_mask_is_carried_along_with_its_hole(tilted_scene: PlaneScene) -> None:
    mask = tilted_scene.hit.copy()
    mask[80:112, 110:150] = False  # a hole inside the region: 2.6% of it
    result, _ = rectify_depth(tilted_scene.image, mask, tilted_scene.depth, "metric", tilted_scene.intrinsics)
    outside = (~result.mask).astype(np.uint8)
    _, _, stats, _ = cv2.connectedComponentsWithStats(outside, connectivity=4)
    h, w = result.mask.shape
    x0, y0, bw, bh, area = stats[1:].T
    interior = (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h)
    # exactly one hole, of about the hole's share of the rectified region; nothing else left unfilled inside
    assert interior.sum() == 1
    share = area[interior][0] / (result.mask.sum() + area[interior][0])
    assert share == pytest.approx(32 * 40 / mask.size, rel=0.35)
    assert np.all(result.image[~result.mask] == 0)


def test_auto_mode_picks_quad_then_depth_then_none(tilted_scene: PlaneScene) -> None:
    quad = tilted_scene.quad(1.0, 0.75)
    assert rectify_request(request_for(tilted_scene, quad=quad, depth=tilted_scene.depth)).method == "quad"
    assert rectify_request(request_for(tilted_scene, depth=tilted_scene.depth, depth_mode="metric")).method == "depth"
    none = rectify_request(request_for(tilted_scene))
    assert none.method == "none"
    assert "no depth available: --rectify auto fell back to none" in none.notes


def test_none_is_the_bounding_box_crop(tilted_scene: PlaneScene) -> None:
    mask = np.zeros_like(tilted_scene.hit)
    mask[20:90, 30:200] = True
    result = rectify_request(request_for(tilted_scene, mask=mask, mode="none"))
    assert result.image.shape == (70, 170, 3)
    np.testing.assert_allclose(result.image, tilted_scene.image[20:90, 30:200] / 255.0, atol=1e-6)


def test_depth_mode_without_depth_is_an_input_error(tilted_scene: PlaneScene) -> None:
    with pytest.raises(InputError) as err:
        rectify_request(request_for(tilted_scene, mode="depth"))
    assert err.value.field == "depth"


class ExactDepth:
    """A user's depth provider (the protocol), answering the scene's true depth."""

    name = "exact"
    depth_mode = "metric"

    def __init__(self, depth: np.ndarray) -> None:
        self.depth = depth
        self.calls = 0

    def estimate(self, image: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.depth


def test_depth_provider_is_used_when_no_depth_is_given(tilted_scene: PlaneScene) -> None:
    provider = ExactDepth(tilted_scene.depth)
    result = rectify_request(request_for(tilted_scene), depth_provider=provider)
    assert provider.calls == 1 and result.method == "depth"
    assert lattice_residual(result.image, result.mask).rms < 0.02


def test_splat_nearest_keeps_the_nearest_point() -> None:
    target = np.array([0, 0, 3, 3, 3], np.int64)
    key = np.array([2.0, 1.0, 5.0, 0.5, 9.0], np.float32)
    values = np.array([10, 20, 30, 40, 50], np.uint32)
    out, covered = splat_nearest(target, key, values, 2, 2)
    assert covered.tolist() == [[True, False], [False, True]]
    assert out[0, 0] == 20 and out[1, 1] == 40


@pytest.mark.parametrize("spread", [0.0, 1e-30])
def test_splat_nearest_with_keys_alike_keeps_the_first_point_without_overflow(spread: float) -> None:
    target = np.array([0, 0, 3, 3], np.int64)
    key = np.array([1.0, 1.0 + spread, 1.0, 1.0], np.float32)  # a plane seen head-on: one depth for all
    values = np.array([10, 20, 30, 40], np.uint32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the keys' scale must not overflow (0 * inf is NaN, cast to an integer)
        out, covered = splat_nearest(target, key, values, 2, 2)
    assert covered.tolist() == [[True, False], [False, True]]
    assert out[0, 0] == 10 and out[1, 1] == 30


def test_fill_holes_fills_every_hole_and_keeps_valid_pixels() -> None:
    rng = np.random.default_rng(0)
    image = rng.random((40, 50, 3)).astype(np.float32)
    valid = rng.random((40, 50)) > 0.4
    valid[10:20, 10:25] = False  # a big hole: needs several rounds
    support = np.ones((40, 50), bool)
    support[:, 45:] = False  # outside the support nothing is filled
    filled, now_valid = fill_holes(np.where(valid[..., None], image, 0), valid, support)
    assert now_valid[support].all() and not now_valid[~support & ~valid].any()
    np.testing.assert_array_equal(filled[valid], image[valid])
    # a one-pixel hole takes the mean of its valid 3x3 neighbours (paper eq. 4)
    y, x = next((y, x) for y, x in zip(*np.nonzero(~valid), strict=True) if 25 < y < 38 and 2 < x < 40)
    window = valid[y - 1 : y + 2, x - 1 : x + 2]
    if window.any():
        expected = image[y - 1 : y + 2, x - 1 : x + 2][window].mean(axis=0)
        np.testing.assert_allclose(filled[y, x], expected, rtol=1e-5)


def test_output_edge_is_capped() -> None:
    assert max(capped_size(10000, 300)) == MAX_OUTPUT_EDGE
    assert capped_size(100.4, 50.6) == (100, 51)


def test_intrinsics_matter_for_quad_aspect(tilted_scene: PlaneScene) -> None:
    quad = tilted_scene.quad(1.0, 0.75)
    wrong = Intrinsics.from_fov(256, 192, 100.0)
    assert abs(quad_aspect(quad, wrong) - 4 / 3) > 0.05


def test_the_camera_read_through_is_recorded_with_its_source(tilted_scene: PlaneScene) -> None:
    """material.json's engine.rectify.camera: the field of view given, else the EXIF focal length's, else the
    default; and a different lens reads a quad as a different rectangle."""
    quad = np.array(WALL_QUAD, float)
    given = rectify_request(request_for(tilted_scene, quad=quad, mode="quad", fov_deg=30.0))
    exif = rectify_request(request_for(tilted_scene, quad=quad, mode="quad", fov_deg=None, focal_35mm=24.0))
    default = rectify_request(request_for(tilted_scene, quad=quad, mode="quad", fov_deg=None))
    assert given.camera == {"fov_deg": 30.0, "source": "given"}
    h, w = tilted_scene.hit.shape
    assert exif.camera == {"fov_deg": round(Intrinsics.from_focal_35mm(w, h, 24.0).fov_deg, 2), "source": "exif"}
    assert default.camera == {"fov_deg": 55.0, "source": "default"} and default.record()["camera"] == default.camera
    assert given.image.shape != default.image.shape  # the quad's aspect follows the lens
