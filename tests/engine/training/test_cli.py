"""`mate train` end to end on data rendered in memory: every target, resume, and the exit-2 contract."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from mate_engine import checkpoint
from mate_engine.cli import engine
from mate_engine.models.depth_net import load_depth_net
from mate_engine.training.loop import read_metrics


def mate(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(engine, list(args))
    return result.exit_code, result.output + (str(result.exception) if result.exception else "")


@pytest.mark.slow
def test_every_target_trains_to_a_loadable_checkpoint(tmp_path: Path) -> None:
    codec_run, depth_run, diffusion_run = tmp_path / "codec", tmp_path / "depth", tmp_path / "diffusion"
    common = ["--preset", "tiny", "--data", "render:3", "--steps", "2", "--batch-size", "2"]
    code, out = mate("train", "--target", "codec", *common, "--resolution", "16", "--out", str(codec_run))
    assert code == 0, out
    codec, _ = checkpoint.load_small_autoencoder(codec_run / "checkpoint")
    code, out = mate("train", "--target", "depth", *common, "--resolution", "32", "--out", str(depth_run))
    assert code == 0, out
    assert load_depth_net(depth_run / "checkpoint").config.input_size == 32
    code, out = mate(
        "train", "--target", "diffusion", *common, "--resolution", "32", "--codec", str(codec_run / "checkpoint"),
        "--out", str(diffusion_run),
    )  # fmt: skip
    assert code == 0, out
    model, _ = checkpoint.load_diffusion_model(diffusion_run / "checkpoint")
    assert model.config.concat_reference and model.config.latent_channels == codec.latent_channels
    assert "How it was trained" in (diffusion_run / "checkpoint" / "MODEL_CARD.md").read_text()
    # resume to more steps: the log continues, the checkpoint says 3 steps
    code, out = mate("train", "--target", "depth", *common[:-4], "--steps", "3", "--batch-size", "2",
                     "--resolution", "32", "--out", str(depth_run), "--resume")  # fmt: skip
    assert code == 0, out
    assert [m["step"] for m in read_metrics(depth_run)][-1] == 3


def test_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    code, out = mate("train", "--target", "depth", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "r"))
    assert code == 2 and "not a folder written by `mate synth`" in out
    code, out = mate("train", "--target", "depth", "--data", "render:x", "--out", str(tmp_path / "r"))
    assert code == 2 and "render:N" in out
    code, out = mate("train", "--target", "depth", "--data", "render:2", "--out", str(tmp_path / "r"), "--resume")
    assert code == 2 and "no saved state" in out
    code, out = mate("train", "--target", "depth", "--data", "render:2", "--out", str(tmp_path / "r"),
                     "--init-from", str(tmp_path))  # fmt: skip
    assert code == 2 and "--target diffusion only" in out
    code, out = mate("train", "--target", "diffusion", "--data", "render:2", "--out", str(tmp_path / "r"),
                     "--init-from", str(tmp_path / "nothing"), "--steps", "1", "--resolution", "32")  # fmt: skip
    assert code == 2 and "--init-from: " in out and "not a MatE checkpoint" in out and "encode" not in out
    assert not (tmp_path / "r").exists()  # nothing was started


# A training option that does not fit the target, the preset or its own range: (target and preset, the option,
# what the one line says).
OPTION_ERRORS = [
    (("diffusion",), ("--residual-warp", "0.01"), ("error: --residual-warp: ", "CORNER,BEND")),
    (("diffusion",), ("--residual-warp", "0.01,0.5"),
     ("--residual-warp: the bend fraction must be in [0, 0.1], got 0.5",)),
    (("depth",), ("--residual-warp", "0,0"), ("--target diffusion only",)),
    (("depth",), ("--predictor-context", "32"), ("error: --predictor-context: ", "--target diffusion only")),
    (("diffusion", "small"), ("--predictor-context", "32"), ("error: --predictor-context: ", "has none")),
    (("codec",), ("--albedo-variation", "0.2"), ("error: --albedo-variation: ", "--target diffusion only")),
    (("diffusion",), ("--albedo-variation", "2"), ("'--albedo-variation': 2.0 is not in the range 0<=x<=1",)),
    (("depth",), ("--foreshorten", "0.3"), ("error: --foreshorten: ", "--target diffusion only")),
    (("diffusion", "small"), ("--foreshorten", "0.3"), ("error: --foreshorten: ", "trains on whole frames")),
    (("diffusion",), ("--foreshorten", "0.5", "--resolution", "128"),
     ("reads 53-cell windows for 24-cell crops, more than the 32-cell frame",)),
    (("codec",), ("--normal-relief-std", "0.02"), ("error: --normal-relief-std: ", "--target diffusion only")),
    (("diffusion",), ("--normal-relief-std", "-1"), ("'--normal-relief-std': -1.0 is not in the range 0<=x<=1",)),
]  # fmt: skip


@pytest.mark.parametrize(("where", "option", "says"), OPTION_ERRORS)
def test_a_training_option_that_does_not_fit_exits_2(
    tmp_path: Path, where: tuple[str, ...], option: tuple[str, ...], says: tuple[str, ...]
) -> None:
    target, *preset = where
    preset_args = ("--preset", preset[0]) if preset else ()
    code, out = mate("train", "--target", target, *preset_args, "--data", "render:2", "--out", str(tmp_path / "r"),
                     *option)  # fmt: skip
    assert code == 2 and all(part in out for part in says), out
    if says[0].startswith("error: "):
        assert out.startswith(says[0])
    assert not (tmp_path / "r").exists()  # nothing was started
