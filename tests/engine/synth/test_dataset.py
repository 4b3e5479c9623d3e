"""The on-disk format, determinism, resumability, the two Datasets and `mate synth`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner, Result

from mate_engine.cli import engine
from mate_engine.errors import InputError
from mate_engine.synth.dataset import KEYS, RenderedDataset, SynthDataset, write_dataset
from mate_engine.synth.render import SynthConfig

torch.set_num_threads(1)


def small_config() -> SynthConfig:
    return SynthConfig(size=40, texture_resolution=64, sky_rows=16, sky_pool=2)


def files_of(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_same_seed_writes_the_same_bytes_and_another_seed_does_not(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, seed in ((a, 5), (b, 5), (c, 6)):
        write_dataset(out, 3, size=40, seed=seed, config=small_config(), batch=2)
    fa, fb, fc = files_of(a), files_of(b), files_of(c)
    assert fa == fb
    assert fa["samples/000000/image.png"] != fc["samples/000000/image.png"]


def test_a_sample_does_not_depend_on_its_batch_or_on_the_samples_before_it() -> None:
    from mate_engine.synth.render import SynthRenderer

    together = SynthRenderer(small_config(), 9).render([0, 1, 2])
    alone = SynthRenderer(small_config(), 9)
    apart = [alone.render([i])[0] for i in (2, 1, 0)][::-1]
    for x, y in zip(together, apart, strict=True):
        assert np.array_equal(x.image, y.image) and np.array_equal(x.depth, y.depth)
        assert np.array_equal(x.maps.normal, y.maps.normal) and np.array_equal(x.mask, y.mask)


def test_the_format_holds_what_the_docs_promise(tmp_path: Path) -> None:
    write_dataset(tmp_path, 2, size=40, seed=1, config=small_config())
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["format"] == "mate-synth/1"
    assert (manifest["count"], manifest["size"], manifest["seed"]) == (2, 40, 1)
    assert manifest["materials"] is None and manifest["hdris"] is None
    folder = tmp_path / "samples" / "000001"
    assert {"image.png", "mask.png", "depth.npy", "albedo.png", "normal.png", "roughness.png", "height.png"} <= {
        p.name for p in folder.iterdir()
    }
    image = cv2.imread(str(folder / "image.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_UNCHANGED)
    height = cv2.imread(str(folder / "height.png"), cv2.IMREAD_UNCHANGED)
    depth = np.load(folder / "depth.npy")
    assert image.shape == (40, 40, 3) and image.dtype == np.uint8
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert height.dtype == np.uint16
    assert depth.dtype == np.float32 and depth.shape == (40, 40)
    assert np.all(depth[mask > 0] > 0)
    meta = json.loads((folder / "meta.json").read_text())
    for key in ("intrinsics", "world_from_camera", "azimuth_deg", "material", "hdri", "exposure", "uv"):
        assert key in meta
    pose = np.array(meta["world_from_camera"])
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
    forward = pose[:3, 2]
    assert meta["azimuth_deg"] == pytest.approx(np.degrees(np.arctan2(forward[1], forward[0])))


def test_writing_resumes_where_it_stopped(tmp_path: Path) -> None:
    full, partial = tmp_path / "full", tmp_path / "partial"
    write_dataset(full, 3, size=40, seed=2, config=small_config())
    write_dataset(partial, 2, size=40, seed=2, config=small_config())
    shutil.rmtree(partial / "samples" / "000001")
    rendered = write_dataset(partial, 3, size=40, seed=2, config=small_config())
    assert rendered == 2  # samples 1 and 2; sample 0 was kept
    assert files_of(partial) == files_of(full)


def test_another_data_set_in_the_folder_is_refused(tmp_path: Path) -> None:
    write_dataset(tmp_path, 1, size=40, seed=2, config=small_config())
    with pytest.raises(InputError, match="other settings"):
        write_dataset(tmp_path, 1, size=40, seed=3, config=small_config())


def test_read_and_rendered_datasets_give_the_same_tensors(tmp_path: Path) -> None:
    write_dataset(tmp_path, 2, size=40, seed=4, config=small_config())
    stored = SynthDataset(tmp_path)
    live = RenderedDataset(40, seed=4, length=2, config=small_config())
    assert len(stored) == 2
    for i in range(2):
        a, b = stored[i], live[i]
        assert tuple(a) == KEYS and tuple(b) == KEYS
        for key in KEYS:
            assert a[key].dtype == torch.float32, key
            assert torch.equal(a[key], b[key]), key
    item = stored[0]
    assert item["image"].shape == (3, 40, 40) and item["mask"].shape == (1, 40, 40)
    assert item["normal"].shape == (3, 40, 40) and item["K"].shape == (3, 3)
    assert item["world_from_camera"].shape == (4, 4) and item["azimuth"].shape == ()
    assert float(item["image"].max()) <= 1 and float(item["normal"].min()) >= -1
    assert torch.allclose(item["normal"].norm(dim=0), torch.ones(40, 40), atol=0.02)
    batch = torch.utils.data.default_collate([stored[0], stored[1]])
    assert batch["image"].shape == (2, 3, 40, 40)


def run_cli(*args: str) -> Result:
    """`mate synth ARGS` in this process (the exit code and the two streams, as a shell would see them)."""
    return CliRunner().invoke(engine, ["synth", *args])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--count", "0"], "count"),
        (["--count", "1", "--size", "16"], "size"),
        (["--count", "1", "--size", "4096"], "size"),
    ],
)
def test_cli_refuses_bad_numbers_with_one_line(tmp_path: Path, extra: list[str], message: str) -> None:
    result = run_cli("--out", str(tmp_path / "d"), *extra)
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "d").exists()


def test_cli_refuses_a_bad_hdri_folder_and_a_bad_material_folder(tmp_path: Path) -> None:
    hdris = tmp_path / "hdri"
    hdris.mkdir()
    (hdris / "broken.hdr").write_bytes(b"#?RADIANCE\nnot really\n")
    result = run_cli("--out", str(tmp_path / "d"), "--count", "1", "--hdri", str(hdris))
    assert result.exit_code == 2 and "broken.hdr" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1

    mats = tmp_path / "mats" / "wood"
    mats.mkdir(parents=True)
    cv2.imwrite(str(mats / "wood_Roughness.png"), np.zeros((8, 8), np.uint8))
    result = run_cli("--out", str(tmp_path / "d"), "--count", "1", "--materials", str(tmp_path / "mats"))
    assert result.exit_code == 2 and "albedo" in result.stderr and "wood" in result.stderr
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_cli_writes_a_data_set(tmp_path: Path) -> None:
    result = run_cli("--out", str(tmp_path / "d"), "--count", "2", "--size", "32", "--seed", "7")
    assert result.exit_code == 0, result.stderr
    assert len(SynthDataset(tmp_path / "d")) == 2


def test_real_materials_and_hdris_flow_into_the_samples(tmp_path: Path) -> None:
    mat = tmp_path / "materials" / "red_tiles"
    mat.mkdir(parents=True)
    cv2.imwrite(str(mat / "red_tiles_Color.png"), np.full((32, 32, 3), (40, 40, 200), np.uint8))  # BGR: red
    cv2.imwrite(str(mat / "red_tiles_Roughness.png"), np.full((32, 32), 200, np.uint8))
    hdris = tmp_path / "hdri"
    hdris.mkdir()
    sky = np.full((16, 32, 3), 0.2, np.float32)
    sky[:8] = 1.5
    assert cv2.imwrite(str(hdris / "test_sky.hdr"), sky)
    cfg = small_config()
    cfg.real_material_chance = cfg.real_hdri_chance = 1.0
    write_dataset(tmp_path / "d", 2, size=40, seed=0, materials_dir=tmp_path / "materials", hdri_dir=hdris, config=cfg)
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert manifest["material_names"] == ["red_tiles"] and manifest["hdri_names"] == ["test_sky.hdr"]
    data = SynthDataset(tmp_path / "d")
    meta = data.meta(0)
    assert meta["material"] == {"name": "red_tiles", "family": "real"} and meta["hdri"] == "test_sky.hdr"
    item = data[0]
    assert torch.allclose(item["albedo"][:, 5, 5], torch.tensor([200, 40, 40]) / 255.0, atol=2 / 255)
    assert float(item["roughness"].mean()) == pytest.approx(200 / 255, abs=2 / 255)
    photo = item["image"][:, item["mask"][0] > 0]
    assert float(photo[0].mean()) > float(photo[1].mean())  # a red material looks red
