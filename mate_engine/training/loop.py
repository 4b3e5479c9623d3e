"""The one training loop for every target (codec, depth, diffusion): AdamW, EMA, gradient clipping, mixed precision
on GPU, seeded and resumable to the same result, a progress bar, metrics as JSON lines and periodic sample sheets.

What is trained, on what data and with which loss is an `Objective`; the loop knows nothing of targets.

Reproducibility: the batch and every random draw of step `i` come from a generator seeded by (seed, i, rank), not
from a stream that runs through the whole run, so resuming from a saved state at step k gives exactly the run that
never stopped (the optimiser, EMA and global RNG states are saved too). With a constant learning rate after warm-up,
`--steps 2000` then `--steps 3000 --resume` is the same run as `--steps 3000`.

Run folder layout::

    RUN_DIR/state/        model.safetensors, ema.safetensors, optimizer.pt, rng.pt, trainer.json (the resume point)
    RUN_DIR/checkpoint/   the exported, loadable model (EMA weights), written at each saved state, at the end and
                          when the run is interrupted (so a long run's latest model can be evaluated while it
                          trains, and a run stopped by Ctrl-C or a time budget's SIGINT keeps its last steps)
    RUN_DIR/metrics.jsonl one JSON object per logged step
    RUN_DIR/samples/      sample sheets (PNG)
    RUN_DIR/summary.json  steps, wall time, device, final loss
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from abc import ABC, abstractmethod
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from mate_engine.maps import write_png
from mate_engine.training.ddp import DistContext, mean_across_ranks, unwrap_model, wrap_model
from mate_engine.training.ema import ExponentialMovingAverage

Batch = dict[str, torch.Tensor]


@dataclass
class LoopConfig:
    """Optimisation and bookkeeping of one run (the target-specific parts live in the Objective)."""

    steps: int  # total optimiser steps of the run (a resumed run continues up to this)
    lr: float = 1e-4  # AdamW learning rate after warm-up
    weight_decay: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.999
    warmup_steps: int = 0  # linear warm-up from 0; constant afterwards (the paper trains at a fixed rate)
    grad_clip: float = 1.0  # max global gradient norm; 0 = no clipping
    ema_decay: float = 0.999  # EMA of the weights (warmed up, see ema.py); the export uses the EMA
    seed: int = 0
    log_every: int = 10  # steps between metrics lines
    save_every: int = 250  # steps between resumable states (and always at the end)
    sample_every: int = 0  # steps between sample sheets; 0 = only at the end
    amp: bool = True  # bf16 autocast on CUDA (ignored on the CPU, where fp32 is faster and exact)


class Objective(ABC):
    """One target: the model it trains, its data, its loss, its sample sheet and how the result is saved."""

    model: nn.Module  # the network whose weights are optimised, averaged and exported

    def setup(self, device: str) -> None:  # noqa: B027 - optional hook
        """Move frozen helpers to the device or pre-compute what the batches need (called once)."""

    @abstractmethod
    def batch(self, step: int, generator: torch.Generator, device: str) -> Batch:
        """The training batch of `step`, drawn with `generator` only (so it is the same on resume)."""

    @abstractmethod
    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """The scalar loss and named metrics; call `model(...)` (it may be DDP-wrapped), draw noise from
        `generator`."""

    def sample_sheet(self, model: nn.Module, device: str) -> np.ndarray | None:
        """An HxWx3 uint8 picture of what `model` (the EMA) does on a fixed input, or None."""
        return None

    @abstractmethod
    def export(self, model: nn.Module, directory: Path, info: dict[str, Any]) -> None:
        """Write a loadable checkpoint of `model` (the EMA weights) into `directory`; `info` describes the run."""


def step_generator(seed: int, step: int, rank: int = 0) -> torch.Generator:
    """A generator for one step, independent of every other step's (NumPy's SeedSequence mixes the three)."""
    state = np.random.SeedSequence([seed, step, rank]).generate_state(2, dtype=np.uint32)
    g = torch.Generator(device="cpu")
    g.manual_seed(int(state[0]) << 32 | int(state[1]))
    return g


def learning_rate(config: LoopConfig, step: int) -> float:
    if config.warmup_steps > 0 and step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    return config.lr


def _atomic_dir(final: Path) -> Path:
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def _swap_in(tmp: Path, final: Path) -> None:
    """Replace `final` by `tmp` so that a crash leaves either the old or the new folder whole."""
    old = final.with_name(final.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)


def save_state(
    run_dir: Path, step: int, model: nn.Module, ema: ExponentialMovingAverage, optimizer: torch.optim.Optimizer
) -> None:
    """Everything a resume needs, written whole or not at all."""
    tmp = _atomic_dir(run_dir / "state")
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp / "model.safetensors"))
    save_file({k: v.detach().cpu() for k, v in ema.state_dict().items()}, str(tmp / "ema.safetensors"))
    torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
    rng: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    torch.save(rng, tmp / "rng.pt")
    (tmp / "trainer.json").write_text(json.dumps({"step": step}) + "\n")
    _swap_in(tmp, run_dir / "state")


def load_state(
    run_dir: Path, model: nn.Module, ema: ExponentialMovingAverage, optimizer: torch.optim.Optimizer, device: str
) -> int:
    """Restore a saved state; returns the step to continue from."""
    state = run_dir / "state"
    model.load_state_dict(load_file(str(state / "model.safetensors"), device=device))
    ema.load_state_dict(load_file(str(state / "ema.safetensors"), device=device))
    optimizer.load_state_dict(torch.load(state / "optimizer.pt", map_location=device, weights_only=False))
    rng = torch.load(state / "rng.pt", weights_only=False)
    torch.set_rng_state(rng["torch"])
    np.random.set_state(rng["numpy"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])
    return int(json.loads((state / "trainer.json").read_text())["step"])


def has_state(run_dir: Path) -> bool:
    return (run_dir / "state" / "trainer.json").is_file()


def _autocast(device: str, enabled: bool) -> Any:
    if enabled and device.startswith("cuda"):
        return torch.autocast(device_type="cuda", dtype=torch.bfloat16)
    return nullcontext()


def train(
    objective: Objective,
    config: LoopConfig,
    run_dir: str | os.PathLike[str],
    *,
    resume: bool = False,
    ctx: DistContext | None = None,
    info: dict[str, Any] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train `objective.model` for `config.steps` steps in `run_dir` and export the EMA to RUN_DIR/checkpoint.

    `resume`: continue from RUN_DIR/state when it exists (an error when it does not). Returns the run summary."""
    ctx = ctx or DistContext()
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    device = ctx.device
    torch.manual_seed(config.seed + ctx.rank)
    np.random.seed((config.seed + ctx.rank) % 2**32)

    objective.setup(device)
    model = objective.model.to(device)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(
        params, lr=config.lr, betas=(config.beta1, config.beta2), weight_decay=config.weight_decay
    )
    ema = ExponentialMovingAverage(model, config.ema_decay)
    start = 0
    if resume:
        if not has_state(run):
            raise FileNotFoundError(f"--resume: {run / 'state'} holds no saved state")
        start = load_state(run, model, ema, optimizer, device)
    trained = wrap_model(model, ctx)

    metrics_path = run / "metrics.jsonl"
    if ctx.is_main and not resume:
        metrics_path.unlink(missing_ok=True)
    bar = tqdm(total=config.steps, initial=start, desc="train", file=sys.stderr, disable=not (progress and ctx.is_main))
    window: dict[str, float] = {}
    window_n = 0
    t_window = time.perf_counter()
    t_start = time.perf_counter()
    last_loss = float("nan")
    step = start
    try:
        for step in range(start, config.steps):
            lr = learning_rate(config, step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            gen = step_generator(config.seed, step, ctx.rank)
            batch = objective.batch(step, gen, device)
            with _autocast(device, config.amp):
                loss, metrics = objective.loss(trained, batch, gen)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"loss is {float(loss)} at step {step}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, config.grad_clip)) if config.grad_clip > 0 else 0.0
            optimizer.step()
            ema.update(model, step)

            last_loss = float(loss.detach())
            for k, v in {"loss": last_loss, "grad_norm": grad_norm, **metrics}.items():
                window[k] = window.get(k, 0.0) + float(v)
            window_n += 1
            bar.update(1)
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                now = time.perf_counter()
                record = {k: mean_across_ranks(v / window_n, ctx) for k, v in window.items()}
                record.update(step=done, lr=lr, sec_per_step=(now - t_window) / window_n)
                if ctx.is_main:
                    with metrics_path.open("a") as f:
                        f.write(json.dumps(record) + "\n")
                    bar.set_postfix(loss=f"{record['loss']:.4f}")
                window, window_n, t_window = {}, 0, now
            if ctx.is_main and config.sample_every > 0 and done % config.sample_every == 0 and done < config.steps:
                _write_sample(objective, ema, model, run, done, device)
            if ctx.is_main and done % config.save_every == 0 and done < config.steps:
                save_state(run, done, model, ema, optimizer)
                _export(objective, ema, model, run, {"steps": done, **(info or {})})
        step = config.steps
    except KeyboardInterrupt:  # a stopped run (Ctrl-C, a budget's SIGINT) keeps what it learnt, loadable
        if ctx.is_main:
            bar.write(f"interrupted: saving the state and the checkpoint at step {step} (continue with --resume)")
            save_state(run, step, model, ema, optimizer)
            _export(objective, ema, model, run, {"steps": step, **(info or {})})
        raise
    finally:
        bar.close()

    summary: dict[str, Any] = {
        "steps": config.steps,
        "started_at_step": start,
        "wall_seconds": round(time.perf_counter() - t_start, 1),
        "device": device,
        "world_size": ctx.world_size,
        "final_loss": last_loss,
        "config": asdict(config),
        **(info or {}),
    }
    if ctx.is_main:
        if start < config.steps:
            save_state(run, config.steps, model, ema, optimizer)
        _export(objective, ema, model, run, summary)  # before the sheet: the model matters, the sheet previews it
        _write_sample(objective, ema, model, run, config.steps, device)
        previous = _read_json(run / "summary.json")
        summary["total_wall_seconds"] = round(previous.get("total_wall_seconds", 0.0) + summary["wall_seconds"], 1)
        (run / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _export(
    objective: Objective, ema: ExponentialMovingAverage, model: nn.Module, run: Path, info: dict[str, Any]
) -> None:
    """The EMA weights as a loadable checkpoint in RUN/checkpoint, swapped in whole."""
    tmp = _atomic_dir(run / "checkpoint")
    objective.export(ema.averaged_copy(unwrap_model(model)), tmp, info)
    _swap_in(tmp, run / "checkpoint")


def _write_sample(
    objective: Objective, ema: ExponentialMovingAverage, model: nn.Module, run: Path, step: int, device: str
) -> None:
    with torch.no_grad():
        sheet = objective.sample_sheet(ema.averaged_copy(unwrap_model(model)), device)
    if sheet is not None:
        write_png(run / "samples" / f"step_{step:06d}.png", sheet)


def read_metrics(run_dir: str | os.PathLike[str]) -> list[dict[str, float]]:
    """The metrics lines of a run, in order."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
