"""Large-scale shading: the slow variation of a photo's brightness that the light, not the material, puts there.

Used twice (docs/TRAINING.md, "Albedo de-lighting"): the classical baseline de-lights the photo with it, and the
diffusion pipeline divides what shading the predictor left in its albedo out of the albedo (the checkpoint's
`inference.albedo_shading_sigma`). Arrays are numpy: images HxWx3 float in [0, 1], masks HxW bool.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import fourier_gaussian, gaussian_filter
from scipy.signal import fftconvolve

from mate_engine.maps import linear_to_srgb, srgb_to_linear

# Luminance weights of linear Rec. 709 primaries.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
MIN_LUMINANCE = 1e-4  # linear; keeps the division finite on black pixels


FFT_BLUR_SIGMA = 8.0  # pixels: above this a direct convolution costs more than one through the FFT
TRUNCATE = 4.0  # the kernel's radius in sigmas, as scipy's gaussian_filter truncates it


def blur(x: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """Gaussian blur of HxW `x` (float64): mirrored at the edges (scipy's "reflect", its kernel truncated at
    TRUNCATE sigmas), or periodic (wrap, the exact Gaussian through the FFT). Wide mirrored blurs convolve the same
    truncated kernel through the FFT, which costs about the same at any sigma (illumination sigmas reach hundreds
    of pixels at 2048 px)."""
    if wrap:
        spectrum = fourier_gaussian(np.fft.rfft2(x), sigma, n=x.shape[1])
        return np.fft.irfft2(spectrum, s=x.shape)
    if sigma <= FFT_BLUR_SIGMA:
        return np.asarray(gaussian_filter(x, sigma, mode="reflect"), np.float64)
    radius = int(TRUNCATE * sigma + 0.5)
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    out = np.pad(np.asarray(x, np.float64), radius, mode="symmetric")  # numpy's "symmetric" is scipy's "reflect"
    out = fftconvolve(out, kernel[None, :], mode="valid", axes=1)
    return np.asarray(fftconvolve(out, kernel[:, None], mode="valid", axes=0), np.float64)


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
    # Beyond the kernel's reach of the mask the blur has nothing to average and gives 0; floored, dividing by it
    # stays finite there (the band outside a region is filled afterwards, but must not be inf or NaN meanwhile).
    shading = np.maximum(masked_blur(luminance, mask, sigma, wrap), MIN_LUMINANCE)
    return shading / max(float(shading[mask].mean()), MIN_LUMINANCE)


def divide_out_shading(albedo: np.ndarray, mask: np.ndarray | None, sigma: float, wrap: bool = False) -> np.ndarray:
    """sRGB HxWx3 `albedo` with its large-scale luminance (`sigma` pixels) divided out, in linear light, sRGB
    HxWx3 float32 in [0, 1] back. `mask` None: all of it; `wrap`: a tileable map stays tileable."""
    m = np.ones(albedo.shape[:2], bool) if mask is None or not np.any(mask) else np.asarray(mask, bool)
    linear = srgb_to_linear(np.clip(albedo, 0.0, 1.0)).astype(np.float64)
    delit = np.clip(linear / shading_field(linear, m, sigma, wrap)[..., None], 0.0, 1.0)
    return np.asarray(linear_to_srgb(delit.astype(np.float32)), np.float32)


# A channel's local spread is floored at this share of its mean over the region: a plain patch keeps its own faint
# spread instead of having its noise stretched to the region's contrast.
STRUCTURE_SPREAD_FLOOR = 0.25


def local_moments(
    linear: np.ndarray, mask: np.ndarray, sigma: float, wrap: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(HxWx3 mean, HxWx3 standard deviation) of each channel of HxWx3 `linear`, over the HxW bool `mask` within a
    Gaussian of `sigma` pixels (wrapping around when `wrap`)."""
    w = mask.astype(np.float64)
    x = linear.astype(np.float64) * w[..., None]
    weight = np.maximum(blur(w, sigma, wrap), 1e-6)[..., None]  # masked_blur's normaliser, shared by the six blurs
    mean = np.stack([blur(x[..., c], sigma, wrap) for c in range(3)], axis=-1) / weight
    square = np.stack([blur(x[..., c] * linear[..., c], sigma, wrap) for c in range(3)], axis=-1) / weight
    return mean, np.sqrt(np.maximum(square - mean**2, 0.0))


def typical_moments(moments: tuple[np.ndarray, np.ndarray], mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(HxWx3 mean, HxWx3 spread) of `local_moments`, each channel's replaced everywhere by its mean over the HxW
    bool `mask`: the region's typical local level and contrast, the same at every pixel."""
    mean, spread = moments
    return (
        np.broadcast_to(mean[mask].mean(axis=0), mean.shape),
        np.broadcast_to(spread[mask].mean(axis=0), spread.shape),
    )


def standardised(
    linear: np.ndarray, mask: np.ndarray, sigma: float, wrap: bool = False
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """(HxWx3 float64 local structure of HxWx3 `linear`: each channel's departure from its local mean over its local
    spread, both at `sigma` pixels over `mask`, the spread floored at STRUCTURE_SPREAD_FLOOR of its typical value;
    `linear`'s own `typical_moments` over the mask). `at_level` puts it back at a level."""
    mean, spread = local_moments(linear, mask, sigma, wrap)
    own = typical_moments((mean, spread), mask)
    spread = np.maximum(spread, STRUCTURE_SPREAD_FLOOR * own[1] + 1e-6)
    return (linear.astype(np.float64) - mean) / spread, own


def at_level(structure: np.ndarray, level: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """HxWx3 linear image in [0, 1]: the `standardised` structure set at `level`, HxWx3 (mean, spread)."""
    return np.clip(structure * level[1] + level[0], 0.0, 1.0)


def restandardised(
    linear: np.ndarray,
    mask: np.ndarray,
    sigma: float,
    wrap: bool = False,
    level: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """HxWx3 linear image (float64 in [0, 1]) whose every channel is `linear`'s local structure (`standardised`: its
    departure from the local mean, over the local spread, both at `sigma` pixels over `mask`) set at `level`: HxWx3
    (mean, spread), e.g. another image's `typical_moments`; None: `linear`'s own typical moments over the mask. Light
    that scales the photo slowly (shading) or adds to it slowly (a broad highlight) changes the local mean and
    spread, not the structure, so it drops out."""
    structure, own = standardised(linear, mask, sigma, wrap)
    return at_level(structure, own if level is None else level)


def matched_moments(x: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """HxWxC `x` moved by one affine map per channel so that its mean and standard deviation over the HxW bool
    `mask` are those of HxWxC `reference` there: the reference's level and contrast, every channel's shape `x`'s
    own. A channel flat over the mask takes the reference's mean."""
    x64 = x.astype(np.float64)
    out = np.empty_like(x64)
    for c in range(x.shape[2]):
        xc, rc = x64[..., c], reference[..., c].astype(np.float64)
        mean, spread = xc[mask].mean(), xc[mask].std()
        gain = rc[mask].std() / spread if spread > 1e-9 else 0.0
        out[..., c] = (xc - mean) * gain + rc[mask].mean()
    return out
