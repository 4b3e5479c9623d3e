"""The training losses of the three targets: codec reconstruction, scale-and-shift-invariant depth, epsilon, and
the predictor's structure term."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def image_gradients(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward differences of BxCxHxW along x and y: (BxCxHx(W-1), BxCx(H-1)xW)."""
    return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]


def log_amplitude_spectrum(x: torch.Tensor) -> torch.Tensor:
    """log(1 + |FFT|) of BxCxHxW per channel (orthonormal FFT, so its scale does not depend on the size)."""
    return torch.log1p(torch.fft.rfft2(x.float(), norm="ortho").abs())


def reconstruction_loss(
    recon: torch.Tensor, target: torch.Tensor, gradient_weight: float = 0.5, spectral_weight: float = 0.1
) -> tuple[torch.Tensor, dict[str, float]]:
    """The codec's loss on BxCxHxW: L1 + a gradient L1 (keeps edges sharp) + an L1 between log-amplitude spectra
    (penalises the blur an L1-only autoencoder settles into, without asking for pixel-exact texture)."""
    l1 = (recon - target).abs().mean()
    (rx, ry), (tx, ty) = image_gradients(recon), image_gradients(target)
    grad = (rx - tx).abs().mean() + (ry - ty).abs().mean()
    spec = (log_amplitude_spectrum(recon) - log_amplitude_spectrum(target)).abs().mean()
    loss = l1 + gradient_weight * grad + spectral_weight * spec
    return loss, {"l1": l1.item(), "gradient": grad.item(), "spectral": spec.item()}


def _normalise_depth(d: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per sample: subtract the masked median, divide by the masked mean absolute deviation (Bx1xHxW)."""
    out = torch.empty_like(d)
    for i in range(d.shape[0]):
        values = d[i][mask[i]]
        if values.numel() < 2:
            out[i] = 0.0
            continue
        median = values.median()
        scale = (values - median).abs().mean().clamp_min(1e-6)
        out[i] = (d[i] - median) / scale
    return out


def align_scale_shift(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The least-squares s, t per sample so that s * pred + t best matches target over the mask (Bx1xHxW)."""
    w = mask.float()
    n = w.sum(dim=(1, 2, 3)).clamp_min(1.0)
    p, t = pred * w, target * w
    a00 = (p * pred).sum(dim=(1, 2, 3))
    a01 = p.sum(dim=(1, 2, 3))
    b0 = (p * target).sum(dim=(1, 2, 3))
    b1 = t.sum(dim=(1, 2, 3))
    det = a00 * n - a01 * a01
    ok = det.abs() > 1e-8
    safe = torch.where(ok, det, torch.ones_like(det))
    s = torch.where(ok, (n * b0 - a01 * b1) / safe, torch.zeros_like(det))
    shift = torch.where(ok, (a00 * b1 - a01 * b0) / safe, b1 / n)
    return s.view(-1, 1, 1, 1) * pred + shift.view(-1, 1, 1, 1)


def scale_shift_invariant_loss(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, gradient_weight: float = 0.5, scales: int = 4
) -> tuple[torch.Tensor, dict[str, float]]:
    """MiDaS-style loss on Bx1xHxW (Ranftl et al. 2020): the target is normalised (median, mean absolute
    deviation), the prediction aligned to it by least-squares scale and shift, then L1 plus a multi-scale gradient
    matching term on the residual. `mask` (Bx1xHxW bool) marks pixels with valid depth."""
    mask = mask.bool()
    target_n = _normalise_depth(target, mask)
    aligned = align_scale_shift(pred, target_n, mask)
    w = mask.float()
    l1 = ((aligned - target_n).abs() * w).sum() / w.sum().clamp_min(1.0)
    grad = pred.new_zeros(())
    residual, wk = aligned - target_n, w
    for _ in range(scales):
        rx, ry = image_gradients(residual)
        mx = wk[..., :, 1:] * wk[..., :, :-1]
        my = wk[..., 1:, :] * wk[..., :-1, :]
        grad = grad + ((rx.abs() * mx).sum() + (ry.abs() * my).sum()) / (mx.sum() + my.sum()).clamp_min(1.0)
        residual = F.avg_pool2d(residual * wk, 2) / F.avg_pool2d(wk, 2).clamp_min(1e-6)
        wk = (F.avg_pool2d(wk, 2) > 0.99).float()
        if residual.shape[-1] < 4:
            break
    loss = l1 + gradient_weight * grad
    return loss, {"ssi_l1": l1.item(), "gradient": grad.item()}


def epsilon_loss(pred_noise: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """Denoising diffusion's simple loss (Ho et al. 2020): MSE between predicted and true noise."""
    return F.mse_loss(pred_noise.float(), noise.float())


# Channels of each codec image (albedo, normal, roughness, height) whose structure the predictor is asked for: the
# albedo's three, the normal's X and Y (Z is nearly constant and follows from them), one of the replicated scalars.
STRUCTURE_CHANNELS: tuple[tuple[int, ...], ...] = ((0, 1, 2), (0, 1), (0,), (0,))
STRUCTURE_BLUR = 5  # box blur edge (pixels) before correlating: a few pixels of residual warp should not count
FLAT_STD = 1e-3  # a truth channel flatter than this (in [-1, 1] units) has no structure to correlate with


def structure_loss(
    pred: list[torch.Tensor], true: list[torch.Tensor], normal_relief_std: float = 0.0
) -> tuple[torch.Tensor, dict[str, float]]:
    """1 - the blurred zero-lag correlation of predicted and true maps, per sample and channel, averaged per map and
    then over the maps: the structure measure `mate eval` leads with, made a loss. It does not care about contrast,
    so a hedging flat map scores the worst (1), where under L1 it is a strong minimum for low-contrast maps such as
    normals. Channels where the truth is flat (FLAT_STD) are left out; so are the normal's channels whose truth
    spreads less than `normal_relief_std` (a near-flat surface's faint relief: asked for its shape, the predictor
    learns to draw the albedo's pattern as relief; the L1 term alone then asks for faint normals there).

    pred, true: the four codec images (Bx3xHxW each, in `MapTensors.as_codec_images` order)."""
    per_map: list[torch.Tensor] = []
    metrics: dict[str, float] = {}
    names = ("albedo", "normal", "roughness", "height")
    for name, p, t, channels in zip(names, pred, true, STRUCTURE_CHANNELS, strict=True):
        x = _blur(p[:, list(channels)].float())
        y = _blur(t[:, list(channels)].float())
        x = x - x.mean(dim=(2, 3), keepdim=True)
        y = y - y.mean(dim=(2, 3), keepdim=True)
        sxx, syy = (x * x).mean(dim=(2, 3)), (y * y).mean(dim=(2, 3))
        corr = (x * y).mean(dim=(2, 3)) / torch.sqrt(sxx * syy + 1e-8)  # BxC
        valid = syy.sqrt() > (max(FLAT_STD, normal_relief_std) if name == "normal" else FLAT_STD)
        if not bool(valid.any()):
            continue
        ncc = corr[valid].mean()
        metrics[f"ncc_{name}"] = ncc.item()
        per_map.append(1 - ncc)
    if not per_map:
        return pred[0].new_zeros(()), metrics
    return torch.stack(per_map).mean(), metrics


def _blur(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, STRUCTURE_BLUR, stride=1, padding=STRUCTURE_BLUR // 2, count_include_pad=False)
