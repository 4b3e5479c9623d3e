"""Coarse rectification (paper section 3.3): unproject by depth, splat, fill holes; or the exact homography of a quad.

Depth mode, step by step (all vectorised over the region's pixels):
1. camera Z from the depth map (`depth.z_from_depth`; `d_shift auto` picks the shift, `planarity.auto_shift`);
2. the paper's unprojection X = (u - cx) Z / fx, Y = (v - cy) Z / fy;
3. beyond the paper: the points are expressed in the region's best plane (PCA), with in-plane axes following the
   image's right and down, instead of dropping Z. For a plane with metric depth the result is the texture up to a
   similarity (the paper's orthographic drop of Z keeps the foreshortening: an affine image);
4. normalise to the region's extent and scale to the target grid: isotropic, so the true aspect is kept, with
   about `sample_scale`^2 target pixels per region pixel; the edge capped at MAX_OUTPUT_EDGE;
5. splat with a z-buffer along the plane normal (the surface nearest the viewer wins);
6. the mask: the region's outline, mapped the same way and filled;
7. fill holes inside the mask with the mean of valid neighbours in a k x k window (paper eq. 4) until none is left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from mate_engine.errors import InputError
from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.depth import DepthProvider, check_depth, prepare_depth_values, z_from_depth
from mate_engine.geometry.inputs import DepthMode, RectifyRequest
from mate_engine.geometry.photo_plane import PlaneEstimate, estimate_plane, plane_homography
from mate_engine.geometry.planarity import PAPER_D_SHIFT, auto_shift, cloud, fit_plane, subsample

MAX_OUTPUT_EDGE = 2048  # pixels: the longest edge of a rectified texture
MIN_OUTPUT_EDGE = 8
HOLE_KERNEL = 3  # k of paper eq. 4
MAX_FILL_ROUNDS = 256  # a safety bound; each round grows the filled area by (k - 1) / 2 pixels
MIN_DISPARITY_SHIFT = 1e-3  # Z = 1 / (disp' + shift) must stay finite at disp' = 0


@dataclass
class Rectified:
    """The coarse rectified texture and its mask."""

    image: np.ndarray  # hxwx3 float32 in [0, 1] (sRGB-encoded like the photo)
    mask: np.ndarray  # hxw bool
    method: str  # "quad", "depth", "plane" (estimated from the photo) or "none"
    d_shift: float | None = None  # the shift used (chosen by `auto` or given)
    notes: list[str] = field(default_factory=list)
    reason: str | None = None  # why this method (the default path's decision, for material.json and the page)
    plane: dict[str, object] | None = None  # the photo-plane estimate's evidence, when one was made
    orientation: str | None = None  # "lines" or "camera": what the output's x follows ("plane" only)
    # the camera the region was read through: {"fov_deg": horizontal field of view, "source": "given", "exif" or
    # "default"} (`rectify_request`; None when rectified without a request)
    camera: dict[str, object] | None = None

    def record(self) -> dict[str, object]:
        """material.json's `engine.rectify` (both engines): the method and why, and what it was read with."""
        return {
            "method": self.method,
            "d_shift": self.d_shift,
            "reason": self.reason,
            "plane": self.plane,
            "camera": self.camera,
        }

    def rgba(self) -> np.ndarray:
        """hxwx4 uint8: the texture with alpha = mask (what rectified.png holds)."""
        rgb = np.round(np.clip(self.image, 0, 1) * 255).astype(np.uint8)
        alpha = np.where(self.mask, 255, 0).astype(np.uint8)
        return np.dstack([rgb, alpha])


# ---------------------------------------------------------------------------------------------------------------
# Sizes


def capped_size(width: float, height: float) -> tuple[int, int]:
    """A target size (float) -> ints, the longest edge at most MAX_OUTPUT_EDGE, each at least MIN_OUTPUT_EDGE."""
    scale = min(1.0, MAX_OUTPUT_EDGE / max(width, height, 1e-9))
    return (
        int(min(MAX_OUTPUT_EDGE, max(MIN_OUTPUT_EDGE, round(width * scale)))),
        int(min(MAX_OUTPUT_EDGE, max(MIN_OUTPUT_EDGE, round(height * scale)))),
    )


# ---------------------------------------------------------------------------------------------------------------
# None: the region's bounding box


def rectify_none(image: np.ndarray, mask: np.ndarray, sample_scale: float = 1.0) -> Rectified:
    """The region's bounding-box crop, resized by `sample_scale`. image: HxWx3 uint8, mask: HxW bool."""
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    y0, y1, x0, x1 = int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1
    crop, crop_mask = image[y0:y1, x0:x1], mask[y0:y1, x0:x1]
    w, h = capped_size((x1 - x0) * sample_scale, (y1 - y0) * sample_scale)
    if (w, h) != (x1 - x0, y1 - y0):
        shrink = w < x1 - x0
        crop = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        crop_mask = cv2.resize(crop_mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    return Rectified(image=crop.astype(np.float32) / 255.0, mask=crop_mask.copy(), method="none")


# ---------------------------------------------------------------------------------------------------------------
# Quad: the exact homography


def quad_aspect(quad: np.ndarray, intrinsics: Intrinsics) -> float:
    """Width / height of the 3-D rectangle whose image is `quad` (4x2 TL, TR, BR, BL), from the intrinsics.

    The corners' rays r_i, scaled by unknown depths l_i, make a parallelogram: P0 + P2 = P1 + P3; with l0 = 1 that
    is a 3x3 linear system. When it has no solution in front of the camera, the image edge lengths decide."""
    rays = np.c_[quad, np.ones(4)] @ np.linalg.inv(intrinsics.K).T  # 4x3
    edges_2d = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)  # 4: TL-TR, TR-BR, BR-BL, BL-TL
    fallback = (edges_2d[0] + edges_2d[2]) / max(edges_2d[1] + edges_2d[3], 1e-9)
    try:
        l1, l2, l3 = np.linalg.solve(np.stack([rays[1], -rays[2], rays[3]], axis=1), rays[0])
    except np.linalg.LinAlgError:
        return float(fallback)
    if min(l1, l2, l3) <= 0:
        return float(fallback)
    p = rays * np.array([1.0, l1, l2, l3])[:, None]  # 4x3 corners in camera space
    width = float(np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[3]))
    height = float(np.linalg.norm(p[3] - p[0]) + np.linalg.norm(p[2] - p[1]))
    return width / max(height, 1e-12)


# Pixels of the photo: how far inside its outline a quad is sampled. The photo's pixels along the outline mix the
# material with what lies beyond it (a lens's blur, anti-aliasing), and a tileable output keeps its border rows.
QUAD_OUTLINE_PX = 1.0


def _largest_stretch(homography: np.ndarray, point: np.ndarray) -> float:
    """How many output pixels one photo pixel at `point` (2,) becomes under `homography` (3x3), in the direction
    it is stretched most: the largest singular value of the map's Jacobian there."""
    p = homography @ np.array([point[0], point[1], 1.0])
    jacobian = (homography[:2, :2] * p[2] - np.outer(p[:2], homography[2, :2])) / p[2] ** 2
    return float(np.linalg.svd(jacobian, compute_uv=False)[0])


def quad_homography(quad: np.ndarray, w: int, h: int, outline_px: float = QUAD_OUTLINE_PX) -> np.ndarray:
    """3x3 homography from the photo to a w x h output of `quad` (4x2 TL, TR, BR, BL) that leaves the quad's
    outline out: the quad's corners are the output's outer corners (half a pixel beyond its border pixels'
    centres), pushed further out, alike on both axes so the aspect holds, until every border pixel is sampled at
    least `outline_px` photo pixels inside the quad."""
    outer = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64) - 0.5
    exact = cv2.getPerspectiveTransform(quad.astype(np.float32), outer.astype(np.float32))
    margin = outline_px * max(_largest_stretch(exact, corner) for corner in quad)  # output pixels
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    grown = centre + (1.0 + 2.0 * margin / min(w, h)) * (outer - centre)
    return cv2.getPerspectiveTransform(quad.astype(np.float32), grown.astype(np.float32))


def rectify_quad(image: np.ndarray, quad: np.ndarray, intrinsics: Intrinsics, sample_scale: float = 1.0) -> Rectified:
    """Warp the quad (4x2, TL, TR, BR, BL) to a rectangle of its true aspect and about sample_scale^2 x its pixel
    area. Pixels whose source lies outside the photo are outside the mask. image: HxWx3 uint8."""
    area = 0.5 * abs(float(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1])))
    aspect = quad_aspect(quad, intrinsics)
    target_area = area * sample_scale**2
    w, h = capped_size(math.sqrt(target_area * aspect), math.sqrt(target_area / aspect))
    # The outline is left out: sampled on the quad's edge, the border rows would be half what lies beyond it, and a
    # tileable output would repeat that sliver as a line along its wrap.
    dst_from_src = quad_homography(quad, w, h)
    warped = cv2.warpPerspective(image, dst_from_src, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    inside = np.ones(image.shape[:2], np.uint8)
    mask = cv2.warpPerspective(inside, dst_from_src, (w, h), flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)
    return Rectified(image=warped.astype(np.float32) / 255.0, mask=mask, method="quad")


# ---------------------------------------------------------------------------------------------------------------
# Plane: the homography of a plane estimated from the photo (the default path)

# Depth providers too coarse to rectify by: with no depth file, `auto` estimates the plane from the photo's own
# straight edges instead (the built-in network's depth left the grid worse than no rectification; issue 13).
PHOTO_PLANE_PROVIDERS = frozenset({"builtin"})
# the texture's lines set the output's x unless the region then fills under this share of the square share it fills
# along the camera's x (docs/RECTIFY.md, "Orientation")
ORIENTATION_SHARE = 0.95


def rectify_plane(
    image: np.ndarray,
    mask: np.ndarray,
    normal: np.ndarray,
    intrinsics: Intrinsics,
    sample_scale: float = 1.0,
    axis: np.ndarray | None = None,
) -> Rectified:
    """Warp the region onto the plane `normal` (3, camera frame): the region's bounding box on the plane, at about
    sample_scale^2 x its pixel area, the mask carried along; the output's x along `axis` when given (a direction of
    the texture) unless that costs the region its share of the output's square (`output_orientation`), else along
    the camera's x. `orientation` in the result says which. image: HxWx3 uint8; mask: HxW bool."""
    ys, xs = np.nonzero(mask)
    outline, _ = region_outline(mask)
    pts = np.concatenate(outline).astype(np.float64) if outline else np.stack([xs, ys], axis=1).astype(np.float64)
    orientation, to_plane, plane_pts = output_orientation(pts, normal, intrinsics, axis)
    lo, hi = plane_pts.min(axis=0), plane_pts.max(axis=0)
    area_plane = float(cv2.contourArea(plane_pts.astype(np.float32))) if len(pts) >= 3 else 0.0
    if area_plane <= 0:
        area_plane = float(np.prod(hi - lo))
    per_unit = sample_scale * math.sqrt(len(xs) / max(area_plane, 1e-30))
    w, h = capped_size((hi[0] - lo[0]) * per_unit + 1, (hi[1] - lo[1]) * per_unit + 1)
    sx, sy = (w - 1) / max(hi[0] - lo[0], 1e-30), (h - 1) / max(hi[1] - lo[1], 1e-30)
    dst_from_src = np.array([[sx, 0, -lo[0] * sx], [0, sy, -lo[1] * sy], [0, 0, 1]]) @ to_plane
    warped = cv2.warpPerspective(image, dst_from_src, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out_mask = cv2.warpPerspective(
        mask.astype(np.uint8), dst_from_src, (w, h), flags=cv2.INTER_NEAREST, borderValue=0
    ).astype(bool)
    return Rectified(image=warped.astype(np.float32) / 255.0, mask=out_mask, method="plane", orientation=orientation)


def _on_plane(pts: np.ndarray, to_plane: np.ndarray) -> np.ndarray:
    """Nx2 image pixels -> Nx2 plane coordinates through the 3x3 homography `to_plane`."""
    q = np.c_[pts, np.ones(len(pts))] @ to_plane.T
    return q[:, :2] / q[:, 2:3]


def square_share(plane_pts: np.ndarray) -> float:
    """The share of its bounding square that the outline `plane_pts` (Nx2, in order) encloses: how much of a
    letterboxed output's frame the region fills (the rest is flat fill, `maps.region_mean_fill`)."""
    extent = float((plane_pts.max(axis=0) - plane_pts.min(axis=0)).max())
    area = abs(float(cv2.contourArea(plane_pts.astype(np.float32)))) if len(plane_pts) >= 3 else 0.0
    return area / max(extent * extent, 1e-30)


def output_orientation(
    outline: np.ndarray, normal: np.ndarray, intrinsics: Intrinsics, axis: np.ndarray | None
) -> tuple[str, np.ndarray, np.ndarray]:
    """("lines" or "camera", the image -> plane homography, the Nx2 `outline` on the plane): the output's x along
    the texture's line family `axis` (tiles and bricks square to the frame, as with a quad) unless the region then
    fills under ORIENTATION_SHARE of the square share it fills with x along the camera's x. A region seen with its
    texture's lines diagonal would otherwise come out a diamond in its square, half flat fill."""
    camera = plane_homography(normal, intrinsics)
    camera_pts = _on_plane(outline, camera)
    if axis is None:
        return "camera", camera, camera_pts
    along = plane_homography(normal, intrinsics, axis)
    along_pts = _on_plane(outline, along)
    if square_share(along_pts) >= ORIENTATION_SHARE * square_share(camera_pts):
        return "lines", along, along_pts
    return "camera", camera, camera_pts


# What a fallback's note tells the user to do when the region may be seen at an angle (not when it is head-on).
OBLIQUE_ADVICE = "if the surface is seen at an angle, mark four corners of a rectangle on it (a quad) to rectify it"


def rectify_default(
    image: np.ndarray, mask: np.ndarray, intrinsics: Intrinsics, sample_scale: float = 1.0
) -> tuple[Rectified, PlaneEstimate]:
    """The default path (a photo and a region, no depth): the plane from the photo when it can be trusted, else the
    region untouched; either way the result says why (`reason`, and a note)."""
    estimate = estimate_plane(image, mask, intrinsics)
    return rectify_by_estimate(image, mask, intrinsics, estimate, sample_scale), estimate


def rectify_by_estimate(
    image: np.ndarray, mask: np.ndarray, intrinsics: Intrinsics, estimate: PlaneEstimate, sample_scale: float = 1.0
) -> Rectified:
    """The default path's decision applied to `image` (HxWx3 uint8): the estimate's plane when trusted, else none.
    Apart from `rectify_default` so that another image of the same view follows the photo's geometry exactly."""
    record = estimate.record()
    if estimate.trusted and estimate.normal is not None:
        result = rectify_plane(image, mask, estimate.normal, intrinsics, sample_scale, estimate.axis)
        result.notes.append(f"rectified by the photo's plane: {estimate.reason}")
        if result.orientation is not None:
            record["orientation"] = result.orientation
    else:
        result = rectify_none(image, mask, sample_scale)
        note = f"left the region as it is (no rectification): {estimate.reason}"
        if not estimate.head_on:
            record["advice"] = OBLIQUE_ADVICE  # material.json and the web page say it too
            note = f"{note}; {OBLIQUE_ADVICE}"
        result.notes.append(note)
    result.reason, result.plane = estimate.reason, record
    return result


# ---------------------------------------------------------------------------------------------------------------
# Depth: unproject, splat, fill


KEY_BITS = 30  # z-buffer key resolution; the sentinel uses the next power, so keys and sentinel stay in int64


def splat_nearest(
    target: np.ndarray, key: np.ndarray, values: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Forward-splat N points to their target pixels; where several land on one pixel the smallest `key` wins.

    One scatter-min does the z-buffer: each point's key, quantised to KEY_BITS, sits in the high half of an int64
    and its index in the low half, so the minimum per pixel names the nearest point (ties: the lower index).
    target: N int64 linear target pixel (y * width + x, in range); key: N float; values: N (any dtype; pack RGB
    into uint32 to move one word a point)
    -> (hxw of values' dtype, undefined where not covered; hxw bool covered)."""
    n = len(key)
    lo, hi = float(key.min()), float(key.max())
    scaled = np.subtract(key, np.float32(lo), dtype=np.float32)  # in place from here: fresh big arrays cost page faults
    if hi > lo:  # divided by the step, not multiplied by its inverse: a tiny range's inverse overflows float32
        scaled /= np.float32((hi - lo) / (2**KEY_BITS - 1))
    else:  # one key for all (a plane seen head-on): every key 0, the lowest index wins
        scaled[:] = 0.0
    packed = scaled.astype(np.int64)  # N
    packed <<= 32
    packed |= np.arange(n, dtype=np.int64)
    sentinel = (2**KEY_BITS << 32) | n
    zbuf = np.full(width * height, sentinel, np.int64)
    np.minimum.at(zbuf, target, packed)
    covered = zbuf < sentinel
    zbuf &= 0xFFFFFFFF
    out = np.take(values, zbuf, mode="clip")  # h*w; the sentinel's index n clips to a real point
    return out.reshape(height, width), covered.reshape(height, width)


def fill_hole_planes(
    planes: list[np.ndarray], valid: np.ndarray, support: np.ndarray, k: int = HOLE_KERNEL
) -> np.ndarray:
    """Paper eq. 4, repeated, in place: each hole pixel inside `support` with valid neighbours in its k x k window
    takes their mean; valid pixels are never changed. Stops when no hole is left (or none can be reached).

    Single-channel planes, so every step is one SIMD pass of OpenCV (box filter, divide, masked copy); uint8 planes
    take the mean rounded to the nearest level.
    planes: C of hxw uint8 or float32 (values off `valid` are ignored and set to 0); valid/support: hxw bool
    -> hxw bool: valid after filling."""
    for plane in planes:
        np.multiply(plane, valid.view(np.uint8), out=plane)  # the box sums below must see only valid pixels
    valid = valid.copy()
    holes = support & ~valid
    for _ in range(MAX_FILL_ROUNDS):
        if not holes.any():
            break
        count = cv2.boxFilter(valid.view(np.uint8), cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
        fill = holes & (count > 0.5)
        if not fill.any():
            break
        fill8 = fill.view(np.uint8)
        np.maximum(count, 1.0, out=count)
        for plane in planes:
            total = cv2.boxFilter(plane, cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
            mean = cv2.divide(total, count)
            cv2.copyTo(cv2.convertScaleAbs(mean) if plane.dtype == np.uint8 else mean, fill8, plane)
        valid |= fill
        holes &= ~fill
    return valid


def fill_holes(
    image: np.ndarray, valid: np.ndarray, support: np.ndarray, k: int = HOLE_KERNEL
) -> tuple[np.ndarray, np.ndarray]:
    """`fill_hole_planes` on an image: hxwxC uint8 or float32 -> (hxwxC of its dtype, zero off the returned valid;
    hxw bool valid after filling)."""
    dtype = np.uint8 if image.dtype == np.uint8 else np.float32
    planes: list[np.ndarray] = [np.ascontiguousarray(image[..., c], dtype=dtype) for c in range(image.shape[2])]
    filled = fill_hole_planes(planes, valid, support, k)
    return cv2.merge(planes).reshape(image.shape), filled


def rgb_words(image: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 -> H*W uint32, each pixel's RGB(+pad) in one word (so splatting moves one word a pixel)."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2RGBA).view(np.uint32).reshape(-1)


def word_planes(words: np.ndarray) -> list[np.ndarray]:
    """hxw uint32 from `rgb_words` -> 3 planes hxw uint8 (R, G, B)."""
    return list(cv2.split(words.view(np.uint8).reshape(*words.shape, 4))[:3])


def region_outline(mask: np.ndarray) -> tuple[list[np.ndarray], list[bool]]:
    """The mask's outer borders and hole borders: (contours, each Mx2 int (x, y) pixels; is_hole flags)."""
    contours, hierarchy = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return [], []
    return [c.reshape(-1, 2) for c in contours], [bool(h[3] >= 0) for h in hierarchy[0]]


def outline_support(
    outlines: list[np.ndarray], holes: list[bool], width: int, height: int, covered: np.ndarray
) -> np.ndarray:
    """Fill the mapped outlines (each Mx2 float target pixels) into the target mask, holes cut out, plus `covered`."""
    support = np.zeros((height, width), np.uint8)
    polys = [np.round(o * 16).astype(np.int32) for o in outlines]
    for value, want_hole in ((1, False), (0, True)):
        chosen = [p for p, h in zip(polys, holes, strict=True) if h == want_hole]
        if chosen:
            cv2.fillPoly(support, chosen, value, lineType=cv2.LINE_8, shift=4)
    return support.astype(bool) | covered


@dataclass(frozen=True)
class DepthRectification:
    """What the depth path decided (for notes, tests and the benchmark)."""

    d_shift: float | None
    auto_interior: bool | None  # None when the shift was not searched
    normal: np.ndarray  # 3, the plane normal in camera space


def rectify_depth(
    image: np.ndarray,
    mask: np.ndarray,
    depth: np.ndarray,
    depth_mode: DepthMode,
    intrinsics: Intrinsics,
    d_shift: float | str = "auto",
    sample_scale: float = 1.0,
    k: int = HOLE_KERNEL,
) -> tuple[Rectified, DepthRectification]:
    """Unproject the region by its depth, express it in its plane, splat and fill (module docstring).

    image: HxWx3 uint8, mask: HxW bool, depth: HxW float32 in `depth_mode`."""
    h, w = mask.shape
    full = bool(mask.all())
    sel = None if full else np.flatnonzero(mask)

    def region(a: np.ndarray) -> np.ndarray:
        flat = a.reshape(h * w, *a.shape[2:])
        return flat if sel is None else flat[sel]

    values = prepare_depth_values(region(depth), depth_mode)  # N
    xn = ((np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx))[None, :]  # 1xW
    yn = ((np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy))[:, None]  # Hx1
    sample = subsample(len(values))
    sample_pix = sample if sel is None else sel[sample]
    xs, ys = xn[0, sample_pix % w], yn[sample_pix // w, 0]

    notes: list[str] = []
    searched: bool | None = None
    shift: float | None
    if depth_mode == "metric":
        shift = None
    elif d_shift == "auto":
        search = auto_shift(values[sample], xs, ys, depth_mode)
        shift, searched = search.shift, search.interior
        if not search.interior:
            notes.append(f"d_shift auto: no shift makes the region distinctly more planar; used {PAPER_D_SHIFT}")
    else:
        shift = float(d_shift)
        if depth_mode == "disparity" and shift < MIN_DISPARITY_SHIFT:
            shift = MIN_DISPARITY_SHIFT
    shift_value = 0.0 if shift is None else shift
    plane = fit_plane(cloud(values[sample], xs, ys, depth_mode, shift_value))

    # Plane coordinates are linear in the point P = Z (xn, yn, 1): a = Z * (x_axis . (xn, yn, 1)), likewise b and the
    # z-buffer key along the normal, so per-pixel gains times Z give them without building the cloud.
    def along(axis: np.ndarray) -> np.ndarray:
        g = region(np.float32(axis[0]) * xn + (np.float32(axis[1]) * yn + np.float32(axis[2])))  # N
        g *= z
        return g

    z = z_from_depth(values, depth_mode, shift_value)  # N
    a, b, key = along(plane.x_axis), along(plane.y_axis), along(plane.normal)  # N each

    outlines, hole_flags = region_outline(mask)
    z_full = np.zeros(h * w, np.float32)
    if sel is None:
        z_full = z
    else:
        z_full[sel] = z
    z_img = z_full.reshape(h, w)
    plane_outlines = []
    for o in outlines:
        zo = z_img[o[:, 1], o[:, 0]]
        po = np.stack([xn[0, o[:, 0]] * zo, yn[o[:, 1], 0] * zo, zo], axis=1).astype(np.float64)
        plane_outlines.append(np.stack([po @ plane.x_axis, po @ plane.y_axis], axis=1))
    a_min, a_max, b_min, b_max = float(a.min()), float(a.max()), float(b.min()), float(b.max())
    area = sum(
        (-1.0 if hole else 1.0) * abs(cv2.contourArea(o.astype(np.float32)))
        for o, hole in zip(plane_outlines, hole_flags, strict=True)
    )
    if area <= 1e-12 * (a_max - a_min + 1e-12) * (b_max - b_min + 1e-12):
        area = (a_max - a_min) * (b_max - b_min)
    pixels_per_unit = sample_scale * math.sqrt(len(values) / max(area, 1e-30))
    out_w, out_h = capped_size((a_max - a_min) * pixels_per_unit + 1, (b_max - b_min) * pixels_per_unit + 1)
    sx = (out_w - 1) / max(a_max - a_min, 1e-30)
    sy = (out_h - 1) / max(b_max - b_min, 1e-30)

    # The nearest target pixel, computed in float32: (a - a_min) * sx lies in [0, out_w - 1] by construction, and
    # y * out_w + x is exact below 2^24 > MAX_OUTPUT_EDGE^2.
    for coord, lo, scale, top in ((a, a_min, sx, out_w - 1), (b, b_min, sy, out_h - 1)):
        coord -= np.float32(lo)
        coord *= np.float32(scale)
        coord += np.float32(0.5)
        np.minimum(coord, np.float32(top), out=coord)
        np.floor(coord, out=coord)
    b *= np.float32(out_w)
    b += a
    splatted, covered = splat_nearest(b.astype(np.int64), key, region(rgb_words(image)), out_w, out_h)
    target_outlines = [np.stack([(o[:, 0] - a_min) * sx, (o[:, 1] - b_min) * sy], axis=1) for o in plane_outlines]
    support = outline_support(target_outlines, hole_flags, out_w, out_h, covered)
    planes = word_planes(splatted)
    valid = fill_hole_planes(planes, covered, support, k)
    texture = np.multiply(cv2.merge(planes), np.float32(1 / 255), dtype=np.float32)
    rect = Rectified(image=texture, mask=valid, method="depth", d_shift=shift, notes=notes)
    return rect, DepthRectification(d_shift=shift, auto_interior=searched, normal=plane.normal)


# ---------------------------------------------------------------------------------------------------------------
# The request


def rectify_request(request: RectifyRequest, depth_provider: DepthProvider | None = None) -> Rectified:
    """Rectify the request's region by its mode (auto: quad if given, else depth if any, else none).

    Depth comes from the request (an uploaded map) or else from `depth_provider`; the request's notes and any new
    ones (fallbacks) are carried in the result's notes. `auto` with no depth file and a provider in
    PHOTO_PLANE_PROVIDERS (the built-in network, the default) takes the default path: `rectify_default`."""
    h, w = request.mask.shape
    intrinsics, source = Intrinsics.resolve_with_source(w, h, request.fov_deg, request.focal_35mm)
    result = _rectified_request(request, intrinsics, depth_provider)
    result.camera = {"fov_deg": round(intrinsics.fov_deg, 2), "source": source}
    return result


def _rectified_request(
    request: RectifyRequest, intrinsics: Intrinsics, depth_provider: DepthProvider | None
) -> Rectified:
    """`rectify_request`'s work, through the camera `intrinsics`."""
    notes = list(request.notes)
    h, w = request.mask.shape
    mode = request.mode
    if mode == "auto":
        if request.quad is not None:
            mode = "quad"
        elif request.depth is None and depth_provider is not None and depth_provider.name in PHOTO_PLANE_PROVIDERS:
            result, _ = rectify_default(request.image, request.mask, intrinsics, request.sample_scale)
            result.notes = notes + result.notes
            return result
        elif request.depth is not None or depth_provider is not None:
            mode = "depth"
        else:
            mode = "none"
            notes.append("no depth available: --rectify auto fell back to none")
    if mode == "quad":
        if request.quad is None:
            raise InputError("`rectify` quad needs `quad` X1,Y1,...,X4,Y4", field="rectify")
        result = rectify_quad(request.image, request.quad, intrinsics, request.sample_scale)
    elif mode == "depth":
        depth, depth_mode = request.depth, request.depth_mode
        if depth is None:
            if depth_provider is None:
                raise InputError(
                    "`rectify` depth needs `depth` FILE or a depth model (`depth_model` DIR or MATE_DEPTH_MODEL)",
                    field="depth",
                )
            depth, depth_mode = depth_provider.estimate(request.image), depth_provider.depth_mode
            if depth.shape != (h, w):
                raise RuntimeError(f"depth provider {depth_provider.name} returned {depth.shape}, not {(h, w)}")
            check_depth(depth, depth_mode, request.mask)
            notes.append(f"depth estimated by {depth_provider.name} ({depth_mode})")
        result, _ = rectify_depth(
            request.image, request.mask, depth, depth_mode, intrinsics, request.d_shift, request.sample_scale
        )
    else:
        result = rectify_none(request.image, request.mask, request.sample_scale)
    result.notes = notes + result.notes
    return result
