"""Sample sheets: rows of small pictures tiled into one HxWx3 uint8 image for a PNG."""

from __future__ import annotations

import numpy as np
import torch


def to_rgb_uint8(x: torch.Tensor) -> np.ndarray:
    """CxHxW in [0, 1] (C = 1 or 3) -> HxWx3 uint8."""
    a = x.detach().float().clamp(0, 1).cpu().numpy()
    if a.shape[0] == 1:
        a = np.repeat(a, 3, axis=0)
    return np.round(a[:3].transpose(1, 2, 0) * 255).astype(np.uint8)


def grid(rows: list[list[np.ndarray]], pad: int = 2) -> np.ndarray:
    """Tile rows of HxWx3 uint8 pictures (all one size) with a white gap of `pad` pixels."""
    h, w = rows[0][0].shape[:2]
    cols = max(len(r) for r in rows)
    out = np.full((len(rows) * (h + pad) + pad, cols * (w + pad) + pad, 3), 255, np.uint8)
    for i, row in enumerate(rows):
        for j, pic in enumerate(row):
            y, x = pad + i * (h + pad), pad + j * (w + pad)
            out[y : y + h, x : x + w] = pic
    return out


def training_card(info: dict[str, object]) -> str:
    """The model card's "How it was trained" section from a run summary."""
    lines = ["## How it was trained", ""]
    if info.get("command"):
        lines += ["```", str(info["command"]), "```", ""]
    for key in ("target", "data", "materials", "hdri", "steps", "wall_seconds", "device", "world_size", "final_loss"):
        if info.get(key) is not None:
            lines.append(f"- {key}: {info[key]}")
    return "\n".join(lines) + "\n"
