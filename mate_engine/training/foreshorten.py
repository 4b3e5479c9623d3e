"""Foreshortening of a training crop: photo and maps squeezed alike along one direction, as a tilt leaves them.

The default geometry path does not always rectify fully: it falls back to the photo as it is, or takes a plane some
degrees off (docs/RECTIFY.md), and either leaves the region compressed along the tilt by up to the cosine of the
tilt left. The model then sees a squeezed material it never saw in training, where every condition was rectified
by the render's exact depth. This resamples a larger window of the frame into the crop, compressed by a factor s
along a direction theta: a crop pixel p (from the centre) shows the window's point M p with
M = R(theta) diag(1/s, 1) R(theta)^T. Photo, mask and maps go through the same M, so the pair stays exact: the
model learns to give the material as the squeezed photo shows it, which is what the pipeline returns in the frame
it rectified to. M is symmetric, without a rotation, so the normals' X and Y keep their values (the evaluation's
registration turns them only by a rotation, docs/TRAINING.md). Measured without a gain on the default path
(docs/TRAINING.md, "What would close the gap"): off by default.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

SUPERSAMPLE = 2  # each crop pixel averages SUPERSAMPLE^2 samples, so a squeeze to half does not alias


def source_cells(crop_cells: int, strongest: float) -> int:
    """The window's edge (latent cells) that holds every point a crop of `crop_cells` squeezed by down to
    1 - `strongest` along any direction reads. M p = p + (1/s - 1)(d.p) d for the direction d, so a corner
    (1, 1) reaches 1 + (1/s - 1)(cos^2 + sin cos) <= 1 + (1/s - 1)(1 + sqrt 2)/2 on either axis."""
    reach = 1 + (1 / (1 - strongest) - 1) * (1 + math.sqrt(2)) / 2
    return math.ceil(crop_cells * reach - 1e-9)


def squeeze_matrix(scale: float, theta: float) -> torch.Tensor:
    """2x2 M = R(theta) diag(1/scale, 1) R(theta)^T, on (x, y)."""
    c, s = math.cos(theta), math.sin(theta)
    rot = torch.tensor([[c, -s], [s, c]])
    return rot @ torch.diag(torch.tensor([1 / scale, 1.0])) @ rot.T


def squeeze_grid(matrix: torch.Tensor, crop_px: int, source_px: int) -> torch.Tensor:
    """The grid_sample grid (1 x crop_px*SUPERSAMPLE x crop_px*SUPERSAMPLE x 2, align_corners=False) that reads the
    centred crop of a source_px window through `matrix`."""
    n = crop_px * SUPERSAMPLE
    t = (torch.arange(n) + 0.5) / n * crop_px - crop_px / 2  # crop pixel offsets from the centre
    yy, xx = torch.meshgrid(t, t, indexing="ij")
    q = torch.stack([xx, yy], dim=-1) @ matrix.T  # window offsets from its centre
    return (q / (source_px / 2))[None]


def squeeze(image: torch.Tensor, grid: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """A 1xCxSxS window read through `grid` and averaged down to the crop: 1xCxNxN."""
    sampled = F.grid_sample(image, grid, mode=mode, padding_mode="border", align_corners=False)
    return F.avg_pool2d(sampled, SUPERSAMPLE)


def centre(image: torch.Tensor, size: int) -> torch.Tensor:
    """The centred size x size window of a ...xSxS tensor."""
    off = (image.shape[-1] - size) // 2
    return image[..., off : off + size, off : off + size]
