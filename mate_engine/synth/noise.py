"""Periodic noise and layouts on the unit torus: every function here tiles by construction.

Textures are N x N grids over texture coordinates x (columns, rightward) and y (rows, downward) in [0, 1); a pattern
is periodic when it is built only from integer frequencies and from lattices indexed modulo their size. Random
numbers come from a `torch.Generator` on the CPU and are moved to `device`, so a seed gives the same texture on any
device.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def rand(gen: torch.Generator, *shape: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """Uniform [0, 1) numbers drawn on the CPU (reproducible across devices), then moved to `device`."""
    return torch.rand(*shape, generator=gen).to(device)


def randn(gen: torch.Generator, *shape: int, device: torch.device | str = "cpu") -> torch.Tensor:
    return torch.randn(*shape, generator=gen).to(device)


def length(t: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Euclidean length along `dim`, kept as a size-1 dim (much faster on the CPU than Tensor.norm here)."""
    return (t * t).sum(dim, keepdim=True).sqrt()


def fract(t: torch.Tensor) -> torch.Tensor:
    """t - floor(t), in [0, 1) also for negative t (torch.frac keeps the sign)."""
    return t - torch.floor(t)


def texel_grid(n: int, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Texel-centre coordinates (x, y), each NxN in [0, 1): x grows along columns, y along rows."""
    c = (torch.arange(n, device=device, dtype=torch.float32) + 0.5) / n
    y, x = torch.meshgrid(c, c, indexing="ij")
    return x, y


def _bspline_matrix(n_out: int, n_lattice: int, device: torch.device | str) -> torch.Tensor:
    """n_out x n_lattice matrix that interpolates a periodic lattice with the cubic B-spline (C2, no overshoot)."""
    pos = (torch.arange(n_out, device=device, dtype=torch.float32) + 0.5) / n_out * n_lattice
    i0 = torch.floor(pos)
    t = pos - i0
    weights = torch.stack(
        [(1 - t) ** 3 / 6, (3 * t**3 - 6 * t**2 + 4) / 6, (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6, t**3 / 6], dim=1
    )  # n_out x 4
    m = torch.zeros(n_out, n_lattice, device=device)
    for k in range(4):
        cols = (i0.long() + k - 1) % n_lattice
        m.index_put_((torch.arange(n_out, device=device), cols), weights[:, k], accumulate=True)
    return m


def value_noise(
    gen: torch.Generator, n: int, freq_x: int, freq_y: int | None = None, channels: int = 1, device: str = "cpu"
) -> torch.Tensor:
    """Periodic smooth noise, CxNxN, zero mean and unit variance; `freq_x` x `freq_y` lattice cells per tile."""
    fy = freq_x if freq_y is None else freq_y
    fx, fy = max(1, min(freq_x, n)), max(1, min(fy, n))
    lattice = randn(gen, channels, fy, fx, device=device)  # CxFyxFx
    my, mx = _bspline_matrix(n, fy, device), _bspline_matrix(n, fx, device)
    out = my @ lattice @ mx.T  # CxNxN
    return standardize(out)


def fbm(
    gen: torch.Generator,
    n: int,
    base_freq: int,
    octaves: int = 5,
    persistence: float = 0.5,
    channels: int = 1,
    aspect: tuple[int, int] = (1, 1),
    device: str = "cpu",
) -> torch.Tensor:
    """Fractal sum of periodic value noise, CxNxN, standardised; `aspect` stretches the lattice (x, y) for grain."""
    total = torch.zeros(channels, n, n, device=device)
    amp, freq = 1.0, base_freq
    for _ in range(octaves):
        if freq > n // 2:
            break
        total += amp * value_noise(gen, n, freq * aspect[0], freq * aspect[1], channels, device)
        amp *= persistence
        freq *= 2
    return standardize(total)


def standardize(t: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit standard deviation over the last two dims (CxHxW)."""
    mean = t.mean(dim=(-2, -1), keepdim=True)
    std = t.std(dim=(-2, -1), keepdim=True).clamp_min(1e-6)
    return (t - mean) / std


def normalize01(t: torch.Tensor) -> torch.Tensor:
    """Stretch to [0, 1] over the last two dims (a flat field becomes 0)."""
    lo = t.amin(dim=(-2, -1), keepdim=True)
    hi = t.amax(dim=(-2, -1), keepdim=True)
    return (t - lo) / (hi - lo).clamp_min(1e-6)


def sample_periodic(tex: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup of a tileable texture CxNxN at coordinates x, y (HxW, any real values, wrapped)."""
    n_rows, n_cols = tex.shape[-2:]
    padded = F.pad(tex[None], (1, 1, 1, 1), mode="circular")  # 1xCx(N+2)x(N+2)
    gx = ((x % 1.0) * n_cols + 1) / (n_cols + 2) * 2 - 1
    gy = ((y % 1.0) * n_rows + 1) / (n_rows + 2) * 2 - 1
    grid = torch.stack([gx, gy], dim=-1)[None]  # 1xHxWx2
    return F.grid_sample(padded, grid, mode="bilinear", padding_mode="border", align_corners=False)[0]


def blur_periodic(t: torch.Tensor, radius: int) -> torch.Tensor:
    """Wide, cheap blur of a tileable CxNxN field (about a Gaussian of `radius` texels), wrapping at the edges:
    shrink by a power of two, box-blur twice at the small size, grow back."""
    if radius < 1:
        return t
    n = t.shape[-1]
    factor = 1
    while radius // (2 * factor) >= 2 and n // (2 * factor) >= 8 and n % (2 * factor) == 0:
        factor *= 2
    small = F.avg_pool2d(t[None], factor) if factor > 1 else t[None]
    r = max(1, radius // factor)
    for _ in range(2):
        small = F.avg_pool2d(F.pad(small, (r, r, r, r), mode="circular"), 2 * r + 1, stride=1)
    if factor == 1:
        return small[0]
    # Grow back with wrap-around: pad one texel circularly, interpolate, crop.
    m = small.shape[-1]
    padded = F.pad(small, (1, 1, 1, 1), mode="circular")
    grown = F.interpolate(padded, scale_factor=factor, mode="bilinear", align_corners=False)
    return grown[0, :, factor : factor + m * factor, factor : factor + m * factor]


def voronoi(
    gen: torch.Generator, n: int, cells: int, jitter: float = 1.0, device: str = "cpu", stretch: float = 1.0
) -> dict[str, torch.Tensor]:
    """Periodic jittered-grid Voronoi on an NxN texture with `cells` x `cells` sites.

    Returns NxN tensors: `f1` (distance to the nearest site, in cell units), `edge` (exact distance to the nearest
    cell border, cell units), `cell` (long id of the nearest site in [0, cells^2)), `local_x`, `local_y` (offset from
    the nearest site, cell units). `stretch` > 1 elongates cells along x.
    """
    site = 0.5 + jitter * (rand(gen, 2, cells, cells, device=device) - 0.5)  # 2xCxC: offset inside its cell
    x, y = texel_grid(n, device)
    px, py = x * cells, y * cells
    ix, iy = torch.floor(px).long(), torch.floor(py).long()
    offsets = [(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]

    def candidate(dx: int, dy: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Site of the neighbouring cell (dx, dy), unwrapped so distances are plain, and its id."""
        wx, wy = (ix + dx) % cells, (iy + dy) % cells
        return (ix + dx) + site[0][wy, wx], (iy + dy) + site[1][wy, wx], wy * cells + wx

    # Pass 1: the nearest site (running minimum; no 9xNxN stacks).
    best = torch.full_like(px, 1e9)
    ax, ay, cell = torch.zeros_like(px), torch.zeros_like(py), torch.zeros_like(ix)
    for dx, dy in offsets:
        sx, sy, ids = candidate(dx, dy)
        dist = torch.sqrt(((sx - px) / stretch) ** 2 + (sy - py) ** 2)
        closer = dist < best
        best = torch.where(closer, dist, best)
        ax, ay, cell = torch.where(closer, sx, ax), torch.where(closer, sy, ay), torch.where(closer, ids, cell)
    # Pass 2: distance to the nearest bisector between that site a and any other site b, in the stretched metric:
    # ((p - (a + b) / 2) . (b - a)) / |b - a|.
    edge = torch.full_like(px, 1e3)
    for dx, dy in offsets:
        sx, sy, _ = candidate(dx, dy)
        bx, by = (sx - ax) / stretch, sy - ay
        blen = torch.sqrt(bx**2 + by**2)
        to_border = -(((px - (ax + sx) / 2) / stretch) * bx + (py - (ay + sy) / 2) * by) / blen.clamp_min(1e-6)
        edge = torch.where(blen > 1e-6, torch.minimum(edge, to_border), edge)
    return {
        "f1": best,
        "edge": edge.clamp_min(0.0),
        "cell": cell,
        "local_x": (px - ax) / stretch,
        "local_y": py - ay,
    }


def periodic_lines(
    gen: torch.Generator, n: int, count: int, width: float, max_freq: int = 3, device: str = "cpu"
) -> torch.Tensor:
    """Thin straight scratches that wrap around the tile, NxN in [0, 1] (1 on a scratch).

    Each line is a level set of frac(p x + q y + c) with integer p, q, so it closes on the torus; a periodic noise
    mask cuts it into segments of random length.
    """
    x, y = texel_grid(n, device)
    out = torch.zeros(n, n, device=device)
    for _ in range(count):
        p, q = 0, 0
        while p == 0 and q == 0:
            p, q = (int(v) for v in torch.randint(-max_freq, max_freq + 1, (2,), generator=gen))
        c = float(torch.rand(1, generator=gen))
        f = fract(p * x + q * y + c)
        dist = torch.minimum(f, 1 - f) / math.hypot(p, q)  # tile units
        strength = 0.3 + 0.7 * float(torch.rand(1, generator=gen))
        line = torch.exp(-((dist / (width * (0.5 + float(torch.rand(1, generator=gen))))) ** 2))
        segment = (value_noise(gen, n, 4, device=device)[0] > 0.6).float()
        out = torch.maximum(out, line * segment * strength)
    return out


def height_to_normal(height: torch.Tensor, depth: float) -> torch.Tensor:
    """Tangent-space normals (3xNxN, OpenGL +Y up) of a tileable height field (1xNxN, [0, 1]).

    `depth` is the height range in tile widths (a brick wall tile 1 m wide with 1 cm mortar recess: 0.01). Rows grow
    downward while +Y points up the image, hence +d/drow for the Y component (as `maps.normal_from_height`).
    """
    n = height.shape[-1]
    h = height[0] * depth * n  # height in texel units
    dx = (torch.roll(h, -1, dims=1) - torch.roll(h, 1, dims=1)) * 0.5
    dy = (torch.roll(h, -1, dims=0) - torch.roll(h, 1, dims=0)) * 0.5
    normal = torch.stack([-dx, dy, torch.ones_like(h)])
    return normal / length(normal, 0)


def smoothstep(e0: float | torch.Tensor, e1: float | torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Hermite step from 0 at `e0` to 1 at `e1` (elementwise)."""
    t = ((x - e0) / (e1 - e0 + 1e-9)).clamp(0.0, 1.0)
    return t * t * (3 - 2 * t)
