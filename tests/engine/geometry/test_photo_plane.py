"""The default geometry path (a photo and a region, no depth): the plane from the photo's straight edges, or the
region untouched with the reason. Measured like the depth paths: a dot grid rendered through the same camera must
come out an affine copy of itself (plane_scene.lattice_residual, grid spacings)."""

import dataclasses
import json
import math
from functools import partial

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.photo_plane import (
    BLOCK_ROUND,
    FOCUS_SPAN,
    MAX_UNCERTAINTY_DEG,
    MIN_BLOCKS,
    MIN_FAMILY_BALANCE,
    SEED,
    TEXTURE_ISOTROPIC,
    CoursePixels,
    CourseProfile,
    CueReading,
    PlaneEstimate,
    Segments,
    TextureFits,
    ThirdCue,
    _dft_power,
    _in_box,
    arbitrated,
    blobs_estimate,
    block_roundness,
    bounded,
    dominant_frequency,
    edge_families,
    either_helps,
    estimate_plane,
    family_span,
    find_vps,
    fit_normal,
    focused_vp,
    frequency_estimate,
    lattice_concentration,
    lines_estimate,
    merge_collinear,
    noise_level,
    plane_axes,
    pool_blocks,
    profile_sharpness,
    region_box,
    region_pixels,
    region_segments,
    resampled_blocks,
    resolved_blocks,
    sharpened,
    texture_estimate,
    texture_shape_costs,
    window_correlations,
)
from mate_engine.geometry.plane_scene import (
    PlaneScene,
    Texture,
    dot_centroids,
    dot_texture,
    framed_rectangle,
    image_texture,
    lattice_residual,
    render_plane,
    tile_texture,
)
from mate_engine.geometry.rectify import (
    OBLIQUE_ADVICE,
    ORIENTATION_SHARE,
    Rectified,
    rectify_by_estimate,
    rectify_default,
    rectify_none,
    rectify_plane,
    rectify_request,
    square_share,
)
from mate_engine.models.codec import letterbox_square
from mate_engine.models.depth_net import BuiltinDepthProvider
from mate_engine.synth.film import FilmSettings, redevelop
from mate_engine.synth.materials import procedural_material
from mate_engine.synth.random import SampleRng

SIZE = (400, 300)
DOTS_ACROSS = 10


def region_of(scene: PlaneScene) -> tuple[float, np.ndarray, np.ndarray]:
    """A material patch framed in the photo: (its half width on the plane, 4x2 corners, HxW bool mask)."""
    half, quad = framed_rectangle(scene)
    mask = np.zeros(scene.image.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(quad * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return half, quad, mask.astype(bool)


def developed(scene: PlaneScene, mask: np.ndarray, film: FilmSettings, seed: int) -> np.ndarray:
    """The scene's photo through the synthetic data's camera (`synth.film.develop`), as bench/rectify_camera.py
    develops it: HxWx3 uint8."""
    return redevelop(scene.image, mask, film, seed)


def estimate_through_camera(
    material: str, tilt: float, yaw: float, fov: float, film: FilmSettings, seed: int
) -> tuple[PlaneEstimate, PlaneScene]:
    """The default path's estimate of a benchmark photo (`bench_photo`) developed through the camera (`developed`),
    and the scene it was rendered from."""
    scene, mask = bench_photo(material, tilt, yaw, fov)
    return estimate_plane(developed(scene, mask, film, seed), mask, scene.intrinsics), scene


def off_deg(est: PlaneEstimate, scene: PlaneScene) -> float:
    """Degrees between the estimate's normal and the scene's plane normal."""
    assert est.normal is not None, est.reason
    return float(np.degrees(np.arccos(min(1.0, abs(float(est.normal @ scene.rotation[:, 2]))))))


def reading(est: PlaneEstimate, cue: str) -> CueReading:
    """The estimate's reading of one cue (it must have been asked)."""
    return next(r for r in est.readings if r.cue == cue)


def grid_like(scene: PlaneScene, tilt: float, yaw: float, half: float) -> PlaneScene:
    """The dot grid through the same camera and plane, DOTS_ACROSS dots across the patch."""
    fov = scene.intrinsics.fov_deg
    return render_plane(*SIZE, dot_texture(2 * half / DOTS_ACROSS), tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov)


@pytest.fixture(scope="module")
def tiles_50() -> tuple[PlaneScene, PlaneScene, np.ndarray]:
    """Tiles on a plane tilted 50 degrees (turned 15), a 55 degree lens; the dot grid twin; the patch's mask."""
    photo = render_plane(*SIZE, tile_texture(0.25), tilt_deg=50.0, yaw_deg=15.0, fov_deg=55.0)
    half, _, mask = region_of(photo)
    return photo, grid_like(photo, 50.0, 15.0, half), mask


def test_tilted_tiles_come_out_head_on(tiles_50: tuple[PlaneScene, PlaneScene, np.ndarray]) -> None:
    photo, grid, mask = tiles_50
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted, est.reason
    assert est.normal is not None
    error = np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2]))))
    assert error < 1.5
    rectified = rectify_plane(grid.image, mask, est.normal, grid.intrinsics)
    untouched = rectify_none(grid.image, mask)
    residual = lattice_residual(rectified.image, rectified.mask).rms
    assert residual < 0.05
    assert residual < 0.2 * lattice_residual(untouched.image, untouched.mask).rms
    json.dumps(est.record())  # what material.json holds
    # the cues asked on the way, the deciding one among them and trusted
    assert any(r.cue == est.cue and r.trusted for r in est.readings)
    assert [c["cue"] for c in est.record()["cues"]] == [r.cue for r in est.readings]


def test_output_is_square_to_the_texture_lines(tiles_50: tuple[PlaneScene, PlaneScene, np.ndarray]) -> None:
    # the x axis follows the tiles' line family nearest the horizontal: the grid comes out unrotated and square
    photo, grid, mask = tiles_50
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.normal is not None and est.axis is not None
    rectified = rectify_plane(grid.image, mask, est.normal, grid.intrinsics, axis=est.axis)
    centroids, idx = dot_centroids(rectified.image, rectified.mask)
    coef, *_ = np.linalg.lstsq(np.c_[idx, np.ones(len(idx))], centroids, rcond=None)
    step_i, step_j = coef[0], coef[1]  # pixels per lattice step along i and j
    assert abs(np.degrees(np.arctan2(step_i[1], step_i[0]))) < 1.5
    assert np.linalg.norm(step_i) / np.linalg.norm(step_j) == pytest.approx(1.0, abs=0.03)


def turned(texture: Texture, degrees: float) -> Texture:
    """`texture` turned by `degrees` within its plane."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return lambda alpha, beta: texture(c * alpha - s * beta, s * alpha + c * beta)


def square_fill(rectified: Rectified) -> float:
    """The share of the output's letterboxed square (`codec.letterbox_square`) that the rectified region fills."""
    return float(letterbox_square(rectified.image, rectified.mask)[1].mean())


def test_square_share_of_an_outline() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    diamond = np.array([[1.0, 0.0], [2.0, 1.0], [1.0, 2.0], [0.0, 1.0]])
    assert square_share(square) == pytest.approx(1.0)
    assert square_share(diamond) == pytest.approx(0.5)
    assert square_share(square * np.array([1.0, 0.5])) == pytest.approx(0.5)


@pytest.mark.parametrize("turn", [10.0, 45.0])
def test_lines_diagonal_to_the_region_do_not_turn_it_into_a_diamond(turn: float) -> None:
    # the whole photo of a tiled floor whose tiles run at `turn` to the camera: square to the tiles, the region
    # (the photo's frame) comes out turned by as much inside its square, at 45 degrees a diamond in flat fill
    photo = render_plane(*SIZE, turned(tile_texture(0.25), turn), tilt_deg=35.0, fov_deg=55.0)
    mask = np.zeros(photo.image.shape[:2], bool)
    mask[20:-20, 20:-20] = True
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "lines" and est.normal is not None and est.axis is not None, est.reason
    result = rectify_by_estimate(photo.image, mask, photo.intrinsics, est)
    camera = rectify_plane(photo.image, mask, est.normal, photo.intrinsics)
    assert camera.orientation == "camera" and result.plane is not None
    if turn == 10.0:  # the tiles nearly square to the frame already: they set its axes
        assert result.orientation == "lines" and result.plane["orientation"] == "lines"
        assert square_fill(result) >= ORIENTATION_SHARE * square_fill(camera)
    else:
        assert result.orientation == "camera" and result.plane["orientation"] == "camera"
        assert square_fill(result) == pytest.approx(square_fill(camera))
    assert square_fill(result) > 0.55  # the diamond fills 0.50


def test_request_with_the_builtin_provider_takes_the_default_path(
    tiles_50: tuple[PlaneScene, PlaneScene, np.ndarray],
) -> None:
    photo, _, mask = tiles_50
    request = RectifyRequest(image=photo.image, mask=mask, fov_deg=55.0)
    result = rectify_request(request, depth_provider=BuiltinDepthProvider())
    assert result.method == "plane"
    assert result.reason is not None and result.reason.startswith("plane from")
    assert any(n.startswith("rectified by the photo's plane: ") for n in result.notes)
    assert result.plane is not None and result.plane["trusted"] is True
    assert result.mask.mean() > 0.6  # the patch fills its rectified box


def test_a_wrong_field_of_view_leaves_the_residual_alone(tiles_50: tuple[PlaneScene, PlaneScene, np.ndarray]) -> None:
    # the vanishing line alone fixes the perspective; the field of view only changes the aspect of the output
    photo, grid, mask = tiles_50
    for fov in (40.0, 70.0):
        intr = Intrinsics.from_fov(*SIZE, fov)
        est = estimate_plane(photo.image, mask, intr)
        assert est.trusted and est.normal is not None, est.reason
        rectified = rectify_plane(grid.image, mask, est.normal, intr)
        assert lattice_residual(rectified.image, rectified.mask).rms < 0.05


def test_a_dot_grid_is_rectified_by_its_alike_dots() -> None:
    # no straight edges: the texture elements (circles on the plane) carry the plane
    photo = render_plane(*SIZE, dot_texture(0.2), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    result, est = rectify_default(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "blobs" and result.method == "plane", est.reason
    assert lattice_residual(result.image, result.mask).rms < 0.05


def test_random_texture_falls_back_to_none_with_the_reason() -> None:
    # speckle: no straight edges, and blobs of every shape, so no cue can be trusted
    speckle = image_texture(np.random.default_rng(0).random((64, 64, 3)), 1.0)
    photo = render_plane(*SIZE, speckle, tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    result, est = rectify_default(photo.image, mask, photo.intrinsics)
    assert not est.trusted and result.method == "none"
    assert result.reason is not None and result.reason == est.reason
    # the reason, and what to do about it
    assert result.notes == [f"left the region as it is (no rectification): {result.reason}; {OBLIQUE_ADVICE}"]
    assert result.plane == {**est.record(), "advice": OBLIQUE_ADVICE} and result.plane["trusted"] is False
    # every cue was asked and declined, each with its own reason (material.json's engine.rectify.plane.cues)
    cues = result.plane["cues"]
    assert [c["cue"] for c in cues] == ["lines", "blobs", "courses", "frequency", "texture"]
    assert not any(c["trusted"] for c in cues) and all(c["reason"] for c in cues)
    assert est.reason in [c["reason"] for c in cues]  # the note names one of them


def test_a_head_on_plane_is_left_as_it_is() -> None:
    photo = render_plane(*SIZE, tile_texture(0.25), tilt_deg=0.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    result, est = rectify_default(photo.image, mask, photo.intrinsics)
    assert result.method == "none" and est.tilt_deg is not None and est.tilt_deg < 2.0
    assert "head-on" in est.reason
    assert result.notes == [f"left the region as it is (no rectification): {est.reason}"]  # nothing to advise
    assert result.plane is not None and "advice" not in result.plane


def _tilted_normal(tilt_deg: float) -> np.ndarray:
    t = np.radians(tilt_deg)
    return np.array([0.0, np.sin(t), np.cos(t)])


def test_a_later_cue_must_agree_with_a_plane_an_earlier_cue_measured_but_did_not_use() -> None:
    edges = PlaneEstimate(False, "too uncertain", normal=_tilted_normal(1.4), tilt_deg=1.4, uncertainty_deg=1.0,
                          cue="lines")  # fmt: skip
    loose = PlaneEstimate(False, "not square", normal=_tilted_normal(30.0), tilt_deg=30.0, cue="blobs")  # no spread
    courses = PlaneEstimate(True, "plane from 138 parallel lines", normal=_tilted_normal(56.8), tilt_deg=56.8,
                            uncertainty_deg=4.3, cue="courses")  # fmt: skip
    refused = bounded(courses, [edges])
    assert not refused.trusted and refused.normal is not None
    assert "the straight edges measured tilt 1.4 +- 1.0 degrees, 55.4 degrees apart" in refused.reason
    assert bounded(courses, [loose]).trusted  # an estimate that failed its own checks bounds nothing
    near = PlaneEstimate(True, "plane", normal=_tilted_normal(3.5), tilt_deg=3.5, uncertainty_deg=0.5, cue="courses")
    assert bounded(near, [edges]).trusted  # 2.1 degrees apart: within 1 + 1.0 + 0.5


def test_head_on_planks_through_a_tone_curve_are_left_as_they_are() -> None:
    # the camera's tone curve (ACES, auto-exposure) turned the edges' head-on reading into a loose 1.4 +- 1.0
    # degrees, and the courses then read 57 degrees: bench/rectify_camera.py's `tone` planks at 0 degrees
    est, _ = estimate_through_camera("planks", 0.0, 0.0, 55.0, FilmSettings(tone_curve="aces"), 0)
    assert not est.trusted, est.reason
    courses = [reading for reading in est.readings if reading.cue == "courses"]
    assert courses and not courses[0].trusted and "the straight edges measured" in courses[0].reason


def test_the_noise_level_is_the_noise_not_the_texture() -> None:
    rng = np.random.default_rng(0)
    ramp = np.tile(np.linspace(40.0, 200.0, 256), (256, 1))
    checks = np.kron((np.indices((32, 32)).sum(axis=0) % 2) * 120.0 + 60.0, np.ones((8, 8)))
    inside = np.ones((256, 256), bool)
    assert abs(noise_level(ramp + rng.normal(0.0, 5.0, ramp.shape), inside) - 5.0) < 0.5
    assert noise_level(checks, inside) < 0.5  # sharp edges over a fifth of the pixels: not noise
    assert abs(noise_level(checks + rng.normal(0.0, 5.0, checks.shape), inside) - 5.0) < 1.0


def test_tiles_under_sensor_noise_are_read_by_their_edges() -> None:
    # noise of about 8 grey levels made specks that the elements' cue took for round elements seen head-on: it
    # then disagreed with the edges by 2.5 degrees and the region was left as it is (bench/rectify_camera.py)
    est, scene = estimate_through_camera(
        "tiles", 15.0, 10.0, 55.0, FilmSettings(tone_curve="aces", read_noise=0.006, shot_noise=0.004), 1001
    )
    assert est.trusted and est.cue == "lines" and est.normal is not None, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ scene.rotation[:, 2])))) < 2.0


def test_tiles_in_a_jpeg_are_rectified_though_the_blocks_move_their_elements() -> None:
    # at quality 55 the elements' plane moves 1.7 degrees; the edges' fitted plane moved 1.0 the other way, 2.4
    # degrees apart, and only `either_helps` kept the region rectified; focused, the edges agree with the elements
    est, scene = estimate_through_camera(
        "tiles", 15.0, 10.0, 55.0, FilmSettings(tone_curve="aces", jpeg_quality=55), 1001
    )
    assert est.trusted and est.cue == "lines" and est.normal is not None, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ scene.rotation[:, 2])))) < 2.0


def test_two_close_cues_that_disagree_both_help() -> None:
    # edges and elements 2.4 degrees apart, each stated within 0.6: past the agreement, and no third cue; were either
    # the truth, rectifying by the other still leaves under half the untouched residual, so the edges decide
    scene, mask = bench_photo("tiles", 15.0, 10.0, 55.0)
    pix = region_pixels(mask)
    close = partial(either_helps, mask, pix, scene.intrinsics)

    def cue(name: str, tilt: float) -> PlaneEstimate:
        return PlaneEstimate(True, f"{name} read", normal=_tilted_normal(tilt), tilt_deg=tilt, uncertainty_deg=0.6,
                             cue=name)  # fmt: skip

    lines, blobs = cue("lines", 17.0), cue("blobs", 19.4)
    decided = arbitrated(lines, blobs, "they disagree", (), close)
    assert decided.trusted and decided.cue == "lines" and "rectifying by either" in decided.reason, decided.reason
    far = arbitrated(lines, cue("blobs", 40.0), "they disagree", (), close)
    assert not far.trusted and far.reason == "they disagree"


def test_a_loose_estimate_an_independent_third_cue_contradicts_is_not_trusted() -> None:
    # a training render of a facade: its 43 texture elements read 42.5 +- 4.9 degrees, its courses 10.9 +- 4.6
    # (the truth 12.1); rectifying by either would more than halve nothing were the other right, so neither is
    # trusted. The courses share the edges' vanishing point, so against the edges they are no second opinion
    scene, mask = bench_photo("tiles", 15.0, 10.0, 55.0)
    close = partial(either_helps, mask, region_pixels(mask), scene.intrinsics)

    def cue(name: str, tilt: float, spread: float) -> PlaneEstimate:
        return PlaneEstimate(True, f"{name} read", normal=_tilted_normal(tilt), tilt_deg=tilt,
                             uncertainty_deg=spread, cue=name, predicted_residual=0.01)  # fmt: skip

    courses = ThirdCue("courses", lambda: cue("courses", 10.9, 4.6), False)
    doubted = sharpened(cue("blobs", 42.5, 4.9), (courses,), close)
    assert not doubted.trusted and "but the courses measured tilt 10.9" in doubted.reason, doubted.reason
    assert sharpened(cue("lines", 42.5, 4.9), (courses,), close).trusted  # not independent of the edges
    near = ThirdCue("courses", lambda: cue("courses", 21.0, 0.6), False)
    assert sharpened(cue("blobs", 17.0, 1.2), (near,), close).trusted  # 4 degrees apart: either helps


def test_a_head_on_dot_grid_is_left_as_it_is_though_its_short_edges_read_a_tilt() -> None:
    # through a tone curve the dots' short edges read 35 +- 9.4 degrees and pass on their own; the dots themselves,
    # the sharper cue here, read the grid head-on, which says where the plane is not
    scene = render_plane(640, 480, dot_texture(0.2), tilt_deg=0.0, fov_deg=40.0, distance=3.0)
    _, _, mask = region_of(scene)
    photo = developed(scene, mask, FilmSettings(tone_curve="aces"), 1000)
    est = estimate_plane(photo, mask, scene.intrinsics)
    assert not est.trusted, est.reason
    assert "but the texture elements measured tilt 0.0" in est.reason


def test_a_plane_known_only_within_tens_of_degrees_is_not_rectified_by() -> None:
    # the benchmark's terrazzo at 45 degrees with a 40 degree lens through a tone curve: its chips line up into
    # courses read 72.7 +- 27.7 degrees, so steep that leaving the region as it is predicts twice the residual
    est, scene = estimate_through_camera("terrazzo", 45.0, 0.0, 40.0, FilmSettings(tone_curve="aces"), 1003)
    courses = reading(est, "courses")
    assert courses.uncertainty_deg is not None and courses.uncertainty_deg > MAX_UNCERTAINTY_DEG, courses.reason
    assert not courses.trusted and "not known within" in courses.reason
    assert not est.trusted or (
        est.normal is not None and np.degrees(np.arccos(abs(float(est.normal @ scene.rotation[:, 2])))) < 10.0
    ), est.reason


def test_head_on_tiles_are_left_as_they_are_though_their_blurred_tiles_read_a_slight_tilt() -> None:
    # the benchmark's tiles head-on with a 70 degree lens, blurred 0.9 px: the tiles taken as elements read 1.4 +-
    # 0.5 degrees, which agrees with the edges' sharper 0.0 +- 0.1 but would still bend the region a little
    est, _ = estimate_through_camera("tiles", 0.0, 0.0, 70.0, FilmSettings(tone_curve="aces", blur_sigma=0.9), 1000)
    blobs = reading(est, "blobs")
    assert blobs.trusted and blobs.tilt_deg is not None and blobs.tilt_deg > 0.5, blobs.reason
    assert not est.trusted and est.cue == "lines" and "seen nearly head-on" in est.reason, est.reason


@pytest.mark.parametrize(
    ("loose", "tilt", "yaw", "fov", "film"),  # film: as bench/rectify_camera.py develops the case (its seed 1005)
    [
        # the benchmark's weave at 15 degrees with a 40 degree lens: its threads' edges read a plane 4.2 degrees off
        # (+- 2.9), its rhythm the right one (+- 0.2)
        ("lines", 15.0, 10.0, 40.0, None),
        # at 70 degrees with a 70 degree lens under a vignette: its threads line up into courses read 27 degrees off
        # (+- 12.6, trusted), its rhythm the right plane (+- 0.2); by the courses the grid was left at 0.990 against
        # 0.741 untouched (docs/RECTIFY.md, "Through a camera")
        ("courses", 70.0, -20.0, 70.0, FilmSettings(tone_curve="aces", vignette=0.35)),
    ],
)
def test_a_weave_goes_by_its_sharper_rhythm_where_a_looser_cue_reads_another_plane(
    loose: str, tilt: float, yaw: float, fov: float, film: FilmSettings | None
) -> None:
    scene, mask = bench_photo("weave", tilt, yaw, fov)
    photo = scene.image if film is None else developed(scene, mask, film, 1005)
    est = estimate_plane(photo, mask, scene.intrinsics)
    first = reading(est, loose)
    assert first.trusted and first.uncertainty_deg is not None and first.uncertainty_deg > 1.0, first.reason
    assert est.trusted and est.cue == "frequency" and "less sharp" in est.reason, est.reason
    assert off_deg(est, scene) < 1.0


def test_a_slightly_blurred_weave_is_read_by_its_rhythm() -> None:
    # the benchmark's weave at 30 degrees with a 55 degree lens under a blur of 0.9 px: the threads' peak loses half
    # its power, and by power alone a coarser rhythm of the weave was the strongest in most windows (6% agreed);
    # the texture gradient then read the plane 17.7 degrees off (docs/RECTIFY.md, "Through a camera")
    est, scene = estimate_through_camera(
        "weave", 30.0, -20.0, 55.0, FilmSettings(tone_curve="aces", blur_sigma=0.9), 1002
    )
    assert est.trusted and est.cue == "frequency", est.reason
    assert off_deg(est, scene) < 0.5


def test_steep_tiles_keep_their_edges_though_their_harmonics_agree_on_another_plane() -> None:
    # the benchmark's tiles at 75 degrees with a 70 degree lens through a tone curve: the windows' strongest peaks do
    # not agree; weighed by frequency, the grout's harmonics agree on a plane 47 degrees off (+- 0.3), which, asked
    # to sharpen the edges' 75.0 +- 4.0, overruled them: 0.616 against 0.021 (docs/RECTIFY.md, "Through a camera")
    scene, mask = bench_photo("tiles", 75.0, 0.0, 70.0)
    photo = developed(scene, mask, FilmSettings(tone_curve="aces"), 1006)
    pix = region_pixels(mask)
    reread = frequency_estimate(photo, mask, pix, scene.intrinsics)
    assert reread.trusted and reread.normal is not None, reread.reason
    assert np.degrees(np.arccos(abs(float(reread.normal @ scene.rotation[:, 2])))) > 20.0
    est = estimate_plane(photo, mask, scene.intrinsics)
    assert est.trusted and est.cue == "lines", est.reason
    assert off_deg(est, scene) < 1.0


EVERY_EFFECT = FilmSettings(
    tone_curve="aces", blur_sigma=0.9, read_noise=0.006, shot_noise=0.004, vignette=0.35, jpeg_quality=55
)


@pytest.mark.parametrize(
    ("material", "tilt", "yaw", "film", "cue", "within"),
    [
        # the dot grid at 15 degrees with a 40 degree lens: the dots' short edges read 8.5 +- 6.8 degrees, too
        # uncertain to rectify by; the dots themselves the right 17.7 +- 0.1
        ("dots", 15.0, 10.0, None, "blobs", 1.0),
        # the weave at 30 degrees through every camera effect (bench/rectify_camera.py's seed 1002): its edges read
        # 29.2 +- 16.4, its rhythm the right 35.5 +- 0.2, 19.3 apart; bounded by the looser edges the rhythm was
        # declined and the texture gradient, looser still, read the plane 16.9 degrees off (0.167 against 0.317
        # untouched; docs/RECTIFY.md, "Through a camera")
        ("weave", 30.0, -20.0, EVERY_EFFECT, "frequency", 0.5),
    ],
)
def test_looser_edges_neither_overrule_nor_bound_a_sharper_cue(
    material: str, tilt: float, yaw: float, film: FilmSettings | None, cue: str, within: float
) -> None:
    scene, mask = bench_photo(material, tilt, yaw, 40.0)
    photo = scene.image if film is None else developed(scene, mask, film, 1002)
    est = estimate_plane(photo, mask, scene.intrinsics)
    lines = reading(est, "lines")
    assert not lines.trusted and lines.uncertainty_deg is not None and lines.uncertainty_deg > 3.0, lines.reason
    assert est.trusted and est.cue == cue, est.reason
    assert off_deg(est, scene) < within


def test_blurred_tiles_go_by_their_edges_where_their_elements_agree() -> None:
    # the benchmark's tiles at 60 degrees with a 55 degree lens under a blur of 0.9 px: edges and elements agree
    # within their spreads, the elements' +- 0.6 sharper than the edges' +- 2.0, but the blur squeezes the small
    # far tiles and the elements read the plane 3.7 degrees off (0.090), the edges 0.9; the loose edges then ask
    # the rhythm, 0.1 off (docs/RECTIFY.md, "Through a camera")
    est, scene = estimate_through_camera(
        "tiles", 60.0, 10.0, 55.0, FilmSettings(tone_curve="aces", blur_sigma=0.9), 1004
    )
    lines, blobs = reading(est, "lines"), reading(est, "blobs")
    assert lines.trusted and blobs.trusted, (lines.reason, blobs.reason)
    assert est.trusted and est.cue != "blobs", est.reason
    assert off_deg(est, scene) < 1.5


def test_a_plain_surface_falls_back() -> None:
    flat = np.full((240, 320, 3), 128, np.uint8)
    result, est = rectify_default(flat, np.ones((240, 320), bool), Intrinsics.from_fov(320, 240))
    assert result.method == "none" and "straight edges" in est.reason


def test_broken_line_is_merged_into_one() -> None:
    # a grout line broken at every tile: four collinear pieces and one parallel line 5 px away
    xs = np.array([0.0, 60.0, 120.0, 180.0])
    p = np.c_[xs, 0.02 * xs + 10.0]
    q = np.c_[xs + 50.0, 0.02 * (xs + 50.0) + 10.0]
    other = np.array([[0.0, 15.0]]), np.array([[200.0, 19.0]])
    merged = merge_collinear(Segments(np.r_[p, other[0]], np.r_[q, other[1]]), tol=1.5)
    assert len(merged.p) == 2
    assert sorted(np.round(merged.length).tolist()) == [200.0, 230.0]


def converging_lines(grain_deg: float) -> tuple[np.ndarray, Segments, np.ndarray]:
    """A 400x300 photo of dark seams, 40 px apart, meeting at a point far to the right, and between them lighter
    streaks turned `grain_deg` about their own middles (wood grain a few degrees off the seams): (image, the
    segments of both as detected lines would give them, the seams' vanishing point)."""
    image = np.full((300, 400, 3), 170, np.uint8)
    vp = np.array([2400.0, 150.0, 1.0])
    seams, streaks = [], []
    for y0 in range(20, 300, 40):
        seams.append(((0.0, float(y0)), (400.0, y0 + (150.0 - y0) * 400.0 / 2400.0)))
        mid = y0 + 20 + (150.0 - y0 - 20) * 200.0 / 2400.0
        slope = (150.0 - y0 - 20) / 2400.0 + math.tan(math.radians(grain_deg))
        streaks.append(((20.0, mid - 180.0 * slope), (380.0, mid + 180.0 * slope)))
    for a, b in streaks:
        cv2.line(image, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), (120, 120, 120), 1, cv2.LINE_AA)
    for a, b in seams:
        cv2.line(image, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), (40, 40, 40), 2, cv2.LINE_AA)
    ends = seams + streaks * 3  # the streaks outnumber the seams, as the grain does on the planks
    segments = Segments(np.array([e[0] for e in ends]), np.array([e[1] for e in ends]))
    return image, segments, vp


def test_a_family_is_focused_on_its_seams_not_on_the_grain_among_them() -> None:
    # the line fit would weigh the streaks three times the seams; the profile along the lines is sharpest from the
    # seams' own point, so the focus finds it from a start where the streaks meet
    image, segments, vp = converging_lines(2.0)
    mask = np.ones(image.shape[:2], bool)
    pixels = CoursePixels(
        np.stack(np.meshgrid(np.arange(400.0), np.arange(300.0)), axis=-1).reshape(-1, 2),
        cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).reshape(-1).astype(np.float64),
    )
    intrinsics = Intrinsics.from_fov(400, 300, 55.0)
    k_inv = np.linalg.inv(intrinsics.K)

    def off(point: np.ndarray) -> float:
        a, b = k_inv @ point, k_inv @ vp
        return math.degrees(math.acos(min(1.0, abs(float(a @ b)) / float(np.linalg.norm(a) * np.linalg.norm(b)))))

    start = np.array([400.0 + 200.0 / math.tan(math.radians(2.0)), 150.0, 1.0])  # about where the streaks point
    assert family_span(segments, region_box(mask)) >= FOCUS_SPAN
    assert profile_sharpness(pixels, vp) > profile_sharpness(pixels, start)
    assert off(start) > 1.0
    other = intrinsics.K @ np.cross(k_inv @ vp, [0.0, 0.0, 1.0])  # a second family, square to the seams
    assert off(focused_vp(pixels, segments, start, other, region_box(mask), intrinsics)) < 0.2


@pytest.mark.parametrize(("tilt", "yaw", "fov", "within_deg"), [(15.0, 10.0, 55.0, 1.0), (45.0, 0.0, 55.0, 1.0),
                                                              (60.0, 10.0, 40.0, 2.0)])  # fmt: skip
def test_planks_edges_go_by_their_seams_not_the_grain(tilt: float, yaw: float, fov: float, within_deg: float) -> None:
    # the benchmark's planks: the grain's long streaks join the seams' family, and its fitted point was 4.6 to 9.6
    # degrees off; these planes were read 5.2, 3.0 and 4.6 degrees off before the focus
    photo, mask = bench_photo("planks", tilt, yaw, fov)
    est = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted, est.reason
    assert off_deg(est, photo) < within_deg


def test_head_joints_are_not_focused() -> None:
    # the benchmark's bricks seen head-on with the 70 degree lens: the head joints' profile is sharpest from a point
    # 1.6 degrees off theirs (their staggered pieces line up with other edges), which read a 1.2 degree tilt (0.021
    # against 0.001 untouched) when every family spanning 0.3 of the region was focused; only the bed joints are
    photo, mask = bench_photo("bricks", 0.0, 0.0, 70.0)
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert not est.trusted and "head-on" in est.reason, est.reason


def test_a_pair_that_fails_its_checks_is_not_rescued_by_the_focus() -> None:
    # the benchmark's tiles at 70 degrees with the 55 degree lens: one family's fitted point is 19 degrees off and
    # the pair is not square; focused, it came within the squareness tolerance, the edges were trusted 3.7 degrees
    # off, and they outvoted the elements' right plane (0.134 against 0.044)
    photo, mask = bench_photo("tiles", 70.0, -20.0, 55.0)
    lines = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert not lines.trusted and "not square" in lines.reason, lines.reason
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "blobs" and off_deg(est, photo) < 2.0, est.reason


def test_a_focus_reaches_the_seams_point_square_to_the_board_ends() -> None:
    # the benchmark's planks at 15 degrees with the 55 degree lens in a JPEG: the seams' fitted point is 8 degrees
    # off and the crossings of the longest lines (grain) miss the seams' point; the scan along the points square to
    # the board ends' finds it (4.4 degrees of the lines' turn away). Before that scan the plane was read 7.6 off
    est, scene = estimate_through_camera(
        "planks", 15.0, 10.0, 55.0, FilmSettings(tone_curve="aces", jpeg_quality=55), 1001
    )
    assert est.trusted and est.cue == "lines", est.reason
    assert off_deg(est, scene) < 1.0


def test_a_focus_that_leaves_the_pair_less_square_is_not_used() -> None:
    # the benchmark's planks at 15 degrees with the 40 degree lens under sensor noise: the seams' fitted point is 24
    # degrees off (the longest lines are grain), and the focus finds another alignment, 35 off, that leaves the pair
    # farther from square (4.9 degrees against 2.8). The fitted points are used: still 24 degrees off, a case the
    # benchmark counts worse than leaving the region, but not the 35 the focus would read
    est, scene = estimate_through_camera(
        "planks", 15.0, 10.0, 40.0, FilmSettings(tone_curve="aces", read_noise=0.006, shot_noise=0.004), 1001
    )
    assert est.trusted and est.cue == "lines", est.reason
    assert off_deg(est, scene) < 30.0


def test_edge_families_close_in_the_photo_are_square_only_past_75_degrees() -> None:
    """A square grid at 45 degrees to the tilt brings its two families closest in the photo, 2 atan(cos tilt) apart:
    at 72 degrees (32 apart) it is rectified; at 78 (25 apart) the pair is declined, since on real photos families
    that close were one texture's streaks (a bark photo read as a grid at 77 degrees, docs/RECTIFY.md); the plane
    there was right, the price of the rule beyond 75 degrees."""
    tiles = tile_texture(0.2)

    def diagonal(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        return tiles((alpha + beta) / np.sqrt(2.0), (beta - alpha) / np.sqrt(2.0))

    for tilt, rectified in ((72.0, True), (78.0, False)):
        photo = render_plane(*SIZE, diagonal, tilt_deg=tilt, yaw_deg=0.0, fov_deg=55.0)
        _, _, mask = region_of(photo)
        est = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
        assert est.trusted is rectified, est.reason
        if rectified:
            assert est.normal is not None and abs(float(est.normal @ photo.rotation[:, 2])) > np.cos(np.radians(2.0))
        else:
            assert "apart in the photo" in est.reason


@pytest.mark.parametrize("count", [1, 2, 7, 113, 226])
def test_the_courses_dft_is_the_sum_of_its_exponentials(count: int) -> None:
    """The blocked DFT the courses' rhythm search runs on equals the plain sum of exponentials at every frequency,
    whatever the number of frequencies (one, a square, or neither)."""
    rng = np.random.default_rng(count)
    s = np.sort(rng.uniform(0.0, 1.0, 361))
    profile = rng.normal(size=361)
    k = 4.0 + 0.25 * np.arange(count)
    direct = np.abs(np.exp(-2j * np.pi * k[:, None] * s[None, :]) @ profile) ** 2
    assert np.allclose(_dft_power(s, profile, k), direct, rtol=1e-9, atol=1e-9 * float(direct.max()))


def test_lines_on_the_courses_lattice_are_told_from_lines_anywhere() -> None:
    """The courses cue's second test: seams evenly spaced sit on the rhythm's lattice even where the grey profile
    between them is soft (no second harmonic); a family of lines placed anywhere does not."""
    centres = (np.arange(200) + 0.5) / 200 * 2 - 1  # the bins' t across the region, no perspective (c = 0)
    profile = np.cos(2 * np.pi * 10 * (centres + 1) / 2)  # ten courses across the region, soft
    course = CourseProfile(
        t=centres, bins=np.zeros(0, int), gray=np.zeros(0), along=np.zeros(0),
        centre=np.array([100.0, 100.0]), across=np.array([0.0, 1.0]), half=100.0,
    )  # fmt: skip

    def horizontal(ts: np.ndarray) -> Segments:  # lines crossing the transversal (x = 100) at t
        y = 100.0 + 100.0 * ts
        return Segments(np.c_[np.full(len(ts), 20.0), y], np.c_[np.full(len(ts), 180.0), y])

    top, _ = dominant_frequency(centres, profile, 0.0)
    seams = (np.arange(10) / 10.0) * 2 - 1 + 0.0025  # on the lattice: t = 2 s - 1, s = j / 10
    assert lattice_concentration(course, horizontal(seams), centres, 0.0, top) > 0.95
    anywhere = np.random.default_rng(0).uniform(-0.95, 0.95, 10)
    assert lattice_concentration(course, horizontal(anywhere), centres, 0.0, top) < 0.5


def test_a_family_of_a_few_segments_beside_hundreds_is_not_a_grid(
    tiles_50: tuple[PlaneScene, PlaneScene, np.ndarray],
) -> None:
    """The second family must hold at least MIN_FAMILY_BALANCE of the first's segments: a dozen beside hundreds were,
    on real facades, chance alignments (docs/RECTIFY.md). The tiles' own families pass; thinned to a few, not."""
    photo, _, mask = tiles_50
    pix = region_pixels(mask)
    edges = edge_families(photo.image, mask, pix, photo.intrinsics)
    assert edges.found is not None
    assert lines_estimate(photo.image, mask, pix, photo.intrinsics, edges).trusted
    vp1, vp2, in1, in2 = edges.found
    weak = np.zeros_like(in2)
    weak[np.flatnonzero(in2)[: max(1, int(MIN_FAMILY_BALANCE * in1.sum()) - 1)]] = True
    thinned = dataclasses.replace(edges, found=(vp1, vp2, in1, weak))
    est = lines_estimate(photo.image, mask, pix, photo.intrinsics, thinned)
    assert not est.trusted and "too weak beside the other" in est.reason


def smooth_noise(sigma: float) -> np.ndarray:
    """256x256x3 grey random field in [0, 1], blurred by `sigma` texels (wrapped: it tiles): a stochastic texture
    with no straight edges and no alike elements."""
    field = gaussian_filter(np.random.default_rng(0).random((256, 256)), sigma, mode="wrap")
    field = (field - field.min()) / np.ptp(field)
    return np.repeat(field[:, :, None], 3, axis=2)


def test_the_texture_gradient_recovers_a_stochastic_plane() -> None:
    # blobs of every shape and no lines: only the change of the texture's scale and squash across the region
    photo = render_plane(*SIZE, image_texture(smooth_noise(8.0), 1.0), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    error = np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2]))))
    assert error < 5.0
    combined = estimate_plane(photo.image, mask, photo.intrinsics)
    assert combined.trusted and combined.cue == "texture"


def test_an_isotropic_texture_is_round_only_on_its_own_plane_and_that_decides() -> None:
    # noise of one blur in every direction: its mean lobe is round on the true plane and squashed by the tilt's
    # cosine seen head-on, so the texture cue's isotropic fit is asked, agrees and decides
    photo = render_plane(*SIZE, image_texture(smooth_noise(8.0), 1.0), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    blocks = pool_blocks(window_correlations(photo.image, mask))
    normals = np.stack([photo.rotation[:, 2], [0.0, 0.0, 1.0]])
    anisotropy = texture_shape_costs(blocks, normals, photo.intrinsics)[1]
    assert anisotropy[0] < 0.2 * TEXTURE_ISOTROPIC < TEXTURE_ISOTROPIC < anisotropy[1]
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None and "isotropic texture" in est.reason, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 4.0


def test_the_texture_gradient_falls_back_on_a_plain_or_too_fine_texture() -> None:
    flat = np.full((240, 320, 3), 128, np.uint8)
    mask = np.ones((240, 320), bool)
    est = texture_estimate(flat, mask, region_pixels(mask), Intrinsics.from_fov(320, 240))
    assert not est.trusted and "too little texture" in est.reason
    # grain at the pixels' own scale: the autocorrelation shows the pixels, not the plane, so it must not decide
    photo = render_plane(*SIZE, image_texture(smooth_noise(1.5), 1.0), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert not est.trusted and "too fine" in est.reason


def test_an_isotropic_texture_is_round_in_every_block_on_its_plane_only() -> None:
    # seen head-on, each block of a tilted isotropic grain is squeezed along the tilt; on the true plane each is
    # round up to its few grains' own unevenness
    photo = render_plane(*SIZE, image_texture(smooth_noise(3.0), 1.0), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    blocks = pool_blocks(window_correlations(photo.image, mask))
    on_plane = block_roundness(blocks, photo.rotation[:, 2], photo.intrinsics)
    head_on = block_roundness(blocks, np.array([0.0, 0.0, 1.0]), photo.intrinsics)
    assert on_plane < 0.1 * head_on
    assert on_plane < 2 * BLOCK_ROUND < 10 * BLOCK_ROUND < head_on


def test_where_the_far_blocks_are_too_fine_the_near_ones_read_the_plane_if_round() -> None:
    # noise of one blur seen at 55 degrees: the far blocks' grain is under the pixels, the near ones still show it;
    # only an isotropic reading, round in every block, may decide from them (the gradient needs the far part)
    photo = render_plane(*SIZE, image_texture(smooth_noise(3.0), 1.0), tilt_deg=55.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    windows = window_correlations(photo.image, mask)
    every = pool_blocks(windows)
    assert MIN_BLOCKS <= len(resolved_blocks(every, windows.scale).u) < len(every.u)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None and "round in every block" in est.reason, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 5.0


def test_steep_chips_seen_with_a_narrow_lens_are_read_round_in_every_block() -> None:
    # the benchmark's terrazzo at 70 degrees with a 40 degree lens (bench/rectify.py): too little change of scale
    # across the patch for the gradient, but its chips are round in every block on one plane only
    mat = procedural_material(SampleRng(9001, sum(map(ord, "terrazzo"))), 512, "terrazzo")
    texture = image_texture(mat.albedo.permute(1, 2, 0).numpy().astype(np.float64), 1.0)
    photo = render_plane(640, 480, texture, tilt_deg=70.0, yaw_deg=-20.0, fov_deg=40.0, distance=3.0)
    _, _, mask = region_of(photo)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None and "round in every block" in est.reason, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 2.0


@pytest.mark.parametrize(("start_azimuth", "azimuth"), [(90.0, 84.0), (0.0, 6.0), (180.0, 174.0)])
def test_the_fit_leaves_a_start_on_an_axis(start_azimuth: float, azimuth: float) -> None:
    # a start on an axis of (p, q), as a quarter of the scan's cells are: a first simplex flat along that axis could
    # never leave it
    def normal_at(tilt: float, az: float) -> np.ndarray:
        t, a = np.radians(tilt), np.radians(az)
        return np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])

    target = normal_at(60.0, azimuth)

    def cost(normals: np.ndarray) -> np.ndarray:
        return 1.0 - (normals @ target) ** 2

    normal = fit_normal(cost, normal_at(60.0, start_azimuth), 1e-6)
    assert np.degrees(np.arccos(min(1.0, float(normal @ target)))) < 0.05


def test_chips_tilted_off_the_vertical_are_read_in_their_own_direction() -> None:
    # the benchmark's terrazzo at 60 degrees, 55 degree lens, its plane turned 10 degrees: the isotropic fit used to
    # stop at the scan's vertical direction, 5 degrees off
    mat = procedural_material(SampleRng(9001, sum(map(ord, "terrazzo"))), 512, "terrazzo")
    texture = image_texture(mat.albedo.permute(1, 2, 0).numpy().astype(np.float64), 1.0)
    photo = render_plane(640, 480, texture, tilt_deg=60.0, yaw_deg=10.0, fov_deg=55.0, distance=3.0)
    _, _, mask = region_of(photo)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 2.5


@pytest.mark.parametrize(("tilt", "yaw", "fov", "within_deg"), [(15.0, 10.0, 70.0, 2.5), (30.0, -20.0, 55.0, 2.0)])
def test_the_texture_spread_leaves_out_its_farthest_blocks(
    tilt: float, yaw: float, fov: float, within_deg: float
) -> None:
    # the benchmark's terrazzo: with one block fewer left out of the spread (TEXTURE_TRIM 0.9) the isotropic fit
    # read these planes 2.9 and 2.3 degrees off
    photo, mask = bench_photo("terrazzo", tilt, yaw, fov)
    est = texture_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    assert off_deg(est, photo) < within_deg


def test_streaks_seen_head_on_are_round_in_their_blocks_on_no_plane() -> None:
    # grain stretched four to one: a plane can squeeze its mean lobe round, not every block, so the isotropic
    # reading declines and the region is left as it is
    field = gaussian_filter(np.random.default_rng(0).random((256, 256)), (1.5, 6.0), mode="wrap")
    field = (field - field.min()) / np.ptp(field)
    photo = render_plane(*SIZE, image_texture(np.repeat(field[:, :, None], 3, axis=2), 1.0), tilt_deg=0.0, fov_deg=40.0)
    _, _, mask = region_of(photo)
    windows = window_correlations(photo.image, mask)
    blocks = resolved_blocks(pool_blocks(windows), windows.scale)
    pix = region_pixels(mask)
    reading = TextureFits(blocks, resampled_blocks(windows), mask, pix, photo.intrinsics).round_in_blocks()
    assert not reading.trusted and "blocks are not round" in reading.reason, reading.reason
    assert not texture_estimate(photo.image, mask, pix, photo.intrinsics).trusted


def steep_bricks() -> np.ndarray:
    """256x256x3 grey bricks, six courses a plane unit: bright mortar between the courses, and head joints so thin
    and faint that at a steep view they are a few pixels of low contrast (the second family that fails)."""
    n = 256
    y, x = np.mgrid[0:n, 0:n] / n
    course = np.floor(y * 6)
    ly, lx = (y * 6) % 1.0, (x * 1.5 + 0.5 * (course % 2)) % 1.0
    mortar = (np.minimum(ly, 1 - ly) < 0.06) | (np.minimum(lx, 1 - lx) < 0.008)
    img = np.where(mortar, 0.9, 0.55 + 0.15 * np.random.default_rng(0).random((n, n)))
    return np.repeat(img[:, :, None], 3, axis=2)


def test_steep_bricks_are_recovered_from_one_family_and_its_courses() -> None:
    # tilted 70 degrees: the two-family lines cue is rejected; the course lines' vanishing point and their even
    # spacing on the plane still give the plane
    photo = render_plane(*SIZE, image_texture(steep_bricks(), 1.0), tilt_deg=70.0, yaw_deg=10.0, fov_deg=55.0)
    half, _, mask = region_of(photo)
    assert not lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics).trusted
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "courses" and est.normal is not None, est.reason
    error = np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2]))))
    assert error < 4.0
    grid = grid_like(photo, 70.0, 10.0, half)
    rectified = rectify_plane(grid.image, mask, est.normal, grid.intrinsics)
    untouched = rectify_none(grid.image, mask)
    residual = lattice_residual(rectified.image, rectified.mask).rms
    assert residual < 0.3 * lattice_residual(untouched.image, untouched.mask).rms


def test_loose_edges_give_way_to_courses_that_predict_less() -> None:
    # the benchmark's bricks at 60 degrees with a 70 degree lens (bench/rectify.py): the edges are trusted but
    # loose (2.6 degrees off, stated 1.1); the courses agree and predict a smaller residual, and are 0.8 off
    mat = procedural_material(SampleRng(9001, sum(map(ord, "bricks"))), 512, "bricks")
    texture = image_texture(mat.albedo.permute(1, 2, 0).numpy().astype(np.float64), 1.0)
    photo = render_plane(640, 480, texture, tilt_deg=60.0, yaw_deg=10.0, fov_deg=70.0, distance=3.0)
    _, _, mask = region_of(photo)
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "courses" and est.normal is not None, est.reason
    assert np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 1.5


def test_the_courses_set_the_output_axes_as_the_lines_do() -> None:
    # bricks turned 25 degrees within their plane: the camera's x projected onto it runs across the courses, the
    # courses' own direction (the estimate's axis) along them
    photo = render_plane(
        *SIZE, turned(image_texture(steep_bricks(), 1.0), 25.0), tilt_deg=70.0, yaw_deg=10.0, fov_deg=55.0
    )
    _, _, mask = region_of(photo)
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "courses" and est.normal is not None and est.axis is not None, est.reason
    courses = np.cos(np.radians(25.0)) * photo.rotation[:, 0] - np.sin(np.radians(25.0)) * photo.rotation[:, 1]
    camera_x = plane_axes(est.normal)[0]
    assert np.degrees(np.arccos(min(1.0, abs(float(est.axis @ courses))))) < 2.0
    assert np.degrees(np.arccos(min(1.0, abs(float(camera_x @ courses))))) > 10.0


def fine_weave() -> np.ndarray:
    """256x256x3 a plain weave, 24 threads a plane unit each way: rounded yarns, warp and weft over and under in
    turn. In a 400x300 photo the threads are 2 to 4 pixels wide, too fine and too many for the edges cue's lines
    and too alike in every direction for its blobs; what is left is the rhythm."""
    n, threads = 256, 24
    y, x = np.mgrid[0:n, 0:n] / n * threads
    a, b = x % 1.0 - 0.5, y % 1.0 - 0.5
    over = (np.floor(x) + np.floor(y)) % 2 == 0
    warp = np.sqrt(np.clip(1 - (2.4 * a) ** 2, 0, None)) * np.where(over, 1.0, 0.6)
    weft = np.sqrt(np.clip(1 - (2.4 * b) ** 2, 0, None)) * np.where(over, 0.6, 1.0)
    img = 0.2 + 0.6 * np.maximum(warp, weft)
    return np.repeat(img[:, :, None], 3, axis=2)


def test_a_weave_is_recovered_from_its_rhythm() -> None:
    # the threads' frequency, measured in windows across the region, is one frequency only on the true plane
    photo = render_plane(*SIZE, image_texture(fine_weave(), 1.0), tilt_deg=55.0, yaw_deg=-20.0, fov_deg=55.0)
    half, _, mask = region_of(photo)
    est = frequency_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    error = np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2]))))
    assert error < 1.0
    grid = grid_like(photo, 55.0, -20.0, half)
    rectified = rectify_plane(grid.image, mask, est.normal, grid.intrinsics)
    assert lattice_residual(rectified.image, rectified.mask).rms < 0.05


def test_the_rhythm_cue_declines_without_one_periodic_rhythm() -> None:
    # smooth noise has a strongest frequency in every window, but it is a different one in each: no plane makes
    # them alike, so the cue must decline rather than return the least bad plane
    photo = render_plane(*SIZE, image_texture(smooth_noise(4.0), 1.0), tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    _, _, mask = region_of(photo)
    est = frequency_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert not est.trusted and "no one periodic rhythm" in est.reason


def bench_photo(material: str, tilt: float, yaw: float, fov: float) -> tuple[PlaneScene, np.ndarray]:
    """One of bench/rectify.py's default-path photos: its procedural material (seed 9001), or "dots" (the dot grid
    itself), on a plane, 640x480, and the framed patch's mask."""
    from mate_engine.synth.materials import procedural_material
    from mate_engine.synth.random import SampleRng

    if material == "dots":
        texture = dot_texture(0.2)
    else:
        maps = procedural_material(SampleRng(9001, sum(map(ord, material))), 512, material)
        texture = image_texture(maps.albedo.permute(1, 2, 0).numpy().astype(np.float64), 1.0)
    photo = render_plane(640, 480, texture, tilt_deg=tilt, yaw_deg=yaw, fov_deg=fov, distance=3.0)
    return photo, region_of(photo)[2]


def test_head_on_bricks_are_not_taken_for_an_isotropic_texture_on_a_tilt() -> None:
    # the benchmark's bricks seen head-on through a 40 degree lens: every other cue declines, and the texture
    # gradient's first fit is loose; roundness alone would read the bricks' long lobes as a plane tilted 36 degrees
    # (rectified to 0.403 against 0.001 untouched, docs/RECTIFY.md), so the check on the first fit's plane, where
    # the lobes are far from round, keeps the isotropic fit out
    photo, mask = bench_photo("bricks", 0.0, 0.0, 40.0)
    blocks = pool_blocks(window_correlations(photo.image, mask))
    assert texture_shape_costs(blocks, photo.rotation[:, 2][None], photo.intrinsics)[1][0] > 2 * TEXTURE_ISOTROPIC
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert "isotropic" not in est.reason
    assert not est.trusted or np.degrees(np.arccos(abs(float(est.normal @ photo.rotation[:, 2])))) < 2.0


def test_an_uncertain_edges_estimate_is_sharpened_by_the_rhythm() -> None:
    # a procedural weave at 45 degrees through a 40 degree lens: its edges give a trusted but loose plane (several
    # degrees off); the threads' rhythm, asked because of that looseness, agrees and is sharper, so it decides, and
    # the reason names both
    photo, mask = bench_photo("weave", 45.0, 0.0, 40.0)
    truth = photo.rotation[:, 2]
    edges = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert edges.trusted and edges.normal is not None and (edges.uncertainty_deg or 0.0) > 1.0, edges.reason
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "frequency" and "the lines cue agrees" in est.reason, est.reason
    assert est.normal is not None
    error = np.degrees(np.arccos(abs(float(est.normal @ truth))))
    edges_error = np.degrees(np.arccos(abs(float(edges.normal @ truth))))
    assert error < 0.5 < 2.0 < edges_error, (error, edges_error)


def test_disagreeing_edges_and_elements_are_arbitrated_by_a_third_cue() -> None:
    # procedural tiles at 15 degrees through a 40 degree lens: the edges (right) and the tiles as elements (6 degrees
    # off, overconfident) are both trusted and disagree; the courses side with the edges, so the edges decide
    photo, mask = bench_photo("tiles", 15.0, 10.0, 40.0)
    pix = region_pixels(mask)
    edges = lines_estimate(photo.image, mask, pix, photo.intrinsics)
    elements = blobs_estimate(photo.image, mask, pix, photo.intrinsics)
    assert edges.trusted and elements.trusted and edges.normal is not None and elements.normal is not None
    est = estimate_plane(photo.image, mask, photo.intrinsics)
    assert est.trusted and est.cue == "lines" and "the courses side with the edges" in est.reason, est.reason
    assert est.normal is not None
    truth = photo.rotation[:, 2]
    error = np.degrees(np.arccos(min(1.0, abs(float(est.normal @ truth)))))
    elements_error = np.degrees(np.arccos(min(1.0, abs(float(elements.normal @ truth)))))
    assert error < 0.5 < 3.0 < elements_error, (error, elements_error)


def test_edges_meeting_inside_the_region_are_no_vanishing_point() -> None:
    # procedural planks at 60 degrees through a 55 degree lens: the wood grain's many short, wavy edges meet at a
    # point inside the region, which outweighs the few plank ends; parallel lines on a plane meet on its horizon,
    # outside its image, so such a point is ruled out and the plank ends' point is found
    photo, mask = bench_photo("planks", 60.0, 10.0, 55.0)
    segments, box = region_segments(photo.image, mask), region_box(mask)
    unconstrained = find_vps(segments, photo.intrinsics, np.random.default_rng(SEED))
    assert unconstrained is not None and any(_in_box(vp, box) for vp in unconstrained[:2])
    found = find_vps(segments, photo.intrinsics, np.random.default_rng(SEED), box)
    assert found is not None and not any(_in_box(vp, box) for vp in found[:2])
    est = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    error = np.degrees(np.arccos(min(1.0, abs(float(est.normal @ photo.rotation[:, 2])))))
    assert error < 3.0, error


def test_a_vanishing_line_across_the_region_is_no_hypothesis() -> None:
    # procedural planks at 45 degrees through a 40 degree lens: the grain splits into two near-level "families" whose
    # points lie beside the region and whose line crosses it; ruled out in the search, the plank ends are found
    photo, mask = bench_photo("planks", 45.0, 0.0, 40.0)
    est = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert est.trusted and est.normal is not None, est.reason
    error = np.degrees(np.arccos(min(1.0, abs(float(est.normal @ photo.rotation[:, 2])))))
    assert error < 1.0, error


def test_edges_that_run_every_way_are_not_two_families() -> None:
    # procedural terrazzo at 30 degrees through a 40 degree lens: two "families" of chip edges pass every geometric
    # check but hold under a fifth of the region's edges; the edges cue declines instead of rectifying 36 degrees off
    photo, mask = bench_photo("terrazzo", 30.0, -20.0, 40.0)
    est = lines_estimate(photo.image, mask, region_pixels(mask), photo.intrinsics)
    assert not est.trusted and "run every way" in est.reason, est.reason
    chosen = estimate_plane(photo.image, mask, photo.intrinsics)
    assert not chosen.trusted or chosen.cue != "lines", chosen.reason
