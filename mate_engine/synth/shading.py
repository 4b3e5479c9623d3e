"""GGX Cook-Torrance shading: the BRDF terms, the split-sum environment BRDF, and one shading function.

The specular lobe is f_s = D F G / (4 (n.l)(n.v)) with the GGX distribution D (alpha = roughness^2), Schlick's
Fresnel F and the height-correlated Smith G (Heitz 2014). Under an environment, the split-sum approximation (Karis
2013) gives L_s = prefiltered(R, roughness) * (F0 A + B), with A, B the environment BRDF integrated numerically here
once (no fitted approximation). The diffuse lobe is Lambert, weighted by (1 - metalness)(1 - E_s) where E_s is the
dielectric specular albedo, so a white furnace neither gains nor loses much energy.
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch
import torch.nn.functional as F

from mate_engine.synth.noise import length

DIELECTRIC_F0 = 0.04


def ggx_d(n_dot_h: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    a2 = alpha * alpha
    return a2 / (math.pi * (n_dot_h * n_dot_h * (a2 - 1) + 1).pow(2)).clamp_min(1e-12)


def smith_visibility(n_dot_v: torch.Tensor, n_dot_l: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """G / (4 (n.l)(n.v)), height-correlated Smith for GGX."""
    a2 = alpha * alpha
    gv = n_dot_l * torch.sqrt(n_dot_v * n_dot_v * (1 - a2) + a2)
    gl = n_dot_v * torch.sqrt(n_dot_l * n_dot_l * (1 - a2) + a2)
    return 0.5 / (gv + gl).clamp_min(1e-12)


def fresnel_schlick(f0: torch.Tensor, v_dot_h: torch.Tensor) -> torch.Tensor:
    return f0 + (1 - f0) * (1 - v_dot_h).clamp(0, 1).pow(5)


@lru_cache(maxsize=4)
def env_brdf_table(size: int = 32, samples: int = 1024) -> torch.Tensor:
    """2 x size x size table of (A, B) over (n.v across columns, roughness down rows), both at texel centres,
    by GGX importance sampling with a Hammersley set (deterministic)."""
    i = torch.arange(samples, dtype=torch.float64)
    bits = i.long()
    rev: torch.Tensor = torch.zeros_like(i)
    for bit in range(16):  # radical inverse base 2
        rev += ((bits >> bit) & 1).double() * 2.0 ** (-(bit + 1))
    xi1, xi2 = (i + 0.5) / samples, rev
    mu = (torch.arange(size, dtype=torch.float64) + 0.5) / size
    rough = (torch.arange(size, dtype=torch.float64) + 0.5) / size
    r, m = torch.meshgrid(rough, mu, indexing="ij")  # size x size
    alpha = (r * r)[..., None]
    n_dot_v = m[..., None]
    v = torch.stack([torch.sqrt(1 - n_dot_v**2), torch.zeros_like(n_dot_v), n_dot_v])  # 3 x size x size x 1
    # GGX half vectors around n = +z.
    cos_h = torch.sqrt((1 - xi1) / (1 + (alpha * alpha - 1) * xi1))
    sin_h = torch.sqrt(1 - cos_h**2)
    phi = 2 * math.pi * xi2
    h = torch.stack([sin_h * torch.cos(phi), sin_h * torch.sin(phi), cos_h.expand_as(sin_h)])
    v_dot_h = (v * h).sum(0)
    l_z = 2 * v_dot_h * h[2] - v[2]
    valid = (l_z > 0).double()
    n_dot_l = l_z.clamp_min(1e-12)
    vis = smith_visibility(n_dot_v.expand_as(n_dot_l), n_dot_l, alpha.expand_as(n_dot_l))
    g_vis = 4 * vis * n_dot_l * v_dot_h / h[2].clamp_min(1e-12) * valid
    fc = (1 - v_dot_h).clamp(0, 1).pow(5)
    a = ((1 - fc) * g_vis).mean(-1)
    b = (fc * g_vis).mean(-1)
    return torch.stack([a, b]).float()


def env_brdf(n_dot_v: torch.Tensor, roughness: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(A, B) at each pixel (Bx1xHxW in, Bx1xHxW out) by bilinear lookup in `env_brdf_table`."""
    table = env_brdf_table().to(n_dot_v.device)[None].expand(n_dot_v.shape[0], -1, -1, -1)
    size = table.shape[-1]
    gx = (2 * (n_dot_v[:, 0] * size - 0.5) + 1) / size - 1
    gy = (2 * (roughness[:, 0] * size - 0.5) + 1) / size - 1
    ab = F.grid_sample(table, torch.stack([gx, gy], -1), mode="bilinear", padding_mode="border", align_corners=False)
    return ab[:, 0:1], ab[:, 1:2]


def shade(
    albedo: torch.Tensor,
    metalness: torch.Tensor,
    roughness: torch.Tensor,
    normal: torch.Tensor,
    view: torch.Tensor,
    specular_env: torch.Tensor,
    irradiance: torch.Tensor,
    sun_dir: torch.Tensor | None = None,
    sun_irradiance: torch.Tensor | None = None,
    sun_visibility: torch.Tensor | None = None,
    occlusion: torch.Tensor | None = None,
) -> torch.Tensor:
    """Outgoing linear radiance (Bx3xHxW).

    albedo Bx3xHxW linear; metalness, roughness Bx1xHxW; normal and view Bx3xHxW unit (view points to the eye);
    specular_env Bx3xHxW prefiltered radiance along the reflection at this roughness; irradiance Bx3xHxW = E(n)/pi;
    sun_dir Bx3 unit towards the sun, sun_irradiance Bx3, sun_visibility Bx1xHxW in [0, 1]; occlusion Bx1xHxW.
    """
    n_dot_v = (normal * view).sum(1, keepdim=True).clamp(1e-4, 1.0)
    rough = roughness.clamp(0.02, 1.0)
    alpha = rough * rough
    f0 = DIELECTRIC_F0 * (1 - metalness) + albedo * metalness
    a, b = env_brdf(n_dot_v, rough)
    spec_albedo_dielectric = DIELECTRIC_F0 * a + b
    kd = (1 - metalness) * (1 - spec_albedo_dielectric)
    ao = torch.ones_like(rough) if occlusion is None else occlusion
    radiance = (kd * albedo * irradiance + specular_env * (f0 * a + b)) * ao
    if sun_dir is not None and sun_irradiance is not None:
        l = sun_dir.view(-1, 3, 1, 1)
        n_dot_l = (normal * l).sum(1, keepdim=True).clamp_min(0.0)
        half = view + l
        half = half / length(half, 1).clamp_min(1e-8)
        n_dot_h = (normal * half).sum(1, keepdim=True).clamp(0.0, 1.0)
        v_dot_h = (view * half).sum(1, keepdim=True).clamp(0.0, 1.0)
        spec = ggx_d(n_dot_h, alpha) * smith_visibility(n_dot_v, n_dot_l, alpha) * fresnel_schlick(f0, v_dot_h)
        direct = (kd * albedo / math.pi + spec) * n_dot_l * sun_irradiance.view(-1, 3, 1, 1)
        if sun_visibility is not None:
            direct = direct * sun_visibility
        radiance = radiance + direct
    return radiance
