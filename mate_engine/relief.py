"""Relief read from a photo's own shading, without a model: the classical baseline's height and normals, and the
direction the pipeline can give its normals (`pipeline.photo_relief_normals`).

De-lit first (the large-scale luminance divided out, as light), darker fine detail of the log luminance is read as
deeper (cavities are shadowed): a band-pass between a pixel and DETAIL_SIGMA of the shorter side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mate_engine.maps import srgb_to_linear
from mate_engine.shading import LUMA, blur, masked_blur, shading_field

ILLUMINATION_SIGMA = 0.125  # of the image's shorter side: what counts as "large-scale" lighting
DETAIL_SIGMA = 0.03  # of the shorter side: the band-pass's upper cut, the scale of bumps that read as relief


def delit_linear(image: np.ndarray, mask: np.ndarray, tileable: bool) -> np.ndarray:
    """HxWx3 linear albedo (float64 in [0, 1]) of the sRGB HxWx3 `image` in [0, 1]: its luminance blurred over the
    HxW bool `mask` at ILLUMINATION_SIGMA of the shorter side taken as shading and divided out (the region's mean
    brightness kept); wrapping around when `tileable`."""
    linear = srgb_to_linear(image).astype(np.float64)
    shading = shading_field(linear, mask, ILLUMINATION_SIGMA * float(min(mask.shape)), tileable)
    return np.clip(linear / shading[..., None], 0.0, 1.0)


def log_luminance(albedo_linear: np.ndarray) -> np.ndarray:
    """HxW natural log of the HxWx3 linear albedo's luminance (floored at 1e-4)."""
    return np.log(np.maximum(albedo_linear @ LUMA.astype(np.float64), 1e-4))


def luminance_band(log_lum: np.ndarray, mask: np.ndarray, tileable: bool) -> np.ndarray:
    """HxW band-pass of the HxW log luminance over the HxW bool `mask`: between a pixel and DETAIL_SIGMA of the
    shorter side, the scale of bumps that read as relief."""
    side = float(min(mask.shape))
    return blur(log_lum, 1.0, tileable) - masked_blur(log_lum, mask, DETAIL_SIGMA * side, tileable)


def luminance_height(log_lum: np.ndarray, mask: np.ndarray, tileable: bool) -> np.ndarray:
    """HxW height in [0, 1] (float32) from the HxW log luminance of a de-lit albedo (`log_luminance`): its band-pass
    (`luminance_band`), the 1st to 99th percentile inside the mask stretched to [0, 1]."""
    detail = luminance_band(log_lum, mask, tileable)
    lo, hi = np.percentile(detail[mask], [1, 99])
    return np.clip((detail - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class PhotoRelief:
    """The reading of one photo (`read_relief`): what the classical engine's maps and the pipeline's normals use."""

    albedo_linear: np.ndarray  # HxWx3 float64 in [0, 1]: the de-lit photo (`delit_linear`)
    log_luminance: np.ndarray  # HxW: its log luminance (`log_luminance`)
    height: np.ndarray  # HxW float32 in [0, 1]: darker fine detail read as deeper (`luminance_height`)


def read_relief(image: np.ndarray, mask: np.ndarray, tileable: bool) -> PhotoRelief:
    """The sRGB HxWx3 `image` in [0, 1] (filled outside the HxW bool `mask` by the caller) de-lit, and its
    luminance's band-pass read as height, over the mask; every filter wrapping around when `tileable`."""
    albedo_linear = delit_linear(image, mask, tileable)
    log_lum = log_luminance(albedo_linear)
    return PhotoRelief(albedo_linear, log_lum, luminance_height(log_lum, mask, tileable))
