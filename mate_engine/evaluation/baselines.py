"""Two photo-to-maps methods that need no model, the floor every learned model must clear (DESIGN section 5).

- `identity_maps`: the rectified crop as albedo, a flat normal, constant roughness and flat height.
- `classical_maps`: a hand-made method: de-lighting by dividing out large-scale luminance, height from luminance
  detail (a band-pass of the de-lit luminance), normals from that height, roughness from local contrast.
  `mate extract --engine classical` calls it.

Both take the coarse rectified image (HxWx3 float [0, 1], sRGB-encoded) and its mask (HxW bool, or None for all).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from mate_engine.maps import MaterialMaps, linear_to_srgb, normal_from_height, srgb_to_linear

# Luminance weights of linear Rec. 709 primaries.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
IDENTITY_ROUGHNESS = 0.5
ILLUMINATION_SIGMA = 0.125  # of the image's shorter side: what counts as "large-scale" lighting
DETAIL_SIGMA = 0.03  # of the shorter side: the band-pass's upper cut, the scale of bumps that read as relief
NORMAL_STRENGTH = 2.0  # height range in width/100 pixels units (maps.normal_from_height)
CONTRAST_SIGMA = 0.02  # of the shorter side: the window of local contrast


def _checked(image: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"rectified image must be HxWx3, got {image.shape}")
    m = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != image.shape[:2]:
        raise ValueError(f"mask must be {image.shape[:2]}, got {m.shape}")
    if not m.any():
        m = np.ones_like(m)
    return np.clip(image.astype(np.float32), 0.0, 1.0), m


def _fill_outside(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """HxWxC: pixels outside the mask take the mean inside it (so they add no false texture)."""
    out = image.copy()
    out[~mask] = image[mask].mean(axis=0)
    return out


def _masked_blur(x: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Normalised convolution: a Gaussian blur of HxW `x` that only averages pixels inside the mask."""
    w = mask.astype(np.float64)
    num = gaussian_filter(x * w, sigma, mode="reflect")
    den = gaussian_filter(w, sigma, mode="reflect")
    return np.asarray(num / np.maximum(den, 1e-6), np.float64)


def identity_maps(image: np.ndarray, mask: np.ndarray | None = None) -> MaterialMaps:
    """The rectified crop (HxWx3 [0, 1]) as albedo, a flat normal, roughness 0.5 and flat height."""
    image, mask = _checked(image, mask)
    h, w = mask.shape
    flat = MaterialMaps.flat(h, w)
    flat.albedo = _fill_outside(image, mask)
    flat.roughness[:] = IDENTITY_ROUGHNESS
    return flat


def classical_maps(image: np.ndarray, mask: np.ndarray | None = None) -> MaterialMaps:
    """A hand-made photo-to-maps method on the rectified image (HxWx3 float [0, 1], sRGB) and its mask (HxW)."""
    image, mask = _checked(image, mask)
    image = _fill_outside(image, mask)
    side = float(min(mask.shape))
    linear = srgb_to_linear(image).astype(np.float64)  # HxWx3
    luminance = np.maximum(linear @ LUMA.astype(np.float64), 1e-4)  # HxW

    # De-lighting: the large-scale luminance is taken as shading; dividing it out keeps the mean brightness.
    shading = _masked_blur(luminance, mask, ILLUMINATION_SIGMA * side)
    shading = shading / max(float(shading[mask].mean()), 1e-4)
    albedo_linear = np.clip(linear / shading[..., None], 0.0, 1.0)
    albedo = linear_to_srgb(albedo_linear.astype(np.float32))

    # Height: darker de-lit detail reads as deeper (cavities are shadowed); band-pass of log luminance.
    log_lum = np.log(np.maximum(albedo_linear @ LUMA.astype(np.float64), 1e-4))
    detail = gaussian_filter(log_lum, 1.0) - _masked_blur(log_lum, mask, DETAIL_SIGMA * side)
    lo, hi = np.percentile(detail[mask], [1, 99])
    height = np.clip((detail - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)
    normal = normal_from_height(height, strength=NORMAL_STRENGTH, wrap=False)

    # Roughness: strong local contrast means a rough, broken surface; smooth regions read as glossier.
    sigma = max(CONTRAST_SIGMA * side, 1.0)
    mean = gaussian_filter(log_lum, sigma)
    local_std = np.sqrt(np.maximum(gaussian_filter(log_lum**2, sigma) - mean**2, 0.0))
    contrast = local_std / max(float(np.percentile(local_std[mask], 95)), 1e-6)
    roughness = np.clip(0.35 + 0.55 * contrast, 0.05, 1.0).astype(np.float32)

    return MaterialMaps(albedo=albedo, normal=normal, roughness=roughness, height=height)


BASELINES = {"identity": identity_maps, "classical": classical_maps}
