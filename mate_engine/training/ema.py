"""Exponential moving average of a model's weights (the weights that get shipped)."""

from __future__ import annotations

import copy

import torch
from torch import nn


class ExponentialMovingAverage:
    """Shadow copies of a model's floating-point parameters and buffers.

    The decay warms up as min(decay, (1 + step) / (10 + step)), so early, still-random weights do not dominate the
    average of a short CPU run.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.shadow: dict[str, torch.Tensor] = {
            k: v.detach().clone() for k, v in model.state_dict().items() if v.dtype.is_floating_point
        }

    def decay_at(self, step: int) -> float:
        return min(self.decay, (1.0 + step) / (10.0 + step))

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        d = self.decay_at(step)
        for k, v in model.state_dict().items():
            if k in self.shadow:
                self.shadow[k].lerp_(v.detach().to(self.shadow[k].dtype), 1.0 - d)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.contiguous() for k, v in self.shadow.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        missing = set(self.shadow) - set(state)
        if missing:
            raise KeyError(f"EMA state lacks {sorted(missing)[:3]}...")
        for k in self.shadow:
            self.shadow[k].copy_(state[k])

    def averaged_copy(self, model: nn.Module) -> nn.Module:
        """A deep copy of `model` carrying the averaged weights (eval mode)."""
        out = copy.deepcopy(model)
        out.load_state_dict({**out.state_dict(), **self.shadow})
        return out.eval()
