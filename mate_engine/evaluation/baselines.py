"""Two photo-to-maps methods that need no model, the floor every learned model must clear (docs/DESIGN.md section 5).

- `identity_maps`: the rectified crop as albedo, a flat normal, constant roughness and flat height.
- `classical_maps`: a hand-made method: the albedo the photo's local structure (each channel's local level and
  contrast taken off and set to the region's typical ones, so slow light, multiplied or added, drops out), height
  from luminance detail (a band-pass of the luminance with large-scale luminance divided out), normals from that
  height, roughness from local contrast.
  With `size` it works on a square crop of the region at that edge; with `tileable` each map's jump across the wrap
  is then smoothed away near the edges (`maps.seamless_maps`, periodic plus smooth, the rest untouched), so every
  map tiles, as the diffusion engine's do.
- `run_classical`: the classical engine of `mate extract --engine classical` and of the service's
  `"engine": "classical"`: rectify, classical_maps at the options' size and tileability, the result as the pipeline
  gives it.

Both take the coarse rectified image (HxWx3 float [0, 1], sRGB-encoded) and its mask (HxW bool, or None for all).
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np

from mate_engine.extraction import ExtractionResult, ExtractOptions, ProgressCallback, extraction_notes
from mate_engine.geometry.depth import DepthProvider
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import rectify_request
from mate_engine.geometry.region import centred_square, flat_fill_note
from mate_engine.highlights import repair_highlights
from mate_engine.maps import (
    MaterialInfo,
    MaterialMaps,
    fill_outside,
    linear_to_srgb,
    normal_from_height,
    region_mean_fill,
    seamless_maps,
    srgb_to_linear,
)
from mate_engine.options import check_options
from mate_engine.relief import read_relief
from mate_engine.shading import blur, restandardised

IDENTITY_ROUGHNESS = 0.5
NORMAL_STRENGTH = 2.0  # height range in width/100 pixels units (maps.normal_from_height)
CONTRAST_SIGMA = 0.02  # of the shorter side: the window of local contrast
# Of the shorter side: the window whose local level and contrast the albedo's structure is taken off
# (`shading.restandardised`; docs/TRAINING.md, "The photo's structure at the model's level").
STRUCTURE_SIGMA = 0.06
# 9: the glow around a filled highlight taken out too (`highlights.without_glow`); 8: tileable maps made as untiled
# ones and then made seamless (`maps.seamless_maps`, as the diffusion engine's), not from a seamless photo with its
# flat fill taken for material and every filter wrapping around; 7: the photo's
# specular highlights filled first (`highlights.repair_highlights`); 6: the albedo the photo's
# structure at the region's typical local level (`shading.restandardised`), not the photo with its large-scale
# luminance divided out; 5: the band outside the region flat, the region's mean; 4:
# seamless by periodic plus smooth near the edges (3: an offset-and-blend there; 2: over the whole length; 1: never
# seamless)
CLASSICAL_VERSION = "9"


def _checked(image: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"rectified image must be HxWx3, got {image.shape}")
    m = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != image.shape[:2]:
        raise ValueError(f"mask must be {image.shape[:2]}, got {m.shape}")
    if not m.any():
        m = np.ones_like(m)
    return np.clip(image.astype(np.float32), 0.0, 1.0), m


def square_crop(image: np.ndarray, mask: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The centred square of the region's bounding box (texture kept undistorted), resized to size x size:
    (size x size x 3 float, size x size bool)."""
    cy, cx, side = centred_square(mask)
    crop, crop_mask = image[cy : cy + side, cx : cx + side], mask[cy : cy + side, cx : cx + side]
    interpolation = cv2.INTER_AREA if side >= size else cv2.INTER_CUBIC
    out = np.clip(cv2.resize(crop, (size, size), interpolation=interpolation), 0.0, 1.0)
    out_mask = cv2.resize(crop_mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0
    return out.astype(np.float32), out_mask


def identity_maps(image: np.ndarray, mask: np.ndarray | None = None) -> MaterialMaps:
    """The rectified crop (HxWx3 [0, 1]) as albedo, a flat normal, roughness 0.5 and flat height."""
    image, mask = _checked(image, mask)
    h, w = mask.shape
    flat = MaterialMaps.flat(h, w)
    flat.albedo = fill_outside(image, mask)
    flat.roughness[:] = IDENTITY_ROUGHNESS
    return flat


def classical_maps(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    size: int | None = None,
    tileable: bool = False,
    fill_highlights: bool = True,
) -> MaterialMaps:
    """A hand-made photo-to-maps method on the rectified image (HxWx3 float [0, 1], sRGB) and its mask (HxW).

    size: square maps of that edge from the centred square of the region (None: the image's own size and shape).
    tileable: seamless maps: each map, made from the region as for an untiled one, has its jump across the wrap
    smoothed away near the ends along every axis the region spans (`maps.seamless_maps`, the diffusion engine's
    step), the rest untouched. Outside the region every map is the region's mean (a flat normal), as the diffusion
    engine's is (`maps.region_mean_fill`).
    fill_highlights: fill the photo's specular highlights first (`highlights.repair_highlights`, as the diffusion
    engine does; the extraction option of that name); False also when the caller already has."""
    image, mask = _checked(image, mask)
    if fill_highlights:
        image = repair_highlights(image, mask).image
    image = fill_outside(image, mask)
    if size is not None:
        image, mask = square_crop(image, mask, size)
    side = float(min(mask.shape))
    # Albedo: the photo's local structure at the region's typical level and contrast, so slow light drops out.
    # Height: darker detail of the photo with its large-scale luminance divided out reads as deeper (cavities are
    # shadowed); normals from that height.
    structure = restandardised(srgb_to_linear(image), mask, STRUCTURE_SIGMA * side)
    albedo = linear_to_srgb(structure.astype(np.float32))
    relief = read_relief(image, mask, False)
    height, log_lum = relief.height, relief.log_luminance
    normal = normal_from_height(height, strength=NORMAL_STRENGTH)

    # Roughness: strong local contrast means a rough, broken surface; smooth regions read as glossier.
    sigma = max(CONTRAST_SIGMA * side, 1.0)
    mean = blur(log_lum, sigma)
    local_std = np.sqrt(np.maximum(blur(log_lum**2, sigma) - mean**2, 0.0))
    contrast = local_std / max(float(np.percentile(local_std[mask], 95)), 1e-6)
    roughness = np.clip(0.35 + 0.55 * contrast, 0.05, 1.0).astype(np.float32)

    maps = MaterialMaps(albedo=albedo, normal=normal, roughness=roughness, height=height)
    if tileable:  # as the diffusion engine does: the region's maps, their jump across the wrap smoothed away
        maps = seamless_maps(maps, mask)
    return region_mean_fill(maps, mask)


def run_classical(
    request: RectifyRequest,
    options: ExtractOptions,
    *,
    depth_provider: DepthProvider | None = None,
    progress: ProgressCallback | None = None,
    image_sha256: str = "",
) -> ExtractionResult:
    """The classical engine, with the pipeline's interface: rectify the request, make size x size maps (seamless when
    tileable) and record them as the diffusion engine does. The options are judged by the contract (no model, so
    its own granularity); seed, steps, guidance and scheduler do not apply. `image_sha256`: the uploaded file's."""
    check_options(dataclasses.asdict(options))
    report = progress or (lambda stage, step, total: None)
    report("rectifying", 0, 1)
    start = time.perf_counter()
    rectified = rectify_request(request, depth_provider=depth_provider)
    repaired = repair_highlights(rectified.image, rectified.mask, enabled=options.fill_highlights)
    rectify_ms = (time.perf_counter() - start) * 1000.0
    report("rectifying", 1, 1)
    report("decoding", 0, 1)  # the stage in which the diffusion engine makes its maps
    start = time.perf_counter()
    maps = classical_maps(
        repaired.image, rectified.mask, size=options.size, tileable=options.tileable, fill_highlights=False
    )
    region_share = _square_share(rectified.mask)
    tile_note = flat_fill_note(region_share, options.tileable)
    notes = extraction_notes(rectified, repaired.note, tile_note)
    info = MaterialInfo(
        seed=None,
        steps=None,
        tileable=options.tileable,
        normal_convention=options.normal_convention,
        model={"name": "classical", "version": CLASSICAL_VERSION, "sha256": ""},
        timings_ms={"rectifying": rectify_ms, "classical": (time.perf_counter() - start) * 1000.0},
        image_sha256=image_sha256,
        extra={
            "engine": {
                "engine": "classical",
                "tileable_requested": options.tileable,  # kept from version 1, which ignored it
                "region_share": round(region_share, 4),
                "tile_note": tile_note,
                "notes": notes,
                "highlights": repaired.record(),
                "rectify": rectified.record(),
            }
        },
    )
    report("decoding", 1, 1)
    return ExtractionResult(maps=maps, rectified=rectified, info=info, notes=notes)


def _square_share(mask: np.ndarray) -> float:
    """The region's share of the square `classical_maps` works on at a size (`square_crop`'s; all of it when empty)."""
    if not mask.any():
        return 1.0
    cy, cx, side = centred_square(mask)
    return float(mask[cy : cy + side, cx : cx + side].mean())


BASELINES = {"identity": identity_maps, "classical": classical_maps}
