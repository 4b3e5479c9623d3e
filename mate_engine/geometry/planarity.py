"""How planar a region's point cloud is, its best plane, and `d_shift auto`: the shift that makes it most planar.

A cloud P = Z (xn, yn, 1) lies on a plane n . P = d (not through the camera) exactly when its inverse depth
1 / Z = (n . (xn, yn, 1)) / d is an affine function of the image coordinates (xn, yn). So planarity is measured as
the share of 1 / Z's variance an affine fit leaves unexplained, sqrt(1 - R^2): 0 for a plane, scale-free, cheap.

With relative depth (Z = D' + shift) only the true shift makes a photographed plane's cloud planar, so the search
recovers it. As the shift grows, Z flattens toward a constant and the cost tends to a constant (the nonlinearity of
D' itself), and with noisy depth the curve can be shallow, so the search is bounded and keeps an interior minimum.
With disparity (Z = 1 / (disp' + shift)) a plane's disparity is affine in the image for every shift: a planar region
fixes no shift, every choice gives some plane (of another tilt). There the search only decides when the surface's
curvature does; a flat cost curve falls back to the paper's 0.8, which puts the nearest point at the same depth
ratio as relative depth with d_shift 0.8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from mate_engine.geometry.depth import z_from_depth
from mate_engine.geometry.inputs import DepthMode

AUTO_SHIFT_RANGE = (0.01, 10.0)  # on [0, 1]-normalised depth or disparity
AUTO_SHIFT_GRID = 41  # log-spaced candidates before the bounded refinement
PAPER_D_SHIFT = 0.8  # the authors' fixed shift; the fallback when `auto` finds no interior minimum
DISTINCT_MINIMUM = 0.5  # an interior minimum counts when its cost is below this share of both ends' costs
PLANE_SAMPLES = 8192  # region pixels used to fit planes (a deterministic subsample)


@dataclass(frozen=True)
class PlaneFrame:
    """A plane in camera coordinates with in-plane axes that follow the image's right and down."""

    origin: np.ndarray  # 3, the cloud's centroid
    x_axis: np.ndarray  # 3, unit: the camera's +X projected onto the plane
    y_axis: np.ndarray  # 3, unit: normal x x_axis (the image's down, seen from the camera side)
    normal: np.ndarray  # 3, unit, pointing away from the camera (normal . origin > 0)


def cloud(values: np.ndarray, xn: np.ndarray, yn: np.ndarray, mode: DepthMode, shift: float) -> np.ndarray:
    """Unproject: values (N, prepared depth), xn/yn (N, (u - cx)/fx and (v - cy)/fy) -> Nx3 points (X, Y, Z)."""
    z = z_from_depth(values, mode, shift)
    return np.stack([xn * z, yn * z, z], axis=1)


class AffineFit:
    """Least squares of a value on (xn, yn, 1) for many values over one set of points: the basis is factored once.

    xn, yn: N."""

    def __init__(self, xn: np.ndarray, yn: np.ndarray) -> None:
        design = np.stack([xn, yn, np.ones_like(xn)], axis=1).astype(np.float64)  # Nx3
        self.basis, _ = np.linalg.qr(design)  # Nx3, orthonormal columns spanning the affine functions

    def nonplanarity(self, z: np.ndarray) -> float:
        """sqrt(1 - R^2) of the affine fit of 1 / Z: 0 when the cloud P = Z (xn, yn, 1) is a plane. z: N."""
        w = 1.0 / z.astype(np.float64)
        residual = w - self.basis @ (self.basis.T @ w)
        spread = float(np.sum((w - w.mean()) ** 2))
        return float(np.sqrt(np.sum(residual**2) / max(spread, 1e-300)))


def nonplanarity(z: np.ndarray, xn: np.ndarray, yn: np.ndarray) -> float:
    """sqrt(1 - R^2) of the affine least-squares fit of 1 / Z on (xn, yn): 0 when the cloud is a plane.

    z, xn, yn: N."""
    return AffineFit(xn, yn).nonplanarity(z)


def fit_plane(points: np.ndarray) -> PlaneFrame:
    """PCA plane of an Nx3 cloud, with in-plane axes aligned to the camera's X and Y."""
    p = points.astype(np.float64)
    origin = p.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(p - origin, rowvar=False))
    normal = vecs[:, 0]
    if normal @ origin < 0:
        normal = -normal
    ex = np.array([1.0, 0.0, 0.0])
    x_axis = ex - (ex @ normal) * normal
    if np.linalg.norm(x_axis) < 0.1:  # seen edge-on along X: use the camera's Y instead
        ey = np.array([0.0, 1.0, 0.0])
        y_axis = ey - (ey @ normal) * normal
        y_axis /= np.linalg.norm(y_axis)
        x_axis = np.cross(y_axis, normal)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    return PlaneFrame(origin=origin, x_axis=x_axis, y_axis=y_axis, normal=normal)


def subsample(count: int, limit: int = PLANE_SAMPLES, seed: int = 0) -> np.ndarray:
    """Indices of at most `limit` of `count` items, deterministic."""
    if count <= limit:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).choice(count, size=limit, replace=False))


@dataclass(frozen=True)
class ShiftSearch:
    shift: float
    cost: float
    interior: bool  # False: no distinct interior minimum in the range; `shift` is the paper's fallback
    grid: np.ndarray  # G candidate shifts
    costs: np.ndarray  # G their nonplanarity


def auto_shift(
    values: np.ndarray, xn: np.ndarray, yn: np.ndarray, mode: DepthMode, bounds: tuple[float, float] = AUTO_SHIFT_RANGE
) -> ShiftSearch:
    """The shift in `bounds` that makes the cloud most planar: a log-spaced scan, then a bounded refinement around
    the lowest interior local minimum. values, xn, yn: N (a subsample of the region)."""
    grid = np.geomspace(bounds[0], bounds[1], AUTO_SHIFT_GRID)
    fit = AffineFit(xn, yn)

    def cost(log_shift: float) -> float:
        return fit.nonplanarity(z_from_depth(values, mode, float(np.exp(log_shift))))

    costs = np.array([cost(float(np.log(s))) for s in grid])
    inner = np.arange(1, len(grid) - 1)
    local = inner[(costs[inner] <= costs[inner - 1]) & (costs[inner] <= costs[inner + 1])]
    best = int(local[np.argmin(costs[local])]) if len(local) else -1
    # distinct: clearly below both ends of the range (a flat curve, as disparity of a plane gives, decides nothing)
    if best < 0 or costs[best] > DISTINCT_MINIMUM * min(costs[0], costs[-1]):
        return ShiftSearch(PAPER_D_SHIFT, cost(float(np.log(PAPER_D_SHIFT))), False, grid, costs)
    res = minimize_scalar(
        cost,
        bounds=(float(np.log(grid[best - 1])), float(np.log(grid[best + 1]))),
        method="bounded",
        options={"xatol": 1e-4},
    )
    shift, value = float(np.exp(res.x)), float(res.fun)
    if value > costs[best]:
        shift, value = float(grid[best]), float(costs[best])
    return ShiftSearch(shift, value, True, grid, costs)
