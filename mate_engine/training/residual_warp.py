"""A bounded, known residual distortion for the diffusion condition (docs/TRAINING.md, "Aligned conditions").

Training rectifies each render by its exact metric depth, so the condition lines up with its target maps; inference
rectifies by an estimate (a plane, a depth network) or a user's quad, which leaves a small residual distortion. This
module puts such a residual back, drawn per sample and bounded: a homography from corner offsets of at most
`corner_fraction` of the edge, plus a smooth displacement field (a coarse random grid, bicubically upsampled) of at
most `bend_fraction` of the edge. The model so learns to absorb the residual distortion without ever being taught
that the photo's layout is unrelated to the maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mate_engine.errors import InputError


@dataclass(frozen=True)
class ResidualWarp:
    """The bounds of the residual distortion, as fractions of the image edge."""

    corner_fraction: float = 0.015  # each corner moves by at most this much (uniform in x and y)
    bend_fraction: float = 0.005  # the smooth field moves a pixel by at most this much
    bend_grid: int = 4  # control points a side of the smooth field

    def displacement(self, size: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Where each output pixel samples the input: (map_x, map_y), HxW float32 each, for cv2.remap."""
        h, w = size
        edge = float(max(h, w))
        corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float32)
        moved = corners + rng.uniform(-1, 1, (4, 2)).astype(np.float32) * self.corner_fraction * edge
        inverse = cv2.getPerspectiveTransform(corners, moved)  # output pixel -> input pixel
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        points = np.stack([xs, ys, np.ones_like(xs)], -1) @ inverse.T.astype(np.float32)
        map_x = points[..., 0] / points[..., 2]
        map_y = points[..., 1] / points[..., 2]
        for axis in (map_x, map_y):
            coarse = rng.uniform(-1, 1, (self.bend_grid, self.bend_grid)).astype(np.float32)
            field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
            axis += np.clip(field, -1, 1) * self.bend_fraction * edge
        return map_x.astype(np.float32), map_y.astype(np.float32)

    def apply(self, image: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The warped HxWx3 image (float32) and HxW bool mask; what falls outside the input is masked out."""
        map_x, map_y = self.displacement(mask.shape, rng)
        warped = cv2.remap(image.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        coverage = cv2.remap(
            mask.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        return warped, coverage > 0.5


NO_WARP = ResidualWarp(corner_fraction=0.0, bend_fraction=0.0)

MAX_FRACTION = 0.1  # a residual of a tenth of the edge is a wrong geometry, not what a good estimate leaves


def parse_residual_warp(text: str) -> ResidualWarp:
    """ "CORNER,BEND" (fractions of the edge, each in [0, MAX_FRACTION]) -> the ResidualWarp; InputError otherwise."""
    parts = text.split(",")
    try:
        corner, bend = (float(p) for p in parts)
    except ValueError:
        raise InputError(
            f"expected two numbers CORNER,BEND (fractions of the edge), got {text!r}", "residual_warp"
        ) from None
    for name, value in (("corner", corner), ("bend", bend)):
        if not 0.0 <= value <= MAX_FRACTION:
            raise InputError(f"the {name} fraction must be in [0, {MAX_FRACTION}], got {value:g}", "residual_warp")
    return ResidualWarp(corner_fraction=corner, bend_fraction=bend)
