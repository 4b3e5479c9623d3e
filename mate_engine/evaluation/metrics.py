"""Per-map measures between a predicted and a ground-truth material (docs/DESIGN.md section 5, Evaluation).

Every function takes two maps of one size in the conventions of `mate_engine.maps` and returns a float. The maps are
first put on a common [0, 1] scale by `map_channels` (normals as `n * 0.5 + 0.5`, height stretched to its full
range, as the result zip stores it), so the numbers of different maps are comparable in kind.

- `ssim`: the structural similarity of Wang et al. 2004 (Gaussian window, sigma 1.5, K1 0.01, K2 0.03), the
  paper's measure. Pixel-aligned, so it rewards predictions that are smooth where the truth is.
- `stats_distance`: translation-invariant: per channel |mean difference| + |std difference| + the 1-D Wasserstein
  distance between the two value distributions, averaged over the three and over channels.
- `spectrum_distance`: translation-invariant: the mean absolute difference of the radially averaged log10 power
  spectra (Hann-windowed, frequency in units of the Nyquist frequency, so it does not depend on the map's size).
- `normal_angular_error`: mean angle in degrees between predicted and true unit normals, pixel by pixel.
- `structure_ncc`: the zero-lag normalised cross-correlation of the two maps after a Gaussian blur (sigma
  NCC_SIGMA pixels at the truth's size), per channel, averaged; for normals the X and Y channels only (Z carries
  little structure). 1: the same structure in the same place; a constant map, or a texture of the right colours and
  grain in the wrong place, scores about 0. Unlike SSIM it does not reward a flat map for matching a flat truth,
  and unlike the statistics and spectrum distances it cannot be won without the right things in the right place.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from mate_engine.maps import MaterialMaps, normalize_normals

SSIM_SIGMA = 1.5
SSIM_K1, SSIM_K2 = 0.01, 0.03
HISTOGRAM_QUANTILES = 64
SPECTRUM_BINS = 32
# Below the power of 8-bit quantisation noise (~2e-7 after the window), so any stored texture sits above it while a
# perfectly constant map is not scored as infinitely far.
SPECTRUM_FLOOR = 1e-8
NCC_SIGMA = 2.0  # pixels: the blur forgives sub-pixel and one-pixel misregistration, not misplaced structure
NORMAL_NCC_CHANNELS = (0, 1)  # X and Y of the normal
NCC_FLAT = 1e-5  # a channel whose spread is below this (about 1/400 of an 8-bit level) counts as flat
# Every measure `compare_maps` gives, in report order, with its name; the first two are better higher, the rest lower.
MEASURE_NAMES = {"ncc": "NCC", "ssim": "SSIM", "stats": "stats distance", "spectrum": "spectrum distance",
                 "angular_deg": "angular error (deg)"}  # fmt: skip
HIGHER_IS_BETTER = ("ncc", "ssim")


def map_channels(maps: MaterialMaps, name: str) -> np.ndarray:
    """One map of `maps` as HxWxC float32 on [0, 1]: albedo (C=3, sRGB), normal (C=3, n*0.5+0.5), roughness (C=1),
    height (C=1, stretched to its own [min, max] because height has no physical scale)."""
    if name == "albedo":
        return np.clip(maps.albedo, 0.0, 1.0)
    if name == "normal":
        return np.clip(maps.normal * 0.5 + 0.5, 0.0, 1.0)
    if name == "roughness":
        return np.clip(maps.roughness, 0.0, 1.0)[..., None]
    if name == "height":
        h = maps.height.astype(np.float32)
        lo, hi = float(h.min()), float(h.max())
        return (np.zeros_like(h) if hi - lo < 1e-8 else (h - lo) / (hi - lo))[..., None]
    raise ValueError(f"unknown map {name!r}")


def _check_pair(pred: np.ndarray, true: np.ndarray) -> None:
    if pred.shape != true.shape or pred.ndim != 3:
        raise ValueError(f"maps must both be HxWxC of one shape, got {pred.shape} and {true.shape}")


def ssim(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean SSIM over pixels and channels of two HxWxC maps on [0, 1] (data range 1)."""
    _check_pair(pred, true)
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    values = []
    for c in range(pred.shape[2]):
        x, y = pred[..., c].astype(np.float64), true[..., c].astype(np.float64)
        mx, my = gaussian_filter(x, SSIM_SIGMA), gaussian_filter(y, SSIM_SIGMA)
        vx = gaussian_filter(x * x, SSIM_SIGMA) - mx * mx
        vy = gaussian_filter(y * y, SSIM_SIGMA) - my * my
        cxy = gaussian_filter(x * y, SSIM_SIGMA) - mx * my
        s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        values.append(float(s.mean()))
    return float(np.mean(values))


def stats_distance(pred: np.ndarray, true: np.ndarray) -> float:
    """Distance between the value distributions of two HxWxC maps (sizes may differ): per channel the mean of
    |Δmean|, |Δstd| and the 1-D Wasserstein distance (mean |Δ| of matched quantiles); averaged over channels."""
    if pred.ndim != 3 or true.ndim != 3 or pred.shape[2] != true.shape[2]:
        raise ValueError(f"maps must both be HxWxC with one C, got {pred.shape} and {true.shape}")
    q = (np.arange(HISTOGRAM_QUANTILES) + 0.5) / HISTOGRAM_QUANTILES
    values = []
    for c in range(pred.shape[2]):
        x, y = pred[..., c].ravel().astype(np.float64), true[..., c].ravel().astype(np.float64)
        wasserstein = float(np.abs(np.quantile(x, q) - np.quantile(y, q)).mean())
        values.append((abs(x.mean() - y.mean()) + abs(x.std() - y.std()) + wasserstein) / 3.0)
    return float(np.mean(values))


def radial_log_spectrum(channel: np.ndarray, bins: int = SPECTRUM_BINS) -> np.ndarray:
    """Radially averaged log10 power spectrum of an HxW map: `bins` values over radii (0, 1] of the Nyquist
    frequency. The mean is removed and a Hann window applied, so the map's borders do not leak into the spectrum."""
    h, w = channel.shape
    x = channel.astype(np.float64) - channel.mean()
    x = x * np.outer(np.hanning(h), np.hanning(w))
    power = np.abs(np.fft.fft2(x)) ** 2 / (h * w)
    fy = np.fft.fftfreq(h)[:, None] * 2.0  # in units of Nyquist
    fx = np.fft.fftfreq(w)[None, :] * 2.0
    radius = np.sqrt(fx**2 + fy**2).ravel()
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.digitize(radius, edges[1:-1])  # bin index 0..bins-1; the DC term falls in bin 0 with its neighbours
    keep = (radius > 0) & (radius <= 1.0)
    sums = np.bincount(which[keep], weights=power.ravel()[keep], minlength=bins)
    counts = np.bincount(which[keep], minlength=bins)
    mean_power = sums / np.maximum(counts, 1)
    return np.log10(mean_power + SPECTRUM_FLOOR)


def spectrum_distance(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean |Δ log10 power| between radially averaged spectra of two HxWxC maps (sizes may differ), averaged over
    frequency bins and channels. A constant map scores the distance of the truth's spectrum from SPECTRUM_FLOOR."""
    if pred.ndim != 3 or true.ndim != 3 or pred.shape[2] != true.shape[2]:
        raise ValueError(f"maps must both be HxWxC with one C, got {pred.shape} and {true.shape}")
    values = [
        float(np.abs(radial_log_spectrum(pred[..., c]) - radial_log_spectrum(true[..., c])).mean())
        for c in range(pred.shape[2])
    ]
    return float(np.mean(values))


def normal_angular_error(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean angle in degrees between two HxWx3 normal maps (unit vectors in [-1, 1]; renormalised here)."""
    _check_pair(pred, true)
    a, b = normalize_normals(pred), normalize_normals(true)
    cos = np.clip((a * b).sum(axis=-1), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)).mean())


def structure_ncc(pred: np.ndarray, true: np.ndarray, channels: tuple[int, ...] | None = None) -> float:
    """Blurred zero-lag NCC of two HxWxC maps, averaged over `channels` (None: all). A channel flat in either map
    scores 0 (nothing in it can correlate)."""
    _check_pair(pred, true)
    values = []
    for c in channels if channels is not None else range(pred.shape[2]):
        x = gaussian_filter(pred[..., c].astype(np.float64), NCC_SIGMA)
        y = gaussian_filter(true[..., c].astype(np.float64), NCC_SIGMA)
        x, y = x - x.mean(), y - y.mean()
        if x.std() < NCC_FLAT or y.std() < NCC_FLAT:  # a flat map (up to resampling round-off) has no structure
            values.append(0.0)
            continue
        values.append(float((x * y).sum()) / float(np.sqrt((x * x).sum() * (y * y).sum())))
    return float(np.mean(values))


def resize_maps(maps: MaterialMaps, size: tuple[int, int]) -> MaterialMaps:
    """Resample every map to (height, width) = `size` (area filter when shrinking, bilinear when growing);
    normals are renormalised."""
    import cv2

    h, w = size
    if maps.albedo.shape[:2] == (h, w):
        return maps
    shrink = h * w < maps.albedo.shape[0] * maps.albedo.shape[1]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR

    def r(a: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.resize(a, (w, h), interpolation=interp), np.float32)

    return MaterialMaps(
        albedo=r(maps.albedo),
        normal=normalize_normals(r(maps.normal)),
        roughness=r(maps.roughness),
        height=r(maps.height),
        metalness=None if maps.metalness is None else r(maps.metalness),
    )


def compare_maps(pred: MaterialMaps, true: MaterialMaps) -> dict[str, dict[str, float]]:
    """Every measure for every map: {map: {"ncc", "ssim", "stats", "spectrum"(, "angular_deg" for normal)}}.
    `pred` is resampled to the size of `true` first."""
    pred = resize_maps(pred, true.albedo.shape[:2])
    out: dict[str, dict[str, float]] = {}
    for name in ("albedo", "normal", "roughness", "height"):
        p, t = map_channels(pred, name), map_channels(true, name)
        channels = NORMAL_NCC_CHANNELS if name == "normal" else None
        row = {
            "ncc": structure_ncc(p, t, channels),
            "ssim": ssim(p, t),
            "stats": stats_distance(p, t),
            "spectrum": spectrum_distance(p, t),
        }
        if name == "normal":
            row["angular_deg"] = normal_angular_error(pred.normal, true.normal)
        out[name] = row
    return out
