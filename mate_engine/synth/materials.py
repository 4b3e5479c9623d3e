"""Procedural PBR materials, tileable by construction, and the tensor form every material takes in the renderer.

Each family (bricks, tiles, planks, cobbles, weave, metal, plaster, ground, marble, leather, terrazzo) draws its
layout, scale, palette and wear from a `SampleRng` and builds one height field first; the normal map is derived from
that height (so the two agree), and albedo and roughness are tied to the same structure (mortar is rough and light,
grooves collect dirt, rust is rough and not metallic). All maps follow `mate_engine.maps` conventions, as tensors:

- albedo     3xNxN sRGB-encoded [0, 1]
- normal     3xNxN unit tangent-space vectors, OpenGL (+Y up the image)
- roughness  1xNxN linear [0, 1]
- height     1xNxN [0, 1], normalised over the whole material (0 = its lowest point)
- metalness  1xNxN [0, 1], or None for dielectrics
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from mate_engine.maps import MaterialMaps
from mate_engine.synth import noise
from mate_engine.synth.noise import fbm, fract, length, normalize01, smoothstep, texel_grid, value_noise, voronoi
from mate_engine.synth.random import SampleRng

Color = tuple[float, float, float]


@dataclass
class MaterialTextures:
    """One tileable material as tensors on one device (shapes in the module docstring)."""

    albedo: torch.Tensor  # 3xNxN sRGB
    normal: torch.Tensor  # 3xNxN unit, OpenGL
    roughness: torch.Tensor  # 1xNxN
    height: torch.Tensor  # 1xNxN [0, 1]
    metalness: torch.Tensor | None = None  # 1xNxN, None = dielectric
    name: str = "material"
    family: str = "unknown"

    @property
    def resolution(self) -> int:
        return int(self.albedo.shape[-1])

    def to(self, device: torch.device | str) -> MaterialTextures:
        metal = None if self.metalness is None else self.metalness.to(device)
        return replace(
            self,
            albedo=self.albedo.to(device),
            normal=self.normal.to(device),
            roughness=self.roughness.to(device),
            height=self.height.to(device),
            metalness=metal,
        )

    def resized(self, n: int) -> MaterialTextures:
        """The same material at NxN texels (area filter when shrinking, bilinear when growing; normals renormalised)."""
        if n == self.resolution:
            return self

        def scale(t: torch.Tensor) -> torch.Tensor:
            mode = "area" if n < t.shape[-1] else "bilinear"
            kwargs = {} if mode == "area" else {"align_corners": False}
            return F.interpolate(t[None], size=(n, n), mode=mode, **kwargs)[0]

        normal = scale(self.normal)
        metal = None if self.metalness is None else scale(self.metalness)
        return replace(
            self,
            albedo=scale(self.albedo),
            normal=normal / length(normal, 0).clamp_min(1e-6),
            roughness=scale(self.roughness),
            height=scale(self.height),
            metalness=metal,
        )

    def to_maps(self) -> MaterialMaps:
        """The NumPy MaterialMaps of `mate_engine.maps` (HxWxC float32)."""

        def hwc(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().permute(1, 2, 0).numpy().astype(np.float32)

        return MaterialMaps(
            albedo=hwc(self.albedo),
            normal=hwc(self.normal),
            roughness=hwc(self.roughness)[..., 0],
            height=hwc(self.height)[..., 0],
            metalness=None if self.metalness is None else hwc(self.metalness)[..., 0],
        )

    @classmethod
    def from_maps(cls, maps: MaterialMaps, name: str = "material", family: str = "real") -> MaterialTextures:
        def chw(a: np.ndarray) -> torch.Tensor:
            a = a[..., None] if a.ndim == 2 else a
            return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1))).float()

        return cls(
            albedo=chw(maps.albedo),
            normal=chw(maps.normal),
            roughness=chw(maps.roughness),
            height=chw(maps.height),
            metalness=None if maps.metalness is None else chw(maps.metalness),
            name=name,
            family=family,
        )


def rotate_material(mat: MaterialTextures, angle_deg: float) -> MaterialTextures:
    """The material turned counter-clockwise by `angle_deg` (image up = +Y), wrapping around the tile.

    Turning a normal map turns its vectors too: the XY components are rotated by the same angle, so a bump that
    faced right still faces away from its own centre. Angles that are multiples of 90 degrees permute texels exactly.
    """
    n = mat.resolution
    device = mat.albedo.device
    quarter = angle_deg / 90.0
    if abs(quarter - round(quarter)) < 1e-9:
        k = round(quarter) % 4

        def turn(t: torch.Tensor) -> torch.Tensor:
            return torch.rot90(t, k, dims=(-2, -1))  # counter-clockwise as displayed

    else:
        x, y = texel_grid(n, device)
        # Output texel at offset d from the centre (in y-up coordinates) shows input texel at R(-angle) d.
        a = math.radians(angle_deg)
        dx, dy = x - 0.5, 0.5 - y
        sx = math.cos(a) * dx + math.sin(a) * dy
        sy = -math.sin(a) * dx + math.cos(a) * dy

        def turn(t: torch.Tensor) -> torch.Tensor:
            return noise.sample_periodic(t, sx + 0.5, 0.5 - sy)

    a = math.radians(angle_deg)
    normal = turn(mat.normal)
    nx = math.cos(a) * normal[0] - math.sin(a) * normal[1]
    ny = math.sin(a) * normal[0] + math.cos(a) * normal[1]
    normal = torch.stack([nx, ny, normal[2]])
    normal = normal / length(normal, 0).clamp_min(1e-6)
    metal = None if mat.metalness is None else turn(mat.metalness)
    return replace(
        mat,
        albedo=turn(mat.albedo),
        normal=normal,
        roughness=turn(mat.roughness),
        height=turn(mat.height),
        metalness=metal,
    )


def constant_material(
    n: int,
    albedo: Color = (0.5, 0.5, 0.5),
    roughness: float = 0.5,
    metalness: float | None = None,
    device: str = "cpu",
) -> MaterialTextures:
    """A featureless material (flat normal) for tests and calibration."""
    normal = torch.zeros(3, n, n, device=device)
    normal[2] = 1.0
    return MaterialTextures(
        albedo=torch.tensor(albedo, device=device).view(3, 1, 1).expand(3, n, n).clone(),
        normal=normal,
        roughness=torch.full((1, n, n), roughness, device=device),
        height=torch.zeros(1, n, n, device=device),
        metalness=None if metalness is None else torch.full((1, n, n), metalness, device=device),
        name="constant",
        family="constant",
    )


# ---------------------------------------------------------------------------------------------------------------
# Building blocks shared by the families


def _color(rng: SampleRng, palette: list[Color], value: float = 0.12, tint: float = 0.03) -> torch.Tensor:
    """A palette colour (sRGB) with its brightness and tint jittered: 3 tensor."""
    base = np.asarray(rng.choice(palette), np.float64)
    base = base * rng.uniform(1 - value, 1 + value) + rng.np.uniform(-tint, tint, 3)
    return torch.tensor(np.clip(base, 0.02, 0.98), dtype=torch.float32)


def _per_element(rng: SampleRng, count: int, spread: float, device: str) -> torch.Tensor:
    """count x 3 multiplicative colour variations around 1: mostly brightness, a little hue."""
    bright = 1 + spread * (2 * noise.rand(rng.torch, count, 1, device=device) - 1)
    hue = 1 + 0.25 * spread * (2 * noise.rand(rng.torch, count, 3, device=device) - 1)
    return bright * hue


def _mix(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Lerp between colours or fields; `t` broadcasts (1xNxN or NxN)."""
    return a + (b - a) * t


def _field(color: torch.Tensor, n: int, device: str) -> torch.Tensor:
    return color.to(device).view(3, 1, 1).expand(3, n, n)


def _grime(rng: SampleRng, height: torch.Tensor, n: int, device: str, amount: float) -> torch.Tensor:
    """1xNxN darkening factor in (0, 1]: dirt settles in the low parts, patchily."""
    patches = normalize01(fbm(rng.torch, n, 2, 4, device=device))
    cavity = (1 - height).clamp(0, 1) ** 2
    return 1 - amount * cavity * (0.4 + 0.6 * patches)


def _finish(
    rng: SampleRng,
    name: str,
    albedo: torch.Tensor,
    height: torch.Tensor,
    roughness: torch.Tensor,
    depth: float,
    metalness: torch.Tensor | None = None,
) -> MaterialTextures:
    """Clamp to the conventions, normalise the height, and derive the normal from it (depth: tile widths)."""
    height = normalize01(height.reshape(1, *height.shape[-2:]))
    return MaterialTextures(
        albedo=albedo.clamp(0.01, 1.0),
        normal=noise.height_to_normal(height, depth),
        roughness=roughness.reshape(1, *height.shape[-2:]).clamp(0.02, 1.0),
        height=height,
        metalness=None if metalness is None else metalness.reshape(1, *height.shape[-2:]).clamp(0, 1),
        name=f"{name}-{rng.integer(0, 99999):05d}",
        family=name,
    )


# ---------------------------------------------------------------------------------------------------------------
# Families

BRICK_COLORS: list[Color] = [
    (0.56, 0.26, 0.18),
    (0.66, 0.36, 0.26),
    (0.45, 0.21, 0.16),
    (0.72, 0.58, 0.44),
    (0.38, 0.32, 0.30),
    (0.82, 0.79, 0.73),
    (0.60, 0.45, 0.35),
]
STONE_COLORS: list[Color] = [
    (0.52, 0.51, 0.49),
    (0.60, 0.55, 0.48),
    (0.42, 0.40, 0.39),
    (0.66, 0.62, 0.55),
    (0.50, 0.44, 0.38),
    (0.35, 0.34, 0.36),
]
MORTAR_COLORS: list[Color] = [(0.70, 0.68, 0.63), (0.58, 0.57, 0.55), (0.78, 0.75, 0.68), (0.45, 0.44, 0.42)]


def bricks(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    rows = rng.choice([4, 6, 8, 10, 12])
    cols = max(1, round(rows / rng.uniform(1.6, 3.5)))
    x, y = texel_grid(n, device)
    row = torch.floor(y * rows).long() % rows
    shift = torch.tensor([0.5 * (r % 2) for r in range(rows)], device=device)
    if rng.chance(0.3):  # random bond: each course offset at random
        shift = noise.rand(rng.torch, rows, device=device)
    cx = x * cols - shift[row]
    col = torch.floor(cx).long() % cols
    lx, ly = fract(cx), fract(y * rows)
    # Distance to the brick's border in tile units, roughened so the edges look chipped.
    edge = torch.minimum(torch.minimum(lx, 1 - lx) / cols, torch.minimum(ly, 1 - ly) / rows)
    mortar = rng.uniform(0.04, 0.12) / rows
    chip = value_noise(rng.torch, n, 24, device=device)[0] * mortar * rng.uniform(0.1, 0.5)
    edge = edge + chip
    bevel = mortar * rng.uniform(0.3, 1.2)
    face = smoothstep(mortar * 0.5, mortar * 0.5 + bevel, edge)  # 0 in the mortar, 1 on the face
    ids = row * cols + col
    surface = fbm(rng.torch, n, 8, 5, device=device)[0]
    lift = noise.rand(rng.torch, rows * cols, device=device)[ids] * 0.1
    height = face * (0.75 + lift + 0.06 * surface) + (1 - face) * (0.15 + 0.03 * surface)

    base = _color(rng, BRICK_COLORS)
    variation = _per_element(rng, rows * cols, rng.uniform(0.08, 0.25), device)[ids].permute(2, 0, 1)
    speckle = fbm(rng.torch, n, 16, 4, device=device)
    brick_rgb = _field(base, n, device) * variation * (1 + 0.12 * speckle)
    mortar_rgb = _field(_color(rng, MORTAR_COLORS), n, device) * (1 + 0.08 * surface)
    albedo = _mix(mortar_rgb, brick_rgb, face) * _grime(rng, height, n, device, rng.uniform(0.0, 0.5))
    roughness = _mix(torch.full_like(face, 0.92), 0.8 + 0.08 * surface, face) + rng.uniform(-0.12, 0.05)
    return _finish(rng, "bricks", albedo, height, roughness, depth=rng.uniform(0.1, 0.2) / rows)


TILE_COLORS: list[Color] = [
    (0.90, 0.89, 0.86),
    (0.85, 0.80, 0.68),
    (0.25, 0.42, 0.62),
    (0.38, 0.55, 0.45),
    (0.70, 0.38, 0.26),
    (0.12, 0.12, 0.13),
    (0.55, 0.56, 0.58),
    (0.78, 0.70, 0.52),
]


def tiles(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    count = rng.choice([2, 3, 4, 5, 6, 8])
    rows = count * rng.choice([1, 1, 2])
    x, y = texel_grid(n, device)
    row = torch.floor(y * rows).long() % rows
    offset = 0.5 * (row % 2).float() if rng.chance(0.3) else torch.zeros_like(x)
    cx = x * count - offset
    col = torch.floor(cx).long() % count
    lx, ly = fract(cx), fract(y * rows)
    edge = torch.minimum(torch.minimum(lx, 1 - lx) / count, torch.minimum(ly, 1 - ly) / rows)
    grout = rng.uniform(0.015, 0.06) / count
    face = smoothstep(grout * 0.5, grout * 0.5 + grout * rng.uniform(0.3, 1.0), edge)
    ids = row * count + col
    tilt = (noise.rand(rng.torch, 2, rows * count, device=device) - 0.5) * 0.06
    wave = value_noise(rng.torch, n, 6, device=device)[0]
    height = face * (0.85 + tilt[0][ids] * (lx - 0.5) + tilt[1][ids] * (ly - 0.5) + 0.01 * wave) + (1 - face) * 0.2

    glazed = rng.chance(0.75)
    a, b = _color(rng, TILE_COLORS), _color(rng, TILE_COLORS)
    checker = ((row + col) % 2).float() if rng.chance(0.25) else torch.zeros_like(x)
    tile_rgb = _mix(_field(a, n, device), _field(b, n, device), checker)
    tile_rgb = tile_rgb * _per_element(rng, rows * count, rng.uniform(0.02, 0.12), device)[ids].permute(2, 0, 1)
    mottle = fbm(rng.torch, n, 4, 5, device=device)
    tile_rgb = tile_rgb * (1 + rng.uniform(0.0, 0.12) * mottle)
    grout_rgb = _field(_color(rng, MORTAR_COLORS), n, device) * (1 + 0.05 * mottle)
    albedo = _mix(grout_rgb, tile_rgb, face) * _grime(rng, height, n, device, rng.uniform(0.0, 0.4))
    face_rough = rng.uniform(0.05, 0.3) if glazed else rng.uniform(0.55, 0.8)
    roughness = _mix(torch.full_like(face, 0.9), face_rough + 0.05 * mottle[0].abs(), face)
    return _finish(rng, "tiles", albedo, height, roughness, depth=rng.uniform(0.05, 0.12) / count)


WOOD_COLORS: list[tuple[Color, Color]] = [
    ((0.66, 0.47, 0.29), (0.48, 0.31, 0.17)),  # oak
    ((0.40, 0.26, 0.16), (0.24, 0.14, 0.08)),  # walnut
    ((0.82, 0.65, 0.43), (0.66, 0.46, 0.27)),  # pine
    ((0.60, 0.57, 0.52), (0.42, 0.40, 0.37)),  # weathered grey
    ((0.62, 0.33, 0.22), (0.45, 0.21, 0.13)),  # cherry
    ((0.86, 0.78, 0.64), (0.72, 0.62, 0.48)),  # ash / birch
]


def planks(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    rows = rng.choice([3, 4, 5, 6, 8])
    x, y = texel_grid(n, device)
    row = torch.floor(y * rows).long() % rows
    ly = fract(y * rows)
    # Each course is cut into 1-3 boards at random places; cuts are per course, so the layout still wraps.
    cuts = []
    for _ in range(rows):
        k = rng.integer(1, 3)
        cuts.append(sorted(rng.np.uniform(0, 1, k).tolist()))
    seg = torch.zeros_like(row)
    dist_cut = torch.full_like(x, 1.0)
    for r, cs in enumerate(cuts):
        in_row = row == r
        # Board index = cuts at or left of x, modulo the count: the board across x = 0 is one board.
        count = sum((x >= c).long() for c in cs) % len(cs)
        nearest = torch.stack([torch.minimum(fract(x - c), fract(c - x)) for c in cs]).amin(dim=0)
        seg = torch.where(in_row, count, seg)
        dist_cut = torch.where(in_row, nearest, dist_cut)
    ids = row * 4 + seg
    gap = rng.uniform(0.0015, 0.006)
    edge = torch.minimum(torch.minimum(ly, 1 - ly) / rows, dist_cut)
    board = smoothstep(gap * 0.5, gap * 1.5, edge)

    # Grain: rings bent by stretched noise, sharpened into early/late wood bands.
    offset = noise.rand(rng.torch, rows * 4, device=device)[ids] * 10
    warp = fbm(rng.torch, n, 2, 4, aspect=(1, 4), device=device)[0]
    ring_freq = rng.uniform(3, 9)
    t = ly * ring_freq + rng.uniform(0.5, 1.6) * warp + offset
    rings = (0.5 + 0.5 * torch.sin(2 * math.pi * t)) ** rng.uniform(1.5, 4)
    streak = fbm(rng.torch, n, 2, 5, aspect=(1, 16), device=device)[0]
    light, dark = WOOD_COLORS[rng.integer(0, len(WOOD_COLORS) - 1)]
    tint = rng.uniform(0.85, 1.15)
    light_t, dark_t = torch.tensor(light) * tint, torch.tensor(dark) * tint
    grain = (0.85 * rings + 0.25 * streak).clamp(0, 1)
    wood = _mix(_field(light_t, n, device), _field(dark_t, n, device), grain)
    wood = wood * _per_element(rng, rows * 4, rng.uniform(0.05, 0.2), device)[ids].permute(2, 0, 1)
    cup = 0.05 * (2 * ly - 1) ** 2
    height = board * (0.8 - cup + 0.03 * rings + 0.01 * streak)
    albedo = _mix(_field(torch.tensor(dark) * 0.55, n, device), wood, board)
    varnish = rng.uniform(0.25, 0.75)
    roughness = _mix(torch.full_like(board, 0.9), varnish + 0.1 * rings, board)
    albedo = albedo * _grime(rng, height, n, device, rng.uniform(0.0, 0.3))
    return _finish(rng, "planks", albedo, height, roughness, depth=rng.uniform(0.005, 0.015))


def cobbles(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    cells = rng.integer(4, 12)
    v = voronoi(rng.torch, n, cells, rng.uniform(0.7, 1.0), device, stretch=rng.choice([1.0, 1.0, 1.4]))
    gap = rng.uniform(0.03, 0.14)
    rounding = rng.uniform(0.15, 0.45)
    wobble = fbm(rng.torch, n, 2 * cells, 3, device=device)[0] * 0.04
    edge = v["edge"] + wobble
    dome = torch.sqrt(smoothstep(gap, gap + rounding, edge).clamp_min(0))
    stone = (edge > gap).float()
    lift = noise.rand(rng.torch, cells * cells, device=device)[v["cell"]] * 0.2
    surface = fbm(rng.torch, n, 4 * cells, 4, device=device)[0]
    height = dome * (0.7 + lift + 0.05 * surface) + 0.1 * (1 - stone) * (1 + 0.3 * surface)

    base = _color(rng, STONE_COLORS)
    var = _per_element(rng, cells * cells, rng.uniform(0.1, 0.35), device)[v["cell"]].permute(2, 0, 1)
    stone_rgb = _field(base, n, device) * var * (1 + 0.1 * fbm(rng.torch, n, 8 * cells, 3, device=device))
    fill_rgb = _field(_color(rng, [(0.45, 0.38, 0.30), *MORTAR_COLORS]), n, device) * (1 + 0.15 * surface)
    face = smoothstep(gap, gap + 0.05, edge)
    albedo = _mix(fill_rgb, stone_rgb, face) * _grime(rng, height, n, device, rng.uniform(0.1, 0.5))
    roughness = _mix(torch.full_like(face, 0.95), 0.7 + 0.1 * surface, face)
    if rng.chance(0.2):  # wet: darker and glossier
        albedo = albedo * 0.75
        roughness = roughness * rng.uniform(0.3, 0.6)
    return _finish(rng, "cobbles", albedo, height, roughness, depth=rng.uniform(0.15, 0.35) / cells)


FABRIC_COLORS: list[Color] = [
    (0.20, 0.28, 0.48),
    (0.62, 0.14, 0.14),
    (0.80, 0.76, 0.66),
    (0.30, 0.30, 0.32),
    (0.35, 0.45, 0.28),
    (0.85, 0.85, 0.85),
    (0.65, 0.48, 0.25),
    (0.10, 0.10, 0.12),
]


def weave(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    pattern = rng.choice(["plain", "twill", "basket"])
    period = {"plain": 2, "twill": 4, "basket": 4}[pattern]
    threads = period * rng.integer(3, 10)
    x, y = texel_grid(n, device)
    i, j = torch.floor(x * threads).long(), torch.floor(y * threads).long()
    a, b = fract(x * threads) - 0.5, fract(y * threads) - 0.5
    if pattern == "plain":
        warp_on_top = (i + j) % 2 == 0
    elif pattern == "twill":
        warp_on_top = (i + j) % 4 < 2
    else:
        warp_on_top = ((i // 2) + (j // 2)) % 2 == 0
    top = warp_on_top.float()
    width = rng.uniform(0.7, 0.95)

    def profile(d: torch.Tensor) -> torch.Tensor:  # across a thread: a rounded yarn of `width` cells
        return torch.sqrt((1 - (2 * d / width) ** 2).clamp_min(0))

    warp_h = profile(a) * (0.5 + 0.5 * (2 * top - 1) * torch.cos(math.pi * b))
    weft_h = profile(b) * (0.5 - 0.5 * (2 * top - 1) * torch.cos(math.pi * a))
    warp_wins = warp_h >= weft_h
    fibres_x = fbm(rng.torch, n, 4, 4, aspect=(1, 8), device=device)[0]
    fibres_y = fbm(rng.torch, n, 4, 4, aspect=(8, 1), device=device)[0]
    fibres = torch.where(warp_wins, fibres_y, fibres_x)
    height = torch.maximum(warp_h, weft_h) + 0.06 * fibres

    c_warp = _color(rng, FABRIC_COLORS)
    c_weft = c_warp * rng.uniform(0.7, 1.0) if rng.chance(0.6) else _color(rng, FABRIC_COLORS)
    rgb = torch.where(warp_wins[None], _field(c_warp, n, device), _field(c_weft, n, device))
    rgb = rgb * (0.75 + 0.25 * height.clamp(0, 1)) * (1 + 0.1 * fibres)
    slub = fbm(rng.torch, n, 2, 4, device=device)
    rgb = rgb * (1 + rng.uniform(0, 0.1) * slub)
    roughness = 0.85 + 0.08 * fibres + rng.uniform(-0.15, 0.1)
    return _finish(rng, "weave", rgb, height, roughness, depth=rng.uniform(0.2, 0.5) / threads)


METAL_F0: list[Color] = [  # linear reflectance at normal incidence
    (0.56, 0.57, 0.58),  # iron / steel
    (0.91, 0.92, 0.92),  # aluminium
    (0.95, 0.64, 0.54),  # copper
    (1.00, 0.78, 0.34),  # gold
    (0.91, 0.78, 0.42),  # brass
    (0.66, 0.66, 0.66),  # zinc / galvanised
    (0.97, 0.96, 0.91),  # silver
]
PAINT_COLORS: list[Color] = [
    (0.70, 0.12, 0.10),
    (0.15, 0.30, 0.55),
    (0.20, 0.42, 0.25),
    (0.85, 0.70, 0.15),
    (0.88, 0.88, 0.86),
    (0.15, 0.15, 0.15),
]


def _srgb(linear: torch.Tensor) -> torch.Tensor:
    linear = linear.clamp(0, 1)
    return torch.where(linear <= 0.0031308, linear * 12.92, 1.055 * linear.pow(1 / 2.4) - 0.055)


def metal(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    style = rng.choice(["brushed", "scratched", "hammered", "rusty", "painted"])
    f0 = torch.tensor(rng.choice(METAL_F0)) * rng.uniform(0.9, 1.0)
    base = _field(_srgb(f0), n, device)
    brushed = fbm(rng.torch, n, 2, 5, aspect=(1, 32), device=device)[0]  # streaks along x
    scratches = noise.periodic_lines(rng.torch, n, rng.integer(5, 25), rng.uniform(0.0008, 0.003), device=device)
    height = 0.5 + 0.01 * brushed - 0.3 * scratches
    rough = rng.uniform(0.15, 0.45) + 0.05 * brushed + 0.15 * scratches
    metalness = torch.ones(n, n, device=device)
    albedo = base * (1 + 0.03 * brushed)
    depth = 0.002
    if style == "hammered":
        v = voronoi(rng.torch, n, rng.integer(6, 16), 0.9, device)
        height = -(v["f1"] ** 2) + 0.02 * brushed
        rough = rng.uniform(0.1, 0.3) + 0.05 * v["f1"]
        depth = rng.uniform(0.005, 0.015)
    wear = normalize01(fbm(rng.torch, n, 2, 6, device=device))[0]
    if style == "rusty":
        amount = rng.uniform(0.3, 0.7)
        rust = smoothstep(1 - amount, 1 - amount + 0.15, wear)
        rust_rgb = _field(_color(rng, [(0.45, 0.20, 0.08), (0.35, 0.16, 0.07), (0.55, 0.30, 0.12)]), n, device)
        pits = fbm(rng.torch, n, 16, 4, device=device)[0]
        rust_rgb = rust_rgb * (1 + 0.25 * pits)
        albedo = _mix(albedo, rust_rgb, rust)
        height = height + rust * (0.4 + 0.1 * pits)
        rough = _mix(rough, 0.85 + 0.1 * pits, rust)
        metalness = 1 - rust
        depth = 0.004
    elif style == "painted":
        paint_rgb = _field(_color(rng, PAINT_COLORS), n, device) * (1 + 0.04 * fbm(rng.torch, n, 8, 3, device=device))
        chips = 1 - smoothstep(0.72, 0.76, wear + 0.15 * value_noise(rng.torch, n, 32, device=device)[0])
        albedo = _mix(albedo, paint_rgb, chips)
        height = height + 0.6 * chips
        rough = _mix(rough, rng.uniform(0.3, 0.6) + 0.05 * brushed, chips)
        metalness = 1 - chips
        depth = 0.003
    return _finish(rng, "metal", albedo, height, rough, depth=depth, metalness=metalness)


PLASTER_COLORS: list[Color] = [
    (0.85, 0.84, 0.80),
    (0.62, 0.62, 0.60),
    (0.52, 0.52, 0.50),
    (0.80, 0.73, 0.62),
    (0.72, 0.78, 0.80),
    (0.86, 0.76, 0.70),
]


def plaster(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    style = rng.choice(["concrete", "stucco", "troweled"])
    base = _color(rng, PLASTER_COLORS)
    grain = fbm(rng.torch, n, 16, 5, device=device)[0]
    stains = fbm(rng.torch, n, 2, 5, device=device)
    height = 0.5 + 0.1 * grain
    if style == "stucco":
        # Knock-down stucco: rough noise cut at a random level into flattened, irregular splats.
        blobs = fbm(rng.torch, n, rng.integer(6, 14), 5, persistence=0.65, device=device)[0]
        height = height + 0.5 * smoothstep(rng.uniform(-0.2, 0.4), 1.2, blobs).sqrt()
    elif style == "troweled":
        swirl = fbm(rng.torch, n, 3, 5, aspect=(2, 1), device=device)[0]
        height = height + 0.3 * torch.tanh(2 * swirl)
    # Pores: small round pits.
    pore_cells = rng.integer(20, 50)
    v = voronoi(rng.torch, n, pore_cells, 1.0, device)
    pore = (noise.rand(rng.torch, pore_cells**2, device=device)[v["cell"]] < 0.25).float()
    pits = pore * (1 - smoothstep(0.05, 0.15, v["f1"]))
    height = height - rng.uniform(0.2, 0.6) * pits
    albedo = _field(base, n, device) * (1 + rng.uniform(0.04, 0.15) * stains) * (1 + 0.03 * grain)
    albedo = albedo * (1 - 0.25 * pits)
    roughness = 0.85 + 0.05 * grain + rng.uniform(-0.15, 0.1)
    return _finish(rng, "plaster", albedo, height, roughness, depth=rng.uniform(0.004, 0.015))


SOIL_COLORS: list[Color] = [(0.42, 0.33, 0.24), (0.55, 0.47, 0.36), (0.33, 0.26, 0.20), (0.65, 0.57, 0.44)]


def ground(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    soil = _field(_color(rng, SOIL_COLORS), n, device)
    lumps = fbm(rng.torch, n, 4, 6, device=device)
    height = 0.3 + 0.1 * lumps[0]
    albedo = soil * (1 + 0.15 * lumps)
    roughness = torch.full((n, n), 0.92, device=device)
    for layer in range(rng.integer(1, 2)):
        cells = rng.integer(10, 28) * (layer + 1)
        v = voronoi(rng.torch, n, cells, 1.0, device)
        density = rng.uniform(0.4, 0.95)
        count = cells * cells
        present = (noise.rand(rng.torch, count, device=device)[v["cell"]] < density).float()
        size = 0.1 + 0.35 * noise.rand(rng.torch, count, device=device)[v["cell"]]
        pebble = present * torch.sqrt(smoothstep(size * 0.3, size + 0.15, v["edge"]).clamp_min(0))
        peb_rgb = _field(_color(rng, STONE_COLORS), n, device)
        peb_rgb = peb_rgb * _per_element(rng, count, 0.3, device)[v["cell"]].permute(2, 0, 1)
        height = torch.maximum(height, 0.3 + 0.6 * pebble / (layer + 1))
        albedo = _mix(albedo, peb_rgb, (pebble > 0.05).float()[None] * smoothstep(0.0, 0.2, pebble))
        roughness = _mix(roughness, torch.full_like(roughness, 0.7), (pebble > 0.05).float())
    albedo = albedo * _grime(rng, normalize01(height[None]), n, device, rng.uniform(0.1, 0.4))
    return _finish(rng, "ground", albedo, height, roughness, depth=rng.uniform(0.01, 0.03))


MARBLE_COLORS: list[tuple[Color, Color]] = [
    ((0.92, 0.91, 0.88), (0.45, 0.45, 0.47)),  # Carrara
    ((0.12, 0.12, 0.13), (0.85, 0.85, 0.82)),  # Nero Marquina
    ((0.88, 0.82, 0.70), (0.62, 0.48, 0.30)),  # travertine-like
    ((0.25, 0.40, 0.32), (0.85, 0.90, 0.86)),  # verde
    ((0.80, 0.62, 0.58), (0.55, 0.32, 0.30)),  # rosso
]


def marble(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    x, y = texel_grid(n, device)
    fx, fy = rng.integer(1, 3), rng.integer(0, 2)
    turb = fbm(rng.torch, n, 2, 6, persistence=0.55, device=device)[0]
    t = fx * x + fy * y + rng.uniform(0.6, 1.5) * turb  # integer frequencies: the bands wrap
    # Broad, soft bands from a warped sine, and a network of thin veins from ridged noise (1 - |noise|).
    bands = (1 - torch.abs(torch.sin(math.pi * t * rng.integer(1, 3)))) ** rng.uniform(2, 5)
    ridged = 1 - fbm(rng.torch, n, rng.integer(2, 4), 6, persistence=0.5, device=device)[0].abs() / 2.5
    veins = ridged.clamp(0, 1) ** rng.uniform(12, 40)
    base, vein = MARBLE_COLORS[rng.integer(0, len(MARBLE_COLORS) - 1)]
    cloud = fbm(rng.torch, n, 4, 5, device=device)
    rgb = _field(torch.tensor(base), n, device) * (1 + 0.06 * cloud)
    strength = (rng.uniform(0.15, 0.45) * bands + rng.uniform(0.6, 1.0) * veins).clamp(0, 1)
    rgb = _mix(rgb, _field(torch.tensor(vein), n, device), strength)
    height = 0.5 + 0.02 * veins + 0.01 * cloud[0]
    roughness = rng.uniform(0.03, 0.25) + 0.05 * veins
    grout = torch.zeros_like(x)
    if rng.chance(0.35):  # cut into slabs
        k = rng.choice([2, 3, 4])
        edge = torch.minimum(torch.minimum(fract(x * k), 1 - fract(x * k)), 1 - fract(y * k))
        edge = torch.minimum(edge, fract(y * k)) / k
        grout = 1 - smoothstep(0.002, 0.004, edge)
        rgb = _mix(rgb, _field(torch.tensor((0.6, 0.6, 0.58)), n, device), grout)
        height = height - 0.4 * grout
        roughness = _mix(roughness, torch.full_like(roughness, 0.9), grout)
    return _finish(rng, "marble", rgb, height, roughness, depth=rng.uniform(0.001, 0.003))


LEATHER_COLORS: list[Color] = [
    (0.36, 0.20, 0.11),
    (0.12, 0.10, 0.09),
    (0.62, 0.42, 0.24),
    (0.45, 0.10, 0.08),
    (0.25, 0.17, 0.12),
]


def leather(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    cells = rng.integer(16, 40)
    v = voronoi(rng.torch, n, cells, 1.0, device)
    crease = rng.uniform(0.04, 0.12)
    grain = torch.sqrt(smoothstep(0.0, crease + 0.3, v["edge"]).clamp_min(0))
    fine = fbm(rng.torch, n, 2 * cells, 3, device=device)[0]
    wrinkles = fbm(rng.torch, n, 3, 5, aspect=(1, 3), device=device)[0]
    height = grain * 0.8 + 0.04 * fine + 0.1 * wrinkles
    rgb = _field(_color(rng, LEATHER_COLORS), n, device)
    rgb = rgb * (0.8 + 0.2 * grain) * (1 + 0.1 * fbm(rng.torch, n, 2, 4, device=device))
    roughness = rng.uniform(0.4, 0.7) + 0.1 * (1 - grain)
    return _finish(rng, "leather", rgb, height, roughness, depth=rng.uniform(0.2, 0.5) / cells)


def terrazzo(rng: SampleRng, n: int, device: str = "cpu") -> MaterialTextures:
    matrix = _field(_color(rng, PLASTER_COLORS), n, device)
    cells = rng.integer(12, 30)
    v = voronoi(rng.torch, n, cells, 1.0, device)
    count = cells * cells
    size = 0.05 + 0.3 * noise.rand(rng.torch, count, device=device)[v["cell"]]
    chip = (v["edge"] > size).float() * (noise.rand(rng.torch, count, device=device)[v["cell"]] < 0.7).float()
    palette = [_color(rng, [*STONE_COLORS, *TILE_COLORS, *PAINT_COLORS]) for _ in range(4)]
    choice = torch.floor(noise.rand(rng.torch, count, device=device) * 4).long()[v["cell"]]
    chip_rgb = torch.stack(palette).to(device)[choice].permute(2, 0, 1)
    speck = fbm(rng.torch, n, 32, 3, device=device)
    rgb = _mix(matrix * (1 + 0.05 * speck), chip_rgb, chip)
    height = 0.5 + 0.05 * chip + 0.01 * speck[0]
    roughness = rng.uniform(0.1, 0.4) + 0.03 * speck[0]
    return _finish(rng, "terrazzo", rgb, height, roughness, depth=0.001)


FAMILIES: dict[str, Callable[[SampleRng, int, str], MaterialTextures]] = {
    "bricks": bricks,
    "tiles": tiles,
    "planks": planks,
    "cobbles": cobbles,
    "weave": weave,
    "metal": metal,
    "plaster": plaster,
    "ground": ground,
    "marble": marble,
    "leather": leather,
    "terrazzo": terrazzo,
}


def procedural_material(
    rng: SampleRng, resolution: int, family: str | None = None, device: str = "cpu"
) -> MaterialTextures:
    """A random material of `family` (None: a family drawn uniformly), NxN texels on `device`."""
    name = family if family is not None else rng.choice(sorted(FAMILIES))
    if name not in FAMILIES:
        raise ValueError(f"unknown material family {name!r}; known: {', '.join(sorted(FAMILIES))}")
    with torch.no_grad():
        return FAMILIES[name](rng, resolution, device)
