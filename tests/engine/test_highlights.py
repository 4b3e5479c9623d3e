"""Specular highlights (mate_engine/highlights.py): a clipped highlight is filled with the region's own texture; the
material's own bright specks, thin veins and an overexposed photo are left alone."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from mate_engine.cli import engine
from mate_engine.highlights import GLOW_REACH, highlight_holes, repair_highlights
from mate_engine.maps import linear_to_srgb, srgb_to_linear

SIZE = 192


def marble(seed: int = 0) -> np.ndarray:
    """SIZExSIZEx3 sRGB float32: a dark, veined texture (blurred noise, its ridges brighter), well below clipping."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal((SIZE, SIZE)).astype(np.float32), (0, 0), 3.0)
    veins = np.exp(-((noise / noise.std()) ** 2) * 4.0)  # bright where the field crosses zero: thin, winding lines
    grey = 0.05 + 0.35 * veins
    tint = np.array([1.0, 1.05, 0.95], np.float32)
    return np.asarray(linear_to_srgb(np.clip(grey[..., None] * tint, 0, 1).astype(np.float32)), np.float32)


def with_highlight(image: np.ndarray, centre: tuple[float, float], sigma: float, peak: float) -> np.ndarray:
    """The image with a mirror reflection added in linear light: a Gaussian glow of `peak` times white, clipped."""
    y, x = np.mgrid[:SIZE, :SIZE].astype(np.float32)
    glow = peak * np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * sigma**2))
    return np.asarray(linear_to_srgb(np.clip(srgb_to_linear(image) + glow[..., None], 0, 1)), np.float32)


def detail(image: np.ndarray) -> np.ndarray:
    """HxW: the luminance's departure from its 3 px mean (the texture's fine structure)."""
    grey = image.mean(axis=-1)
    return np.abs(grey - cv2.GaussianBlur(grey, (0, 0), 3.0))


def test_a_clipped_highlight_is_filled_with_the_regions_texture() -> None:
    base = marble()
    photo = with_highlight(base, (70.0, 60.0), 10.0, 4.0)
    core = photo.min(axis=-1) >= 0.99
    assert core.sum() > 300  # the highlight clips, and the material's structure there is gone
    inner = cv2.erode(core.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # beyond the detail filter's reach
    assert detail(photo)[inner].mean() < 0.1 * detail(base).mean()

    repair = repair_highlights(photo)

    assert repair.methods == ["transplant"] and repair.note is not None and "1 specular highlight" in repair.note
    assert repair.hole[core].all()
    assert not (repair.image[core].max(axis=-1) >= 0.97).any()
    # texture in the hole, about as much as elsewhere: the material, not a smooth patch
    assert detail(repair.image)[inner].mean() > 0.5 * detail(base)[~repair.hole].mean()
    # beyond a feather of the hole light is only taken out (the glow), and beyond the glow's reach nothing changes
    away = cv2.distanceTransform((~repair.hole).astype(np.uint8), cv2.DIST_L2, 5)
    near = away > 6
    assert (srgb_to_linear(repair.image[near]) <= srgb_to_linear(photo[near]) + 1e-6).all()
    far = away > GLOW_REACH * SIZE + 2
    assert far.sum() > 1000 and np.array_equal(repair.image[far], photo[far])


def test_the_glow_around_a_filled_highlight_is_taken_out_and_its_texture_kept() -> None:
    """A broad reflection clips at its centre and lifts the level all round it: the core is filled, and the light
    the glow adds around it is taken out in linear light, so the albedo read there is not a pale patch."""
    base = marble(1)
    photo = with_highlight(base, (96.0, 96.0), 16.0, 3.0)
    repair = repair_highlights(photo)
    assert repair.methods and repair.glow > 0.0 and repair.note is not None and "glow" in repair.note
    assert repair.record()["glow"] == round(repair.glow, 4)
    away = cv2.distanceTransform((~repair.hole).astype(np.uint8), cv2.DIST_L2, 5)
    ring = (away > 6) & (away < 30)  # the glow, outside the filled core and its feather
    lit, kept, truth = (srgb_to_linear(x[ring]).mean(axis=-1) for x in (photo, repair.image, base))
    assert (lit - truth).mean() > 0.05  # the glow lifts the level there
    assert abs((kept - truth).mean()) < 0.3 * (lit - truth).mean()
    assert np.corrcoef(kept, truth)[0, 1] > np.corrcoef(lit, truth)[0, 1] + 0.05  # the veins, not the glow's slope
    # a model is shown the photo with the core filled and the glow kept: the glow is evidence of a glossy surface
    assert repair.filled is not None and np.array_equal(repair.condition[ring], photo[ring])


def test_a_near_clipped_speck_beside_a_highlight_is_not_a_highlight_of_its_own() -> None:
    photo = marble(8)
    photo[80:100, 80:100] = 1.0  # a clipped core
    photo[90, 101] = 0.93  # a near-clipped pixel within the rim's reach (2 px), not touching the core
    holes, _ = highlight_holes(photo, np.ones((SIZE, SIZE), bool))
    assert len(holes) == 1 and holes[0][85, 85] and not holes[0][90, 101]


def test_the_materials_own_bright_specks_and_thin_veins_are_left_alone() -> None:
    photo = marble(1)
    photo[40:42, 10:180] = 1.0  # a clipped vein, 2 px wide
    photo[100:103, 100:103] = 1.0  # a sparkle
    repair = repair_highlights(photo)
    assert repair.note is None and repair.share == 0.0 and not repair.hole.any()
    assert np.array_equal(repair.image, photo)


def test_a_bright_saturated_colour_that_clips_one_channel_is_left_alone() -> None:
    photo = marble(7)
    photo[40:120, 30:130, 0] = 1.0  # red clipped over a large patch; green and blue keep the texture
    repair = repair_highlights(photo)
    assert repair.note is None and not repair.hole.any()
    assert np.array_equal(repair.image, photo)


def test_only_highlights_inside_the_region_are_filled() -> None:
    photo = with_highlight(marble(2), (150.0, 150.0), 10.0, 4.0)
    mask = np.zeros((SIZE, SIZE), bool)
    mask[:110, :110] = True  # the highlight is outside the region
    repair = repair_highlights(photo, mask)
    assert not repair.hole.any() and np.array_equal(repair.image, photo)


def test_an_overexposed_photo_is_left_alone_with_a_note() -> None:
    photo = marble(3)
    photo[:, : SIZE // 2] = 1.0
    repair = repair_highlights(photo)
    assert np.array_equal(repair.image, photo) and not repair.hole.any()
    assert repair.note is not None and "overexposed" in repair.note and "50%" in repair.note


def test_a_highlight_with_no_free_part_of_the_region_as_large_is_inpainted() -> None:
    photo = with_highlight(marble(4), (96.0, 96.0), 34.0, 1.8)  # about 90 px across, in the middle
    repair = repair_highlights(photo)
    assert repair.methods == ["inpaint"]
    assert not (repair.image[repair.hole].max(axis=-1) >= 0.97).any()


def test_mate_extract_fills_a_highlight_and_says_so(tmp_path: Path) -> None:
    photo = with_highlight(marble(5), (70.0, 120.0), 9.0, 4.0)
    image = tmp_path / "glossy.png"
    cv2.imwrite(str(image), np.round(photo[..., ::-1] * 255).astype(np.uint8))
    out = tmp_path / "glossy.zip"
    args = ["extract", str(image), "-o", str(out), "--engine", "classical", "--rectify", "none", "--size", str(SIZE)]
    result = CliRunner().invoke(engine, args)
    assert result.exit_code == 0, result.output
    assert "filled 1 specular highlight" in result.output
    with zipfile.ZipFile(out) as zf:
        meta = json.loads(zf.read("material.json"))
        encoded = np.frombuffer(zf.read("albedo.png"), np.uint8)
    albedo = np.asarray(cv2.imdecode(encoded, cv2.IMREAD_COLOR), np.float32)[..., ::-1] / 255.0
    record = meta["engine"]["highlights"]
    assert record["highlights"] == 1 and record["methods"] == ["transplant"] and record["repaired_share"] > 0.005
    # the albedo (in the photo's frame: the whole photo, not rectified) has the material's texture where the
    # highlight was, not a flat patch
    inner = cv2.erode((photo.min(axis=-1) >= 0.99).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    assert inner.sum() > 50
    assert detail(albedo)[inner].mean() > 0.5 * detail(albedo)[~inner].mean()


def test_mate_extract_keeps_a_highlight_when_asked(tmp_path: Path) -> None:
    photo = with_highlight(marble(5), (70.0, 120.0), 9.0, 4.0)
    image = tmp_path / "glossy.png"
    cv2.imwrite(str(image), np.round(photo[..., ::-1] * 255).astype(np.uint8))
    out = tmp_path / "kept.zip"
    args = ["extract", str(image), "-o", str(out), "--engine", "classical", "--rectify", "none", "--size", str(SIZE),
            "--keep-highlights"]  # fmt: skip
    result = CliRunner().invoke(engine, args)
    assert result.exit_code == 0, result.output
    assert "specular highlight" not in result.output
    with zipfile.ZipFile(out) as zf:
        record = json.loads(zf.read("material.json"))["engine"]["highlights"]
    assert record == {"fill": False, "repaired_share": 0.0, "highlights": 0, "methods": [], "glow": 0.0, "note": None}
