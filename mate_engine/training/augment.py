"""Augmentation of a diffusion training batch: the eight symmetries of the square, a swap of colour channels, a
smooth variation of the albedo, and a foreshortening (`training/foreshorten.py`).

Each is a valid scene of its own, so the pair (photo, maps) stays a true pair: turning or mirroring the surface with
its lighting turns the photo and every map alike (the normals' tangent X/Y turned with them), and a permutation of
R, G, B applied to the photo and the albedo is the same material and light in permuted colours. The training set
holds few real materials (six in the shipped recipe); these multiply what the predictor sees of their layouts and
colours without a new render.

The albedo variation multiplies the albedo and the photo alike, in linear light, by one smooth random field over the
sample's whole frame (the crop's window of it for the crop, all of it for the reference): faded patches, stains and
weathering, which the real training materials barely have. That is exact for the diffusely reflected light and
scales a highlight with the albedo beneath it, so a bright patch in the photo is no longer always a highlight to
remove. Measured without a gain (docs/TRAINING.md, "What would close the gap"): off by default.

Works on the codec's images: each latent is decoded, transformed and encoded again, exact for the lossless
space-to-depth codec (a reshuffle of its pixels), two codec passes a step for a learned one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from mate_engine.models.codec import Codec
from mate_engine.synth.film import linear_to_srgb, srgb_to_linear
from mate_engine.training import foreshorten as fs

# Batch keys holding codec latents of a photo (condition, reference) and of the four maps, and the masks beside them.
PHOTO_KEYS = ("cond", "ref")
MASK_KEYS = ("cond_mask", "ref_mask")
MAPS_KEY = "latents"
COLOUR_PERMUTATIONS = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))
CROP_ORIGIN_KEY = "crop_origin"  # Bx2 (y, x) of each crop in its frame, latent cells (diffusion_objective.draw_crops)
FRAME_KEY = "frame_cells"  # Bx2 (h, w): the frame's edges in latent cells, where the crops were cut
# The albedo variation: the share of samples that get one, the field's knots across the frame (drawn per sample:
# patches from a third to a twelfth of the frame) and its colour's spread beside its brightness's.
ALBEDO_VARIATION_SHARE = 0.5
ALBEDO_VARIATION_KNOTS = (3, 12)
ALBEDO_VARIATION_CHROMA = 0.25
FORESHORTEN_SHARE = 0.5  # the share of samples squeezed (the others keep the crop as rectified)


@dataclass(frozen=True)
class MapAugment:
    """Which augmentations a training batch gets, each drawn per sample."""

    dihedral: bool = False  # one of the 8 flips/turns of the square, uniformly
    colour_swap: bool = False  # one of the 6 orders of R, G, B for photo and albedo, uniformly
    albedo_variation: float = 0.0  # spread (std of the log gain) of a smooth field on albedo and photo; 0: none
    foreshorten: float = 0.0  # strongest squeeze, 1 - its smallest scale (0.5: down to half); 0: none

    @property
    def active(self) -> bool:
        return self.dihedral or self.colour_swap or self.albedo_variation > 0 or self.foreshorten > 0

    def source_cells(self, crop_cells: int) -> int:
        """The window to draw for a crop of `crop_cells` (larger when foreshortening reads beyond the crop)."""
        return fs.source_cells(crop_cells, self.foreshorten) if self.foreshorten > 0 else crop_cells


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


def variation_field(edge_px: int, spread: float, generator: torch.Generator, knots: int | None = None) -> torch.Tensor:
    """A smooth positive 3 x edge_px x edge_px gain field: log gains at knots x knots points over the frame (a
    shared brightness of std `spread`, each channel's colour of std `spread * ALBEDO_VARIATION_CHROMA`),
    interpolated bicubically. Draws from `generator` only."""
    if knots is None:
        low, high = ALBEDO_VARIATION_KNOTS
        knots = int(torch.randint(low, high + 1, (1,), generator=generator))
    brightness = torch.randn(1, 1, knots, knots, generator=generator) * spread
    colour = torch.randn(1, 3, knots, knots, generator=generator) * spread * ALBEDO_VARIATION_CHROMA
    log_gain = F.interpolate(brightness + colour, size=(edge_px, edge_px), mode="bicubic", align_corners=True)
    return log_gain[0].exp()


def _with_gain(image: torch.Tensor, gain: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """A 3xHxW codec image ([-1, 1], sRGB) times `gain` (3xHxW) in linear light; with a 1xHxW pixel mask only where
    it is set (the masked-out condition is zero and stays so)."""
    lit = linear_to_srgb(srgb_to_linear((image + 1) / 2) * gain) * 2 - 1
    return lit if mask is None else torch.where(mask > 0, lit, image)


def _pixel_mask(image: torch.Tensor, cell_mask: torch.Tensor, factor: int) -> torch.Tensor:
    """1xHxW: the pixels of a masked condition (image * mask) that lie in its region: in a latent cell the mask
    touches, and not exactly zero, the value a masked-out pixel holds."""
    cells = F.interpolate(cell_mask[None], scale_factor=factor, mode="nearest")[0]
    return ((cells > 0) & (image != 0).any(dim=0, keepdim=True)).float()


def _vary_albedo(
    batch: dict[str, torch.Tensor], codec: Codec, albedo: torch.Tensor, spread: float, generator: torch.Generator
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The albedo variation on a batch in its drawn orientation: the new albedo (Bx3xHxW codec images) and the
    photos' new latents. Each sample's field spans its frame (FRAME_KEY); the crop (CROP_ORIGIN_KEY) takes its
    window, the reference (whole frame, any edge) all of it resized."""
    f = codec.downsample_factor
    frame_h, frame_w = (int(v) for v in batch[FRAME_KEY][0])
    if frame_h != frame_w:
        raise ValueError("the albedo variation needs square frames")
    edge_px = frame_h * f
    b = albedo.shape[0]
    picked = (torch.rand(b, generator=generator) < ALBEDO_VARIATION_SHARE).tolist()
    photos = {key: codec.decode(batch[key]) for key in PHOTO_KEYS if key in batch}
    new_albedo = albedo.clone()
    for i in range(b):
        if not picked[i]:
            continue
        field = variation_field(edge_px, spread, generator)
        y, x = (int(v) * f for v in batch[CROP_ORIGIN_KEY][i])
        h, w = albedo.shape[-2:]
        new_albedo[i] = _with_gain(albedo[i], field[:, y : y + h, x : x + w])
        if "cond" in photos:
            cond = photos["cond"][i]
            mask = _pixel_mask(cond, batch["cond_mask"][i], f)
            photos["cond"][i] = _with_gain(cond, field[:, y : y + h, x : x + w], mask)
        if "ref" in photos:
            ref = photos["ref"][i]
            whole = F.interpolate(field[None], size=ref.shape[-2:], mode="area")[0]
            photos["ref"][i] = _with_gain(ref, whole, _pixel_mask(ref, batch["ref_mask"][i], f))
    return new_albedo, {key: codec.encode(image) for key, image in photos.items()}


def _foreshorten(
    maps: list[torch.Tensor],
    cond: torch.Tensor,
    cond_mask: torch.Tensor,
    factor: int,
    crop_cells: int,
    strongest: float,
    generator: torch.Generator,
) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Windows (maps: four Bx3xSxS codec images; cond Bx3xSxS; cond_mask Bx1x(S/f)x(S/f) cells) cut to crops of
    crop_cells: FORESHORTEN_SHARE of the samples squeezed alike by a scale drawn in [1 - strongest, 1] along a
    direction drawn in [0, pi), the others centre-cut. Normals renormalised after the resampling."""
    crop_px, source_px = crop_cells * factor, cond.shape[-1]
    b = cond.shape[0]
    picked = (torch.rand(b, generator=generator) < FORESHORTEN_SHARE).tolist()
    scales = (1 - strongest * torch.rand(b, generator=generator)).tolist()
    thetas = (math.pi * torch.rand(b, generator=generator)).tolist()
    pixel_mask = F.interpolate(cond_mask, scale_factor=factor, mode="nearest")
    images = [*maps, cond, pixel_mask]
    out: list[list[torch.Tensor]] = [[] for _ in images]
    for i in range(b):
        if picked[i]:
            grid = fs.squeeze_grid(fs.squeeze_matrix(scales[i], thetas[i]), crop_px, source_px)
            cut = [fs.squeeze(x[i : i + 1], grid) for x in images]
        else:
            cut = [fs.centre(x[i : i + 1], crop_px) for x in images]
        for slot, x in zip(out, cut, strict=True):
            slot.append(x)
    albedo, normal, roughness, height, photo, mask_px = (torch.cat(x) for x in out)
    normal = F.normalize(normal, dim=1)
    return [albedo, normal, roughness, height], photo, F.avg_pool2d(mask_px, factor)


def augment_batch(
    batch: dict[str, torch.Tensor],
    codec: Codec,
    augment: MapAugment,
    generator: torch.Generator,
    crop_cells: int | None = None,
) -> dict[str, torch.Tensor]:
    """The batch with each sample's albedo varied, foreshortened, then turned/mirrored and its colours swapped as
    `augment` asks (new tensors; keys other than the latents, photos and masks pass through). Draws from
    `generator` only, so a resumed run draws the same. Latents BxCxhxw as `diffusion_objective.draw_crops` gives
    them (the albedo variation needs its crop origins); square crops only. With foreshortening the crops are the
    larger windows of `augment.source_cells(crop_cells)`, and come out crop_cells a side."""
    if not augment.active:
        return batch
    b = batch[MAPS_KEY].shape[0]
    codes = torch.randint(8, (b,), generator=generator).tolist() if augment.dihedral else [0] * b
    picks = torch.randint(len(COLOUR_PERMUTATIONS), (b,), generator=generator).tolist()
    orders = [COLOUR_PERMUTATIONS[p] if augment.colour_swap else (0, 1, 2) for p in picks]
    c = codec.latent_channels
    out = dict(batch)
    albedo, normal, roughness, height = (codec.decode(z) for z in torch.split(batch[MAPS_KEY], c, dim=1))
    if augment.albedo_variation > 0:
        albedo, varied = _vary_albedo(batch, codec, albedo, augment.albedo_variation, generator)
        batch = {**batch, **varied}
    if augment.foreshorten > 0:
        if crop_cells is None:
            raise ValueError("foreshortening needs the crop's size")
        source = batch[MAPS_KEY].shape[-1]
        maps, photo, mask = _foreshorten(
            [albedo, normal, roughness, height], codec.decode(batch["cond"]), batch["cond_mask"],
            codec.downsample_factor, crop_cells, augment.foreshorten, generator,
        )  # fmt: skip
        albedo, normal, roughness, height = maps
        batch = {**batch, "cond": codec.encode(photo), "cond_mask": mask}
        if CROP_ORIGIN_KEY in batch:
            out[CROP_ORIGIN_KEY] = batch[CROP_ORIGIN_KEY] + (source - crop_cells) // 2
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
