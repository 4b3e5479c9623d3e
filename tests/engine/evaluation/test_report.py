"""`mate eval` on a tiny synthetic folder: every measure for every engine, rectification and depth tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from mate_engine import checkpoint
from mate_engine.cli import engine
from mate_engine.evaluation.report import default_engines, evaluate, load_eval_samples, markdown
from mate_engine.models.depth_net import MODEL_TYPE, BuiltinDepthProvider, DepthNet, DepthNetConfig
from mate_engine.synth.dataset import write_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    write_dataset(out, 2, size=48, seed=3)
    return out


@pytest.fixture(scope="module")
def depth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("depth")
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(channels=[8, 16], input_size=32))
    checkpoint.write_checkpoint(
        out, kind="depth", name="random-depth", version="0", weights=net.state_dict(),
        model_config={"model_type": MODEL_TYPE, "channels": [8, 16], "input_size": 32, "blocks_per_level": 2,
                      "groups": 8},
    )  # fmt: skip
    return out


@pytest.mark.slow
def test_every_measure_for_every_engine(synth_dir: Path, depth_dir: Path, tmp_path: Path) -> None:
    samples = load_eval_samples(synth_dir, real_only=False)
    assert len(samples) == 2 and load_eval_samples(synth_dir, real_only=True) == []  # procedural only
    model_dir = checkpoint.save_random_checkpoint(tmp_path / "model", "tiny", reference_size=32, concat_reference=True)
    engines = default_engines("diffusion", str(model_dir), steps=2, size=32)
    report = evaluate(samples, engines, BuiltinDepthProvider(depth_dir), progress=False)
    assert list(report.engines) == ["diffusion", "classical", "identity"]
    for table in report.engines.values():
        for name in ("albedo", "normal", "roughness", "height"):
            assert {"ssim", "stats", "spectrum"} <= set(table[name])
            assert all(np.isfinite(v) for v in table[name].values())
        assert table["normal"]["angular_deg"] >= 0
    assert report.engines["identity"]["normal"]["angular_deg"] > 0  # flat normal vs a bumpy truth
    assert set(report.rectification) == {"none", "depth network", "default path", "true depth"}
    assert 0 <= report.depth["delta1"] <= 1 and report.depth["abs_rel"] >= 0
    text = markdown(report)
    assert "| albedo | SSIM ↑ |" in text and "n/a (no weights)" in text and "AbsRel" in text
    data = report.to_json()
    assert data["lpips"] == "n/a (no weights)" and len(data["samples"]) == 2


def test_eval_cli_baselines_json(synth_dir: Path, depth_dir: Path, tmp_path: Path) -> None:
    from mate_engine.geometry.depth import register_depth_provider

    register_depth_provider("test-random", lambda: BuiltinDepthProvider(depth_dir))
    out = tmp_path / "report.json"
    result = CliRunner().invoke(
        engine,
        ["eval", "--data", str(synth_dir), "--engine", "classical", "--all-samples", "--depth-model", "test-random",
         "--json", str(out), "--markdown", str(tmp_path / "r.md"), "--geometry", "exact",
         "--sheet", str(tmp_path / "sheet.png"), "--sheet-rows", "2"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert set(data["engines"]) == {"classical", "identity", "constant", "unrelated"}
    assert data["info"]["geometry"] == "exact"
    for name in ("albedo", "normal", "roughness", "height"):  # the references carry no structure of the truth
        assert abs(data["engines"]["constant"][name]["ncc"]) < 1e-6
    text = (tmp_path / "r.md").read_text()
    assert "| height | spectrum distance ↓ |" in text and "| albedo | NCC ↑ |" in text
    from PIL import Image

    with Image.open(tmp_path / "sheet.png") as sheet:  # 2 rows; photo + (truth, classical) x 4 maps
        assert sheet.size[0] > 9 * 96 and sheet.size[1] > 2 * 96


def test_eval_cli_refuses_a_folder_without_held_out_samples(synth_dir: Path) -> None:
    result = CliRunner().invoke(engine, ["eval", "--data", str(synth_dir), "--engine", "identity"])
    assert result.exit_code == 2 and "--all-samples" in result.output


def test_ncc_per_material_is_each_materials_mean() -> None:
    from mate_engine.evaluation.report import EvalReport

    def scores(ncc: float) -> dict[str, dict[str, float]]:
        return {m: {"ncc": ncc} for m in ("albedo", "normal", "roughness", "height")}

    samples = [
        {"material": "stone", "diffusion": scores(0.8), "classical": scores(0.6), "constant": scores(0.0)},
        {"material": "stone", "diffusion": scores(0.5), "classical": scores(0.6), "constant": scores(0.0)},
        {"material": "marble", "diffusion": scores(0.1), "classical": scores(0.3), "constant": scores(0.0)},
    ]
    engines = {e: {m: {"ncc": 0.0} for m in ("albedo", "normal", "roughness", "height")} for e in samples[0]}
    del engines["material"]
    report = EvalReport(engines=engines, rectification={}, depth={}, samples=samples)
    per = report.per_material()
    assert list(per) == ["marble", "stone"]
    assert per["stone"]["diffusion"]["albedo"] == pytest.approx(0.65)
    assert per["marble"]["classical"]["height"] == pytest.approx(0.3)
    text = markdown(report)
    assert "| stone (2) | albedo | **0.650** | 0.600 |" in text
    assert "| marble (1) | normal | 0.100 | **0.300** |" in text  # the reference (constant) is left out
    assert report.to_json()["per_material_ncc"] == per


def test_paired_difference_is_the_mean_difference_with_a_photo_bootstrap_interval() -> None:
    from mate_engine.evaluation.report import EvalReport

    def scores(ncc: float) -> dict[str, dict[str, float]]:
        return {"albedo": {"ncc": ncc}}

    # b beats a by 0.1 on every photo but one, where it loses by 0.5: the mean gain is small and uncertain
    gains = [0.1] * 9 + [-0.5]
    samples = [{"material": "stone", "a": scores(0.5), "b": scores(0.5 + g)} for g in gains]
    report = EvalReport(engines={"a": {}, "b": {}}, rectification={}, depth={}, samples=samples)
    mean, low, high = report.paired_difference("b", "a")
    assert mean == pytest.approx(0.04)
    assert low < 0.0 < mean < high <= 0.1 + 1e-12  # the one bad photo puts zero inside the interval
    same = EvalReport(engines={"a": {}, "b": {}}, rectification={}, depth={}, samples=samples[:9])
    assert same.paired_difference("b", "a") == pytest.approx((0.1, 0.1, 0.1))  # a constant gain: no spread
    assert report.paired_difference("a", "b")[0] == pytest.approx(-0.04)
    with pytest.raises(ValueError):
        EvalReport(engines={}, rectification={}, depth={}).paired_difference("a", "b")


def test_eval_cli_skips_the_first_samples(synth_dir: Path, tmp_path: Path) -> None:
    """--skip N leaves out the first N samples (with --limit, a later slice: the split that chooses settings)."""
    out = tmp_path / "report.json"
    args = ["eval", "--data", str(synth_dir), "--engine", "identity", "--all-samples", "--depth-model", "none"]
    result = CliRunner().invoke(engine, [*args, "--skip", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    names = [s.name for s in load_eval_samples(synth_dir, real_only=False)]
    assert [s["name"] for s in data["samples"]] == names[1:] and data["info"]["skipped"] == 1
    result = CliRunner().invoke(engine, [*args, "--skip", "2"])
    assert result.exit_code == 2 and "--skip 2 leaves no samples" in result.output
