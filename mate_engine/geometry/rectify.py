"""Coarse rectification (paper section 3.3): unproject by depth, splat, fill holes; or the exact homography of a quad.

Interface fixed by the foundations; issue 2 implements it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mate_engine.geometry.inputs import RectifyRequest


@dataclass
class Rectified:
    """The coarse rectified texture and its mask."""

    image: np.ndarray  # hxwx3 float32 in [0, 1] (sRGB-encoded like the photo)
    mask: np.ndarray  # hxw bool
    method: str  # "quad", "depth" or "none"
    d_shift: float | None = None  # the shift used (chosen by `auto` or given)
    notes: list[str] = field(default_factory=list)

    def rgba(self) -> np.ndarray:
        """hxwx4 uint8: the texture with alpha = mask (what rectified.png holds)."""
        rgb = np.round(np.clip(self.image, 0, 1) * 255).astype(np.uint8)
        alpha = np.where(self.mask, 255, 0).astype(np.uint8)
        return np.dstack([rgb, alpha])


def rectify_request(request: RectifyRequest, depth_provider: object | None = None) -> Rectified:
    """Rectify the request's region by its mode (auto: quad if given, else depth if any, else none)."""
    raise NotImplementedError("issue 2")
