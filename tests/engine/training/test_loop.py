"""The generic loop: loss goes down, save/resume continues identically, DDP at world size 1, metrics and sheets."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from torch import nn

from mate_engine.training.ddp import init_distributed, shutdown
from mate_engine.training.loop import Batch, LoopConfig, Objective, read_metrics, step_generator, train


class Regression(Objective):
    """Fit y = A x + noise with a small MLP; batches drawn by the step's generator."""

    def __init__(self) -> None:
        torch.manual_seed(0)
        self.model = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 2))
        self.a = torch.randn(2, 4, generator=torch.Generator().manual_seed(1))
        self.exported: dict[str, torch.Tensor] | None = None

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        x = torch.randn(8, 4, generator=generator)
        return {"x": x, "y": x @ self.a.T}

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        noise = 0.01 * torch.randn(batch["y"].shape, generator=generator)
        loss = (model(batch["x"]) - batch["y"] - noise).pow(2).mean()
        return loss, {"mse": float(loss.detach())}

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray:
        return np.zeros((4, 6, 3), np.uint8)

    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        torch.save(model.state_dict(), directory / "weights.pt")
        (directory / "info.json").write_text(json.dumps({"steps": info["steps"]}))


def config(steps: int, **kw: Any) -> LoopConfig:
    return LoopConfig(steps=steps, lr=1e-2, warmup_steps=2, log_every=2, save_every=3, **kw)


def test_loss_goes_down_and_run_folder_is_complete(tmp_path: Path) -> None:
    summary = train(Regression(), config(40, sample_every=20), tmp_path, progress=False)
    lines = read_metrics(tmp_path)
    assert lines[0]["step"] == 2 and lines[-1]["step"] == 40
    assert lines[-1]["loss"] < 0.2 * lines[0]["loss"]
    assert {"loss", "lr", "grad_norm", "mse", "sec_per_step"} <= set(lines[-1])
    assert (tmp_path / "checkpoint" / "weights.pt").is_file()
    assert json.loads((tmp_path / "checkpoint" / "info.json").read_text())["steps"] == 40
    assert (tmp_path / "samples" / "step_000020.png").is_file() and (tmp_path / "samples" / "step_000040.png").is_file()
    assert json.loads((tmp_path / "state" / "trainer.json").read_text())["step"] == 40
    assert summary["steps"] == 40 and np.isfinite(summary["final_loss"])


def test_resume_continues_identically(tmp_path: Path) -> None:
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(Regression(), config(10), straight, progress=False)
    train(Regression(), config(6), split, progress=False)
    train(Regression(), config(10), split, resume=True, progress=False)
    for name in ("model.safetensors", "ema.safetensors"):
        a, b = load_file(str(straight / "state" / name)), load_file(str(split / "state" / name))
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    assert [m["loss"] for m in read_metrics(straight)] == [m["loss"] for m in read_metrics(split)]


class StoppedAt(Regression):
    """Regression whose step `stop` raises KeyboardInterrupt, as Ctrl-C or a time budget's SIGINT would."""

    def __init__(self, stop: int) -> None:
        super().__init__()
        self.stop = stop

    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        if step == self.stop:
            raise KeyboardInterrupt
        return super().batch(step, generator, device)


def test_an_interrupted_run_saves_its_state_and_a_loadable_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt):
        train(StoppedAt(7), config(40), tmp_path, progress=False)  # saves every 3 steps: the last at 6
    assert json.loads((tmp_path / "state" / "trainer.json").read_text())["step"] == 7
    assert json.loads((tmp_path / "checkpoint" / "info.json").read_text())["steps"] == 7
    train(Regression(), config(10), tmp_path, resume=True, progress=False)
    assert json.loads((tmp_path / "checkpoint" / "info.json").read_text())["steps"] == 10


def test_resume_without_state_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        train(Regression(), config(4), tmp_path, resume=True, progress=False)


def test_step_generators_are_independent_and_reproducible() -> None:
    a = torch.rand(4, generator=step_generator(0, 5))
    assert torch.equal(a, torch.rand(4, generator=step_generator(0, 5)))
    assert not torch.equal(a, torch.rand(4, generator=step_generator(0, 6)))
    assert not torch.equal(a, torch.rand(4, generator=step_generator(0, 5, rank=1)))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_ddp_world_size_one_matches_single_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    train(Regression(), config(6), tmp_path / "plain", progress=False)
    env = {
        "RANK": "0",
        "WORLD_SIZE": "1",
        "LOCAL_RANK": "0",
        "MASTER_ADDR": "127.0.0.1",
        "MASTER_PORT": str(_free_port()),
    }
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    ctx = init_distributed("cpu")
    try:
        assert ctx.initialised and ctx.world_size == 1 and ctx.is_main
        train(Regression(), config(6), tmp_path / "ddp", ctx=ctx, progress=False)
    finally:
        shutdown(ctx)
    a = load_file(str(tmp_path / "plain" / "state" / "model.safetensors"))
    b = load_file(str(tmp_path / "ddp" / "state" / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-6, atol=1e-7)
    assert "RANK" in os.environ  # the monkeypatch is still in force here; it is undone after the test
