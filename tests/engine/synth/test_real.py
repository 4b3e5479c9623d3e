"""Real material folders in ambientCG, Poly Haven, MatSynth and plain naming, made here with OpenCV."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

import cv2
import numpy as np
import pytest
import torch

from mate_engine.errors import InputError
from mate_engine.synth.real import (
    MaterialLibrary,
    classify,
    find_material_folders,
    load_material,
    scan_material_folder,
)

N = 16


def rgb_write(path: Path, rgb: np.ndarray) -> None:
    assert cv2.imwrite(str(path), rgb[..., ::-1] if rgb.ndim == 3 else rgb)


def normal_image(tilt_x: float, tilt_y: float, dtype: type = np.uint8) -> np.ndarray:
    n = np.array([tilt_x, tilt_y, 1.0])
    n /= np.linalg.norm(n)
    scale = 255 if dtype == np.uint8 else 65535
    return np.broadcast_to(np.round((n * 0.5 + 0.5) * scale), (N, N, 3)).astype(dtype)


def gradient(dtype: type = np.uint8) -> np.ndarray:
    scale = 255 if dtype == np.uint8 else 65535
    return np.tile(np.linspace(0, scale, N), (N, 1)).astype(dtype)


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("Bricks066_1K-JPG_Color.jpg", "albedo"),
        ("Bricks066_1K-JPG_NormalGL.jpg", "normal"),
        ("Bricks066_1K-JPG_NormalDX.jpg", "normal_dx"),
        ("Bricks066_1K-JPG_Displacement.jpg", "height"),
        ("Metal030_1K-JPG_Color.jpg", "albedo"),
        ("Metal030_1K-JPG_Metalness.jpg", "metalness"),
        ("metal_plate_diff_1k.jpg", "albedo"),
        ("metal_plate_metal_1k.png", "metalness"),
        ("denim_fabric_nor_gl_1k.png", "normal"),
        ("denim_fabric_nor_dx_1k.exr", "normal_dx"),
        ("denim_fabric_rough_1k.jpg", "roughness"),
        ("denim_fabric_disp_1k.png", "height"),
        ("basecolor.png", "albedo"),
        ("metallic.png", "metalness"),
        ("height.png", "height"),
        ("albedo.jpg", "albedo"),
        ("Bricks066_1K-JPG_AmbientOcclusion.jpg", None),
        ("notes.txt", None),
    ],
)
def test_file_names_are_read_as_the_right_map(name: str, kind: str | None) -> None:
    assert classify(Path(name)) == kind


def test_ambientcg_folder_with_directx_normals_is_converted_to_opengl(tmp_path: Path) -> None:
    d = tmp_path / "Bricks066"
    d.mkdir()
    rgb_write(d / "Bricks066_1K-JPG_Color.png", np.full((N, N, 3), (200, 100, 50), np.uint8))
    rgb_write(d / "Bricks066_1K-JPG_NormalDX.png", normal_image(0.3, 0.4))
    rgb_write(d / "Bricks066_1K-JPG_Roughness.png", np.full((N, N), 128, np.uint8))
    rgb_write(d / "Bricks066_1K-JPG_Displacement.png", gradient())
    mat = load_material(scan_material_folder(d), 8)
    assert mat.albedo.shape == (3, 8, 8)
    assert torch.allclose(mat.albedo[:, 0, 0], torch.tensor([200, 100, 50]) / 255.0, atol=1e-3)
    expected = torch.tensor([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])  # green flipped
    assert torch.allclose(mat.normal[:, 4, 4], expected.float(), atol=0.01)
    assert float(mat.roughness.mean()) == pytest.approx(128 / 255, abs=1e-3)
    assert float(mat.height.min()) == 0 and float(mat.height.max()) == pytest.approx(1.0)
    assert mat.metalness is None


def test_poly_haven_folder_with_16_bit_maps_and_rgb_scalars(tmp_path: Path) -> None:
    d = tmp_path / "denim_fabric"
    d.mkdir()
    rgb_write(d / "denim_fabric_diff_1k.jpg", np.full((N, N, 3), 90, np.uint8))
    rgb_write(d / "denim_fabric_nor_gl_1k.png", normal_image(-0.2, 0.1, np.uint16))
    rough = np.zeros((N, N, 3), np.uint16)
    rough[..., 0] = 30000  # red channel: the one to read
    rough[..., 1:] = 65535
    rgb_write(d / "denim_fabric_rough_1k.png", rough)
    rgb_write(d / "denim_fabric_disp_1k.png", np.dstack([gradient(np.uint16)] * 3))
    rgb_write(d / "denim_fabric_metal_1k.png", np.zeros((N, N), np.uint8))
    files = scan_material_folder(d)
    assert files.metalness is not None and not files.normal_directx
    mat = load_material(files, N)
    assert float(mat.roughness.mean()) == pytest.approx(30000 / 65535, abs=1e-4)  # 16 bits kept, channel 0
    n = np.array([-0.2, 0.1, 1.0]) / np.linalg.norm([-0.2, 0.1, 1.0])
    assert torch.allclose(mat.normal[:, 3, 3], torch.tensor(n).float(), atol=1e-3)
    assert mat.metalness is not None and float(mat.metalness.max()) == 0


def test_matsynth_and_plain_names_and_exr_height(tmp_path: Path) -> None:
    ms = tmp_path / "set" / "matsynth_wood"
    ms.mkdir(parents=True)
    rgb_write(ms / "basecolor.png", np.full((N, N, 3), 120, np.uint8))
    rgb_write(ms / "normal.png", normal_image(0.0, 0.0))
    cv2.imwrite(str(ms / "height.exr"), np.tile(np.linspace(-2, 5, N, dtype=np.float32), (N, 1)))
    plain = tmp_path / "set" / "plain"
    plain.mkdir()
    rgb_write(plain / "albedo.jpg", np.full((N, N, 3), 60, np.uint8))
    folders = find_material_folders(tmp_path / "set")
    assert [f.name for f in folders] == ["matsynth_wood", "plain"]
    lib = MaterialLibrary(tmp_path / "set", 8)
    wood = lib.get(0)
    assert float(wood.height[0, 0, 0]) == 0 and float(wood.height[0, 0, -1]) == pytest.approx(1.0)
    only_albedo = lib.get(1)
    assert float(only_albedo.roughness.mean()) == 0.5 and float(only_albedo.normal[2].min()) == 1.0
    assert find_material_folders(plain) == [plain]  # a material folder itself is accepted too


def test_a_folder_without_albedo_names_the_folder(tmp_path: Path) -> None:
    d = tmp_path / "nothing_here"
    d.mkdir()
    rgb_write(d / "thing_Roughness.png", np.zeros((N, N), np.uint8))
    with pytest.raises(InputError, match=r"nothing_here.*albedo") as err:
        scan_material_folder(d)
    assert err.value.field == "materials"


def test_an_unreadable_map_names_the_file(tmp_path: Path) -> None:
    d = tmp_path / "broken"
    d.mkdir()
    rgb_write(d / "albedo.png", np.zeros((N, N, 3), np.uint8))
    (d / "normal.png").write_bytes(b"\x89PNG\r\n\x1a\n not a png")
    with pytest.raises(InputError, match=r"normal\.png"):
        scan_material_folder(d)


def test_maps_of_different_sizes_are_refused(tmp_path: Path) -> None:
    d = tmp_path / "mixed"
    d.mkdir()
    rgb_write(d / "albedo.png", np.zeros((N, N, 3), np.uint8))
    rgb_write(d / "roughness.png", np.zeros((2 * N, 2 * N), np.uint8))
    with pytest.raises(InputError, match="different sizes"):
        scan_material_folder(d)


def test_an_empty_or_missing_root_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        find_material_folders(tmp_path / "nope")
    with pytest.raises(InputError, match="no material folders"):
        find_material_folders(tmp_path)
