"""The surface: a square plane deformed by a thin-plate spline, and rays cast against it.

The plane spans [-half, half]^2 in world X, Y. A thin-plate spline through K random control points gives a height
z = h(x, y) (Bookstein 1989: h = a0 + a.p + sum w_k U(|p - c_k|), U(r) = r^2 log r, solved with a little smoothing);
its best-fitting plane is removed so the surface's mean plane stays z = 0 (the canonical XY plane the maps are
aligned to). The spline is tabulated with its gradient on a G x G grid, and rays are intersected with the height
field by marching the slab [h_min, h_max] and refining the first crossing by bisection: exact for a flat plane,
and first-hit correct (occlusion included) for any smooth surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mate_engine.synth.random import SampleRng


@dataclass
class Surface:
    """One deformed plane: a height field over [-half, half]^2 (world units)."""

    half_size: float
    grid: torch.Tensor  # 3xGxG float32: h, dh/dx, dh/dy at the nodes; row index = y ascending, column = x ascending
    control_points: np.ndarray  # Kx3: x, y, displacement (before the plane fit was removed)

    @property
    def h_min(self) -> float:
        return float(self.grid[0].min())

    @property
    def h_max(self) -> float:
        return float(self.grid[0].max())


def _tps_kernel(r: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(r > 0, r * r * np.log(np.maximum(r, 1e-12)), 0.0)


def thin_plate_surface(
    points: np.ndarray, half_size: float, grid_size: int = 96, smoothing: float = 0.01, max_slope: float | None = None
) -> Surface:
    """Tabulate the spline through `points` (Kx3: x, y, z) on a grid over the plane, minus its best-fit plane.

    `max_slope` rescales the displacement so that the steepest gradient equals it (None: as solved).
    """
    c, z = points[:, :2].astype(np.float64), points[:, 2].astype(np.float64)
    k = len(c)
    dist = np.linalg.norm(c[:, None] - c[None], axis=-1)
    system = np.zeros((k + 3, k + 3))
    system[:k, :k] = _tps_kernel(dist) + smoothing * np.eye(k)
    system[:k, k:] = np.c_[np.ones(k), c]
    system[k:, :k] = system[:k, k:].T
    sol = np.linalg.solve(system, np.r_[z, np.zeros(3)])
    w, affine = sol[:k], sol[k:]

    axis = np.linspace(-half_size, half_size, grid_size)
    gx, gy = np.meshgrid(axis, axis, indexing="xy")  # row index = y ascending, column = x ascending
    dx, dy = gx[..., None] - c[:, 0], gy[..., None] - c[:, 1]
    r = np.sqrt(dx**2 + dy**2)
    height = affine[0] + affine[1] * gx + affine[2] * gy + (_tps_kernel(r) * w).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        du = np.where(r > 0, 2 * np.log(np.maximum(r, 1e-12)) + 1, 0.0)  # dU/dr / r
    grad_x = affine[1] + (w * du * dx).sum(-1)
    grad_y = affine[2] + (w * du * dy).sum(-1)
    # Remove the least-squares plane: the mean surface is z = 0 and its mean normal is +Z.
    design = np.c_[np.ones(gx.size), gx.ravel(), gy.ravel()]
    coef, *_ = np.linalg.lstsq(design, height.ravel(), rcond=None)
    height = height - (design @ coef).reshape(height.shape)
    grad_x, grad_y = grad_x - coef[1], grad_y - coef[2]
    if max_slope is not None:
        steepest = float(np.sqrt(grad_x**2 + grad_y**2).max())
        scale = max_slope / steepest if steepest > 1e-9 else 0.0
        height, grad_x, grad_y = height * scale, grad_x * scale, grad_y * scale
    grid = torch.from_numpy(np.stack([height, grad_x, grad_y])).float()
    return Surface(half_size=half_size, grid=grid, control_points=points)


def flat_surface(half_size: float, grid_size: int = 8) -> Surface:
    return Surface(half_size, torch.zeros(3, grid_size, grid_size), np.zeros((0, 3)))


def sample_surface(rng: SampleRng, half_size: float, flat_chance: float = 0.1) -> Surface:
    """A random deformation: 4 to 12 control points over (a little beyond) the plane, steepest slope up to 0.6."""
    if rng.chance(flat_chance):
        return flat_surface(half_size)
    k = rng.integer(4, 12)
    xy = rng.np.uniform(-1.2 * half_size, 1.2 * half_size, size=(k, 2))
    z = rng.np.normal(0, 1, size=(k, 1))
    return thin_plate_surface(np.c_[xy, z], half_size, max_slope=rng.uniform(0.05, 0.6))


def surface_lookup(grids: torch.Tensor, half: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(h, dh/dx, dh/dy) at world x, y (BxNxM each) from grids (Bx3xGxG) over [-half, half]^2: Bx3xNxM."""
    g = torch.stack([x / half.view(-1, 1, 1), y / half.view(-1, 1, 1)], dim=-1)
    return F.grid_sample(grids, g, mode="bilinear", padding_mode="border", align_corners=True)


@dataclass
class Hits:
    """Where each camera ray meets the surface (B x H x W unless stated)."""

    t: torch.Tensor  # ray parameter = camera depth (0 where missed)
    hit: torch.Tensor  # bool
    position: torch.Tensor  # Bx3xHxW world
    gradient: torch.Tensor  # Bx2xHxW dh/dx, dh/dy


def intersect(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    grids: torch.Tensor,
    half: torch.Tensor,
    safe_steps: int = 4,
    newton_steps: int = 4,
    tolerance: float = 1e-4,
) -> Hits:
    """First intersection of rays o + t d (origins Bx3, dirs Bx3xHxW) with the height fields (grids Bx3xGxG).

    Safe steps first: the gap g = z - h(x, y) between ray and surface shrinks along the ray no faster than
    L = |d_z| + s |d_xy| (s: the field's steepest slope), so stepping by g / L never passes the first crossing.
    Newton's method on g(t) then lands on it from the near side; a ray whose gap is not closed is a miss.
    """
    b = dirs.shape[0]
    o = origins.view(b, 3, 1, 1)
    dz = dirs[:, 2]
    dxy = torch.sqrt(dirs[:, 0] ** 2 + dirs[:, 1] ** 2)
    height = grids[:, 0]
    top = height.amax(dim=(1, 2)).view(b, 1, 1) + 1e-4
    bottom = height.amin(dim=(1, 2)).view(b, 1, 1) - 1e-4
    cell = 2 * half.view(b, 1, 1) / (grids.shape[-1] - 1)
    steep = (
        torch.maximum(height.diff(dim=-1).abs().amax(dim=(1, 2)), height.diff(dim=-2).abs().amax(dim=(1, 2))).view(
            b, 1, 1
        )
        / cell
    )  # the bilinear surface is no steeper than its steepest grid edge
    rate = dz.abs() + steep * 1.02 * dxy + 1e-9
    down = dz < -1e-8
    safe_dz = torch.where(down, dz, torch.full_like(dz, -1.0))
    t = ((top - o[:, 2]) / safe_dz).clamp_min(0)
    t_exit = ((bottom - o[:, 2]) / safe_dz).clamp_min(0)

    def probe(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gap above the surface (BxHxW) and the surface's (h, dh/dx, dh/dy) at the ray point o + t d."""
        p = o + t[:, None] * dirs
        surf = surface_lookup(grids, half, p[:, 0], p[:, 1])
        return p[:, 2] - surf[:, 0], surf

    for _ in range(safe_steps):
        g, _ = probe(t)
        t = torch.minimum(t + g.clamp_min(0) / rate, t_exit)
    for _ in range(newton_steps):
        g, surf = probe(t)
        slope = dz - (surf[:, 1] * dirs[:, 0] + surf[:, 2] * dirs[:, 1])  # dg/dt; < 0 where the ray goes in
        newton = t - g / torch.where(slope < -1e-6, slope, torch.full_like(slope, -1e-6))
        t = torch.where(slope < -1e-6, newton, t + g.clamp_min(0) / rate).clamp_min(0)
        t = torch.minimum(t, t_exit)
    g, _ = probe(t)
    position = o + t[:, None] * dirs
    inside = (position[:, 0].abs() <= half.view(b, 1, 1)) & (position[:, 1].abs() <= half.view(b, 1, 1))
    hit = down & inside & (g.abs() < tolerance * (1 + t))
    t = torch.where(hit, t, torch.zeros_like(t))
    position = o + t[:, None] * dirs
    lookup = surface_lookup(grids, half, position[:, 0], position[:, 1])
    return Hits(t=t, hit=hit, position=position, gradient=lookup[:, 1:3])
