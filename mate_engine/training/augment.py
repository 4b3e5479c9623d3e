"""Augmentation of a diffusion training batch: the eight symmetries of the square and a swap of colour channels.

Each is a valid scene of its own, so the pair (photo, maps) stays a true pair: turning or mirroring the surface with
its lighting turns the photo and every map alike (the normals' tangent X/Y turned with them), and a permutation of
R, G, B applied to the photo and the albedo is the same material and light in permuted colours. The training set
holds few real materials (six in the shipped recipe); these multiply what the predictor sees of their layouts and
colours without a new render.

Works on the codec's images: each latent is decoded, transformed and encoded again, exact for the lossless
space-to-depth codec (a reshuffle of its pixels), two codec passes a step for a learned one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from mate_engine.models.codec import Codec

# Batch keys holding codec latents of a photo (condition, reference) and of the four maps, and the masks beside them.
PHOTO_KEYS = ("cond", "ref")
MASK_KEYS = ("cond_mask", "ref_mask")
MAPS_KEY = "latents"
COLOUR_PERMUTATIONS = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))


@dataclass(frozen=True)
class MapAugment:
    """Which augmentations a training batch gets, each drawn per sample."""

    dihedral: bool = False  # one of the 8 flips/turns of the square, uniformly
    colour_swap: bool = False  # one of the 6 orders of R, G, B for photo and albedo, uniformly

    @property
    def active(self) -> bool:
        return self.dihedral or self.colour_swap


NO_AUGMENT = MapAugment()
FULL_AUGMENT = MapAugment(dihedral=True, colour_swap=True)  # what `--augment` and the tiny preset draw


def dihedral(x: torch.Tensor, code: int) -> torch.Tensor:
    """One of the 8 symmetries of the square on a ...xHxW tensor (H = W): bit 0 mirrors left-right, bit 1
    top-bottom, bit 2 transposes (after the mirrors). Code 0 is the identity."""
    if code & 1:
        x = x.flip(-1)
    if code & 2:
        x = x.flip(-2)
    if code & 4:
        x = x.transpose(-1, -2)
    return x


def dihedral_normals(normal: torch.Tensor, code: int) -> torch.Tensor:
    """`dihedral` on a Bx3xHxW tangent-space normal image (OpenGL, +Y up the image), the vectors turned with the
    grid: a left-right mirror negates X, a top-bottom mirror negates Y, a transpose (which swaps the image's right
    and down directions) maps (X, Y) to (-Y, -X)."""
    n = dihedral(normal, code)
    nx, ny, nz = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    if code & 1:
        nx = -nx
    if code & 2:
        ny = -ny
    if code & 4:
        nx, ny = -ny, -nx
    return torch.cat([nx, ny, nz], dim=1)


def _per_sample(x: torch.Tensor, codes: list[int], fn: Callable[[torch.Tensor, int], torch.Tensor]) -> torch.Tensor:
    return torch.cat([fn(x[i : i + 1], c) for i, c in enumerate(codes)])


def _permute_colours(image: torch.Tensor, orders: list[tuple[int, int, int]]) -> torch.Tensor:
    """Bx3xHxW with sample i's channels in orders[i]."""
    return torch.cat([image[i : i + 1, list(order)] for i, order in enumerate(orders)])


def augment_batch(
    batch: dict[str, torch.Tensor], codec: Codec, augment: MapAugment, generator: torch.Generator
) -> dict[str, torch.Tensor]:
    """The batch with each sample turned/mirrored and its colours swapped as `augment` asks (new tensors; keys
    other than the latents, photos and masks pass through). Draws from `generator` only, so a resumed run draws the
    same. Latents BxCxhxw as `diffusion_objective.draw_crops` gives them; square crops only."""
    if not augment.active:
        return batch
    b = batch[MAPS_KEY].shape[0]
    codes = torch.randint(8, (b,), generator=generator).tolist() if augment.dihedral else [0] * b
    picks = torch.randint(len(COLOUR_PERMUTATIONS), (b,), generator=generator).tolist()
    orders = [COLOUR_PERMUTATIONS[p] if augment.colour_swap else (0, 1, 2) for p in picks]
    c = codec.latent_channels
    out = dict(batch)
    albedo, normal, roughness, height = (codec.decode(z) for z in torch.split(batch[MAPS_KEY], c, dim=1))
    albedo = _permute_colours(_per_sample(albedo, codes, dihedral), orders)
    normal = _per_sample(normal, codes, dihedral_normals)
    roughness, height = (_per_sample(m, codes, dihedral) for m in (roughness, height))
    out[MAPS_KEY] = torch.cat([codec.encode(m) for m in (albedo, normal, roughness, height)], dim=1)
    for key in PHOTO_KEYS:
        if key in batch:
            image = _permute_colours(_per_sample(codec.decode(batch[key]), codes, dihedral), orders)
            out[key] = codec.encode(image)
    for key in MASK_KEYS:
        if key in batch:
            out[key] = _per_sample(batch[key], codes, dihedral)
    return out
