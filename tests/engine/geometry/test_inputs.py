"""Reading and checking inputs: photos (EXIF focal and orientation), masks, quads, boxes, depth files, options."""

import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from mate_engine.errors import InputError
from mate_engine.geometry.camera import Intrinsics, load_photo
from mate_engine.geometry.depth import check_depth, decode_depth, read_depth, z_from_depth
from mate_engine.geometry.inputs import load_inputs
from mate_engine.geometry.region import mask_from_box
from mate_engine.options import FOV_FALLBACK_DEG


def png(array: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", array)
    assert ok
    return buf.tobytes()


def photo_bytes(w: int = 64, h: int = 48, fmt: str = "PNG", exif: Image.Exif | None = None) -> bytes:
    rng = np.random.default_rng(1)
    img = Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    out = io.BytesIO()
    img.save(out, format=fmt, **({"exif": exif} if exif is not None else {}))
    return out.getvalue()


def error_of(fn, *args, **kw) -> InputError:
    with pytest.raises(InputError) as err:
        fn(*args, **kw)
    return err.value


# ---- camera ---------------------------------------------------------------------------------------------------


def test_intrinsics_from_fov_and_focal() -> None:
    intr = Intrinsics.from_fov(640, 480, 90.0)
    assert intr.fx == pytest.approx(320.0) and intr.cx == pytest.approx(319.5) and intr.cy == pytest.approx(239.5)
    assert intr.fov_deg == pytest.approx(90.0)
    # a 36 x 24 mm frame at 36 mm: the 3:2 image's width spans 36 mm, so fx = width
    full = Intrinsics.from_focal_35mm(3000, 2000, 36.0)
    assert full.fx == pytest.approx(3000.0, rel=1e-3)
    assert Intrinsics.resolve(640, 480).fov_deg == pytest.approx(FOV_FALLBACK_DEG)
    assert Intrinsics.resolve(640, 480, fov_deg=40.0, focal_35mm=24.0).fov_deg == pytest.approx(40.0)
    assert Intrinsics.resolve(640, 480, focal_35mm=36.0).fx == pytest.approx(
        Intrinsics.from_focal_35mm(640, 480, 36).fx
    )


def test_exif_focal_and_orientation_are_applied() -> None:
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    exif.get_ifd(0x8769)[0xA405] = 28
    photo = load_photo(photo_bytes(64, 48, "JPEG", exif))
    assert photo.rgb.shape == (64, 48, 3)  # upright: portrait
    assert photo.focal_35mm == pytest.approx(28.0)
    assert load_photo(photo_bytes()).focal_35mm is None


def test_photo_errors() -> None:
    assert error_of(load_photo, b"not an image at all").field == "image"
    too_big = error_of(load_photo, photo_bytes(64, 48), max_pixels=1000)
    assert too_big.field == "image" and "MP" in too_big.message
    gray16 = Image.fromarray(np.full((20, 30), 40000, np.uint16))
    buf = io.BytesIO()
    gray16.save(buf, format="PNG")
    assert load_photo(buf.getvalue()).rgb[0, 0].tolist() == [156, 156, 156]  # scaled, not clipped


# ---- depth files -----------------------------------------------------------------------------------------------


def test_depth_formats_round_trip(tmp_path: Path) -> None:
    depth = np.linspace(0.5, 3.0, 48 * 64, dtype=np.float32).reshape(48, 64)
    np.save(tmp_path / "d.npy", depth)
    cv2.imwrite(str(tmp_path / "d.tif"), depth)
    cv2.imwrite(str(tmp_path / "d.png"), np.round(depth / 3.0 * 65535).astype(np.uint16))
    np.testing.assert_array_equal(read_depth(tmp_path / "d.npy"), depth)
    np.testing.assert_array_equal(read_depth(tmp_path / "d.tif"), depth)
    np.testing.assert_allclose(read_depth(tmp_path / "d.png") / 65535 * 3.0, depth, atol=1e-4)
    np.testing.assert_array_equal(read_depth((tmp_path / "d.npy").read_bytes(), "upload.npy"), depth)
    assert error_of(decode_depth, b"garbage", "x.png").field == "depth"
    assert error_of(read_depth, tmp_path / "missing.npy").field == "depth"


def test_bad_depth_values() -> None:
    region = np.ones((4, 4), bool)
    nan = np.ones((4, 4), np.float32)
    nan[1, 1] = np.nan
    nan[0, 0] = 2
    assert "NaN" in error_of(check_depth, nan, "relative", region).message
    assert "constant" in error_of(check_depth, np.full((4, 4), 3, np.float32), "relative", region).message
    negative = np.linspace(-1, 1, 16, dtype=np.float32).reshape(4, 4)
    assert "positive" in error_of(check_depth, negative, "metric", region).message
    check_depth(negative, "relative", region)  # relative depth may be anything affine


def test_depth_modes_to_z() -> None:
    v = np.array([0.0, 0.5, 1.0], np.float32)
    np.testing.assert_allclose(z_from_depth(v, "relative", 0.8), [0.8, 1.3, 1.8])
    np.testing.assert_allclose(z_from_depth(v, "disparity", 0.5), [2.0, 1.0, 2 / 3])  # larger = nearer
    np.testing.assert_allclose(z_from_depth(v + 1, "metric", 0.8), [1.0, 1.5, 2.0])


# ---- load_inputs -----------------------------------------------------------------------------------------------


def test_load_inputs_whole_image_and_defaults() -> None:
    req = load_inputs(photo_bytes())
    assert req.image.shape == (48, 64, 3) and req.mask.all() and req.quad is None and req.depth is None
    assert req.d_shift == "auto" and req.sample_scale == 1.0


def cut_out_bytes(alpha: np.ndarray, fmt: str = "PNG") -> bytes:
    rng = np.random.default_rng(2)
    rgba = np.dstack([rng.integers(0, 255, (*alpha.shape, 3), dtype=np.uint8), alpha])
    out = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(out, format=fmt)
    return out.getvalue()


def test_a_cut_out_with_no_region_is_its_opaque_part() -> None:
    alpha = np.zeros((48, 64), np.uint8)
    alpha[8:40, 20:60] = 255
    alpha[8:40, 19] = 40  # an anti-aliased rim is the material's too
    req = load_inputs(cut_out_bytes(alpha))
    assert np.array_equal(req.mask, alpha > 0)
    assert any("alpha" in note for note in req.notes)
    # a region given is used as given
    box = np.zeros((48, 64), np.uint8)
    box[:, :10] = 255
    given = load_inputs(cut_out_bytes(alpha), mask=png(box))
    assert np.array_equal(given.mask, box > 0) and not given.notes
    # alpha the same everywhere is no cut-out: the whole image, no note
    opaque = load_inputs(cut_out_bytes(np.full((48, 64), 255, np.uint8)))
    assert opaque.mask.all() and not opaque.notes


def test_a_cut_out_palette_png_and_its_orientation() -> None:
    alpha = np.zeros((48, 64), np.uint8)
    alpha[:, 32:] = 255
    img = Image.fromarray((alpha > 0).astype(np.uint8), "P")  # palette entry 0 transparent, 1 grey
    img.putpalette([0, 0, 0, 90, 90, 90])
    out = io.BytesIO()
    img.save(out, format="PNG", transparency=0)
    assert np.array_equal(load_inputs(out.getvalue()).mask, alpha > 0)
    exif = Image.Exif()
    exif[0x0112] = 6  # shown turned 90 degrees clockwise: the opaque right half becomes the bottom half
    turned = io.BytesIO()
    Image.fromarray(np.dstack([np.full((48, 64, 3), 90, np.uint8), alpha]), "RGBA").save(turned, "PNG", exif=exif)
    photo = load_photo(turned.getvalue())
    assert photo.opaque is not None and photo.opaque.shape == (64, 48)
    assert photo.opaque[32:].all() and not photo.opaque[:32].any()


def test_mask_checks(tmp_path: Path) -> None:
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 5:40] = 255
    (tmp_path / "m.png").write_bytes(png(mask))
    req = load_inputs(photo_bytes(), mask=tmp_path / "m.png")
    assert req.mask.sum() == 20 * 35
    wrong = error_of(load_inputs, photo_bytes(), mask=png(np.ones((10, 10), np.uint8)))
    assert wrong.field == "mask" and "10x10" in wrong.message and "64x48" in wrong.message
    empty = error_of(load_inputs, photo_bytes(), mask=png(np.zeros((48, 64), np.uint8)))
    assert empty.field == "mask" and "empty" in empty.message
    rgba = np.zeros((48, 64, 4), np.uint8)
    rgba[..., :3] = 255
    rgba[:24, :, 3] = 255  # a cut-out: opaque = material
    assert load_inputs(photo_bytes(), mask=png(rgba)).mask.sum() == 24 * 64


@pytest.mark.parametrize(
    ("quad", "words"),
    [
        ("1,2,3", "8 comma-separated"),
        ("0,0,10,0,10,0.5,0,0.5", "degenerate"),
        ("0,0,0,40,60,40,60,0", "counter-clockwise"),
        ("0,0,60,40,60,0,0,40", "convex"),
        ("0,0,600,0,600,40,0,40", "inside"),
        ("0,0,x,0,60,40,0,40", "numbers"),
    ],
)
def test_quad_checks(quad: str, words: str) -> None:
    err = error_of(load_inputs, photo_bytes(), quad=quad)
    assert err.field == "quad" and words in err.message


def test_quad_gives_mask_and_corners() -> None:
    req = load_inputs(photo_bytes(), quad=[4, 4, 60, 6, 58, 44, 2, 40])
    assert req.quad is not None and req.quad.shape == (4, 2)
    assert req.mask[24, 30] and not req.mask[1, 1]


@pytest.mark.parametrize("box", ["10,10,5,20", "0,0,65,48", "1,2,3", "10,10,12,12"])
def test_box_checks(box: str) -> None:
    assert error_of(load_inputs, photo_bytes(), box=box).field == "box"


def test_box_is_refined_by_grabcut() -> None:
    # a red disc on a noisy gray ground; the box is loose around it
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(128, 10, (120, 160, 3)), 0, 255).astype(np.uint8)
    cv2.circle(img, (80, 60), 30, (220, 30, 30), -1)
    mask = mask_from_box(img, (35, 15, 125, 105), notes := [])
    disc = np.zeros((120, 160), np.uint8)
    cv2.circle(disc, (80, 60), 30, 1, -1)
    iou = (mask & disc.astype(bool)).sum() / (mask | disc.astype(bool)).sum()
    assert iou > 0.85 and not notes
    # a box over the whole image leaves GrabCut no background: the rectangle, and a note
    whole = mask_from_box(img, (0, 0, 160, 120), notes)
    assert whole.all() and notes


def test_one_region_only() -> None:
    err = error_of(load_inputs, photo_bytes(), quad="4,4,60,6,58,44,2,40", box="1,1,30,30")
    assert err.field == "region"


def test_depth_checks_in_load_inputs() -> None:
    depth = np.linspace(1, 2, 48 * 64, dtype=np.float32).reshape(48, 64)
    buf = io.BytesIO()
    np.save(buf, depth)
    req = load_inputs(photo_bytes(), depth=buf.getvalue(), depth_filename="d.npy", depth_mode="metric")
    assert req.depth is not None and req.depth_mode == "metric"
    small = io.BytesIO()
    np.save(small, depth[:10])
    err = error_of(load_inputs, photo_bytes(), depth=small.getvalue(), depth_filename="d.npy")
    assert err.field == "depth" and "64x10" in err.message and "64x48" in err.message
    bad = depth.copy()
    bad[3, 3] = np.inf
    bad_buf = io.BytesIO()
    np.save(bad_buf, bad)
    assert error_of(load_inputs, photo_bytes(), depth=bad_buf.getvalue()).field == "depth"


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"sample_scale": 0}, "sample_scale"),
        ({"sample_scale": 4.5}, "sample_scale"),
        ({"d_shift": -0.1}, "d_shift"),
        ({"d_shift": 101}, "d_shift"),
        ({"d_shift": "sometimes"}, "d_shift"),
        ({"fov_deg": 5}, "fov"),
        ({"fov_deg": 170}, "fov"),
        ({"depth_mode": "inverse"}, "depth_mode"),
        ({"mode": "magic"}, "rectify"),
        ({"mode": "quad"}, "rectify"),
    ],
)
def test_option_ranges(options: dict, field: str) -> None:
    assert error_of(load_inputs, photo_bytes(), **options).field == field


def test_option_values_accepted() -> None:
    req = load_inputs(photo_bytes(), d_shift="0.8", sample_scale=4, fov_deg=60)
    assert req.d_shift == 0.8 and req.sample_scale == 4.0 and req.fov_deg == 60.0
