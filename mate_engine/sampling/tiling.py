"""Tileable and large outputs: noise rolling, seamless decoding, and overlapping windows blended with a ramp.

- Noise rolling (ControlMat, Vecchio et al. 2024, used by the paper's supplement): each step the latent is rolled by
  a random offset, denoised, and rolled back, so no place is a border for long and the result wraps around.
- Circular padding (beyond the paper, for the seams its supplement reports): every convolution of the decoder (and,
  while sampling a tileable output, of the main U-Net) pads circularly, so the network works on a torus and the
  border sees its wrap-around neighbours. It is the exact form of "pad the latent circularly, decode, crop": padding
  at every layer instead of once, so no margin is too small and GroupNorm sees the tile's own statistics. Windowed
  decoding pads the latent circularly by a margin and crops it (the once-at-the-input form).
- Windows: a function of a latent (a U-Net pass, a decode) is applied to overlapping windows whose results are
  blended with linear ramps, so memory is bounded by the window, not the output.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

# ---------------------------------------------------------------------------------------------------------------
# Noise rolling


def random_shift(generator: torch.Generator, size: tuple[int, int]) -> tuple[int, int]:
    """A uniformly random (dy, dx) offset in [0, h) x [0, w), drawn from `generator` (so sampling stays seeded)."""
    dy = int(torch.randint(0, size[0], (1,), generator=generator).item())
    dx = int(torch.randint(0, size[1], (1,), generator=generator).item())
    return dy, dx


def roll(x: torch.Tensor, shift: tuple[int, int]) -> torch.Tensor:
    """Circular shift of the last two axes (BxCxHxW) by (dy, dx); roll(roll(x, s), -s) == x."""
    if shift == (0, 0):
        return x
    return torch.roll(x, shifts=shift, dims=(-2, -1))


def unroll(x: torch.Tensor, shift: tuple[int, int]) -> torch.Tensor:
    return roll(x, (-shift[0], -shift[1]))


@contextmanager
def circular_padding(module: nn.Module, enabled: bool = True) -> Iterator[None]:
    """While inside, every padded Conv2d of `module` pads circularly (wrap-around) instead of with zeros."""
    convs = [m for m in module.modules() if isinstance(m, nn.Conv2d) and any(p > 0 for p in _padding(m))]
    saved = [m.padding_mode for m in convs]
    if enabled:
        for m in convs:
            m.padding_mode = "circular"  # Conv2d pads by F.pad(mode=padding_mode) when it is not "zeros"
    try:
        yield
    finally:
        for m, mode in zip(convs, saved, strict=True):
            m.padding_mode = mode


def _padding(conv: nn.Conv2d) -> tuple[int, ...]:
    return (0,) if isinstance(conv.padding, str) else tuple(conv.padding)


# ---------------------------------------------------------------------------------------------------------------
# Windows


def window_spans(length: int, window: int, overlap: int, align: int = 1) -> list[tuple[int, int]]:
    """[start, end) spans covering [0, length) with as few windows as cores of `window` allow, neighbours sharing
    about `overlap` cells: n = ceil(length / window) windows of ceil((length + (n - 1) overlap) / n) cells (so a window
    is at most window + overlap), evenly spaced, starts and sizes multiples of `align` (the U-Net's factor; length
    must be one)."""
    if length <= window:
        return [(0, length)]
    n = math.ceil(length / window)
    size = min(length, math.ceil((length + (n - 1) * overlap) / n / align) * align)
    starts = [round(i * (length - size) / (n - 1) / align) * align for i in range(n)]
    return [(s, s + size) for s in starts]


def ramp(length: int, overlap: int, ramp_start: bool, ramp_end: bool) -> torch.Tensor:
    """1-D blend weights (length): rising linearly over `overlap` at a shared start, falling at a shared end, else 1.

    Never zero, so every position has weight and the blend is a convex combination."""
    w = torch.ones(length)
    n = min(overlap, length)
    if n > 0:
        rise = torch.arange(1, n + 1, dtype=torch.float32) / (n + 1)
        if ramp_start:
            w[:n] = torch.minimum(w[:n], rise)
        if ramp_end:
            w[length - n :] = torch.minimum(w[length - n :], rise.flip(0))
    return w


def tile_weights(
    span_y: tuple[int, int], span_x: tuple[int, int], size: tuple[int, int], overlap: int, scale: int = 1
) -> torch.Tensor:
    """1x1xhxw weights of one window (in output units: `scale` x the latent span), ramped only where a neighbour
    shares the edge."""
    (y0, y1), (x0, x1) = span_y, span_x
    wy = ramp((y1 - y0) * scale, overlap * scale, y0 > 0, y1 < size[0])
    wx = ramp((x1 - x0) * scale, overlap * scale, x0 > 0, x1 < size[1])
    return (wy[:, None] * wx[None, :])[None, None]


def blend_windows(
    fn: Callable[[torch.Tensor, tuple[int, int], tuple[int, int]], torch.Tensor],
    x: torch.Tensor,  # BxCxHxW
    window: int | None,
    overlap: int,
    align: int = 1,
) -> torch.Tensor:
    """fn over overlapping windows of x, blended with ramps: fn(x_window, span_y, span_x) -> BxC'xhxw (same h, w).

    window None, or x no larger than the window: one call on the whole of x."""
    h, w = x.shape[-2:]
    if window is None or (h <= window and w <= window):
        return fn(x, (0, h), (0, w))
    out: torch.Tensor | None = None
    total = x.new_zeros(1, 1, h, w)
    for sy in window_spans(h, window, overlap, align):
        for sx in window_spans(w, window, overlap, align):
            part = fn(x[..., sy[0] : sy[1], sx[0] : sx[1]], sy, sx)
            if out is None:
                out = part.new_zeros(part.shape[0], part.shape[1], h, w)
            weight = tile_weights(sy, sx, (h, w), overlap).to(part)
            out[..., sy[0] : sy[1], sx[0] : sx[1]] += part * weight
            total[..., sy[0] : sy[1], sx[0] : sx[1]] += weight.to(total)
    assert out is not None
    return out / total.to(out)


def torus_starts(length: int, window: int, overlap: int, align: int = 1) -> list[int]:
    """Starts of windows laid around a circle of `length` cells (the last one wraps past the end), evenly spaced so
    neighbours share at least `overlap` cells; multiples of `align`. Needs window < length."""
    count = math.ceil(length / max(1, window - overlap))
    return sorted({round(i * length / count / align) * align % length for i in range(count)})


def torus_windows(
    fn: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,  # 1xCxHxW, periodic in both directions
    window: int,
    overlap: int,
    align: int = 1,
    batch: int = 16,
) -> torch.Tensor:
    """fn over `window`-sized windows of x laid on the torus (windows wrap around the edges), blended with ramps:
    fn(Nxcxwindowxwindow) -> NxC'xwindowxwindow, called on up to `batch` windows at once (a small network's cost
    is mostly per call). Every window sees an ordinary, non-wrapping input (what fn was trained on), and the blend
    is defined on the torus, so the result tiles without a seam. Needs window < H, W."""
    h, w = x.shape[-2:]
    if not (window < h and window < w):
        raise ValueError(f"torus windows of {window} need a larger input than {h}x{w}")
    extended = F.pad(x, (0, window, 0, window), mode="circular")  # a window starting anywhere is a plain slice
    edge = ramp(window, overlap, True, True)
    weight = (edge[:, None] * edge[None, :])[None, None].to(x)
    starts = [
        (y0, x0) for y0 in torus_starts(h, window, overlap, align) for x0 in torus_starts(w, window, overlap, align)
    ]
    out: torch.Tensor | None = None
    total = x.new_zeros(1, 1, h + window, w + window)
    for i in range(0, len(starts), batch):
        chunk = starts[i : i + batch]
        parts = fn(torch.cat([extended[..., y0 : y0 + window, x0 : x0 + window] for y0, x0 in chunk]))
        if out is None:
            out = parts.new_zeros(1, parts.shape[1], h + window, w + window)
        for part, (y0, x0) in zip(parts, chunk, strict=True):
            out[..., y0 : y0 + window, x0 : x0 + window] += part * weight.to(part)
            total[..., y0 : y0 + window, x0 : x0 + window] += weight
    assert out is not None
    return _fold(out, h, w) / _fold(total, h, w).to(out)


def _fold(padded: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """BxCx(h+a)x(w+b) accumulated past the edges -> BxCxhxw, the overhang added back at the start (a <= h, b <= w)."""
    out = padded[..., :h, :w].clone()
    a, b = padded.shape[-2] - h, padded.shape[-1] - w
    out[..., :a, :] += padded[..., h:, :w]
    out[..., :, :b] += padded[..., :h, w:]
    out[..., :a, :b] += padded[..., h:, w:]
    return out


# ---------------------------------------------------------------------------------------------------------------
# Decoding


def decode_latents(
    codec: nn.Module,  # a Codec: .decode(BxCxhxw) -> Bx3x(h*f)x(w*f), .downsample_factor
    z: torch.Tensor,  # BxCxhxw
    seamless: bool,
    window: int | None = None,  # latent edge of one decoded tile, context included; None: one pass
    overlap: int = 8,  # latent cells two neighbouring tiles' cores share (blended with a ramp)
    margin: int = 16,  # latent cells of context decoded around each core and cropped away
) -> torch.Tensor:
    """Decode BxCxhxw -> Bx3x(h*f)x(w*f) with the codec.

    seamless: the decoder pads circularly at every convolution in one pass (a periodic latent gives an exactly
    periodic image); over windows the latent is padded circularly by `margin` and each core decoded with that much
    context, then cropped. Otherwise the outer border is decoded as the codec would (no context beyond the image).
    Cores are window - 2 * margin cells, so a decoded tile stays within `window` (memory bounded by it); the margin
    must cover the decoder's reach, or tile borders show (16 cells suffice for the small codec)."""
    decode: Callable[[torch.Tensor], torch.Tensor] = codec.decode  # type: ignore[assignment]
    factor = int(codec.downsample_factor)  # type: ignore[arg-type]
    h, w = z.shape[-2:]
    if window is None or (h <= window and w <= window):
        with circular_padding(codec, seamless):
            return decode(z)
    margin = min(margin, h, w, max(0, (window - 8) // 2))  # circular padding wraps at most once; cores >= 8
    core_size = window - 2 * margin
    offset = margin if seamless else 0
    padded = F.pad(z, (margin, margin, margin, margin), mode="circular") if seamless else z
    ph, pw = padded.shape[-2:]
    out: torch.Tensor | None = None
    total: torch.Tensor | None = None
    for y0, y1 in window_spans(h, core_size, overlap):
        for x0, x1 in window_spans(w, core_size, overlap):
            cy0, cy1 = max(0, y0 + offset - margin), min(ph, y1 + offset + margin)
            cx0, cx1 = max(0, x0 + offset - margin), min(pw, x1 + offset + margin)
            decoded = decode(padded[..., cy0:cy1, cx0:cx1])
            oy, ox = (y0 + offset - cy0) * factor, (x0 + offset - cx0) * factor
            core = decoded[..., oy : oy + (y1 - y0) * factor, ox : ox + (x1 - x0) * factor]
            if out is None or total is None:
                out = core.new_zeros(core.shape[0], core.shape[1], h * factor, w * factor)
                total = core.new_zeros(1, 1, h * factor, w * factor)
            weight = tile_weights((y0, y1), (x0, x1), (h, w), overlap, factor).to(core)
            out[..., y0 * factor : y1 * factor, x0 * factor : x1 * factor] += core * weight
            total[..., y0 * factor : y1 * factor, x0 * factor : x1 * factor] += weight
    assert out is not None and total is not None
    return out / total


# ---------------------------------------------------------------------------------------------------------------
# Measuring seams


def seam_ratio(image: torch.Tensor, period: int = 1) -> float:
    """How visible the wrap-around seams are: mean |difference| across the wrap (last column to first, last row to
    first) over the mean |difference| between neighbours inside. ~1 for a tileable image, larger with seams.

    image: ...xHxW. `period`: compare the wrap only with inside pairs that straddle the same lattice (x % period == 0):
    for an image decoded from latents, period = the codec's factor, since the wrap pair always straddles two latent
    cells and pairs inside one cell are smoother by construction."""
    x = image.float()
    h, w = x.shape[-2:]
    cols = torch.arange(period, w, period)
    rows = torch.arange(period, h, period)
    inside_x = (x[..., :, cols] - x[..., :, cols - 1]).abs().flatten()
    inside_y = (x[..., rows, :] - x[..., rows - 1, :]).abs().flatten()
    across_x = (x[..., :, 0] - x[..., :, -1]).abs().flatten()
    across_y = (x[..., 0, :] - x[..., -1, :]).abs().flatten()
    inside = torch.cat([inside_x, inside_y]).mean()
    across = torch.cat([across_x, across_y])
    return float(across.mean() / inside.clamp_min(1e-12))
