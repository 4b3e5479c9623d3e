"""The output's frame against the truth's, through the photo: what lets zero-lag measures judge the default path.

With the render's exact geometry the output is already in the truth's frame. On the default path (photo and region
only) it is not: the estimated plane leaves an affine map at best, and the fallback (no rectification) leaves the
whole perspective, so a perfect engine would still score NCC 0 at zero lag. Both frames are images of the same photo,
so each is tied to the photo's pixels by following coordinate images through the very rectification the photo went
through (same plane estimate, same crop, same letterbox): every output pixel learns which photo pixel it shows. Both
frames are planar views of a plane, so each relation is a homography, fitted robustly; their composition carries an
engine's maps into the truth's frame, where the usual measures apply. The normals' X and Y are turned by the same
map's local rotation, so a rotated frame is not scored as wrong normals.

No content is matched: the registration follows the geometry the product chose, so a wrong plane still shows as a
worse score (what it leaves beyond a homography, and the output it wastes outside the truth's frame).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.depth import DepthProvider
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.photo_plane import estimate_plane
from mate_engine.geometry.rectify import PHOTO_PLANE_PROVIDERS, Rectified, rectify_by_estimate, rectify_request
from mate_engine.maps import MaterialMaps
from mate_engine.models.codec import output_square

FINE_PERIOD = 32.0  # photo pixels per turn of the fine coordinate code (its phase survives interpolation)
FIT_GRID = 96  # output cells a side whose photo positions feed the homography fit
RANSAC_PX = 1.5  # photo pixels: correspondences further from the fit are fill-in, not the warp
MIN_POINTS = 64


@dataclass(frozen=True)
class Registration:
    """truth_to_output: 3x3, a truth pixel's index (x, y, 1) -> the output's unit square (u, v in [0, 1] over its
    edge, a pixel's centre at (i + 0.5) / edge); rotation: 2x2, an in-plane direction in the output's image axes ->
    the truth's (x right, y down)."""

    truth_to_output: np.ndarray
    rotation: np.ndarray

    def to_truth(self, maps: MaterialMaps, size: tuple[int, int]) -> tuple[MaterialMaps, np.ndarray]:
        """The engine's maps resampled into the truth's frame of (height, width) = `size`, and the HxW bool mask of
        truth pixels that the output covers. Outside it the maps hold the covered pixels' mean (normal: flat), which
        adds nothing to a zero-lag correlation."""
        h, w = size
        edge = maps.albedo.shape[0]
        to_pixels = np.array([[edge, 0, -0.5], [0, edge, -0.5], [0, 0, 1]]) @ self.truth_to_output

        def warp(a: np.ndarray, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            out = cv2.warpPerspective(a.astype(np.float32), to_pixels, (w, h), flags=flags, borderMode=border)
            return np.asarray(out, np.float32)

        covered = warp(np.ones(maps.albedo.shape[:2], np.float32), cv2.BORDER_CONSTANT) > 0.999
        normal = warp(maps.normal)
        xy = np.stack([normal[..., 0], -normal[..., 1]], axis=-1) @ self.rotation.T  # OpenGL Y is up
        normal = np.dstack([xy[..., 0], -xy[..., 1], normal[..., 2]])
        return (
            MaterialMaps(
                albedo=_filled(warp(maps.albedo), covered, None),
                normal=_filled(normal, covered, np.array([0.0, 0.0, 1.0], np.float32)),
                roughness=_filled(warp(maps.roughness), covered, None),
                height=_filled(warp(maps.height), covered, None),
            ),
            covered,
        )


def _filled(a: np.ndarray, covered: np.ndarray, value: np.ndarray | None) -> np.ndarray:
    out = a.copy()
    if not covered.any():
        out[...] = 0 if value is None else value
        return out
    out[~covered] = a[covered].mean(axis=0) if value is None else value
    return out


def coordinate_codes(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three HxWx3 uint8 images of a photo's own pixel positions: coarse (x, y scaled to 0..255, and 255 marking
    the photo), and the phase of x and of y on FINE_PERIOD (cos, sin). Interpolation keeps a linear ramp and a
    phase, so a rectified copy tells each output pixel its photo position to a fraction of a pixel."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    coarse = np.dstack([x / max(w - 1, 1) * 255, y / max(h - 1, 1) * 255, np.full_like(x, 255)])

    def phase(t: np.ndarray) -> np.ndarray:
        a = 2 * math.pi * t / FINE_PERIOD
        return np.dstack([128 + 127 * np.cos(a), 128 + 127 * np.sin(a), np.full_like(t, 255)])

    return tuple(np.round(c).astype(np.uint8) for c in (coarse, phase(x), phase(y)))  # type: ignore[return-value]


def decode_positions(coarse: np.ndarray, fine_x: np.ndarray, fine_y: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The photo (x, y) per pixel of rectified code images (float, NxMx3 each), NxMx2, NaN where unknown."""
    h, w = shape
    valid = (coarse[..., 2] > 250) & (fine_x[..., 2] > 250) & (fine_y[..., 2] > 250)
    rough = np.stack([coarse[..., 0] / 255 * (w - 1), coarse[..., 1] / 255 * (h - 1)], axis=-1)
    out = np.empty_like(rough)
    for i, fine in enumerate((fine_x, fine_y)):
        turn = np.arctan2(fine[..., 1] - 128, fine[..., 0] - 128) / (2 * math.pi) * FINE_PERIOD  # position mod period
        k = np.round((rough[..., i] - turn) / FINE_PERIOD)
        out[..., i] = turn + k * FINE_PERIOD
        valid &= np.abs(out[..., i] - rough[..., i]) < 0.25 * FINE_PERIOD  # a torn phase (fill seams) disagrees
    out[~valid] = np.nan
    return out


def view_rectifier(request: RectifyRequest, depth_provider: DepthProvider | None) -> Callable[[np.ndarray], Rectified]:
    """A function rectifying another image of the request's view (HxWx3 uint8) exactly as `rectify_request`
    rectifies the photo: the default path's plane, or the provider's depth, comes from the photo, once."""
    h, w = request.mask.shape
    if request.mode == "auto" and request.quad is None and request.depth is None and depth_provider is not None:
        if depth_provider.name in PHOTO_PLANE_PROVIDERS:
            intrinsics = Intrinsics.resolve(w, h, request.fov_deg, request.focal_35mm)
            estimate = estimate_plane(request.image, request.mask, intrinsics)
            return lambda image: rectify_by_estimate(image, request.mask, intrinsics, estimate, request.sample_scale)
        with_depth = replace(
            request, depth=depth_provider.estimate(request.image), depth_mode=depth_provider.depth_mode
        )
        return lambda image: rectify_request(replace(with_depth, image=image))
    return lambda image: rectify_request(replace(request, image=image), depth_provider)


def output_to_photo(request: RectifyRequest, depth_provider: DepthProvider | None, tileable: bool) -> np.ndarray:
    """3x3: the output's unit square (its rectification in the frame of codec.output_square) -> photo pixels, fitted
    over FIT_GRID^2 cells."""
    shape = request.mask.shape
    rectify = view_rectifier(request, depth_provider)
    views = []
    for code in coordinate_codes(*shape):
        rect = rectify(code)
        square, square_mask = output_square(rect.image, rect.mask, tileable)
        cells = cv2.resize(square, (FIT_GRID, FIT_GRID), interpolation=cv2.INTER_AREA) * 255
        inside = cv2.resize(square_mask.astype(np.float32), (FIT_GRID, FIT_GRID), interpolation=cv2.INTER_AREA)
        cells[inside < 0.999] = 0  # cells touching the padding mix in zeros
        views.append(cells)
    positions = decode_positions(views[0], views[1], views[2], shape)
    u, v = np.meshgrid((np.arange(FIT_GRID) + 0.5) / FIT_GRID, (np.arange(FIT_GRID) + 0.5) / FIT_GRID)
    ok = np.isfinite(positions).all(axis=-1)
    if int(ok.sum()) < MIN_POINTS:
        raise ValueError(f"only {int(ok.sum())} output cells could be traced to the photo")
    src = np.stack([u[ok], v[ok]], axis=1).astype(np.float32)
    homography, _ = cv2.findHomography(src, positions[ok].astype(np.float32), cv2.RANSAC, RANSAC_PX)
    if homography is None:
        raise ValueError("no homography ties the output to the photo")
    return np.asarray(homography, np.float64)


def register(
    output_request: RectifyRequest,
    truth_request: RectifyRequest,
    depth_provider: DepthProvider | None,
    truth_size: tuple[int, int],
) -> Registration:
    """How an output made from `output_request` lies in the truth's frame, the letterboxed rectification of
    `truth_request` (the render's exact geometry, no provider) at (height, width) = `truth_size`."""
    h, w = truth_size
    truth_unit = output_to_photo(truth_request, None, tileable=False)  # the letterbox
    output_unit = output_to_photo(output_request, depth_provider, tileable=True)  # a default extraction's frame
    from_truth_pixels = np.array([[1 / w, 0, 0.5 / w], [0, 1 / h, 0.5 / h], [0, 0, 1]])
    truth_to_output = np.linalg.inv(output_unit) @ truth_unit @ from_truth_pixels
    return Registration(truth_to_output=truth_to_output, rotation=_local_rotation(truth_to_output, (h, w)))


def _local_rotation(truth_to_output: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The rotation part (polar decomposition) of the map's Jacobian at the truth frame's centre, as the map from the
    output's image axes to the truth's (2x2)."""
    h, w = size
    centre = np.array([w / 2, h / 2, 1.0])

    def at(p: np.ndarray) -> np.ndarray:
        q = truth_to_output @ p
        return q[:2] / q[2]

    step_x, step_y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    jac = np.stack([at(centre + step_x) - at(centre), at(centre + step_y) - at(centre)], axis=1)  # d out / d truth
    left, _, right = np.linalg.svd(jac)
    return (left @ right).T  # out -> truth
