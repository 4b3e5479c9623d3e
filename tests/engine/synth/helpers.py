"""Small scenes and reference integrals shared by the synth tests (independent of the renderer's own code paths)."""

from __future__ import annotations

import math

import numpy as np
import torch

from mate_engine.synth.camera import Camera
from mate_engine.synth.materials import MaterialTextures
from mate_engine.synth.noise import height_to_normal, texel_grid


def head_on_camera(size: int = 8, fov: float = 10.0, azimuth_deg: float | None = None, height: float = 4.0) -> Camera:
    """Looking straight down at the origin; with `azimuth_deg`, tilted by 1e-4 rad so the azimuth is defined."""
    eye = np.array([0.0, 0.0, height])
    if azimuth_deg is not None:
        a = math.radians(azimuth_deg)
        eps = height * 1e-4
        eye = np.array([-eps * math.cos(a), -eps * math.sin(a), height])
    return Camera(eye=eye, target=np.zeros(3), fov_deg=fov, size=size)


def smooth_material(n: int = 64, depth: float = 0.08) -> MaterialTextures:
    """A tileable, low-frequency material with an asymmetric bump pattern and colour ramp (no metal)."""
    x, y = texel_grid(n)
    height = (0.5 + 0.25 * torch.sin(2 * math.pi * x) + 0.2 * torch.cos(2 * math.pi * (x + 2 * y)))[None]
    height = (height - height.min()) / (height.max() - height.min())
    albedo = torch.stack(
        [0.3 + 0.4 * torch.sin(math.pi * x) ** 2, 0.2 + 0.5 * torch.sin(math.pi * y) ** 2, 0.5 + 0.0 * x]
    )
    return MaterialTextures(
        albedo=albedo,
        normal=height_to_normal(height, depth),
        roughness=(0.4 + 0.3 * torch.sin(math.pi * (x + y)) ** 2)[None],
        height=height,
        metalness=None,
        name="smooth",
        family="test",
    )


def ggx_specular_albedo(mu: float, roughness: float, f0: float, rows: int = 400) -> float:
    """int f_s(l, v) (n.l) dl over the hemisphere by midpoint quadrature (GGX, height-correlated Smith, Schlick)."""
    alpha = roughness * roughness
    a2 = alpha * alpha
    theta = (np.arange(rows) + 0.5) / rows * (math.pi / 2)
    phi = (np.arange(2 * rows) + 0.5) / (2 * rows) * 2 * math.pi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    l = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
    v = np.array([math.sqrt(1 - mu * mu), 0.0, mu]).reshape(3, 1, 1)
    h = l + v
    h = h / np.linalg.norm(h, axis=0, keepdims=True)
    n_dot_h, v_dot_h, n_dot_l = h[2], (v * h).sum(0), l[2]
    d = a2 / (math.pi * (n_dot_h**2 * (a2 - 1) + 1) ** 2)
    vis = 0.5 / (n_dot_l * np.sqrt(mu**2 * (1 - a2) + a2) + mu * np.sqrt(n_dot_l**2 * (1 - a2) + a2))
    fresnel = f0 + (1 - f0) * (1 - v_dot_h) ** 5
    integrand = d * vis * fresnel * n_dot_l * np.sin(t)
    return float(integrand.sum() * (math.pi / 2 / rows) * (2 * math.pi / (2 * rows)))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
