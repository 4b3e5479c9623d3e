"""Large-scale shading: the slow variation of a photo's brightness that the light, not the material, puts there.

Used twice (docs/TRAINING.md, "Albedo de-lighting"): the classical baseline de-lights the photo with it, and the
diffusion pipeline divides what shading the predictor left in its albedo out of the albedo (the checkpoint's
`inference.albedo_shading_sigma`). Arrays are numpy: images HxWx3 float in [0, 1], masks HxW bool.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import fourier_gaussian, gaussian_filter

from mate_engine.maps import linear_to_srgb, srgb_to_linear

# Luminance weights of linear Rec. 709 primaries.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
MIN_LUMINANCE = 1e-4  # linear; keeps the division finite on black pixels


FFT_BLUR_SIGMA = 8.0  # pixels: above this a direct convolution costs more than the FFT of the padded image


def blur(x: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """Gaussian blur of HxW `x` (float64): mirrored at the edges, or periodic (wrap). Wide blurs go through the FFT,
    which costs the same at any sigma (illumination sigmas reach hundreds of pixels at 2048 px): periodic as it is,
    mirrored by padding with the mirror image 4 sigma wide (where scipy's direct filter truncates its kernel)."""
    if not wrap and sigma <= FFT_BLUR_SIGMA:
        return np.asarray(gaussian_filter(x, sigma, mode="reflect"), np.float64)
    pad = 0 if wrap else int(np.ceil(4 * sigma))
    padded = np.pad(x.astype(np.float64), pad, mode="symmetric") if pad else x.astype(np.float64)
    spectrum = fourier_gaussian(np.fft.rfft2(padded), sigma, n=padded.shape[1])
    out = np.fft.irfft2(spectrum, s=padded.shape)
    return out[pad : pad + x.shape[0], pad : pad + x.shape[1]] if pad else out


def masked_blur(x: np.ndarray, mask: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """Normalised convolution: a Gaussian blur of HxW `x` that only averages pixels inside the HxW mask."""
    w = mask.astype(np.float64)
    num = blur(x * w, sigma, wrap)
    den = blur(w, sigma, wrap)
    return np.asarray(num / np.maximum(den, 1e-6), np.float64)


def shading_field(linear: np.ndarray, mask: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """HxW: the luminance of linear HxWx3 `linear` blurred over `mask` at `sigma` pixels, divided by its mean inside
    the mask (so dividing it out keeps the region's mean brightness)."""
    luminance = np.maximum(linear.astype(np.float64) @ LUMA.astype(np.float64), MIN_LUMINANCE)
    shading = masked_blur(luminance, mask, sigma, wrap)
    return shading / max(float(shading[mask].mean()), MIN_LUMINANCE)


def divide_out_shading(albedo: np.ndarray, mask: np.ndarray | None, sigma: float, wrap: bool = False) -> np.ndarray:
    """sRGB HxWx3 `albedo` with its large-scale luminance (`sigma` pixels) divided out, in linear light, sRGB
    HxWx3 float32 in [0, 1] back. `mask` None: all of it; `wrap`: a tileable map stays tileable."""
    m = np.ones(albedo.shape[:2], bool) if mask is None or not np.any(mask) else np.asarray(mask, bool)
    linear = srgb_to_linear(np.clip(albedo, 0.0, 1.0)).astype(np.float64)
    delit = np.clip(linear / shading_field(linear, m, sigma, wrap)[..., None], 0.0, 1.0)
    return np.asarray(linear_to_srgb(delit.astype(np.float32)), np.float32)
