"""The zip contract (docs/DESIGN.md section 4) and the map conventions."""

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from mate_engine import maps as M


def random_maps(h: int = 32, w: int = 48, seed: int = 0, metal: bool = False) -> M.MaterialMaps:
    rng = np.random.default_rng(seed)
    height = rng.random((h, w)).astype(np.float32)
    return M.MaterialMaps(
        albedo=rng.random((h, w, 3)).astype(np.float32),
        normal=M.normal_from_height(height, strength=3.0),
        roughness=rng.random((h, w)).astype(np.float32),
        height=height,
        metalness=rng.random((h, w)).astype(np.float32) if metal else None,
    )


def test_srgb_roundtrip() -> None:
    x = np.linspace(0, 1, 1001, dtype=np.float32)
    assert np.abs(M.linear_to_srgb(M.srgb_to_linear(x)) - x).max() < 1e-5
    assert M.srgb_to_linear(np.array([0.5]))[0] == pytest.approx(0.2140, abs=1e-4)


def test_normal_from_height_points_uphill_in_opengl() -> None:
    # Height grows to the right (+x) and toward the top of the image (+y in OpenGL): the normal leans to -x and -y.
    yy, xx = np.mgrid[0:16, 0:16].astype(np.float32)
    n = M.normal_from_height(xx / 16 - yy / 16, wrap=False)
    assert n[8, 8, 0] < 0 and n[8, 8, 1] < 0 and n[8, 8, 2] > 0
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)


def test_zip_matches_contract(tmp_path: Path) -> None:
    maps = random_maps(metal=True)
    rect = np.zeros((20, 30, 4), np.uint8)
    rect[..., 3] = 255
    info = M.MaterialInfo(seed=7, steps=3, model={"name": "t", "version": "1", "sha256": "ab"}, image_sha256="cd")
    out = tmp_path / "out.zip"
    M.write_material_zip(out, maps, rect, info)
    assert not [p for p in tmp_path.iterdir() if p.name != "out.zip"], "a temporary file was left behind"
    with zipfile.ZipFile(out) as zf:
        names = set(zf.namelist())
        assert {
            "albedo.png",
            "normal.png",
            "roughness.png",
            "height.png",
            "rectified.png",
            "material.json",
            "material.gltf",
            "metallic_roughness.png",
        } <= names
        meta = json.loads(zf.read("material.json"))
        gltf = json.loads(zf.read("material.gltf"))

        def dec(n: str) -> np.ndarray:
            return cv2.imdecode(np.frombuffer(zf.read(n), np.uint8), cv2.IMREAD_UNCHANGED)

        assert dec("albedo.png").shape == (32, 48, 3) and dec("albedo.png").dtype == np.uint8
        assert dec("normal.png").shape == (32, 48, 3)
        assert dec("roughness.png").shape == (32, 48) and dec("roughness.png").dtype == np.uint8
        height = dec("height.png")
        assert height.dtype == np.uint16 and height.min() == 0 and height.max() == 65535
        assert dec("rectified.png").shape == (20, 30, 4)
    assert meta["format"] == "mate-material/1" and meta["size"] == [48, 32]
    assert meta["seed"] == 7 and meta["steps"] == 3 and meta["normal_convention"] == "opengl"
    assert meta["model"] == {"name": "t", "version": "1", "sha256": "ab"}
    assert meta["source"] == {"image_sha256": "cd"}
    assert gltf["asset"]["version"] == "2.0" and gltf["images"][0]["uri"] == "albedo.png"
    back, _ = M.read_material_zip(out)
    assert np.abs(back.albedo - maps.albedo).max() <= 0.5 / 255 + 1e-6
    assert np.degrees(np.arccos(np.clip((back.normal * maps.normal).sum(-1), -1, 1))).max() < 1.0


def test_directx_flips_green_and_reads_back(tmp_path: Path) -> None:
    maps = random_maps()
    rect = np.zeros((8, 8, 4), np.uint8)
    gl = M.encode_maps(maps, "opengl")["normal"]
    dx = M.encode_maps(maps, "directx")["normal"]
    assert np.array_equal(gl[..., 0], dx[..., 0])
    assert np.abs(gl[..., 1].astype(int) + dx[..., 1].astype(int) - 255).max() <= 1
    M.write_material_zip(tmp_path / "dx.zip", maps, rect, M.MaterialInfo(normal_convention="directx"))
    back, meta = M.read_material_zip(tmp_path / "dx.zip")
    assert meta["normal_convention"] == "directx"
    assert (back.normal * maps.normal).sum(-1).min() > 0.999
    with zipfile.ZipFile(tmp_path / "dx.zip") as zf:
        assert json.loads(zf.read("material.gltf"))["images"][2]["uri"] == "normal_opengl.png"


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    maps = random_maps()
    with pytest.raises(ValueError):
        M.write_material_zip(tmp_path / "bad.zip", maps, np.zeros((4, 4, 3), np.uint8), M.MaterialInfo())
    assert list(tmp_path.iterdir()) == []


def test_png_keeps_16_bits(tmp_path: Path) -> None:
    img = (np.arange(64 * 64, dtype=np.uint32) * 16).reshape(64, 64).astype(np.uint16)
    M.write_png(tmp_path / "h.png", img)
    assert np.array_equal(M.read_image(tmp_path / "h.png"), img)


def test_make_seamless_corrects_only_near_the_ends_and_keeps_the_layout() -> None:
    """Opposite edges then continue each other (the step across the wrap is one of the image's own steps), the
    middle is the image itself, on the axes asked; near the ends only a smooth change of level is added, so the
    image's detail stays where it was (an offset-and-blend would mix in another part of the image there)."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:80]
    grain = 0.02 * rng.standard_normal((64, 80))
    image = np.clip(0.3 + 0.4 * x / 80 + 0.2 * y / 64 + grain, 0, 1)
    out = M.make_seamless(image)  # reaches SEAM_MIN_PX (16 px) here, more than 1/32 of the edge
    np.testing.assert_allclose(out[16:-16, 16:-16], image[16:-16, 16:-16], atol=1e-6)
    for axis in (0, 1):
        lines = np.moveaxis(out, axis, 0)
        seam, steps = np.abs(lines[0] - lines[-1]).mean(), np.abs(np.diff(lines, axis=0)).mean(axis=1)
        assert seam <= 1.5 * np.median(steps), axis
        raw = np.moveaxis(image, axis, 0)
        assert np.abs(raw[0] - raw[-1]).mean() > 5 * np.median(steps)  # the ramp's seam, which was removed
    change = out - image  # the correction: smooth, so the grain near the ends is the image's own
    edge = (slice(1, 15), slice(1, 79))
    assert np.corrcoef((out - gaussian_filter(out, 2))[edge].ravel(), grain[edge].ravel())[0, 1] > 0.95
    assert np.abs(change).max() > 0.1
    only_rows = M.make_seamless(image, axes=(0,))
    np.testing.assert_allclose(only_rows[16:-16], image[16:-16], atol=1e-6)  # columns' ends untouched
    wide = M.make_seamless(image, min_reach_px=24)
    np.testing.assert_allclose(wide[24:-24, 24:-24], image[24:-24, 24:-24], atol=1e-6)
    assert not np.allclose(wide[16:24, 1:-1], image[16:24, 1:-1], atol=1e-3)
    signed = M.make_seamless(image - 0.5, value_range=None)
    assert signed.min() < 0  # not clipped: normals' X and Y are signed


def test_make_seamless_changes_an_image_that_already_wraps_by_less_than_a_step() -> None:
    """Periodic plus smooth takes the step across the wrap for a jump (the decomposition knows no neighbour beyond
    an end), so even a tile that already wraps is smoothed at its ends, but by no more than one of its own steps."""
    y, x = np.mgrid[0:48, 0:64]
    tile = 0.5 + 0.2 * np.sin(2 * np.pi * 3 * x / 64) * np.cos(2 * np.pi * 2 * y / 48)
    step = max(np.abs(np.diff(tile, axis=a)).max() for a in (0, 1))
    for reach in (M.SEAM_REACH, None):
        assert np.abs(M.make_seamless(tile, reach=reach) - tile).max() <= 1.2 * step
    np.testing.assert_allclose(M.make_seamless(tile)[16:-16, 16:-16], tile[16:-16, 16:-16], atol=1e-6)


def test_seamless_maps_leaves_an_axis_whose_ends_the_region_reaches_on_different_lines() -> None:
    """A letterboxed region touching the top in a few columns and the bottom in others meets the flat fill across
    the wrap at both ends: its ends' level is left alone (smoothing their jump to what lies outside the region bent
    it by 0.4 on a held-out photo). A region reaching both ends on the same columns is made seamless."""
    rng = np.random.default_rng(4)
    h, w = 64, 80
    albedo = np.clip(0.4 + 0.05 * rng.standard_normal((h, w, 3)), 0, 1).astype(np.float32)
    albedo[-8:] += 0.4  # a bright band at the bottom: a large jump across the wrap
    maps = M.MaterialMaps.flat(h, w)
    maps.albedo = np.clip(albedo, 0, 1)
    slanted = np.zeros((h, w), bool)  # touches the top in columns 0-9, the bottom in columns 30-79
    for row in range(h):
        slanted[row, max(0, row // 2 - 2) : min(w, 10 + row)] = True
    slanted[-1, 30:] = True
    assert slanted[0].sum() and slanted[-1].sum() and not (slanted[0] & slanted[-1]).any()
    assert not M.spans(slanted, 0)
    np.testing.assert_array_equal(M.seamless_maps(maps, slanted).albedo, maps.albedo)
    full = np.ones((h, w), bool)
    assert M.spans(full, 0) and M.spans(full, 1)
    seamed = M.seamless_maps(maps, full).albedo
    assert np.abs(seamed[0] - seamed[-1]).mean() < 0.5 * np.abs(albedo[0] - albedo[-1]).mean()
