"""Specular highlights in a rectified photo: found, and filled from another part of the region.

On a glossy surface (polished stone, glazed tile, varnish, metal) the light's mirror image can clip the photo's
channels: there the material's structure is gone, and a glow around the clipped core lifts the level. Every map is
read from the photo, so without a repair the highlight stays in all of them: a smooth pale patch in the albedo with
no veins or grain, a bump in the height (docs/EXTRACT.md, "Highlights").

A highlight is a clipped, near-white core (some channel at or above CLIP_LEVEL, none below CORE_LEAST) that is large
and thick enough not to be the material's own (a sparkle, a thin bright vein), with its rim (near-clipped pixels
next to it). Only that is filled: in the glow around it the material's structure is still in the photo, under light
that adds to it, and that light is taken out instead (`without_glow`: the lower envelope's rise near the holes,
subtracted in linear light), as the albedo's restandardisation takes out any slow light. The hole is filled
with the part of the region whose surroundings match the hole's surroundings best (an FFT correlation over every
offset, on a copy at most SEARCH_EDGE px), at the level of those surroundings, blended in over a feather; where no
part of the region is free to fill it, it is inpainted smoothly (OpenCV's Telea). A photo clipped over more than
MAX_CLIPPED_SHARE of its region is overexposed, not highlighted: it is left alone, with a note.

Arrays are numpy: images HxWx3 float in [0, 1] (sRGB-encoded), masks HxW bool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.signal import fftconvolve

from mate_engine.maps import linear_to_srgb, srgb_to_linear
from mate_engine.shading import blur, masked_blur

CLIP_LEVEL = 0.97  # sRGB: a channel at or above this has lost the material's structure
# sRGB: every channel of a highlight's core at least this: the mirror image of the light is near white, while a
# bright saturated colour (a red brick in sunlight) clips one channel and keeps its texture in the others
CORE_LEAST = 0.8
MIN_CORE_SHARE = 0.001  # of the region: smaller clipped specks are the material's own sparkle
MIN_CORE_RADIUS = 0.008  # of the region's side (at least 2 px): the core's inscribed radius; thinner is a bright vein
SHOULDER_LEVEL = 0.9  # sRGB: the core's rim down to this (its contrast squeezed flat) is filled with it ...
SHOULDER_REACH = 0.012  # ... within this share of the region's side (at least 2 px) of the core
FEATHER = 0.012  # of the region's side (at least 2 px): the fill fades into the photo over this
MAX_CLIPPED_SHARE = 0.25  # of the region: clipped beyond this the photo is overexposed; nothing is repaired
SEARCH_EDGE = 384  # the source of each fill is searched on a copy whose longest edge is at most this
FIELD_SIGMA_PX = 6.0  # the fill's smooth change of level is computed on a copy where its blur is this wide
# The glow: the light a highlight's broad reflection adds around its core. Its level is the photo's lower envelope
# (a grey opening by a disk of GLOW_ELEMENT of the region's side, which the texture's light features do not fit,
# then smoothed at that radius) above the envelope's median over the region; it is taken out, in linear light,
# within GLOW_REACH of the region's side of a filled highlight, fading to nothing there (docs/EXTRACT.md,
# "Highlights"). Farther off, a light patch is the material's.
GLOW_ELEMENT = 0.027
GLOW_REACH = 0.45
GLOW_EDGE = 512  # the envelope is computed on a copy whose longest edge is at most this (it is smooth)


@dataclass
class HighlightRepair:
    """The photo with its highlights filled, and what was done (for material.json and the user's note)."""

    image: np.ndarray  # HxWx3 float32 in [0, 1], sRGB: the photo, its highlights filled and their glow taken out
    hole: np.ndarray  # HxW bool: the pixels filled
    share: float  # of the region filled (0 when nothing was)
    methods: list[str] = field(default_factory=list)  # per highlight: "transplant" or "inpaint"
    note: str | None = None
    enabled: bool = True  # False: asked to keep the photo as it is (nothing was looked for)
    glow: float = 0.0  # the mean linear light taken out of the region with the highlights' glow (`without_glow`)
    # HxWx3: the photo with its highlights filled but their glow kept (None: as `image`): what a model is shown, for
    # whom the glow is evidence of a glossy surface; the maps read from the photo read `image`
    filled: np.ndarray | None = None

    @property
    def condition(self) -> np.ndarray:
        """HxWx3: what a model is shown (`filled`, else `image`)."""
        return self.image if self.filled is None else self.filled

    def record(self) -> dict[str, object]:
        """What material.json holds under `engine.highlights`."""
        return {
            "fill": self.enabled,
            "repaired_share": round(self.share, 4),
            "highlights": len(self.methods),
            "methods": self.methods,
            "glow": round(self.glow, 4),
            "note": self.note,
        }


def region_side(mask: np.ndarray) -> float:
    """The side of a square of the region's area: the length the thresholds above are shares of."""
    return math.sqrt(max(float(mask.sum()), 1.0))


def _px(share: float, side: float) -> float:
    return max(2.0, share * side)


def highlight_holes(image: np.ndarray, mask: np.ndarray) -> tuple[list[np.ndarray], float]:
    """(the holes, one HxW bool per highlight, largest first; the region's share clipped). image HxWx3 [0, 1] sRGB,
    mask HxW bool."""
    area = float(mask.sum())
    brightest = image.max(axis=-1)
    clipped = (brightest >= CLIP_LEVEL) & (image.min(axis=-1) >= CORE_LEAST) & mask
    clipped_share = float(clipped.sum()) / max(area, 1.0)
    if not clipped.any() or clipped_share > MAX_CLIPPED_SHARE:
        return [], clipped_share
    side = region_side(mask)
    shoulder = (brightest >= SHOULDER_LEVEL) & mask
    count, cores = cv2.connectedComponents(clipped.astype(np.uint8), connectivity=8)
    radius = cv2.distanceTransform(np.pad(clipped, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    reach = _px(SHOULDER_REACH, side)
    chosen = np.zeros_like(clipped)
    for label in range(1, count):
        core = cores == label
        if core.sum() >= MIN_CORE_SHARE * area and radius[core].max() >= _px(MIN_CORE_RADIUS, side):
            chosen |= core
    if not chosen.any():
        return [], clipped_share
    near = cv2.distanceTransform((~chosen).astype(np.uint8), cv2.DIST_L2, 5) <= reach
    _, zones = cv2.connectedComponents((chosen | (shoulder & near)).astype(np.uint8), connectivity=8)
    holes = [zones == z for z in np.unique(zones[chosen])]  # a speck of rim apart from every core is not one
    return sorted(holes, key=lambda h: -int(h.sum())), clipped_share


def _correlate(a: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """sum over the kernel's window of kernel * a, at every placement wholly inside `a` ('valid')."""
    return np.asarray(fftconvolve(a, kernel[::-1, ::-1], mode="valid"), np.float64)


def best_source(image: np.ndarray, free: np.ndarray, hole: np.ndarray, ring: np.ndarray) -> tuple[int, int] | None:
    """The offset (dy, dx) that moves the hole and its ring wholly onto `free` pixels (inside the region, no hole)
    with the least squared difference between the ring's pixels and those it lands on; None when none is free.
    All HxW (image HxWx3), on the search copy."""
    support = hole | ring
    ys, xs = np.nonzero(support)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    if y1 - y0 >= free.shape[0] or x1 - x0 >= free.shape[1]:
        return None
    kernel_support = support[y0:y1, x0:x1].astype(np.float64)
    kernel_ring = ring[y0:y1, x0:x1].astype(np.float64)
    blocked = _correlate((~free).astype(np.float64), kernel_support)  # blocked pixels under each placement
    cost = np.zeros_like(blocked)
    for c in range(image.shape[2]):
        channel = image[..., c].astype(np.float64)
        target = channel[y0:y1, x0:x1] * kernel_ring
        cost += _correlate(channel**2, kernel_ring) - 2.0 * _correlate(channel, target)
    cost[blocked > 0.5] = np.inf
    if not np.isfinite(cost).any():
        return None
    py, px = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return int(py - y0), int(px - x0)


def _search_copy(
    image: np.ndarray, free: np.ndarray, hole: np.ndarray, ring: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(scale, image, free, hole, ring) on a copy at most SEARCH_EDGE px: free pixels only where all of the copy's
    pixel was free, hole and ring wherever any of it was."""
    scale = min(1.0, SEARCH_EDGE / max(free.shape))
    if scale == 1.0:
        return 1.0, image, free, hole, ring
    size = (max(1, round(free.shape[1] * scale)), max(1, round(free.shape[0] * scale)))

    def share(x: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.resize(x.astype(np.float32), size, interpolation=cv2.INTER_AREA))

    small = np.asarray(cv2.resize(image.astype(np.float32), size, interpolation=cv2.INTER_AREA))
    # eroded a pixel: the offset, scaled back, is rounded
    free_small = cv2.erode((share(free) > 0.999).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return scale, small, free_small, share(hole) > 0.0, share(ring) > 0.0


def _shifted(image: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """image moved so that out[y, x] = image[y + dy, x + dx] (edges repeated where that leaves the image)."""
    h, w = image.shape[:2]
    yi = np.clip(np.arange(h) + dy, 0, h - 1)
    xi = np.clip(np.arange(w) + dx, 0, w - 1)
    return image[yi[:, None], xi[None, :]]


def level_matched(source: np.ndarray, image: np.ndarray, hole: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """`source` (HxWx3 sRGB) plus, in linear light, the smooth field that takes its level to the photo's on the
    hole's ring, spread across the hole: the glow around a highlight is slow light, like the rest of the photo's
    shading, and the later steps take it out alike; a fill at the source's own level would leave a dark patch in
    the glow instead."""
    reach = max(2.0, 0.5 * math.sqrt(float(hole.sum()) / math.pi))  # about half the hole's radius
    ys, xs = np.nonzero(hole | ring)
    pad = math.ceil(4.0 * reach)  # the blur's reach: beyond it the field is not needed (the fill's alpha is 0)
    box = (slice(max(0, ys.min() - pad), ys.max() + pad + 1), slice(max(0, xs.min() - pad), xs.max() + pad + 1))
    src, img = srgb_to_linear(source[box]).astype(np.float64), srgb_to_linear(image[box]).astype(np.float64)
    field = _smooth_fill(img - src, ring[box], reach)
    out = np.array(source, np.float32, copy=True)
    out[box] = linear_to_srgb(np.clip(src + field, 0.0, 1.0).astype(np.float32))
    return out


def _smooth_fill(x: np.ndarray, known: np.ndarray, sigma: float) -> np.ndarray:
    """HxWx3: `x` where HxW `known` holds, averaged over it by a Gaussian of `sigma` px (normalised convolution),
    everywhere. A smooth field, so it is computed on a copy where sigma is about FIELD_SIGMA_PX and enlarged."""
    scale = min(1.0, FIELD_SIGMA_PX / sigma)
    if scale == 1.0:
        return np.stack([masked_blur(x[..., c], known, sigma) for c in range(3)], axis=-1)
    h, w = known.shape
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    weight = np.asarray(cv2.resize(known.astype(np.float32), size, interpolation=cv2.INTER_AREA), np.float64)
    sums = np.asarray(cv2.resize((x * known[..., None]).astype(np.float32), size, interpolation=cv2.INTER_AREA))
    small = np.stack([blur(sums[..., c].astype(np.float64), sigma * scale) for c in range(3)], axis=-1)
    small /= np.maximum(blur(weight, sigma * scale), 1e-9)[..., None]
    return np.asarray(cv2.resize(small.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR), np.float64)


def fill_hole(image: np.ndarray, mask: np.ndarray, hole: np.ndarray, holes: np.ndarray) -> tuple[np.ndarray, str]:
    """(image with `hole` filled, the method): the best-matching free part of the region moved in and blended over
    the feather, else a smooth inpainting. `holes`: every highlight's pixels (no source may take from them)."""
    side = region_side(mask)
    feather = _px(FEATHER, side)
    outside = cv2.distanceTransform((~hole).astype(np.uint8), cv2.DIST_L2, 5)
    ring = (outside > 0) & (outside <= 2.0 * feather) & mask
    blocked_by_holes = cv2.dilate(holes.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    free = mask & ~blocked_by_holes
    scale, small, small_free, small_hole, small_ring = _search_copy(image, free, hole, ring)
    offset = best_source(small, small_free, small_hole, small_ring) if small_hole.any() else None
    alpha = np.clip(1.0 - outside / feather, 0.0, 1.0)[..., None]  # 1 in the hole, 0 a feather beyond it
    if offset is not None:
        dy, dx = round(offset[0] / scale), round(offset[1] / scale)
        source = _shifted(image, dy, dx)
        taken = _shifted(free[..., None], dy, dx)[..., 0]
        if taken[(alpha[..., 0] > 0) & mask].all():
            source = level_matched(source, image, hole, ring)
            return (alpha * source + (1.0 - alpha) * image).astype(np.float32), "transplant"
    # outside the region the photo is not the material: the inpainting draws on the region's mean there instead
    surroundings = np.where(mask[..., None], image, image[mask & ~holes].mean(axis=0))
    eight_bit = np.round(np.clip(surroundings, 0, 1) * 255).astype(np.uint8)
    radius = max(3, round(feather))
    painted = cv2.inpaint(eight_bit, hole.astype(np.uint8), radius, cv2.INPAINT_TELEA).astype(np.float32) / 255.0
    return (alpha * painted + (1.0 - alpha) * image).astype(np.float32), "inpaint"


def glow_light(image: np.ndarray, mask: np.ndarray, holes: np.ndarray) -> tuple[np.ndarray, tuple[slice, slice]]:
    """(linear light that the highlights' glow adds to the sRGB `image` (HxWx3 [0, 1]) over the region `mask` (HxW
    bool) near the filled `holes` (HxW bool), within the box it returns: the rest is 0; that box of the image, as
    slices). The light is the lower envelope's excess over its median (module constants), fading linearly from the
    holes to nothing at GLOW_REACH of the region's side, and 0 outside the region. The envelope is the level under
    the texture: a glossy surface's reflection lifts it, the material's own light features do not, being narrower
    than the opening's disk. An empty box: no glow."""
    h, w = mask.shape
    nothing = (np.zeros((0, 0, 3), np.float32), (slice(0, 0), slice(0, 0)))
    scale = min(1.0, GLOW_EDGE / max(h, w))
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    shrunk = np.asarray(cv2.resize(np.asarray(image, np.float32), size, interpolation=cv2.INTER_AREA), np.float32)
    small = srgb_to_linear(np.clip(shrunk, 0.0, 1.0)).astype(np.float32)  # the envelope is smooth: shrunk first
    small_region = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    small_holes = cv2.resize(holes.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    if not small_region.any():
        return nothing
    side = region_side(small_region)
    radius = _px(GLOW_ELEMENT, side)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * round(radius) + 1, 2 * round(radius) + 1))
    away = cv2.distanceTransform((~small_holes).astype(np.uint8), cv2.DIST_L2, 5)
    fade = np.clip(1.0 - away / (GLOW_REACH * side), 0.0, 1.0) * small_region
    excess = np.zeros_like(small)
    for c in range(3):
        # outside the region the photo is not the material: its mean there, so the region's edge is no envelope
        channel = np.where(small_region, small[..., c], small[..., c][small_region].mean()).astype(np.float32)
        envelope = cv2.GaussianBlur(cv2.morphologyEx(channel, cv2.MORPH_OPEN, disk), (0, 0), radius)
        excess[..., c] = np.maximum(envelope - np.median(envelope[small_region]), 0.0) * fade
    ys, xs = np.nonzero(excess.max(axis=-1) > 0)
    if len(ys) == 0:
        return nothing
    # every full-size pixel whose bilinear sample reaches a lit pixel of the copy (cv2: x_small = (x + 0.5) s - 0.5)
    sy, sx = size[1] / h, size[0] / w
    y0, y1 = max(0, math.floor((ys.min() - 0.5) / sy - 0.5) - 1), min(h, math.ceil((ys.max() + 1.5) / sy - 0.5) + 2)
    x0, x1 = max(0, math.floor((xs.min() - 0.5) / sx - 0.5) - 1), min(w, math.ceil((xs.max() + 1.5) / sx - 0.5) + 2)
    box = (slice(y0, y1), slice(x0, x1))
    full = np.asarray(cv2.resize(excess, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)
    return np.where(mask[box][..., None], full[box], 0.0).astype(np.float32), box


def without_glow(image: np.ndarray, mask: np.ndarray, holes: np.ndarray) -> tuple[np.ndarray, float]:
    """(the sRGB HxWx3 `image` with the highlights' glow taken out over the region `mask`, the mean linear light taken
    out of the region): `glow_light` subtracted in linear light. Pixels outside the region, or farther from every
    hole than GLOW_REACH of the region's side (and a pixel of the copy the glow is computed on), are returned
    unchanged."""
    glow, box = glow_light(image, mask, holes)
    changed = glow.max(axis=-1) > 0 if glow.size else np.zeros((0, 0), bool)
    if not changed.any():
        return image, 0.0
    linear = srgb_to_linear(np.clip(image[box], 0.0, 1.0)).astype(np.float32)  # the sRGB curve only in the box
    out = np.asarray(linear_to_srgb(np.clip(linear - glow, 0.0, 1.0)), np.float32)
    result = np.asarray(image, np.float32).copy()
    result[box] = np.where(changed[..., None], out, result[box])
    return result, float(glow.sum(dtype=np.float64)) / (3.0 * max(int(mask.sum()), 1))


def repair_highlights(image: np.ndarray, mask: np.ndarray | None = None, *, enabled: bool = True) -> HighlightRepair:
    """The photo (HxWx3 float [0, 1], sRGB) with the specular highlights inside `mask` (HxW bool; None: all)
    filled and their glow taken out (module docstring). Pixels farther than GLOW_REACH of the region's side from
    every hole are returned unchanged. `enabled` False (the
    `fill_highlights` option): the photo as it is, nothing looked for."""
    image = np.asarray(image, np.float32)
    region = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if not enabled:
        return HighlightRepair(image, np.zeros_like(region), 0.0, enabled=False)
    if not region.any():
        return HighlightRepair(image, np.zeros_like(region), 0.0)
    holes, clipped_share = highlight_holes(image, region)
    if not holes:
        note = None
        if clipped_share > MAX_CLIPPED_SHARE:
            note = (
                f"{100 * clipped_share:.0f}% of the region is clipped to white: the photo is overexposed there and"
                " its structure is lost (take it darker)"
            )
        return HighlightRepair(image, np.zeros_like(region), 0.0, note=note)
    every = np.logical_or.reduce(holes)
    out, methods = image, []
    for hole in holes:
        out, method = fill_hole(out, region, hole, every)
        methods.append(method)
    filled, (out, glow) = out, without_glow(out, region, every)
    share = float((every & region).sum()) / float(region.sum())
    how = "from elsewhere in the region" if "inpaint" not in methods else "smoothly where nothing else was free"
    plural = "s" if len(holes) > 1 else ""
    note = f"filled {len(holes)} specular highlight{plural} ({100 * share:.1f}% of the region) {how}"
    if glow > 0.0:
        note += f", and took out the light of {'their' if plural else 'its'} glow"
    return HighlightRepair(out, every, share, methods, note, glow=glow, filled=filled)
