"""Analytically rendered photos of a textured plane, and how far a rectified image is from an affine copy of it.

Used by the tests, the benchmark and the bundled example: a pinhole camera looks at a plane through (0, 0, distance),
tilted about the camera's X axis (its top recedes) and turned about Y; each pixel's ray is intersected with the plane
and the texture is evaluated at the hit's plane coordinates (supersampled), so depth and geometry are exact.

The dot texture encodes each dot's lattice index (i, j) in its red and green, so a rectified image's dots can be
matched to the lattice without guessing; `lattice_residual` fits an affine map lattice -> dot centroids and reports
what it leaves, in grid spacings: 0 for a perfect rectification, whatever the scale, aspect or shear.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from mate_engine.geometry.camera import Intrinsics

Texture = Callable[[np.ndarray, np.ndarray], np.ndarray]  # plane coords (N, N) -> Nx3 float RGB in [0, 1]

DOT_RADIUS = 0.3  # of the grid spacing
INDEX_STEP = 4  # red/green levels per lattice step: code = 128 + INDEX_STEP * index (|index| <= 31)


def dot_texture(spacing: float) -> Texture:
    """White ground, a dot at every lattice point (i, j) * spacing, coloured (128 + 4 i, 128 + 4 j, 0) / 255."""

    def texture(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        i, j = np.round(alpha / spacing), np.round(beta / spacing)
        inside = np.hypot(alpha - i * spacing, beta - j * spacing) < DOT_RADIUS * spacing
        red = np.clip(128 + INDEX_STEP * i, 0, 255) / 255.0
        green = np.clip(128 + INDEX_STEP * j, 0, 255) / 255.0
        rgb = np.ones((alpha.size, 3))
        rgb[inside] = np.stack([red[inside], green[inside], np.zeros(int(inside.sum()))], axis=1)
        return rgb

    return texture


def tile_texture(spacing: float, seed: int = 0) -> Texture:
    """Square ceramic tiles of `spacing` with grout lines and a per-tile shade (for the bundled example)."""
    rng = np.random.default_rng(seed)
    palette = rng.uniform(0.55, 0.9, size=(64, 64, 1)) * np.array([0.95, 0.75, 0.55]) + rng.normal(0, 0.03, (64, 64, 3))

    def texture(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        fi, fj = alpha / spacing, beta / spacing
        i, j = np.floor(fi).astype(int) % 64, np.floor(fj).astype(int) % 64
        grout = np.minimum(np.abs(fi - np.round(fi)), np.abs(fj - np.round(fj))) < 0.04
        rgb = np.clip(palette[j, i], 0, 1)
        glaze = 0.05 * (fi - np.floor(fi)) - 0.05 * (fj - np.floor(fj))  # a soft sheen across each tile
        rgb = np.clip(rgb + glaze[:, None], 0, 1)
        rgb[grout] = (0.35, 0.33, 0.3)
        return rgb

    return texture


@dataclass(frozen=True)
class PlaneScene:
    """A rendered photo of a plane and its truth."""

    image: np.ndarray  # HxWx3 uint8
    depth: np.ndarray  # HxW float32, metric camera Z (0 where the ray misses)
    hit: np.ndarray  # HxW bool, the ray meets the plane in front of the camera
    intrinsics: Intrinsics
    rotation: np.ndarray  # 3x3: columns = plane axes e1 (right), e2 (down), normal (away from the camera)
    distance: float

    def project(self, alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Plane coordinates (N, N) -> Nx2 pixel positions."""
        p = (
            np.array([0.0, 0.0, self.distance])
            + np.outer(alpha, self.rotation[:, 0])
            + np.outer(beta, self.rotation[:, 1])
        )
        uvw = p @ self.intrinsics.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    def quad(self, half_width: float, half_height: float) -> np.ndarray:
        """4x2 pixel corners (TL, TR, BR, BL) of the plane's rectangle |alpha| <= hw, |beta| <= hh."""
        a = np.array([-half_width, half_width, half_width, -half_width])
        b = np.array([-half_height, -half_height, half_height, half_height])
        return self.project(a, b)

    def disparity(self) -> np.ndarray:
        """HxW float32, 1 / Z (0 where the ray misses)."""
        return np.where(self.hit, 1.0 / np.maximum(self.depth, 1e-9), 0.0).astype(np.float32)


def plane_rotation(tilt_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """3x3: rotate the fronto-parallel frame (X, Y, Z) by `tilt` about X (its top away from the camera, like a floor
    seen from above), then `yaw` about Y."""
    t, y = -math.radians(tilt_deg), math.radians(yaw_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    return ry @ rx


def render_plane(
    width: int,
    height: int,
    texture: Texture,
    tilt_deg: float = 45.0,
    yaw_deg: float = 0.0,
    fov_deg: float = 55.0,
    distance: float = 3.0,
    supersample: int = 3,
) -> PlaneScene:
    """Render the plane by casting supersample^2 rays per pixel (their mean colour; the centre ray's depth)."""
    intr = Intrinsics.from_fov(width, height, fov_deg)
    rot = plane_rotation(tilt_deg, yaw_deg)
    e1, e2, normal = rot[:, 0], rot[:, 1], rot[:, 2]
    origin = np.array([0.0, 0.0, distance])

    def cast(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)  # ...x3
        facing = rays @ normal
        ok = facing > 1e-6
        t = np.where(ok, (origin @ normal) / np.where(ok, facing, 1.0), 0.0)
        hit = ok & (t > 0)
        rel = rays * t[..., None] - origin
        return rel @ e1, rel @ e2, t, hit

    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    color = np.zeros((height, width, 3))
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    for dy in offsets:
        for dx in offsets:
            alpha, beta, _, hit = cast(u + dx, v + dy)
            rgb = texture(alpha.ravel(), beta.ravel()).reshape(height, width, 3)
            color += np.where(hit[..., None], rgb, 0.0)
    color /= supersample**2
    _, _, depth, hit = cast(u, v)
    image = np.round(np.clip(color, 0, 1) * 255).astype(np.uint8)
    return PlaneScene(image, np.where(hit, depth, 0).astype(np.float32), hit, intr, rot, distance)


@dataclass(frozen=True)
class LatticeFit:
    rms: float  # grid spacings: RMS distance between dots and the affine lattice
    max: float  # grid spacings
    count: int  # dots used


def dot_centroids(image: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Whole dots of the dot texture in an RGB image: (Nx2 float centroids (x, y), Nx2 int lattice indices (i, j)).

    image: hxwx3 uint8 or float in [0, 1]; dots touching the border or the outside of `mask` are dropped."""
    img = image.astype(np.float64) * (255.0 if image.dtype != np.uint8 else 1.0)
    h, w = img.shape[:2]
    weight = np.clip(1.0 - img[..., 2] / 255.0, 0, 1)
    dots = (weight > 0.5).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(dots, connectivity=8)
    bad = np.zeros(count, bool)
    if mask is not None:  # a dot cut by the mask's edge has a shifted centroid
        outside_grown = cv2.dilate((~mask).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        bad[np.unique(labels[outside_grown & (labels > 0)])] = True
    x0, y0, bw, bh = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3]
    bad |= (x0 <= 0) | (y0 <= 0) | (x0 + bw >= w) | (y0 + bh >= h)
    areas = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = np.nonzero(~bad)[0]
    keep = keep[keep > 0]
    if len(keep) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2), int)
    keep = keep[areas[keep] > 0.4 * np.median(areas[keep])]
    lab = labels.ravel()
    wts = weight.ravel() * (lab > 0)
    ys, xs = np.divmod(np.arange(h * w), w)
    sum_w = np.bincount(lab, wts, count)
    cx = np.bincount(lab, wts * xs, count) / np.maximum(sum_w, 1e-12)
    cy = np.bincount(lab, wts * ys, count) / np.maximum(sum_w, 1e-12)
    core = (weight.ravel() > 0.9) & (lab > 0)
    indices = []
    for channel in (0, 1):
        code = img[..., channel].ravel()
        # the median code of each dot's core pixels (sorted by label, then code)
        order = np.lexsort((code[core], lab[core]))
        lab_sorted, code_sorted = lab[core][order], code[core][order]
        starts = np.searchsorted(lab_sorted, keep, side="left")
        ends = np.searchsorted(lab_sorted, keep, side="right")
        mid = np.where(ends > starts, (starts + ends - 1) // 2, 0)
        med = np.where(ends > starts, code_sorted[np.minimum(mid, len(code_sorted) - 1)], np.nan)
        indices.append((med - 128.0) / INDEX_STEP)
    idx = np.stack(indices, axis=1)
    good = np.isfinite(idx).all(axis=1)
    return np.stack([cx[keep], cy[keep]], axis=1)[good], np.round(idx[good]).astype(int)


def lattice_residual(image: np.ndarray, mask: np.ndarray | None = None) -> LatticeFit:
    """Fit centroid = A (i, j) + t by least squares; the residual, mapped back by A^-1, is in grid spacings."""
    centroids, idx = dot_centroids(image, mask)
    if len(idx) < 6:
        raise ValueError(f"only {len(idx)} whole dots found; the image is not a rectified dot grid")
    design = np.c_[idx.astype(np.float64), np.ones(len(idx))]  # Nx3
    coef, *_ = np.linalg.lstsq(design, centroids, rcond=None)  # 3x2
    residual_px = centroids - design @ coef  # Nx2
    residual = residual_px @ np.linalg.inv(coef[:2])  # pixel offsets -> lattice units
    dist = np.linalg.norm(residual, axis=1)
    return LatticeFit(rms=float(np.sqrt(np.mean(dist**2))), max=float(dist.max()), count=len(idx))


def image_texture(rgb: np.ndarray, period: float) -> Texture:
    """A texture from an image (hxwx3 float in [0, 1]) repeated every `period` plane units, bilinear."""
    h, w = rgb.shape[:2]

    def texture(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        x = (alpha / period % 1.0) * w - 0.5
        y = (beta / period % 1.0) * h - 0.5
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]

        def at(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
            return rgb[yy % h, xx % w]

        top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
        bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
        return top * (1 - fy) + bottom * fy

    return texture


def framed_rectangle(scene: PlaneScene, aspect: float = 0.75, margin: float = 0.05) -> tuple[float, np.ndarray]:
    """The largest plane rectangle |alpha| <= s, |beta| <= aspect * s whose image lies inside the photo with
    `margin` (a share of each side) to spare: (s, its 4x2 pixel corners TL, TR, BR, BL). A material patch as a user
    would frame it, whatever the tilt (the whole plane reaches the horizon at steep tilts)."""
    w, h = scene.intrinsics.width, scene.intrinsics.height
    lo, hi = 1e-3, 1e3
    for _ in range(50):
        s = math.sqrt(lo * hi)
        q = scene.quad(s, aspect * s)
        ok = bool(
            np.all(q[:, 0] > margin * w)
            and np.all(q[:, 0] < (1 - margin) * w)
            and np.all(q[:, 1] > margin * h)
            and np.all(q[:, 1] < (1 - margin) * h)
        )
        lo, hi = (s, hi) if ok else (lo, s)
    return lo, scene.quad(lo, aspect * lo)
