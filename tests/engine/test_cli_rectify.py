"""`mate rectify` (docs/DESIGN.md section 2): writes an RGBA PNG (alpha = mask); a bad input exits 2 with one line and
leaves nothing behind."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mate_engine.cli import engine
from mate_engine.geometry.plane_scene import (
    dot_texture,
    framed_rectangle,
    image_texture,
    lattice_residual,
    render_plane,
    tile_texture,
)


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("cli-rectify")
    scene = render_plane(192, 144, dot_texture(0.25), tilt_deg=40.0, fov_deg=55.0, distance=3.0, supersample=3)
    files = {
        "image": folder / "photo.png",
        "depth": folder / "depth.npy",
        "relative": folder / "relative.tif",
        "nan": folder / "nan.npy",
        "mask": folder / "mask.png",
        "small_mask": folder / "small_mask.png",
        "empty_mask": folder / "empty.png",
        "text": folder / "notes.txt",
    }
    cv2.imwrite(str(files["image"]), scene.image[..., ::-1])
    np.save(files["depth"], scene.depth)
    cv2.imwrite(str(files["relative"]), (scene.depth * 3 - 1).astype(np.float32))
    nan = scene.depth.copy()
    nan[5, 5] = np.nan
    np.save(files["nan"], nan)
    mask = np.zeros((144, 192), np.uint8)
    mask[20:120, 30:170] = 255
    cv2.imwrite(str(files["mask"]), mask)
    cv2.imwrite(str(files["small_mask"]), mask[:100])
    cv2.imwrite(str(files["empty_mask"]), np.zeros((144, 192), np.uint8))
    files["text"].write_text("hello")
    return files


def run(*args: str):
    return CliRunner().invoke(engine, ["rectify", *args])


def test_rectify_with_metric_depth_writes_rgba(scene_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "rectified.png"
    result = run(
        str(scene_files["image"]), "-o", str(out), "--depth", str(scene_files["depth"]), "--depth-mode", "metric"
    )
    assert result.exit_code == 0, result.output
    assert "wrote" in result.stderr and "depth" in result.stderr
    rgba = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert rgba.ndim == 3 and rgba.shape[2] == 4
    alpha = rgba[..., 3] > 0
    assert alpha.mean() > 0.5 and set(np.unique(rgba[..., 3])) <= {0, 255}
    rgb = cv2.cvtColor(rgba, cv2.COLOR_BGRA2RGB)
    assert lattice_residual(rgb, alpha).rms < 0.03


def test_rectify_relative_tiff_auto_and_mask(scene_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "r.png"
    args = ["--depth", str(scene_files["relative"]), "--mask", str(scene_files["mask"]), "--d-shift", "auto"]
    result = run(str(scene_files["image"]), "-o", str(out), *args)
    assert result.exit_code == 0, result.output
    assert "d_shift" in result.stderr and out.is_file()


def test_no_depth_falls_back_to_none_with_a_note(scene_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "r.png"
    result = run(str(scene_files["image"]), "-o", str(out), "--box", "20,20,150,120", "--depth-model", "none")
    assert result.exit_code == 0, result.output
    assert "no depth available: --rectify auto fell back to none" in result.stderr
    assert cv2.imread(str(out), cv2.IMREAD_UNCHANGED).shape[:2] == (100, 130)


def test_depth_comes_from_the_builtin_network_when_asked(scene_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "r.png"
    result = run(str(scene_files["image"]), "-o", str(out), "--box", "20,20,150,120", "--rectify", "depth")
    assert result.exit_code == 0, result.output
    assert "depth estimated by builtin" in result.stderr and ", depth, d_shift" in result.stderr
    assert out.is_file()


def test_default_path_says_why_it_left_the_region(tmp_path: Path) -> None:
    # speckle has no straight edges and no alike texture elements: the region is left as it is, with the reason
    speckle = image_texture(np.random.default_rng(0).random((64, 64, 3)), 1.0)
    scene = render_plane(320, 240, speckle, tilt_deg=40.0, yaw_deg=10.0, fov_deg=55.0)
    cv2.imwrite(str(tmp_path / "speckle.png"), scene.image[..., ::-1])
    out = tmp_path / "r.png"
    result = run(str(tmp_path / "speckle.png"), "-o", str(out), "--box", "20,20,300,220")
    assert result.exit_code == 0, result.output
    assert "note: left the region as it is (no rectification): " in result.stderr
    assert ", none)" in result.stderr and out.is_file()


def test_default_path_rectifies_tiles_by_their_plane(tmp_path: Path) -> None:
    scene = render_plane(320, 240, tile_texture(0.25), tilt_deg=40.0, yaw_deg=15.0, fov_deg=55.0)
    _, quad = framed_rectangle(scene)
    mask = np.zeros((240, 320), np.uint8)
    cv2.fillPoly(mask, [np.round(quad).astype(np.int32)], 255)
    cv2.imwrite(str(tmp_path / "tiles.png"), scene.image[..., ::-1])
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    out = tmp_path / "r.png"
    result = run(str(tmp_path / "tiles.png"), "-o", str(out), "--mask", str(tmp_path / "mask.png"), "--fov", "55")
    assert result.exit_code == 0, result.output
    assert "note: rectified by the photo's plane: plane from" in result.stderr and ", plane)" in result.stderr


def test_quad_mode(scene_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "q.png"
    result = run(str(scene_files["image"]), "-o", str(out), "--quad", "40,30,150,30,170,120,20,120")
    assert result.exit_code == 0, result.output
    assert "quad" in result.stderr


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--mask", "{small_mask}"], "mask:"),
        (["--mask", "{empty_mask}"], "mask:"),
        (["--depth", "{nan}"], "depth:"),
        (["--depth", "{text}"], "depth:"),
        (["--quad", "10,10,11,10,11,11,10,11"], "quad:"),
        (["--box", "10,10,5,5"], "box:"),
        (["--sample-scale", "5"], "--sample-scale:"),
        (["--d-shift", "-1"], "--d-shift:"),
        (["--fov", "200"], "fov:"),
        (["--rectify", "quad"], "rectify:"),
        (["--rectify", "depth", "--depth-model", "none"], "depth:"),
        (["--depth-model", "{text}"], "--depth-model:"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    scene_files: dict[str, Path], tmp_path: Path, extra: list[str], field: str
) -> None:
    out = tmp_path / "never.png"
    args = [a.format(**{k: str(v) for k, v in scene_files.items()}) for a in extra]
    result = run(str(scene_files["image"]), "-o", str(out), *args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and field in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_non_image_and_bad_output(scene_files: dict[str, Path], tmp_path: Path) -> None:
    result = run(str(scene_files["text"]), "-o", str(tmp_path / "x.png"))
    assert result.exit_code == 2 and "IMAGE:" in result.stderr
    result = run(str(scene_files["image"]), "-o", str(tmp_path / "x.jpg"))
    assert result.exit_code == 2 and "output:" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_depth_model_from_environment(scene_files: dict[str, Path], tmp_path: Path) -> None:
    result = CliRunner(env={"MATE_DEPTH_MODEL": str(tmp_path / "missing-model")}).invoke(
        engine, ["rectify", str(scene_files["image"]), "-o", str(tmp_path / "x.png")]
    )
    assert result.exit_code == 2 and "--depth-model:" in result.stderr
