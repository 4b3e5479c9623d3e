"""One seeded source of randomness per sample: NumPy for scene choices, torch for fields, both from one seed."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import torch

T = TypeVar("T")


class SampleRng:
    """Scalars from a NumPy Generator, tensors from a CPU torch.Generator seeded by it.

    `SampleRng(seed, index)` gives the same stream for the same pair whatever else was drawn before, so sample i of a
    data set does not depend on the samples rendered before it (resumable writing, on-the-fly data sets).
    """

    def __init__(self, *key: int) -> None:
        self.np = np.random.default_rng([int(k) & 0xFFFFFFFF for k in key])
        self.torch = torch.Generator(device="cpu")
        self.torch.manual_seed(int(self.np.integers(0, 2**62)))

    def uniform(self, lo: float = 0.0, hi: float = 1.0) -> float:
        return float(self.np.uniform(lo, hi))

    def log_uniform(self, lo: float, hi: float) -> float:
        return float(np.exp(self.np.uniform(np.log(lo), np.log(hi))))

    def integer(self, lo: int, hi: int) -> int:
        """Uniform integer in [lo, hi] (both included)."""
        return int(self.np.integers(lo, hi + 1))

    def choice(self, options: Sequence[T]) -> T:
        return options[int(self.np.integers(0, len(options)))]

    def chance(self, p: float) -> bool:
        return bool(self.np.uniform() < p)

    def child(self, tag: int) -> SampleRng:
        """An independent stream derived from this one (for a part whose draws must not shift the others)."""
        return SampleRng(int(self.np.integers(0, 2**31)), tag)
