"""Process-wide numeric settings for running the models on a CPU."""

from __future__ import annotations

import torch


def flush_denormals() -> None:
    """Flush subnormal floats to zero on the CPU. Masked-out (zero) regions drive activations into subnormals, which
    x86 CPUs compute at a fraction of normal speed: a tiny-preset training step took 20 to 30 s with them, 1 s
    without. The flag lives in each thread's FPU state and worker threads copy it when they are created, so call
    this before the first parallel torch operation of the process (later calls reach only the calling thread)."""
    torch.set_flush_denormal(True)
