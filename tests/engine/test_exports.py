"""Artist-ready exports: ambient occlusion from the height, the packed ORM texture, the glTF that uses them, 16-bit
normals, and the viewer settings (normal strength, height scale) material.json and the glTF record."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from mate_engine import maps as M
from mate_engine.errors import InputError


def pit_and_bump(n: int = 128) -> np.ndarray:
    """A flat plateau at 0.5 with a round pit (down to 0) at x = 40 and a round bump (up to 1) at x = 90."""
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    height = np.full((n, n), 0.5, np.float32)
    height -= 0.5 * np.exp(-((x - 40) ** 2 + (y - 64) ** 2) / (2 * 4.0**2))
    height += 0.5 * np.exp(-((x - 90) ** 2 + (y - 64) ** 2) / (2 * 4.0**2))
    return height


def tileable_height(n: int = 96, seed: int = 0) -> np.ndarray:
    """Smooth periodic noise (a sum of whole-period sines): it tiles, so its AO must too."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) * (2 * np.pi / n)
    height = np.zeros((n, n), np.float32)
    for _ in range(12):
        fx, fy = rng.integers(1, 9, size=2)
        height += np.sin(fx * x + fy * y + rng.uniform(0, 2 * np.pi)).astype(np.float32) / (fx + fy)
    return height


def material(h: int = 32, w: int = 48, seed: int = 0, metal: bool = False) -> M.MaterialMaps:
    rng = np.random.default_rng(seed)
    height = rng.random((h, w)).astype(np.float32)
    return M.MaterialMaps(
        albedo=rng.random((h, w, 3)).astype(np.float32),
        normal=M.normal_from_height(height, strength=3.0),
        roughness=rng.random((h, w)).astype(np.float32),
        height=height,
        metalness=rng.random((h, w)).astype(np.float32) if metal else None,
    )


def angle_degrees(a: np.ndarray, b: np.ndarray) -> float:
    """The largest angle between two normal maps, in float64 (float32's arccos near 1 is coarser than 16 bits)."""
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    cross = np.linalg.norm(np.cross(a64, b64), axis=-1)
    return float(np.degrees(np.arctan2(cross, (a64 * b64).sum(-1))).max())


def write_zip(path: Path, maps: M.MaterialMaps, **info: object) -> zipfile.ZipFile:
    rect = np.full((8, 8, 4), 255, np.uint8)
    M.write_material_zip(path, maps, rect, M.MaterialInfo(**info))  # type: ignore[arg-type]
    return zipfile.ZipFile(path)


def png(zf: zipfile.ZipFile, name: str) -> np.ndarray:
    """A PNG of the zip as stored (bit depth kept), RGB order."""
    arr = cv2.imdecode(np.frombuffer(zf.read(name), np.uint8), cv2.IMREAD_UNCHANGED)
    assert arr is not None, f"{name} is not a PNG"
    return np.asarray(cv2.cvtColor(arr, cv2.COLOR_BGR2RGB) if arr.ndim == 3 else arr)


# --- ambient occlusion ------------------------------------------------------------------------------------------


def test_ao_is_bright_on_flat_ground_and_peaks_and_dark_in_pits() -> None:
    ao = M.ambient_occlusion(pit_and_bump(), height_scale=0.05)
    assert ao.dtype == np.float32 and ao.shape == (128, 128)
    assert ao.min() >= 0.0 and ao.max() <= 1.0
    assert ao[10, 10] > 0.999  # flat plateau, far from both
    assert ao[64, 90] > 0.999  # the top of the bump sees the whole sky
    assert ao[64, 40] < 0.85  # the bottom of the pit does not
    assert ao[64, 40] < ao[64, 46] < ao[64, 60]  # and it opens up toward the rim
    assert ao[64, 40] == ao.min()


def test_ao_grows_darker_with_the_relief_and_is_white_without_one() -> None:
    height = pit_and_bump()
    shallow, deep = (M.ambient_occlusion(height, height_scale=s)[64, 40] for s in (0.01, 0.1))
    assert deep < shallow < 1.0
    assert np.all(M.ambient_occlusion(height, height_scale=0.0) == 1.0)
    assert np.all(M.ambient_occlusion(np.full((16, 16), 0.3, np.float32)) == 1.0)


def test_tileable_ao_is_seamless() -> None:
    height = tileable_height()
    ao = M.ambient_occlusion(height, height_scale=0.05, tileable=True)
    assert ao.min() < 0.9  # there is occlusion to be seamless about
    # Wrapping makes it shift-equivariant: the AO of the map rolled by any amount is the AO rolled.
    for shift in [(1, 0), (0, 1), (37, -29), (48, 48)]:
        rolled = M.ambient_occlusion(np.roll(height, shift, axis=(0, 1)), height_scale=0.05, tileable=True)
        assert np.abs(rolled - np.roll(ao, shift, axis=(0, 1))).max() < 1e-5
    # Across the seam (last column to first) it changes no more than between any two neighbouring columns.
    inner = np.abs(np.diff(ao, axis=1)).max()
    assert np.abs(ao[:, -1] - ao[:, 0]).max() <= inner + 1e-6
    assert np.abs(ao[-1, :] - ao[0, :]).max() <= np.abs(np.diff(ao, axis=0)).max() + 1e-6


def test_a_trench_on_the_border_has_two_walls_only_when_tileable() -> None:
    n = 64
    x = np.mgrid[0:n, 0:n][1].astype(np.float32)
    # A trench centred on the left edge: tiled, its other half is at the right edge; not tiled, the edge extends.
    height = 1.0 - np.exp(-(x**2) / (2 * 3.0**2)) - np.exp(-((x - n) ** 2) / (2 * 3.0**2))
    tiled = M.ambient_occlusion(height, height_scale=0.1, tileable=True)
    single = M.ambient_occlusion(height, height_scale=0.1, tileable=False)
    assert tiled[:, 0].max() < single[:, 0].min() - 0.05  # walls on both sides, across the seam, versus one
    centred = M.ambient_occlusion(np.roll(height, n // 2, axis=1), height_scale=0.1, tileable=False)
    assert np.abs(tiled[:, 0] - centred[:, n // 2]).max() < 1e-5  # the same as that trench away from any border


# --- the zip: ao.png, orm.png, the glTF --------------------------------------------------------------------------


@pytest.mark.parametrize("metal", [False, True])
def test_orm_channels_are_the_maps(tmp_path: Path, metal: bool) -> None:
    maps = material(metal=metal)
    with write_zip(tmp_path / "m.zip", maps, tileable=True) as zf:
        names = set(zf.namelist())
        assert {"ao.png", "orm.png", "metallic_roughness.png"} <= names
        ao, orm, rough = png(zf, "ao.png"), png(zf, "orm.png"), png(zf, "roughness.png")
        assert ao.dtype == np.uint8 and ao.shape == (32, 48)
        assert orm.dtype == np.uint8 and orm.shape == (32, 48, 3)
        assert np.array_equal(orm[..., 0], ao)
        assert np.array_equal(orm[..., 1], rough)
        metal_channel = png(zf, "metalness.png") if metal else np.zeros((32, 48), np.uint8)
        assert np.array_equal(orm[..., 2], metal_channel)
        # The AO in the zip is the AO of the height as stored, with the recorded relief and tiling.
        expected = M.quantize8(M.ambient_occlusion(maps.height, M.DEFAULT_HEIGHT_SCALE, tileable=True))
        assert np.array_equal(ao, expected)
        # metallic_roughness.png stays, its G and B the same as orm.png's; R is "no occlusion" when read as ORM.
        mr = png(zf, "metallic_roughness.png")
        assert np.array_equal(mr[..., 1:], orm[..., 1:]) and np.all(mr[..., 0] == 255)
        meta = json.loads(zf.read("material.json"))
    assert meta["maps"]["ao"] == "ao.png" and meta["maps"]["orm"] == "orm.png"
    assert meta["maps"]["metallic_roughness"] == "metallic_roughness.png"
    assert set(meta["maps"].values()) <= names


def test_the_gltf_uses_orm_for_occlusion_and_metallic_roughness(tmp_path: Path) -> None:
    maps = material(metal=True)
    with write_zip(tmp_path / "m.zip", maps, normal_strength=1.5, height_scale=0.04) as zf:
        gltf = json.loads(zf.read("material.gltf"))
        names = set(zf.namelist())
        meta = json.loads(zf.read("material.json"))
    (mat,) = gltf["materials"]

    def uri(texture_info: dict) -> str:
        texture = gltf["textures"][texture_info["index"]]
        return str(gltf["images"][texture["source"]]["uri"])

    pbr = mat["pbrMetallicRoughness"]
    assert uri(pbr["baseColorTexture"]) == "albedo.png"
    assert uri(pbr["metallicRoughnessTexture"]) == "orm.png"
    assert uri(mat["occlusionTexture"]) == "orm.png"
    assert mat["occlusionTexture"].get("strength", 1.0) == 1.0
    assert uri(mat["normalTexture"]) == "normal.png"
    assert mat["normalTexture"]["scale"] == 1.5
    assert mat["extras"] == {"height_texture": "height.png", "height_scale": 0.04}
    # Every image the glTF names is in the zip; the same texture serves both ORM slots.
    assert {image["uri"] for image in gltf["images"]} <= names
    assert pbr["metallicRoughnessTexture"]["index"] == mat["occlusionTexture"]["index"]
    assert meta["normal_strength"] == 1.5 and meta["height_scale"] == 0.04 and meta["normal_bits"] == 8


def test_viewer_settings_default_and_shape_the_ao(tmp_path: Path) -> None:
    maps = material()
    with write_zip(tmp_path / "a.zip", maps) as zf:
        meta = json.loads(zf.read("material.json"))
        default_ao = png(zf, "ao.png")
    assert (meta["normal_bits"], meta["normal_strength"], meta["height_scale"]) == (8, 1.0, 0.02)
    with write_zip(tmp_path / "b.zip", maps, height_scale=0.2) as zf:
        deeper_ao = png(zf, "ao.png")
    assert deeper_ao.mean() < default_ao.mean()  # more relief, more occlusion


# --- 16-bit normals ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_16_bit_normals_round_trip(tmp_path: Path, convention: str) -> None:
    maps = material(64, 64, seed=3)
    with write_zip(tmp_path / "n.zip", maps, normal_bits=16, normal_convention=convention) as zf:
        normal = png(zf, "normal.png")
        gltf_normal = png(zf, "normal_opengl.png") if convention == "directx" else normal
        meta = json.loads(zf.read("material.json"))
    assert normal.dtype == np.uint16 and normal.shape == (64, 64, 3) and meta["normal_bits"] == 16
    assert gltf_normal.dtype == np.uint16
    back, _ = M.read_material_zip(tmp_path / "n.zip")
    M.write_material_zip(tmp_path / "n8.zip", maps, np.full((8, 8, 4), 255, np.uint8), M.MaterialInfo())
    back8, _ = M.read_material_zip(tmp_path / "n8.zip")
    error_16, error_8 = angle_degrees(back.normal, maps.normal), angle_degrees(back8.normal, maps.normal)
    assert error_16 < 0.01 < error_8  # 16 bits: under a hundredth of a degree; 8 bits: a fair part of one
    # The stored values are exactly n * 0.5 + 0.5 over 65535, in the asked convention.
    stored = M.convert_normal_convention(maps.normal, "opengl", convention)  # type: ignore[arg-type]
    assert np.abs(normal.astype(np.float64) / 65535 * 2 - 1 - stored).max() <= 1 / 65535 + 1e-6


@pytest.mark.parametrize(
    ("bits", "strength", "scale", "field"),
    [(12, 1.0, 0.02, "normal_bits"), (8, -1.0, 0.02, "normal_strength"), (8, float("nan"), 0.02, "normal_strength"),
     (8, 1.0, 2.0, "height_scale"), (16, 1.0, -0.1, "height_scale")],
)  # fmt: skip
def test_export_options_out_of_range_name_their_field(bits: int, strength: float, scale: float, field: str) -> None:
    with pytest.raises(InputError) as refused:
        M.check_export_options(bits, strength, scale)
    assert refused.value.field == field
    with pytest.raises(InputError):
        M.material_zip_bytes(material(), np.full((8, 8, 4), 255, np.uint8), M.MaterialInfo(normal_bits=bits,
                             normal_strength=strength, height_scale=scale))  # fmt: skip


# --- the command line ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def photo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("photo") / "photo.png"
    rng = np.random.default_rng(0)
    cv2.imwrite(str(path), (rng.random((48, 64, 3)) * 255).astype(np.uint8))
    return path


def extract(*args: str | Path) -> tuple[int, str]:
    from click.testing import CliRunner

    from mate_engine.cli import engine

    # The classical engine and no rectification: the export options, without a model or a depth network.
    result = CliRunner().invoke(engine, ["extract", *map(str, args), "--engine", "classical", "--rectify", "none"])
    return result.exit_code, result.output


def test_cli_writes_16_bit_normals_and_records_the_viewer_settings(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.zip"
    code, output = extract(
        photo, "-o", out, "--normal-bits", "16", "--normal-strength", "2.5", "--height-scale", "0.05"
    )
    assert code == 0, output
    with zipfile.ZipFile(out) as zf:
        meta = json.loads(zf.read("material.json"))
        gltf = json.loads(zf.read("material.gltf"))
        assert png(zf, "normal.png").dtype == np.uint16
        assert {"ao.png", "orm.png", "metallic_roughness.png"} <= set(zf.namelist())
    assert (meta["normal_bits"], meta["normal_strength"], meta["height_scale"]) == (16, 2.5, 0.05)
    assert gltf["materials"][0]["normalTexture"]["scale"] == 2.5


@pytest.mark.parametrize(
    ("flag", "value"), [("--normal-bits", "12"), ("--normal-strength", "-1"), ("--height-scale", "3")]
)
def test_cli_refuses_export_options_out_of_range_with_one_line(
    photo: Path, tmp_path: Path, flag: str, value: str
) -> None:
    out = tmp_path / "m.zip"
    code, output = extract(photo, "-o", out, flag, value)
    assert code == 2
    lines = output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and flag in lines[0], output
    assert not out.exists() and list(tmp_path.iterdir()) == []
