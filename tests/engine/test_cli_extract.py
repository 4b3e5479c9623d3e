"""`mate extract` (docs/DESIGN.md section 2): a zip on success, exit 2 and one line on bad input, no partial output."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from mate_engine import checkpoint as C
from mate_engine.cli import engine
from tests.engine.geometry.conftest import WALL_QUAD, quad_coverage


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(0)
    image = root / "photo.png"
    cv2.imwrite(str(image), (rng.random((48, 64, 3)) * 255).astype(np.uint8))
    mask = root / "mask.png"
    m = np.zeros((48, 64), np.uint8)
    m[8:40, 8:56] = 255
    cv2.imwrite(str(mask), m)
    small_mask = root / "small_mask.png"
    cv2.imwrite(str(small_mask), m[:20, :20])
    return {"image": image, "mask": mask, "small_mask": small_mask, "checkpoint": C.save_random_checkpoint(root / "ck")}


def run(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(engine, ["extract", *map(str, args)])
    return result.exit_code, result.stderr if hasattr(result, "stderr") else result.output


def test_extract_writes_the_zip(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "mat.zip"
    code, err = run(
        files["image"], "-o", out, "--mask", files["mask"], "--checkpoint", files["checkpoint"],
        "--size", "32", "--steps", "2", "--seed", "4", "--normal-convention", "directx", "--device", "cpu",
    )  # fmt: skip
    assert code == 0, err
    assert "wrote" in err
    with zipfile.ZipFile(out) as zf:
        meta = json.loads(zf.read("material.json"))
        assert {"albedo.png", "normal.png", "roughness.png", "height.png", "rectified.png"} <= set(zf.namelist())
    assert meta["size"] == [32, 32] and meta["seed"] == 4 and meta["steps"] == 2
    assert meta["normal_convention"] == "directx" and meta["model"]["name"] == "random-tiny"
    assert meta["source"]["image_sha256"] == C.file_sha256(files["image"])  # the file's bytes


def test_no_tileable_flag_is_recorded(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "mat.zip"
    code, err = run(files["image"], "-o", out, "--checkpoint", files["checkpoint"], "--size", "32", "--steps", "1",
                    "--no-tileable")  # fmt: skip
    assert code == 0, err
    with zipfile.ZipFile(out) as zf:
        assert json.loads(zf.read("material.json"))["tileable"] is False


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--size", "30"], "size"),
        (["--steps", "0"], "steps"),
        (["--quad", "1,2,3"], "quad"),
        (["--mask", "MISSING.png"], "mask"),
        (["--mask", "SMALL"], "mask"),
        pytest.param(
            ["--device", "cuda"], "device",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="on a CUDA machine --device cuda is valid"),
        ),
    ],
)  # fmt: skip
def test_bad_input_exits_2_with_one_line(files: dict[str, Path], tmp_path: Path, extra: list[str], needle: str) -> None:
    named = {"SMALL": str(files["small_mask"]), "MISSING.png": str(tmp_path / "MISSING.png")}
    extra = [named.get(e, e) for e in extra]
    out = tmp_path / "mat.zip"
    code, err = run(files["image"], "-o", out, "--checkpoint", files["checkpoint"], *extra)
    assert code == 2
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".mat.zip.*"))  # nothing half-written


def test_missing_image_and_wrong_output_name(files: dict[str, Path], tmp_path: Path) -> None:
    code, err = run(tmp_path / "nope.jpg", "-o", tmp_path / "m.zip", "--checkpoint", files["checkpoint"])
    assert code == 2 and "image" in err
    code, err = run(files["image"], "-o", tmp_path / "m.png", "--checkpoint", files["checkpoint"])
    assert code == 2 and ".zip" in err


def test_no_default_checkpoint_says_pass_checkpoint(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(C, "DEFAULT_WEIGHTS_DIR", tmp_path)
    monkeypatch.delenv("MATE_CHECKPOINT", raising=False)
    code, err = run(files["image"], "-o", tmp_path / "m.zip")
    assert code == 2 and "--checkpoint" in err and len(err.strip().splitlines()) == 1


def test_classical_engine_needs_no_model(files: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("mate_engine.evaluation.baselines")
    out = tmp_path / "classical.zip"
    code, err = run(files["image"], "-o", out, "--mask", files["mask"], "--engine", "classical")
    assert code == 0, err
    with zipfile.ZipFile(out) as zf:
        meta = json.loads(zf.read("material.json"))
    assert meta["model"]["name"] == "classical" and meta["format"] == "mate-material/1"
    printed = [line.removeprefix("note: ") for line in err.splitlines() if line.startswith("note: ")]
    assert printed and meta["engine"]["notes"] == printed  # material.json keeps the notes the CLI prints


def test_a_tileable_quad_of_a_material_on_a_wall_has_no_line_along_its_wrap(tmp_path: Path) -> None:
    """A quad clicked on the outline of a textured material against a bright wall (the web page's default tool):
    the tileable albedo's steps next to its ends are no larger than its steps inside, so the tile repeats no line
    of the wall (docs/RECTIFY.md, "How it works": the quad's corners are the output's outer corners)."""
    height, width, quad = 240, 320, WALL_QUAD
    inside = quad_coverage(height, width, quad)
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.random((height, width, 3)).astype(np.float32), (0, 0), 2.0)
    material = 60.0 + 400.0 * (texture - texture.mean())  # dark, textured
    photo = np.clip(inside * material + (1.0 - inside) * 240.0, 0, 255).astype(np.uint8)
    image = tmp_path / "wall.png"
    cv2.imwrite(str(image), photo)
    out = tmp_path / "tile.zip"
    corners = ",".join(f"{v:g}" for v in quad.ravel())
    code, err = run(image, "-o", out, "--quad", corners, "--engine", "classical", "--size", "128")
    assert code == 0, err
    with zipfile.ZipFile(out) as zf:
        albedo = cv2.imdecode(np.frombuffer(zf.read("albedo.png"), np.uint8), cv2.IMREAD_COLOR).astype(np.float64)
    for axis in (0, 1):
        tiled = np.concatenate([albedo, albedo], axis=axis)
        steps = np.abs(np.diff(tiled, axis=axis)).mean(axis=(1 - axis, 2))
        n = albedo.shape[axis]
        near_the_wrap = steps[n - 3 : n + 2]  # the last two steps of one tile, the wrap, the first two of the next
        inside_steps = steps[4 : n - 5]
        assert near_the_wrap.max() <= inside_steps.max(), (axis, near_the_wrap, inside_steps.max())
