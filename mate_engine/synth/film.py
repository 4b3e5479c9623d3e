"""From scene radiance to a photo: exposure, white balance, lens, sensor noise, tone curve, sRGB, JPEG.

Every step is drawn per image from a `FilmSettings`, recorded in the sample's metadata, and applied in the order a
camera applies it: radiance is exposed (auto-exposure on the material, then an EV offset), tinted by a white-balance
error, vignetted and slightly defocused, gets shot and read noise, is tone-mapped (ACES fit, Hable filmic or
Reinhard), encoded to sRGB, quantised to 8 bits and optionally JPEG-compressed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from mate_engine.synth.random import SampleRng

TONE_CURVES = ("aces", "filmic", "reinhard")


@dataclass
class FilmSettings:
    key: float = 0.18  # target log-mean luminance of the material after exposure
    ev_offset: float = 0.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the camera's error, on top of its auto WB
    auto_white_balance: float = 0.0  # 0: none; 1: the light's colour fully neutralised (grey world on the light)
    vignette: float = 0.0  # darkening at the corners, fraction
    blur_sigma: float = 0.0  # pixels
    read_noise: float = 0.0  # std, linear units after exposure
    shot_noise: float = 0.0  # variance per unit signal
    tone_curve: str = "aces"
    jpeg_quality: int | None = None  # None: no JPEG round trip

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def sample_film(rng: SampleRng) -> FilmSettings:
    return FilmSettings(
        key=rng.uniform(0.14, 0.24),
        ev_offset=rng.uniform(-0.7, 0.7),
        white_balance=tuple(float(x) for x in np.clip(1 + rng.np.normal(0, 0.04, 3), 0.85, 1.15)),  # type: ignore[arg-type]
        auto_white_balance=rng.uniform(0.5, 1.0),
        vignette=rng.uniform(0.0, 0.35) if rng.chance(0.7) else 0.0,
        blur_sigma=rng.uniform(0.2, 0.9) if rng.chance(0.5) else 0.0,
        read_noise=rng.log_uniform(0.0005, 0.006),
        shot_noise=rng.log_uniform(0.0002, 0.004),
        tone_curve=rng.choice(TONE_CURVES),
        jpeg_quality=rng.integer(55, 95) if rng.chance(0.7) else None,
    )


def luminance(rgb: torch.Tensor) -> torch.Tensor:
    """Rec. 709 luminance, Bx3xHxW -> Bx1xHxW."""
    w = torch.tensor([0.2126, 0.7152, 0.0722], device=rgb.device).view(1, 3, 1, 1)
    return (rgb * w).sum(1, keepdim=True)


def auto_exposure(radiance: torch.Tensor, mask: torch.Tensor, key: float, ev_offset: float) -> float:
    """Scale that brings the log-mean luminance of the masked radiance (3xHxW, mask HxW) to `key` x 2^ev."""
    lum = luminance(radiance[None])[0, 0]
    region = lum[mask] if bool(mask.any()) else lum.flatten()
    log_mean = float(torch.exp(torch.log(region.clamp_min(1e-6)).mean()))
    return key / max(log_mean, 1e-6) * 2.0**ev_offset


def tone_map(x: torch.Tensor, curve: str) -> torch.Tensor:
    """Scene-linear (exposed) -> display-linear [0, 1]."""
    x = x.clamp_min(0)
    if curve == "aces":  # Narkowicz 2015 fit of the ACES reference rendering transform
        return (x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0, 1)
    if curve == "filmic":  # Hable 2010 (Uncharted 2), white point 11.2

        def hable(v: torch.Tensor) -> torch.Tensor:
            a, b, c, d, e, f = 0.15, 0.50, 0.10, 0.20, 0.02, 0.30
            return ((v * (a * v + c * b) + d * e) / (v * (a * v + b) + d * f)) - e / f

        white = hable(torch.tensor(11.2))
        return (hable(2.0 * x) / white).clamp(0, 1)
    if curve == "reinhard":  # extended, white point 4
        return (x * (1 + x / 16) / (1 + x)).clamp(0, 1)
    raise ValueError(f"unknown tone curve {curve!r}")


def linear_to_srgb(c: torch.Tensor) -> torch.Tensor:
    c = c.clamp(0, 1)
    return torch.where(c <= 0.0031308, c * 12.92, 1.055 * c.clamp_min(1e-12).pow(1 / 2.4) - 0.055)


def srgb_to_linear(c: torch.Tensor) -> torch.Tensor:
    c = c.clamp(0, 1)
    return torch.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055).pow(2.4))


def _gaussian_blur(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """3xHxW separable Gaussian blur (reflect padding)."""
    radius = max(1, math.ceil(3 * sigma))
    x = torch.arange(-radius, radius + 1, dtype=img.dtype, device=img.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    out = F.pad(img[None], (radius, radius, 0, 0), mode="reflect")
    out = F.conv2d(out, k.view(1, 1, 1, -1).expand(3, 1, 1, -1), groups=3)
    out = F.pad(out, (0, 0, radius, radius), mode="reflect")
    out = F.conv2d(out, k.view(1, 1, -1, 1).expand(3, 1, -1, 1), groups=3)
    return out[0]


def _centre_distance2(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """HxW squared distance from the image centre, each axis in half its own length (1 at the edges' middles, 2 in
    the corners), so the vignette reaches the corners of any aspect alike."""
    ys = (torch.arange(height, device=like.device, dtype=like.dtype) - (height - 1) / 2) / (height / 2)
    xs = (torch.arange(width, device=like.device, dtype=like.dtype) - (width - 1) / 2) / (width / 2)
    return ys.view(-1, 1) ** 2 + xs.view(1, -1) ** 2


def develop(
    radiance: torch.Tensor,
    mask: torch.Tensor,
    film: FilmSettings,
    gen: torch.Generator,
    illuminant: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> tuple[np.ndarray, float]:
    """One photo: radiance 3xHxW (linear), mask HxW bool (where auto-exposure meters), the light's colour (for the
    auto white balance) -> (HxWx3 uint8 sRGB, the exposure scale used)."""
    light = torch.tensor(illuminant, dtype=torch.float32).clamp_min(1e-6)
    awb = (light / light.mean()) ** (-film.auto_white_balance)
    gains = (awb * torch.tensor(film.white_balance)).to(radiance.device).view(3, 1, 1)
    exposure = auto_exposure(radiance * gains, mask, film.key, film.ev_offset)
    x = radiance * gains * exposure
    if film.vignette > 0:
        height, width = x.shape[-2:]
        x = x * (1 - film.vignette * (_centre_distance2(height, width, x) / 2).clamp(0, 1))
    if film.blur_sigma > 0.05:
        x = _gaussian_blur(x, film.blur_sigma)
    std = torch.sqrt(film.read_noise**2 + film.shot_noise * x.clamp_min(0))
    x = x + std * torch.randn(x.shape, generator=gen).to(x.device)
    display = linear_to_srgb(tone_map(x, film.tone_curve))
    image = np.round(display.permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
    if film.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(film.jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            image = np.ascontiguousarray(decoded[..., ::-1])
    return image, exposure


def redevelop(image: np.ndarray, mask: np.ndarray, film: FilmSettings, seed: int) -> np.ndarray:
    """An 8-bit sRGB render (HxWx3 uint8) taken through `film` as if it were the scene: its pixels read back to
    linear radiance, then `develop` (auto-exposure metered over `mask`, HxW bool; noise drawn from `seed`) ->
    HxWx3 uint8. How the geometry benchmarks put a clean render through a camera."""
    radiance = srgb_to_linear(torch.from_numpy(image).permute(2, 0, 1).float() / 255.0)
    photo, _ = develop(radiance, torch.from_numpy(mask), film, torch.Generator().manual_seed(seed))
    return photo
