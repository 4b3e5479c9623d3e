"""ExtractionPipeline: image + region -> rectified -> latents -> sampled -> MaterialMaps.

Interface fixed by the foundations (the CLI and the service worker call it). Stages, each timed and reported through
`progress(stage, step, total)`: rectifying (geometry), encoding (the condition latent z_c = E(I * m) and, in cached
mode, the reference U-Net's features), sampling (the denoising loop, one report per step), decoding (the four maps,
seamless when tileable, in windows when large), packaging (tensors to MaterialMaps and MaterialInfo).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import cv2
import numpy as np
import torch

from mate_engine.checkpoint import CheckpointInfo, load_codec, load_diffusion_model, resolve_checkpoint
from mate_engine.errors import Canceled, InputError
from mate_engine.extraction import CancelCheck, ExtractionResult, ExtractOptions, ProgressCallback, extraction_notes
from mate_engine.geometry.depth import DepthProvider
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import Rectified, rectify_request
from mate_engine.geometry.region import flat_fill_note
from mate_engine.highlights import HighlightRepair, repair_highlights
from mate_engine.maps import (
    MAP_NAMES,
    MaterialInfo,
    MaterialMaps,
    fill_outside,
    linear_to_srgb,
    normal_from_height,
    normalize_normals,
    region_mean_fill,
    seamless_maps,
    srgb_to_linear,
)
from mate_engine.models.codec import (
    Codec,
    MapTensors,
    SDVAECodec,
    decode_maps,
    encode_condition,
    output_square,
)
from mate_engine.models.depth_net import load_depth_provider
from mate_engine.models.dual_unet import DualUNet
from mate_engine.options import check_options as check_contract
from mate_engine.relief import PhotoRelief, read_relief
from mate_engine.runtime import flush_denormals
from mate_engine.sampling.sampler import SamplerSettings, sample
from mate_engine.sampling.tiling import decode_latents
from mate_engine.shading import (
    at_level,
    divide_out_shading,
    local_moments,
    masked_blur,
    matched_moments,
    standardised,
    typical_moments,
)

DECODE_MARGIN_PX = 64  # context decoded around each tile of a windowed decode (16 latent cells at 4x, 8 at 8x)


def resolve_device(device: str | None) -> torch.device:
    """ "cpu", "cuda", "cuda:N", or None/"auto" (CUDA when available). Asking for CUDA without it is an InputError."""
    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(str(device))
    except RuntimeError:
        raise InputError(f"{device!r} is not a device; use cpu or cuda", field="device") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError("CUDA is not available on this machine; use `device` cpu", field="device")
    if dev.type not in ("cpu", "cuda"):
        raise InputError(f"{device!r} is not supported; use cpu or cuda", field="device")
    return dev


class _StageClock:
    """Times the stages and reports them; `timings_ms` is what material.json records."""

    def __init__(self, progress: ProgressCallback | None, should_cancel: CancelCheck | None, sync: bool) -> None:
        self.progress = progress
        self.should_cancel = should_cancel
        self.sync = sync  # wait for CUDA before reading the clock, so stages are not charged each other's work
        self.timings_ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str, total: int = 1) -> Iterator[None]:
        if self.should_cancel is not None and self.should_cancel():
            raise Canceled(f"canceled before {name}")
        self.report(name, 0, total)
        start = time.perf_counter()
        yield
        if self.sync:
            torch.cuda.synchronize()
        self.timings_ms[name] = (time.perf_counter() - start) * 1000.0
        if name != "sampling":  # sampling reports each step itself
            self.report(name, 1, 1)

    def report(self, stage: str, step: int, total: int) -> None:
        if self.progress is not None:
            self.progress(stage, step, total)


@dataclass(frozen=True)
class OutputFrame:
    """The rectified photo in the output's frame at the output's edge (`ExtractionPipeline.condition_tensors`), what
    the albedo's post-processing compares against: computed once per extraction."""

    photo: np.ndarray  # SxSx3 float64 in [0, 1]
    region: np.ndarray  # SxS bool: the region (the whole square for a filled tileable output)

    @cached_property
    def relief(self) -> PhotoRelief:
        """The classical baseline's reading of the photo over the region (`relief.read_relief`, not wrapping:
        the de-lit photo and its relief), made once for the albedo's and the normals' use of it."""
        return read_relief(fill_outside(self.photo, self.region), self.region, tileable=False)

    @classmethod
    def of(cls, image: torch.Tensor, mask: torch.Tensor) -> OutputFrame:
        """From `condition_tensors`' (1x3xSxS, 1x1xSxS)."""
        photo = image[0].permute(1, 2, 0).cpu().numpy().astype(np.float64)
        return cls(photo=photo, region=mask[0, 0].cpu().numpy() > 0.5)


def photo_detail_albedo(albedo: np.ndarray, frame: OutputFrame, detail_sigma_px: float, tileable: bool) -> np.ndarray:
    """HxWx3 albedo whose change of the photo (`frame`, in the output's frame) is blurred at `detail_sigma_px` over
    the region, so the finest detail is the photo's: the predictor's corrections at its latent cells' own scale
    (4 px) are mostly block noise. Outside the region, the albedo as made."""
    photo, region = frame.photo, frame.region
    change = np.where(region[..., None], albedo - photo, 0.0)
    smooth = np.stack(
        [masked_blur(change[..., c], region, detail_sigma_px, tileable) for c in range(3)],
        axis=-1,
    )
    out = np.where(region[..., None], np.clip(photo + smooth, 0.0, 1.0), albedo)
    return out.astype(albedo.dtype)


def delit_albedo(albedo: np.ndarray, frame: OutputFrame, shading_sigma: float, tileable: bool) -> np.ndarray:
    """HxWx3 albedo with the large-scale shading the model left in it divided out (mate_engine.shading), blurred at
    `shading_sigma` times the edge over the region (`frame`'s; all of it, wrapping around, when tileable)."""
    mask = None if tileable else frame.region
    return divide_out_shading(albedo, mask, shading_sigma * albedo.shape[0], wrap=tileable)


def finished_albedo(
    albedo: np.ndarray,
    frame: OutputFrame,
    tileable: bool,
    shading_sigma: float | None,
    detail_sigma_px: float | None,
) -> np.ndarray:
    """The model's HxWx3 albedo post-processed as an extraction ships it: the photo's detail below
    `detail_sigma_px`, then the de-lighting at `shading_sigma` (docs/TRAINING.md, "Albedo de-lighting" and "Photo
    detail"); a step whose setting is None is skipped."""
    if detail_sigma_px is not None:
        albedo = photo_detail_albedo(albedo, frame, detail_sigma_px, tileable)
    if shading_sigma is not None:
        albedo = delit_albedo(albedo, frame, shading_sigma, tileable)
    return albedo


def _slopes(normal: np.ndarray) -> np.ndarray:
    """HxWx2: the surface's slopes (x / z, y / z) of HxWx3 unit normals."""
    return normal[..., :2] / np.maximum(normal[..., 2:3], 1e-6)


def photo_albedo(albedo: np.ndarray, frame: OutputFrame, weight: float) -> np.ndarray:
    """HxWx3 albedo (sRGB) mixed with the frame's photo de-lit as the classical baseline de-lights it (its
    large-scale luminance over the region divided out: `OutputFrame.relief`), by `weight` (1: the de-lit photo
    alone). The model's own de-lighting is finer (`delit_albedo`) and takes a material's broad changes of colour
    for light; the photo's keeps them (docs/TRAINING.md, "Albedo mixed with the de-lit photo")."""
    if weight == 0.0:
        return albedo
    photo = linear_to_srgb(frame.relief.albedo_linear.astype(np.float32))
    return ((1.0 - weight) * albedo + weight * photo).astype(albedo.dtype)


def photo_structure_albedo(albedo: np.ndarray, frame: OutputFrame, sigma: float, weight: float = 1.0) -> np.ndarray:
    """HxWx3 albedo (sRGB) mixed, by `weight` (1: it alone), with one whose structure is the frame's photo's and
    whose level and contrast are the model's typical ones over the region. Each channel of the photo, in linear
    light, is standardised over the region within a Gaussian of `sigma` times the edge and put back at its own
    typical local mean and spread (`shading.restandardised`): light that scales or adds to the photo slowly drops
    out, and the photo's tone curve stays its own. Then one affine map per channel, in display values, gives it the
    level and contrast the same structure has at the mean over the region of `albedo`'s local mean and spread
    (`shading.typical_moments`, `shading.matched_moments`): the material's colour and contrast are the model's
    reading, which does not follow the exposure. Set in linear light instead, a level far from the photo's own
    bends the structure's tones through the sRGB curve; the model's local level costs structure on every held-out
    material (docs/TRAINING.md, "The photo's structure at the model's level").
    Not wrapping around, even for a tileable output: the photo does not tile (the seam step after this makes the
    output tile). Outside the region, the albedo as made."""
    region, blur_px = frame.region, sigma * albedo.shape[0]
    photo = srgb_to_linear(frame.photo)
    level = typical_moments(local_moments(srgb_to_linear(np.clip(albedo, 0.0, 1.0)), region, blur_px), region)
    structure, own_level = standardised(photo, region, blur_px)  # the photo's blurs, once for both levels
    at_model = linear_to_srgb(at_level(structure, level).astype(np.float32))
    own = linear_to_srgb(at_level(structure, own_level).astype(np.float32))
    structured_srgb = np.clip(matched_moments(own, at_model, region), 0.0, 1.0)
    structured = (1.0 - weight) * albedo + weight * structured_srgb
    return np.where(region[..., None], structured, albedo).astype(albedo.dtype)


def photo_relief_normals(normal: np.ndarray, frame: OutputFrame, weight: float) -> np.ndarray:
    """HxWx3 unit normals whose slopes are the model's mixed with the photo's own relief by `weight` (1: the
    photo's alone), at the model's mean tilt over the region. The photo's relief is the classical baseline's reading
    of it (mate_engine.relief: the band-pass of the de-lit log luminance, as height) on the frame's photo; only its
    direction field is taken, so how steep the normals are stays the model's (docs/TRAINING.md, "Normals from the
    photo's shading")."""
    region = frame.region
    photo = normal_from_height(frame.relief.height, 1.0, wrap=False)
    head, relief = _slopes(normal), _slopes(photo)

    def mean_tilt(slopes: np.ndarray) -> float:
        return float(np.hypot(slopes[..., 0], slopes[..., 1])[region].mean())

    tilt = mean_tilt(head)
    mixed = (1.0 - weight) * head + weight * relief * (tilt / max(mean_tilt(relief), 1e-9))
    mixed *= tilt / max(mean_tilt(mixed), 1e-9)
    return normalize_normals(np.concatenate([mixed, np.ones_like(mixed[..., :1])], axis=-1))


class ExtractionPipeline:
    """Loads a checkpoint once; `run` serves many extractions (not concurrently: one pipeline per worker)."""

    def __init__(
        self,
        model: DualUNet,
        codec: Codec,
        checkpoint: CheckpointInfo,
        codec_id: str = "",
        depth_provider: DepthProvider | None = None,
        reference_size: int | None = None,
    ) -> None:
        self.model = model.eval()
        self.codec = codec.eval()
        self.checkpoint = checkpoint
        self.codec_id = codec_id
        self.depth_provider = depth_provider
        inference = checkpoint.config.get("inference", {})
        self.reference_size = int(reference_size or inference.get("reference_size", 256))
        # The blur of the shading divided out of the albedo, as a fraction of the output's edge; None: left as made.
        # Calibrated per model on held-out photos (docs/TRAINING.md, "Albedo de-lighting").
        sigma = inference.get("albedo_shading_sigma")
        self.albedo_shading_sigma = None if sigma is None else float(sigma)
        # Pixels: the albedo's change of the photo is kept to scales above this Gaussian blur; finer detail is the
        # photo's own (docs/TRAINING.md, "Photo detail"). None: the albedo as made.
        detail = inference.get("albedo_detail_sigma_px")
        self.albedo_detail_sigma_px = None if detail is None else float(detail)
        # The share of the normals' slopes taken from the photo's own relief (`photo_relief_normals`); None: the
        # model's normals as made. Chosen per model on held-out photos (docs/TRAINING.md).
        relief = inference.get("normal_photo_weight")
        self.normal_photo_weight = None if relief is None else float(relief)
        # The share of the albedo taken from the de-lit photo (`photo_albedo`), after the albedo's own
        # post-processing; None: the model's albedo alone. Chosen per model on held-out photos (docs/TRAINING.md).
        photo_share = inference.get("albedo_photo_weight")
        self.albedo_photo_weight = None if photo_share is None else float(photo_share)
        # The albedo's structure taken from the photo, standardised at this blur (a fraction of the output's edge),
        # at the model's typical level and contrast (`photo_structure_albedo`), after the steps above; None: not done.
        structure = inference.get("albedo_structure_sigma")
        self.albedo_structure_sigma = None if structure is None else float(structure)
        # Its share of the albedo (1 when unset: the structured albedo alone); the rest is the albedo as it was.
        # None without the step, so material.json does not record a share of a step that did not run.
        share = inference.get("albedo_structure_weight", 1.0)
        self.albedo_structure_weight = None if structure is None else float(share)
        # The maps a windowed predictor takes from one pass over the whole frame (`SamplerSettings`); empty: none.
        self.predictor_whole_frame = whole_frame_maps(inference.get("predictor_whole_frame", []))
        if codec.latent_channels != model.config.latent_channels:
            raise InputError(
                f"the codec has {codec.latent_channels} latent channels but the model was trained on "
                f"{model.config.latent_channels}; use the codec the checkpoint names",
                field="codec",
            )

    @classmethod
    def load(
        cls,
        checkpoint: str | os.PathLike[str] | None = None,
        device: str = "cpu",
        *,
        codec: str | os.PathLike[str] | None = None,
        depth_model: str | os.PathLike[str] | None = None,
        depth_provider: DepthProvider | None = None,
        half: bool | None = None,
    ) -> ExtractionPipeline:
        """Load from a checkpoint folder (None: the shipped default under mate_engine/weights/).

        codec: a folder that replaces the checkpoint's codec (a diffusers AutoencoderKL such as SD v1.4's `vae`, or a
        MatE codec checkpoint). depth_model: a transformers depth model folder or "builtin", used when a request has
        no depth map (depth_provider: an object instead). half: fp16 U-Nets (default: on CUDA)."""
        flush_denormals()
        dev = resolve_device(device)
        folder = resolve_checkpoint(checkpoint)
        dtype = torch.float16 if (dev.type == "cuda" if half is None else half) else torch.float32
        model, info = load_diffusion_model(folder, dev, dtype)
        if codec is not None:
            codec_model, codec_id = _load_codec_folder(codec)
        else:
            codec_model, codec_id = load_codec(info.config["codec"], folder)
        # The codec stays in float32: decoders are the part most prone to fp16 overflow, and cost little.
        codec_model = codec_model.to(dev)
        provider = depth_provider if depth_provider is not None else load_depth_provider(depth_model)
        return cls(model, codec_model, info, codec_id, provider)

    @property
    def device(self) -> torch.device:
        return self.model.device

    @property
    def size_multiple(self) -> int:
        """Output edges must be multiples of this: the codec's factor times the U-Net's."""
        return int(self.codec.downsample_factor) * self.model.config.downsample_factor

    # -- checks -----------------------------------------------------------------------------------------------

    def check_options(self, options: ExtractOptions) -> None:
        """Every option in the contract's range, or an InputError naming it (before any work is done); `size` also
        a multiple of this model's granularity (mate_engine.options explains the one rule)."""
        check_contract(dataclasses.asdict(options), model_multiple=self.size_multiple)

    # -- stages -----------------------------------------------------------------------------------------------

    def condition_tensors(
        self, rectified: Rectified, reference_size: int, tileable: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The rectified texture and mask in the output's frame (`codec.output_square`: letterboxed to a centred
        square as in training, or a filled region's centred square when tileable), resized so the edge is
        `reference_size` (a multiple of the codec's factor): (1x3xHxW [0, 1], 1x1xHxW [0, 1]) on the device."""
        square_image, square_mask = output_square(rectified.image, rectified.mask, tileable)
        h, w = square_mask.shape
        f = int(self.codec.downsample_factor)
        scale = reference_size / max(h, w)
        rh, rw = (max(f, round(v * scale / f) * f) for v in (h, w))
        image = cv2.resize(square_image, (rw, rh), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(square_mask.astype(np.float32), (rw, rh), interpolation=cv2.INTER_AREA)
        image_t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None]  # 1x3xHxW
        mask_t = torch.from_numpy(np.ascontiguousarray(mask))[None, None]  # 1x1xHxW
        return image_t.to(self.device), mask_t.to(self.device)

    def latent_window(self, options: ExtractOptions) -> tuple[int | None, int]:
        """(window, overlap) in latent cells, multiples of the U-Net's factor; window None: one pass."""
        if options.window is None:
            return None, 0
        align = self.model.config.downsample_factor
        window = max(align, options.window // int(self.codec.downsample_factor) // align * align)
        return window, max(align, window // 8 // align * align)

    def strength(self, options: ExtractOptions) -> float:
        """The share of the schedule run: the option's with a predictor to refine; without one the maps themselves
        are sampled, from pure noise (1)."""
        return float(options.strength) if self.model.config.has_predictor else 1.0

    def sampler_settings(self, options: ExtractOptions) -> SamplerSettings:
        window, overlap = self.latent_window(options)
        return SamplerSettings(
            scheduler=options.scheduler,
            steps=options.steps,
            guidance=float(options.guidance),
            tileable=options.tileable,
            window=window,
            strength=self.strength(options),
            overlap=overlap,
            predictor_whole_frame=self.predictor_whole_frame,
        )

    def decode(self, latents: torch.Tensor, options: ExtractOptions) -> MapTensors:
        """1x(4C)xhxw -> the four maps, seamless when tileable, in windows when larger than the window."""
        window, overlap = self.latent_window(options)
        latents = latents.to(self.device, torch.float32)
        margin = max(4, DECODE_MARGIN_PX // int(self.codec.downsample_factor))
        return decode_maps(
            self.codec,
            latents,
            lambda z: decode_latents(self.codec, z, options.tileable, window, overlap=overlap, margin=margin),
        )

    def output_frame(self, rectified: Rectified, options: ExtractOptions) -> OutputFrame:
        """The rectified photo and its region in the output's frame, at the output's size."""
        return OutputFrame.of(*self.condition_tensors(rectified, options.size, options.tileable))

    def finished_maps(self, maps: MaterialMaps, frame: OutputFrame, tileable: bool) -> MaterialMaps:
        """The decoded maps post-processed as an extraction ships them, in this order: the albedo's own
        de-lighting and photo detail, its mix with the de-lit photo, its structure from the photo, the normals'
        direction from the photo's relief (each step the checkpoint's setting asks for), then the seam across the
        wrap when tileable and the region's mean outside it. `maps` itself is left as it is."""
        maps = dataclasses.replace(maps)
        maps.albedo = finished_albedo(
            maps.albedo, frame, tileable, self.albedo_shading_sigma, self.albedo_detail_sigma_px
        )
        if self.albedo_photo_weight is not None:
            maps.albedo = photo_albedo(maps.albedo, frame, self.albedo_photo_weight)
        if self.albedo_structure_sigma is not None and self.albedo_structure_weight is not None:
            maps.albedo = photo_structure_albedo(
                maps.albedo, frame, self.albedo_structure_sigma, self.albedo_structure_weight
            )
        if self.normal_photo_weight is not None:
            maps.normal = photo_relief_normals(maps.normal, frame, self.normal_photo_weight)
        if tileable:
            maps = seamless_maps(maps, frame.region)
        return region_mean_fill(maps, frame.region)

    def engine_record(
        self,
        options: ExtractOptions,
        rectified: Rectified,
        highlights: HighlightRepair,
        region_share: float,
        tile_note: str | None,
        notes: list[str],
    ) -> dict[str, Any]:
        """material.json's `engine` record of one extraction: the sampler's and post-processing's settings, the
        highlight repair, the rectification and the notes (`extraction_notes`)."""
        return {
            "engine": "diffusion",
            "scheduler": options.scheduler,
            "guidance": float(options.guidance),
            "strength": self.strength(options),
            "albedo_shading_sigma": self.albedo_shading_sigma,
            "albedo_detail_sigma_px": self.albedo_detail_sigma_px,
            "normal_photo_weight": self.normal_photo_weight,
            "albedo_photo_weight": self.albedo_photo_weight,
            "albedo_structure_sigma": self.albedo_structure_sigma,
            "albedo_structure_weight": self.albedo_structure_weight,
            "predictor_whole_frame": list(self.predictor_whole_frame),
            "region_share": round(region_share, 4),
            "tile_note": tile_note,
            "notes": notes,
            "highlights": highlights.record(),
            "reference_mode": self.model.config.reference_mode,
            "rectify": rectified.record(),
            "device": str(self.device),
        }

    @torch.no_grad()
    def run(
        self,
        request: RectifyRequest,
        options: ExtractOptions,
        progress: ProgressCallback | None = None,
        should_cancel: CancelCheck | None = None,
        *,
        image_sha256: str | None = None,
    ) -> ExtractionResult:
        """One extraction. `image_sha256`: the hash of the uploaded file's bytes (else the decoded pixels')."""
        self.check_options(options)
        clock = _StageClock(progress, should_cancel, sync=self.device.type == "cuda")
        with clock.stage("rectifying"):
            rectified = rectify_request(request, depth_provider=self.depth_provider)
            highlights = repair_highlights(rectified.image, rectified.mask, enabled=options.fill_highlights)
            photo = dataclasses.replace(rectified, image=highlights.condition)  # what the model is shown
            read = dataclasses.replace(rectified, image=highlights.image)  # what the maps' post-processing reads
        with clock.stage("encoding"):
            image, mask = self.condition_tensors(photo, options.reference_size or self.reference_size, options.tileable)
            z_c, latent_mask = encode_condition(self.codec, image, mask)
            latent_edge = options.size // int(self.codec.downsample_factor)
            out_image, out_mask = self.condition_tensors(photo, options.size, options.tileable)
            # what the albedo's post-processing compares against and the normals' relief is read from: the model's
            # condition itself unless a glow was taken out
            if highlights.condition is highlights.image:
                frame = OutputFrame.of(out_image, out_mask)
            else:
                frame = OutputFrame.of(*self.condition_tensors(read, options.size, options.tileable))
            concat_latent, concat_mask = None, None
            if self.model.config.concat_reference:  # the condition at the output's own size, not a resized latent
                concat_latent, concat_mask = encode_condition(self.codec, out_image, out_mask)
        with clock.stage("sampling", options.steps):
            latents = sample(
                self.model,
                z_c,
                latent_mask,
                (latent_edge, latent_edge),
                self.sampler_settings(options),
                torch.Generator("cpu").manual_seed(options.seed),  # CPU noise: one seed, one result on any device
                on_step=lambda i, n: clock.report("sampling", i, n),
                should_cancel=should_cancel,
                concat_latent=concat_latent,
                concat_mask=concat_mask,
            )
        with clock.stage("decoding"):
            tensors = self.decode(latents, options)
        with clock.stage("packaging"):
            maps = self.finished_maps(_to_material_maps(tensors), frame, options.tileable)
            region_share = float(frame.region.mean())  # of the output's frame
            tile_note = flat_fill_note(region_share, options.tileable)
            notes = extraction_notes(rectified, highlights.note, tile_note)
            info = MaterialInfo(
                seed=options.seed,
                steps=options.steps,
                tileable=options.tileable,
                normal_convention=options.normal_convention,
                model={**self.checkpoint.model_record(), "codec": self.codec_id},
                image_sha256=image_sha256 or hashlib.sha256(np.ascontiguousarray(request.image).tobytes()).hexdigest(),
                extra={"engine": self.engine_record(options, rectified, highlights, region_share, tile_note, notes)},
            )
        info.timings_ms = dict(clock.timings_ms)
        return ExtractionResult(maps=maps, rectified=rectified, info=info, notes=notes)


def whole_frame_maps(names: list[str]) -> tuple[str, ...]:
    """A checkpoint's `inference.predictor_whole_frame`, checked: names of maps.MAP_NAMES (else an InputError about
    the checkpoint, as every other problem of its config is)."""
    unknown = [n for n in names if n not in MAP_NAMES]
    if unknown:
        raise InputError(
            f"the config's predictor_whole_frame names unknown maps {unknown}; known: {', '.join(MAP_NAMES)}",
            field="checkpoint",
        )
    return tuple(names)


def _load_codec_folder(folder: str | os.PathLike[str]) -> tuple[Codec, str]:
    """A codec folder given by the user: a MatE codec checkpoint, else a diffusers AutoencoderKL."""
    from pathlib import Path

    from mate_engine.checkpoint import CHECKPOINT_FORMAT

    path = Path(folder)
    config = path / "config.json"
    if config.is_file() and CHECKPOINT_FORMAT in config.read_text():
        return load_codec({"kind": "small_autoencoder", "path": str(path)})
    codec = SDVAECodec.from_folder(path)
    return codec, str(codec.path)


def _to_material_maps(tensors: MapTensors) -> MaterialMaps:
    """Batch-1 tensors -> MaterialMaps in maps.py's conventions: normals unit length, scalars clamped to [0, 1]."""

    def hwc(t: torch.Tensor) -> np.ndarray:
        return t[0].permute(1, 2, 0).float().cpu().numpy()

    return MaterialMaps(
        albedo=np.clip(hwc(tensors.albedo), 0.0, 1.0),
        normal=normalize_normals(hwc(tensors.normal)),
        roughness=np.clip(hwc(tensors.roughness)[..., 0], 0.0, 1.0),
        height=np.clip(hwc(tensors.height)[..., 0], 0.0, 1.0),
    )
