"""The denoising loop, written out once: a diffusers scheduler chosen by name around the dual U-Net.

Per step: check for cancellation; (tileable) roll the latent by a random offset; predict the noise of the main U-Net
(over windows when the latent is larger than one, with classifier-free guidance when asked); roll the prediction
back; let the scheduler step; report progress. The reference's features are computed once before the loop in
`cached` mode, inside it at each step's timestep in `per_step` mode.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from diffusers import (
    DDIMScheduler,
    DDPMScheduler,
    DPMSolverMultistepScheduler,
    EulerAncestralDiscreteScheduler,
    EulerDiscreteScheduler,
    HeunDiscreteScheduler,
    PNDMScheduler,
    UniPCMultistepScheduler,
)

from mate_engine.errors import Canceled
from mate_engine.maps import MAP_NAMES
from mate_engine.models.dual_unet import DualUNet, NoiseScheduleConfig, ReferenceFeatures
from mate_engine.sampling.tiling import blend_windows, circular_padding, random_shift, roll, torus_windows, unroll

SCHEDULERS: dict[str, Any] = {
    "ddim": DDIMScheduler,
    "ddpm": DDPMScheduler,
    "euler": EulerDiscreteScheduler,
    "euler_a": EulerAncestralDiscreteScheduler,
    "heun": HeunDiscreteScheduler,
    "dpm++": DPMSolverMultistepScheduler,
    "unipc": UniPCMultistepScheduler,
    "pndm": PNDMScheduler,
}

StepCallback = Callable[[int, int], None]  # (step done, total)
CancelCheck = Callable[[], bool]


def make_scheduler(name: str, schedule: NoiseScheduleConfig) -> Any:
    """A diffusers scheduler by name (see SCHEDULERS) for the model's noise schedule. "trailing" timestep spacing,
    so few-step sampling starts from pure noise; no sample clipping (latents are not bounded)."""
    if name not in SCHEDULERS:
        raise ValueError(f"unknown scheduler {name!r}; choose one of {', '.join(SCHEDULERS)}")
    cls = SCHEDULERS[name]
    options: dict[str, Any] = {
        **schedule.diffusers_config(),
        "timestep_spacing": "trailing",
        "clip_sample": False,
        "set_alpha_to_one": False,
    }
    accepted = inspect.signature(cls.__init__).parameters
    return cls(**{k: v for k, v in options.items() if k in accepted})


@dataclass
class SamplerSettings:
    """How to sample; the pipeline fills it from ExtractOptions."""

    scheduler: str = "ddim"
    steps: int = 20
    guidance: float = 1.0  # classifier-free guidance scale; 1: conditional only (no unconditional pass)
    tileable: bool = True  # noise rolling (and circular padding, below)
    circular_unet: bool = True  # tileable, one window: the main U-Net pads circularly (it then works on a torus)
    window: int | None = None  # latent window edge for windowed denoising; None: the whole latent at once
    overlap: int = 8  # latent cells shared by neighbouring windows (blended with a ramp)
    eta: float = 0.0  # DDIM's stochasticity (0: deterministic)
    # How much of the schedule the loop runs, SDEdit-style (Meng et al. 2022): the last `strength` of the steps,
    # from a zero latent (the residual's prior mean with a predictor) noised to that level. 1: from pure noise;
    # 0: no diffusion at all (the predictor's maps alone).
    strength: float = 1.0
    # Maps (of maps.MAP_NAMES) a predictor trained on crops takes from one pass over the whole frame instead of its
    # windows: those that need more context than a crop shows (docs/TRAINING.md, "Roughness from the whole frame").
    predictor_whole_frame: tuple[str, ...] = ()


def _step_kwargs(scheduler: Any, generator: torch.Generator, eta: float) -> dict[str, Any]:
    accepted = inspect.signature(scheduler.step).parameters
    kwargs: dict[str, Any] = {}
    if "generator" in accepted:
        kwargs["generator"] = generator
    if "eta" in accepted:
        kwargs["eta"] = eta
    return kwargs


def predict_noise(
    model: DualUNet,
    x: torch.Tensor,  # 1x(4C)xhxw, the scheduler-scaled latent (in the rolled frame)
    t: torch.Tensor,  # scalar timestep
    features: ReferenceFeatures,  # batch 1, or 2 (conditional, unconditional) for guidance
    concat: torch.Tensor | None,  # BxCxhxw condition aligned with x (concat_reference), else None
    settings: SamplerSettings,
) -> torch.Tensor:
    """The model's prediction for x, over windows when x is larger than one, guided when features has two rows."""
    guided = features.batch_size == 2
    align = model.config.downsample_factor

    def one_window(xw: torch.Tensor, sy: tuple[int, int], sx: tuple[int, int]) -> torch.Tensor:
        xb = torch.cat([xw, xw]) if guided else xw
        cw = None if concat is None else concat[..., sy[0] : sy[1], sx[0] : sx[1]]
        return model.denoise(xb, t, features, cw)

    out = blend_windows(one_window, x, settings.window, settings.overlap, align)  # Bx(4C)xhxw
    if not guided:
        return out
    cond, uncond = out.chunk(2)
    return uncond + settings.guidance * (cond - uncond)


@torch.no_grad()
def sample(
    model: DualUNet,
    reference: torch.Tensor,  # 1xCxh'xw' condition latent z_c
    ref_mask: torch.Tensor | None,  # 1x1xh'xw' in [0, 1], or None
    latent_size: tuple[int, int],  # (h, w) of the output latent; multiples of model.config.downsample_factor
    settings: SamplerSettings,
    generator: torch.Generator,
    on_step: StepCallback | None = None,
    should_cancel: CancelCheck | None = None,
    concat_latent: torch.Tensor | None = None,  # 1xCxhxw: the condition encoded at the output's size, or None
    concat_mask: torch.Tensor | None = None,  # 1x1xhxw: its mask pooled to that grid (None: all ones)
) -> torch.Tensor:
    """Sample the maps' latents, 1x(4C)xhxw, conditioned on the reference. Seeded by `generator` alone.

    With `concat_reference`, the main U-Net also reads the condition aligned with its input: `concat_latent` when
    given (exact), else the reference latent resized to the output's grid. With a predictor (predict-and-refine),
    its maps are computed once from `concat_latent` (required), the loop samples the residual, and the result is
    prediction + residual."""
    h, w = latent_size
    factor = model.config.downsample_factor
    if h % factor or w % factor:
        raise ValueError(f"latent size {latent_size} must be a multiple of {factor}")
    dtype, device = model.dtype, model.device
    reference = reference.to(device=device, dtype=dtype)
    ref_mask = None if ref_mask is None else ref_mask.to(device=device, dtype=dtype)
    guided = settings.guidance != 1.0
    scheduler = make_scheduler(settings.scheduler, model.config.schedule)
    scheduler.set_timesteps(settings.steps, device=device)
    step_kwargs = _step_kwargs(scheduler, generator, settings.eta)
    if not 0.0 <= settings.strength <= 1.0:
        raise ValueError(f"strength {settings.strength} is not in [0, 1]")

    def reference_features(t: torch.Tensor | None) -> ReferenceFeatures:
        """The conditional features, joined by the unconditional ones (a zeroed reference) when guiding."""
        cond = model.encode_reference(reference, ref_mask, t)
        if not guided:
            return cond
        return ReferenceFeatures.cat([cond, model.encode_reference(torch.zeros_like(reference), None, t)])

    per_step = model.config.reference_mode == "per_step"
    one_window = settings.window is None or (h <= settings.window and w <= settings.window)
    circular = settings.tileable and settings.circular_unet and one_window

    aligned, prediction = None, None
    if model.config.has_predictor and concat_latent is None:
        raise ValueError("a model with a predictor needs concat_latent (the condition at the output's size)")
    if concat_latent is not None and model.config.concat_reference:
        if tuple(concat_latent.shape[-2:]) != (h, w):
            raise ValueError(f"concat_latent is {tuple(concat_latent.shape[-2:])}, the output latent {latent_size}")
        condition = concat_latent.to(device=device, dtype=dtype)
        mask = torch.ones_like(condition[:, :1]) if concat_mask is None else concat_mask.to(device, dtype)
        if model.config.has_predictor:
            context = model.predictor_context(reference, ref_mask)  # the whole photo's, shared by every window
            prediction = predict_maps(model, condition, mask, settings, circular, context)
        aligned, _ = model.aligned_condition(condition, mask, prediction)
        if guided:  # the unconditional row loses the condition, not the prediction it is refined from
            blank = aligned.clone()
            blank[:, : condition.shape[1]] = 0
            aligned = torch.cat([aligned, blank])

    noise = torch.randn((1, model.config.map_channels, h, w), generator=generator, device=generator.device)
    noise = noise.to(device=device, dtype=torch.float32)
    timesteps = scheduler.timesteps
    if settings.strength < 1.0:
        timesteps = timesteps[len(timesteps) - round(len(timesteps) * settings.strength) :]
    if len(timesteps) == len(scheduler.timesteps):
        latents = noise * scheduler.init_noise_sigma
    elif len(timesteps):
        if hasattr(scheduler, "set_begin_index"):  # samplers that keep a step index start from the first one run
            scheduler.set_begin_index(len(scheduler.timesteps) - len(timesteps))
        latents = scheduler.add_noise(torch.zeros_like(noise), noise, timesteps[:1])
    else:
        latents = torch.zeros_like(noise)
    # The reference U-Net runs only when the loop does (strength 0 is the prediction alone).
    cached = None if per_step or not len(timesteps) else reference_features(None)
    with circular_padding(model.main, circular):
        for i, t in enumerate(timesteps):
            if should_cancel is not None and should_cancel():
                raise Canceled(f"canceled at step {i} of {len(timesteps)}")
            features = reference_features(t) if per_step or cached is None else cached
            concat = aligned
            if concat is None and model.config.concat_reference:
                concat = model.concat_condition(features, (h, w))
            shift = random_shift(generator, (h, w)) if settings.tileable else (0, 0)
            x = scheduler.scale_model_input(roll(latents, shift), t).to(dtype)
            concat = None if concat is None else roll(concat, shift)
            eps = unroll(predict_noise(model, x, t, features, concat, settings), shift).float()
            latents = scheduler.step(eps, t, latents, **step_kwargs).prev_sample
            if on_step is not None:
                on_step(i + 1, len(timesteps))
    return latents if prediction is None else prediction.float() + latents


PREDICTOR_OVERLAP_DIVISOR = 2  # neighbouring predictor windows share half their edge (12 of 24 cells)


def predict_maps(
    model: DualUNet,
    condition: torch.Tensor,  # 1xCxhxw at the output's grid
    mask: torch.Tensor,  # 1x1xhxw
    settings: SamplerSettings,
    circular: bool,
    context: torch.Tensor | None = None,  # 1x(time_embed_dim): the predictor's context of the whole photo, if any
) -> torch.Tensor:
    """The predictor's maps, 1x(4C)xhxw. A predictor trained on crops (`predictor_window`) runs over windows of that
    size, laid on the torus when tileable (seamless), the maps of `settings.predictor_whole_frame` from a pass over
    the whole frame; otherwise in one window, circularly padded when tileable, or over the sampler's windows so memory
    stays bounded by the window (the whole-frame pass is the same)."""
    c = condition.shape[1]
    both = torch.cat([condition, mask], dim=1)
    align = model.config.downsample_factor
    trained = model.config.predictor_window
    h, w = both.shape[-2:]

    def predict(xw: torch.Tensor) -> torch.Tensor:
        return model.predict(xw[:, :c], xw[:, c:], context)

    def whole_frame() -> torch.Tensor:
        with circular_padding(model.predictor, circular):
            return blend_windows(lambda xw, sy, sx: predict(xw), both, settings.window, settings.overlap, align)

    if not (trained and trained < h and trained < w):
        return whole_frame()
    # over windows of its training crops (DualUNetConfig)
    overlap = max(align, trained // PREDICTOR_OVERLAP_DIVISOR // align * align)
    if settings.tileable:
        maps = torus_windows(predict, both, trained, overlap, align)
    else:
        maps = blend_windows(lambda xw, sy, sx: predict(xw), both, trained, overlap, align)
    if settings.predictor_whole_frame:
        maps = with_maps_from(maps, whole_frame(), settings.predictor_whole_frame)
    return maps


def with_maps_from(maps: torch.Tensor, other: torch.Tensor, names: tuple[str, ...]) -> torch.Tensor:
    """1x(4C)xhxw `maps` with the latent channels of the maps `names` (of maps.MAP_NAMES, which is the latent's
    order) taken from `other` (the same shape)."""
    chunk = maps.shape[1] // len(MAP_NAMES)
    out = maps.clone()
    for name in names:
        i = MAP_NAMES.index(name)
        out[:, i * chunk : (i + 1) * chunk] = other[:, i * chunk : (i + 1) * chunk]
    return out
