"""Multi-GPU training through `torchrun` (DDP); the same code runs as one plain process when not launched by it.

torchrun sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; when RANK is present we join the process
group (NCCL on CUDA, gloo on the CPU, which is how the tests exercise this path at world size 1).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from mate_engine.pipeline import resolve_device


@dataclass
class DistContext:
    """Where this process stands among its peers."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: str = "cpu"
    initialised: bool = False  # this process joined a process group (and must leave it)

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str | None = None) -> DistContext:
    """Join the torchrun process group when launched by torchrun; else a single-process context."""
    dev = str(resolve_device(device))
    if "RANK" not in os.environ:
        return DistContext(device=dev)
    rank, world = int(os.environ["RANK"]), int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if dev.startswith("cuda"):
        torch.cuda.set_device(local)
        dev = f"cuda:{local}"
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.startswith("cuda") else "gloo", rank=rank, world_size=world)
    return DistContext(rank=rank, world_size=world, local_rank=local, device=dev, initialised=True)


def wrap_model(model: nn.Module, ctx: DistContext) -> nn.Module:
    """DDP-wrap `model` in a process group (gradients are averaged across ranks); the model itself otherwise."""
    if not ctx.initialised:
        return model
    ids = [ctx.local_rank] if ctx.device.startswith("cuda") else None
    return DistributedDataParallel(model, device_ids=ids)


def unwrap_model(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, DistributedDataParallel) else model


def mean_across_ranks(value: float, ctx: DistContext) -> float:
    """The mean of a scalar over all ranks (itself outside a process group)."""
    if not ctx.initialised:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return float(t.item()) / ctx.world_size


def barrier(ctx: DistContext) -> None:
    if ctx.initialised:
        dist.barrier()


def shutdown(ctx: DistContext) -> None:
    if ctx.initialised and dist.is_initialized():
        dist.destroy_process_group()
