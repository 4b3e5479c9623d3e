"""Environment light: equirectangular HDR images (files or procedural skies), prefiltered for GGX shading.

Conventions (world Z up): a direction d = (x, y, z) has polar angle theta = acos(z) and azimuth phi = atan2(y, x);
the equirectangular image has row v = theta / pi (row 0 = zenith) and column u = 0.5 - phi / (2 pi) (mod 1), so the
panorama is not mirrored when seen from inside. Rotating an environment by gamma about Z looks up phi - gamma.

Prefiltering (split sum, Karis 2013): each roughness level holds the environment convolved with the GGX lobe around
the reflection direction (N = V = R), weights D(h) max(R.L, 0) dOmega, normalised; the irradiance map holds the
cosine convolution E(n) = int L(l) max(n.l, 0) dl. Both kernels depend only on the angle between the two directions,
so along the azimuth they are circular correlations, done here exactly with an FFT per row pair.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is first imported (cv2 reads it lazily too)

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from mate_engine.errors import InputError
from mate_engine.synth import noise
from mate_engine.synth.random import SampleRng

HDRI_SUFFIXES = (".hdr", ".exr")
# (roughness, rows) of the prefiltered levels; columns = 2 x rows. Rough lobes are smooth, so they need few texels.
SPECULAR_LEVELS: tuple[tuple[float, int], ...] = (
    (0.0, 256),
    (0.1, 128),
    (0.2, 128),
    (0.3, 64),
    (0.45, 64),
    (0.6, 32),
    (0.8, 32),
    (1.0, 32),
)
IRRADIANCE_ROWS = 32


@dataclass
class Sun:
    """A distant light: unit direction towards the sun (world), and the irradiance it gives a surface facing it."""

    direction: tuple[float, float, float]
    irradiance: tuple[float, float, float]  # linear RGB, same units as the environment's radiance x pi


@dataclass
class Environment:
    """An equirectangular HDR environment (3xHxW linear radiance, W = 2H) and an optional sun."""

    radiance: torch.Tensor  # 3xHxW float32, linear
    name: str
    sun: Sun | None = None


@dataclass
class PrefilteredEnvironment:
    """An environment ready for shading: GGX-prefiltered levels and the irradiance map (CPU tensors)."""

    name: str
    specular: list[torch.Tensor]  # per SPECULAR_LEVELS entry: 3 x rows x 2 rows (rows: the level's, or the source's)
    irradiance: torch.Tensor  # 3 x 32 x 64 (or smaller): E(n) / pi, the radiance a white Lambertian surface reflects
    background: torch.Tensor  # 3xHxW: the environment as seen behind the surface
    sun: Sun | None = None
    mean_radiance: float = field(default=1.0)
    zenith_irradiance: tuple[float, float, float] = (1.0, 1.0, 1.0)  # E(+Z) / pi: the light on the plane, RGB


# ---------------------------------------------------------------------------------------------------------------
# Files


def quiet_imread(path: str | os.PathLike[str], flags: int) -> np.ndarray | None:
    """cv2.imread without OpenCV's own log line on a bad file (our InputError says it in one line)."""
    logging = cv2.utils.logging
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        return cv2.imread(str(path), flags)
    finally:
        logging.setLogLevel(level)


def find_hdris(folder: str | os.PathLike[str]) -> list[Path]:
    """The .hdr / .exr files in `folder` (sorted); an InputError when there is none."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"HDRI folder {str(root)!r} does not exist", field="hdri")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in HDRI_SUFFIXES and p.is_file())
    if not files:
        raise InputError(f"HDRI folder {str(root)!r} holds no .hdr or .exr files", field="hdri")
    return files


def load_hdri(path: str | os.PathLike[str]) -> Environment:
    """Read an equirectangular .hdr (Radiance RGBE) or .exr file as linear radiance; InputError when unusable."""
    p = Path(path)
    image = quiet_imread(p, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR) if p.is_file() else None
    if image is None or image.ndim != 3 or image.shape[0] < 4:
        raise InputError(f"HDRI {str(p)!r} is not a readable .hdr or .exr image", field="hdri")
    h, w = image.shape[:2]
    if abs(w - 2 * h) > max(2, w // 50):
        raise InputError(f"HDRI {str(p)!r} is {w}x{h}; an equirectangular map is twice as wide as high", field="hdri")
    rgb = np.ascontiguousarray(image[..., ::-1].astype(np.float32))
    if not np.isfinite(rgb).all():
        raise InputError(f"HDRI {str(p)!r} holds non-finite values", field="hdri")
    rgb = np.maximum(rgb, 0.0)
    if float(rgb.mean()) <= 0.0:
        raise InputError(f"HDRI {str(p)!r} is black", field="hdri")
    return Environment(torch.from_numpy(rgb).permute(2, 0, 1).contiguous(), p.stem)


def validate_hdri_folder(folder: str | os.PathLike[str]) -> list[Path]:
    """Every HDRI in `folder`, each read once so that a broken file fails before any rendering."""
    files = find_hdris(folder)
    for f in files:
        load_hdri(f)
    return files


# ---------------------------------------------------------------------------------------------------------------
# Directions


def equirect_directions(rows: int, device: str | torch.device = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Texel-centre directions of a rows x 2 rows map (3 x rows x cols) and their solid angles (rows x cols)."""
    cols = 2 * rows
    theta = (torch.arange(rows, device=device, dtype=torch.float64) + 0.5) / rows * math.pi
    u = (torch.arange(cols, device=device, dtype=torch.float64) + 0.5) / cols
    phi = (0.5 - u) * 2 * math.pi
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    dirs = torch.stack([torch.sin(t) * torch.cos(p), torch.sin(t) * torch.sin(p), torch.cos(t)])
    solid = torch.sin(t) * (math.pi / rows) * (2 * math.pi / cols)
    return dirs.float(), solid.float()


def direction_to_equirect(d: torch.Tensor, rotation: torch.Tensor | float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(u, v) in [0, 1) x [0, 1] of unit directions d (Bx3xHxW) in an environment turned by `rotation` (B) radians."""
    phi = torch.atan2(d[:, 1], d[:, 0])
    phi = phi - (rotation.view(-1, 1, 1) if isinstance(rotation, torch.Tensor) else rotation)
    u = noise.fract(0.5 - phi / (2 * math.pi))
    v = torch.arccos(d[:, 2].clamp(-1.0, 1.0)) / math.pi
    return u, v


def sample_equirect(maps: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup in equirectangular maps (Bx3xhxw) at (u, v) (BxHxW each), wrapping in u: Bx3xHxW."""
    h, w = maps.shape[-2:]
    padded = torch.cat([maps[..., -1:], maps, maps[..., :1]], dim=-1)  # one wrapped column each side
    gx = (2 * (u * w - 0.5 + 1) + 1) / (w + 2) - 1
    gy = (2 * (v * h - 0.5) + 1) / h - 1
    grid = torch.stack([gx, gy], dim=-1)
    return F.grid_sample(padded, grid, mode="bilinear", padding_mode="border", align_corners=False)


# ---------------------------------------------------------------------------------------------------------------
# Prefiltering


def resample_equirect(radiance: torch.Tensor, rows: int) -> torch.Tensor:
    """3xHxW -> 3 x rows x 2 rows (area filter when shrinking, bilinear when growing)."""
    if radiance.shape[-2] == rows:
        return radiance
    mode = "area" if rows < radiance.shape[-2] else "bilinear"
    kwargs = {} if mode == "area" else {"align_corners": False}
    return F.interpolate(radiance[None], size=(rows, 2 * rows), mode=mode, **kwargs)[0]


def _correlate_rows(radiance: torch.Tensor, kernel: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """out[c, o, j] = sum_i sum_k K[o, i, k] radiance[c, i, (j + k) mod W] / sum_(i, k) K[o, i, k], with `kernel`
    the (spectrum, normaliser) pair of K from `_kernel`."""
    k_spec, norm = kernel
    spectrum = torch.fft.rfft(radiance.float(), dim=-1)  # C x rows x F
    out_spec = torch.einsum("oif,cif->cof", k_spec, spectrum)
    out = torch.fft.irfft(out_spec, n=radiance.shape[-1], dim=-1)
    return (out / norm).float().clamp_min(0.0)


@lru_cache(maxsize=32)
def _kernel(rows: int, roughness: float | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The azimuthal spectrum (conjugated, rows x rows x F) and the per-row normaliser (1 x rows x 1) of the GGX
    lobe of `roughness` (None: the cosine lobe of irradiance) between texel rows of a rows x 2 rows map.

    K[o, i, k] weighs input texel (row i, column k) for the output texel (row o, column 0); it depends only on the
    angle between the two directions, so it is shared by every environment and cached."""
    cols = 2 * rows
    theta = (torch.arange(rows, dtype=torch.float64) + 0.5) / rows * math.pi
    dphi = torch.arange(cols, dtype=torch.float64) / cols * 2 * math.pi
    st, ct = torch.sin(theta), torch.cos(theta)
    cosang = ct.view(-1, 1, 1) * ct.view(1, -1, 1) + st.view(-1, 1, 1) * st.view(1, -1, 1) * torch.cos(dphi)
    solid = (st * (math.pi / rows) * (2 * math.pi / cols)).view(1, -1, 1)
    if roughness is None:
        kernel = cosang.clamp_min(0) * solid
    else:
        alpha2 = roughness**4  # alpha = roughness^2
        n_dot_h2 = ((1 + cosang) / 2).clamp_min(0)  # (R.h)^2 with h the half vector of R and L
        d = alpha2 / (math.pi * (n_dot_h2 * (alpha2 - 1) + 1) ** 2)
        kernel = d * cosang.clamp_min(0) * solid
    norm = kernel.sum(dim=(1, 2)).clamp_min(1e-30).view(1, -1, 1)
    return torch.fft.rfft(kernel, dim=-1).conj().to(torch.complex64), norm.float()


def ggx_prefilter(radiance: torch.Tensor, roughness: float) -> torch.Tensor:
    """The environment (3 x rows x 2 rows) convolved with the GGX lobe of `roughness` around R (N = V = R)."""
    if roughness <= 0.0:
        return radiance.clone()
    return _correlate_rows(radiance, _kernel(radiance.shape[-2], float(roughness)))


def irradiance_map(radiance: torch.Tensor) -> torch.Tensor:
    """E(n) / pi for every direction n of the map (3 x rows x 2 rows): the cosine-weighted mean radiance."""
    return _correlate_rows(radiance, _kernel(radiance.shape[-2], None))


def prefilter(env: Environment) -> PrefilteredEnvironment:
    """All levels of SPECULAR_LEVELS, the irradiance map and a background copy of `env` (CPU, float32)."""
    radiance = env.radiance.float().cpu()
    source_rows = radiance.shape[-2]
    with torch.no_grad():
        # A small source is filtered at its own size: upsampling first would cost time and add nothing.
        specular = [
            ggx_prefilter(resample_equirect(radiance, min(rows, source_rows)), r) for r, rows in SPECULAR_LEVELS
        ]
        irradiance = irradiance_map(resample_equirect(radiance, min(IRRADIANCE_ROWS, source_rows)))
    background = resample_equirect(radiance, min(512, radiance.shape[-2]))
    _, solid = equirect_directions(IRRADIANCE_ROWS)
    mean = float((resample_equirect(radiance, IRRADIANCE_ROWS).mean(0) * solid).sum() / solid.sum())
    zenith = tuple(float(c) for c in irradiance[:, 0].mean(dim=1))
    return PrefilteredEnvironment(env.name, specular, irradiance, background, env.sun, mean, zenith)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------------------
# Procedural skies


def uniform_environment(radiance: tuple[float, float, float] = (1.0, 1.0, 1.0), rows: int = 16) -> Environment:
    """A constant environment (a white furnace when radiance is 1): the analytic test case."""
    field_ = torch.tensor(radiance, dtype=torch.float32).view(3, 1, 1).expand(3, rows, 2 * rows).clone()
    return Environment(field_, "uniform")


def procedural_sky(rng: SampleRng, rows: int = 128) -> Environment:
    """A random sky: clear, hazy sunset, overcast or studio, with ground below the horizon and a sun where one fits."""
    kind = rng.choice(["clear", "clear", "sunset", "overcast", "studio"])
    dirs, _ = equirect_directions(rows)
    z = dirs[2]
    up = z.clamp_min(0)
    cols = 2 * rows
    u = (torch.arange(cols, dtype=torch.float32) + 0.5) / cols
    clouds_field = noise.normalize01(noise.fbm(rng.torch, max(rows, cols), 4, 6))[0]
    clouds = F.interpolate(clouds_field[None, None], size=(rows, cols), mode="bilinear", align_corners=False)[0, 0]
    sun: Sun | None = None
    sun_elev = math.radians(rng.uniform(8, 75) if kind != "sunset" else rng.uniform(2, 12))
    sun_az = rng.uniform(-math.pi, math.pi)
    sun_dir = torch.tensor(
        [math.cos(sun_elev) * math.cos(sun_az), math.cos(sun_elev) * math.sin(sun_az), math.sin(sun_elev)]
    )
    cos_sun = torch.einsum("c,chw->hw", sun_dir, dirs)

    if kind == "studio":
        base = rng.uniform(0.02, 0.15)
        sky = torch.full((3, rows, cols), base) * (0.6 + 0.4 * up)
        for _ in range(rng.integer(1, 4)):  # soft boxes: bright rectangles in angle space
            el, az = rng.uniform(15, 70), rng.uniform(-180, 180)
            w, h = rng.uniform(10, 40), rng.uniform(10, 30)
            elev = 90 - torch.rad2deg(torch.arccos(z.clamp(-1, 1)))
            azim = torch.rad2deg(torch.atan2(dirs[1], dirs[0]))
            daz = (azim - az + 180) % 360 - 180
            box = noise.smoothstep(1.0, 0.8, (daz.abs() / (w / 2)).clamp(0, 2)) * noise.smoothstep(
                1.0, 0.8, ((elev - el).abs() / (h / 2)).clamp(0, 2)
            )
            strength = rng.uniform(3, 20)
            tint = torch.tensor([1.0, rng.uniform(0.92, 1.0), rng.uniform(0.8, 1.0)]).view(3, 1, 1)
            sky = sky + strength * tint * box
        return Environment(sky, f"studio-{rng.integer(0, 99999):05d}")

    if kind == "overcast":
        grey = rng.uniform(0.6, 1.4)
        sky = grey * (0.55 + 0.45 * up) * (0.85 + 0.3 * clouds)
        sky = sky.expand(3, rows, cols) * torch.tensor([1.0, 1.0, rng.uniform(1.0, 1.1)]).view(3, 1, 1)
    else:
        horizon = torch.tensor([0.75, 0.82, 0.95]) if kind == "clear" else torch.tensor([1.0, 0.55, 0.3])
        zenith = torch.tensor([0.18, 0.35, 0.85]) * rng.uniform(0.6, 1.2)
        if kind == "sunset":
            zenith = torch.tensor([0.25, 0.3, 0.55]) * rng.uniform(0.4, 0.9)
        t = up.pow(rng.uniform(0.35, 0.6))
        sky = horizon.view(3, 1, 1) * (1 - t) + zenith.view(3, 1, 1) * t
        glow = torch.exp((cos_sun - 1) * rng.uniform(8, 30))
        sky = sky + glow * (torch.tensor([1.0, 0.85, 0.6]) * rng.uniform(0.5, 2.0)).view(3, 1, 1)
        cover = rng.uniform(0.0, 0.8)
        cloud = noise.smoothstep(1 - cover, 1 - cover + 0.25, clouds)
        sky = sky * (1 - cloud) + cloud * (0.8 + 0.4 * glow) * sky.mean(0, keepdim=True) * 1.4
        sky = sky * rng.uniform(0.6, 1.6)
        warm = torch.tensor([1.0, 0.93, 0.82]) if kind == "clear" else torch.tensor([1.0, 0.6, 0.35])
        strength = rng.uniform(4, 12) * math.pi * float(sky.mean()) * (1 - 0.7 * cover)
        sun = Sun(tuple(sun_dir.tolist()), tuple((warm * strength).tolist()))  # type: ignore[arg-type]
    # Ground below the horizon: a dim, textured, sky-lit surface.
    ground_color = torch.tensor(rng.choice([(0.25, 0.22, 0.18), (0.18, 0.22, 0.12), (0.3, 0.3, 0.3)]))
    ground_tex = (
        0.8
        + 0.4
        * F.interpolate(noise.normalize01(noise.fbm(rng.torch, cols, 8, 5))[None], size=(rows, cols), mode="bilinear")[
            0
        ]
    )
    ground = ground_color.view(3, 1, 1) * ground_tex * float(sky[:, : rows // 2].mean()) * 1.5
    below = noise.smoothstep(0.02, -0.02, z)
    radiance = sky * (1 - below) + ground * below
    del u
    return Environment(radiance.float().contiguous(), f"sky-{kind}-{rng.integer(0, 99999):05d}", sun)
