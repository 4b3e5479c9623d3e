"""The dual-branch denoiser (paper sec. 3.2): a reference U-Net and a main U-Net of one layout, joined by KV injection.

Both branches are diffusers `UNet2DConditionModel`s built from one `DualUNetConfig`:

- the **reference U-Net** reads the condition latent `z_c = E(I * m)` (BxCxh'xw'). Its cross-attention layers are
  removed (the paper's supplement); a capture processor on each transformer block's self-attention records the
  block's normalised input (the `norm1` output entering `attn1`), BxL'xC_block.
- the **main U-Net** denoises the four maps' latents concatenated on channels (Bx4Cxhxw) and predicts the noise. Its
  second attention (`attn2`, stock cross-attention) takes, as keys and values, the features captured at the block of
  the same module path in the reference (down, mid and up blocks pair one to one), through its own `to_k` / `to_v`,
  optionally biased by the log of the mask so masked-out reference tokens get (almost) no weight.

Why the main U-Net's `cross_attention_dim` is set per block (a tuple equal to `block_out_channels`): the injected
features of a block have that block's width, so with this setting the stock `attn2.to_k` / `attn2.to_v` already have
the right input size; the weights are plain diffusers weights and the processor only changes where keys and values
come from, not how they are projected.

The output is length-agnostic in the reference (attention over L' tokens returns L tokens), so the output resolution is
free of the condition's. `reference_mode="cached"` runs the reference once per extraction at a fixed timestep and
reuses its features at every step; `"per_step"` runs it at every step at the step's timestep (the authors' way).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
import torch.nn.functional as F
from diffusers import UNet2DConditionModel
from diffusers.models.attention import BasicTransformerBlock
from diffusers.models.attention_processor import Attention, AttnProcessor2_0
from torch import nn

from mate_engine.models.config_io import config_from_dict, config_to_dict

ReferenceMode = Literal["cached", "per_step"]
PresetName = Literal["tiny", "cpu", "small", "paper"]


@dataclass
class NoiseScheduleConfig:
    """The forward (noising) process the model is trained under; every sampler is built from it."""

    num_train_timesteps: int = 1000
    beta_start: float = 0.00085  # Stable Diffusion's values
    beta_end: float = 0.012
    beta_schedule: str = "scaled_linear"  # a diffusers beta_schedule name
    prediction_type: str = "epsilon"  # what the main U-Net predicts: "epsilon" (the paper) or "v_prediction"

    def diffusers_config(self) -> dict[str, Any]:
        """The schedule as diffusers scheduler arguments: the one description every scheduler (training noise,
        samplers, the preconditioning's abar table) is built from, and what a checkpoint saves as
        scheduler_config.json."""
        return {
            "num_train_timesteps": self.num_train_timesteps,
            "beta_start": self.beta_start,
            "beta_end": self.beta_end,
            "beta_schedule": self.beta_schedule,
            "prediction_type": self.prediction_type,
        }


@dataclass
class DualUNetConfig:
    """One layout for both branches. Saved as `model` in a checkpoint's config.json."""

    latent_channels: int = 4  # C: channels of one map's latent, = the codec's latent_channels
    num_maps: int = 4  # albedo, normal, roughness, height: the main U-Net denoises num_maps * C channels
    block_out_channels: tuple[int, ...] = (32, 64, 64)  # widths of the U-Net levels (the paper: 256, 512, 1024, 1024)
    layers_per_block: int = 1  # resnets (and transformer blocks) per down level; up levels get one more (diffusers)
    attention_heads: int = 2  # heads per attention layer; head width = block width / heads
    norm_num_groups: int = 8  # GroupNorm groups; must divide every block width
    reference_mode: ReferenceMode = "cached"  # cached: reference once per extraction at reference_timestep
    reference_timestep: int = 0  # the timestep the reference runs at in cached mode
    concat_reference: bool = False  # also concatenate the (resized) condition latent to the main U-Net's input
    mask_attention: bool = True  # bias injected attention by log(mask) so masked-out reference tokens are ignored
    skip_connection: bool = False  # output eps = c_skip(t) x_t + c_out(t) F, F the main U-Net (see `precondition`)
    data_std: float = 0.5  # sigma_data of that preconditioning: the spread of the clean latents
    # Predict-and-refine: the widths of a deterministic U-Net that maps the aligned condition straight to the maps'
    # latents; the diffusion model then samples only the residual (maps - prediction) and reads the prediction
    # beside the condition. Empty: no predictor (the diffusion model samples the maps themselves). Needs
    # concat_reference (the predictor reads the condition at the output's grid).
    predictor_channels: tuple[int, ...] = ()
    # The predictor's albedo starts from the condition itself (its output is a correction added to the condition
    # latent in the albedo's channels): both are the codec's encoding of an image in [-1, 1] in one layout, and
    # albedo is the photo de-lit, so the predictor begins at the identity baseline instead of at a flat map.
    predictor_skip: bool = True
    # Latent cells a side of the crops the predictor was trained on (0: whole frames). Inference runs it over windows
    # of this size: its GroupNorm statistics are then those of a training crop, not of a whole letterboxed frame with
    # its masked-out border (on 8 held-out photos at step 3000 of the tiny run: albedo NCC 0.41 against 0.37).
    predictor_window: int = 0
    # Width of a context the predictor reads beside its window (0: none): a small CNN over the whole photo's
    # reference latent (the photo at `reference_size`), pooled to one vector and added to the predictor's
    # timestep embedding, so each window sees the light and layout of the whole photo (`DualUNet.predictor_context`).
    predictor_context: int = 0
    schedule: NoiseScheduleConfig = field(default_factory=NoiseScheduleConfig)

    def __post_init__(self) -> None:
        self.block_out_channels = tuple(int(c) for c in self.block_out_channels)
        self.predictor_channels = tuple(int(c) for c in self.predictor_channels)
        if self.predictor_context and not self.predictor_channels:
            raise ValueError("predictor_context needs a predictor (predictor_channels)")
        if self.predictor_channels and not self.concat_reference:
            raise ValueError("a predictor needs concat_reference (it reads the condition at the output's grid)")
        if isinstance(self.schedule, dict):
            self.schedule = NoiseScheduleConfig(**self.schedule)
        if self.reference_mode not in ("cached", "per_step"):
            raise ValueError(f"reference_mode must be 'cached' or 'per_step', got {self.reference_mode!r}")
        for width in self.block_out_channels:
            if width % self.norm_num_groups or width % self.attention_heads:
                raise ValueError(f"block width {width} must be divisible by norm_num_groups and attention_heads")

    @property
    def map_channels(self) -> int:
        """Channels of the main U-Net's noisy input and of its output: num_maps * C."""
        return self.num_maps * self.latent_channels

    @property
    def has_predictor(self) -> bool:
        return bool(self.predictor_channels)

    @property
    def concat_channels(self) -> int:
        """Channels the main U-Net reads beside its noisy input: the condition, and the prediction when there is
        a predictor."""
        if not self.concat_reference:
            return 0
        return self.latent_channels + (self.map_channels if self.has_predictor else 0)

    @property
    def downsample_factor(self) -> int:
        """Latent sizes must be multiples of this (both U-Nets halve the size len(blocks) - 1 times)."""
        factors = [2 ** (len(self.block_out_channels) - 1)]
        if self.has_predictor:
            factors.append(2 ** (len(self.predictor_channels) - 1))
        return max(factors)

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DualUNetConfig:
        return config_from_dict(cls, data)


def preset_config(name: PresetName, **overrides: Any) -> DualUNetConfig:
    """The named layouts (docs/DESIGN.md section 5); `overrides` replace single fields (for example latent_channels)."""
    presets: dict[str, dict[str, Any]] = {
        # Trains on a 2-core CPU in about an hour at 32x32 latents.
        "tiny": {"block_out_channels": (32, 64, 64), "layers_per_block": 1, "attention_heads": 2, "norm_num_groups": 8},
        # The layout the `tiny` training preset trains on this 2-core CPU (docs/TRAINING.md, "The tiny diffusion
        # recipe"): space-to-depth latents (48 channels a map), predict-and-refine, the condition concatenated.
        # The first level (64) is narrower than the main input, so the U-Net cannot copy noise through: the skip
        # term does (DualUNet.precondition); a small data_std leans it toward predicting the clean residual, so
        # little noise leaks into samples (at most data_std / 2). The DDPM linear schedule of pixel-space diffusion.
        "cpu": {
            "latent_channels": 48,
            "block_out_channels": (64, 64, 64),
            "layers_per_block": 1,
            "attention_heads": 2,
            "norm_num_groups": 8,
            "concat_reference": True,
            "predictor_channels": (64, 128, 128),
            "skip_connection": True,
            "data_std": 0.1,
            "schedule": NoiseScheduleConfig(beta_schedule="linear", beta_start=0.0001, beta_end=0.02),
        },
        # About 35 M parameters per branch.
        "small": {
            "block_out_channels": (64, 128, 256, 256),
            "layers_per_block": 2,
            "attention_heads": 4,
            "norm_num_groups": 32,
        },
        # The paper's supplement: Stable Diffusion's layout with channels reduced to [256, 512, 1024, 1024].
        "paper": {
            "block_out_channels": (256, 512, 1024, 1024),
            "layers_per_block": 2,
            "attention_heads": 8,
            "norm_num_groups": 32,
        },
    }
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(presets)}")
    return DualUNetConfig(**{**presets[name], **overrides})


# ---------------------------------------------------------------------------------------------------------------
# Reference features


@dataclass
class ReferenceFeatures:
    """What the reference U-Net hands the main U-Net: computed once, reused at every step (cached mode).

    `hidden[path]` is the normalised input of the self-attention of the transformer block at module path `path`
    (for example "down_blocks.0.attentions.0.transformer_blocks.0"), BxL'xC_block. `bias[path]` is the additive
    attention bias for those tokens, Bx1x1xL' (log of the mask pooled to the block's grid), or None for no mask.
    """

    hidden: dict[str, torch.Tensor]
    bias: dict[str, torch.Tensor] | None
    latent: torch.Tensor  # BxCxh'xw': the condition latent (for concat_reference)

    @property
    def batch_size(self) -> int:
        return int(self.latent.shape[0])

    def to(self, dtype: torch.dtype) -> ReferenceFeatures:
        return ReferenceFeatures(
            hidden={k: v.to(dtype) for k, v in self.hidden.items()},
            bias=None if self.bias is None else {k: v.to(dtype) for k, v in self.bias.items()},
            latent=self.latent.to(dtype),
        )

    @staticmethod
    def cat(items: list[ReferenceFeatures]) -> ReferenceFeatures:
        """Join along the batch (for example conditional and unconditional for guidance). A missing bias is zeros."""
        paths = list(items[0].hidden)
        bias: dict[str, torch.Tensor] | None = None
        if any(it.bias is not None for it in items):
            bias = {}
            for path in paths:
                parts = []
                for it in items:
                    h = it.hidden[path]
                    parts.append(it.bias[path] if it.bias is not None else h.new_zeros(h.shape[0], 1, 1, h.shape[1]))
                bias[path] = torch.cat(parts)
        return ReferenceFeatures(
            hidden={p: torch.cat([it.hidden[p] for it in items]) for p in paths},
            bias=bias,
            latent=torch.cat([it.latent for it in items]),
        )


@dataclass
class TrainingOutputs:
    """What one training pass of DualUNet gives the objective (shapes Bx(num_maps*C)xhxw)."""

    output: torch.Tensor | None  # the main U-Net's output (noise or velocity, by prediction_type); None: not run
    residual: torch.Tensor  # what was noised: the maps, or the maps minus the (detached) prediction
    prediction: torch.Tensor | None  # the predictor's maps, with gradient; None without a predictor


def mask_bias(mask: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """log(mask) pooled to a block's grid: Bx1xh'xw' in [0, 1] -> Bx1x1x(gh*gw) additive attention bias.

    Computed in float32 with a floor of 1e-30 (bias about -69, exp(-69) ~ 1e-30), so a masked-out token gets no weight
    in any precision and an all-zero mask degrades to uniform attention rather than NaN."""
    pooled = F.adaptive_avg_pool2d(mask.float(), grid)  # Bx1xghxgw
    return torch.log(pooled.clamp_min(1e-30)).flatten(2).unsqueeze(1)  # Bx1x1xL'


def _block_grids(height: int, width: int, levels: int) -> dict[int, tuple[int, int]]:
    """Token count -> (h, w) of each U-Net level for an input of height x width (stride-2 convs: ceil halving)."""
    grids = {}
    for _ in range(levels):
        grids[height * width] = (height, width)
        height, width = math.ceil(height / 2), math.ceil(width / 2)
    return grids


# ---------------------------------------------------------------------------------------------------------------
# Attention processors


class _FeatureBank:
    """Shared between one DualUNet's processors: what the reference captured, what the main U-Net injects."""

    def __init__(self) -> None:
        self.capturing: dict[str, torch.Tensor] | None = None  # filled by capture processors while not None
        self.injecting: ReferenceFeatures | None = None  # read by injection processors while not None


class CaptureProcessor:
    """On the reference U-Net's attn1: record the block's normalised hidden states, then attend as stock."""

    def __init__(self, bank: _FeatureBank, path: str) -> None:
        self.bank = bank
        self.path = path
        self.inner = AttnProcessor2_0()

    def __call__(
        self,
        attn: Attention,
        hidden_states: torch.Tensor,  # BxLxC: the norm1 output of the transformer block
        encoder_hidden_states: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        temb: torch.Tensor | None = None,
        *args: Any,
        **kwargs: Any,
    ) -> torch.Tensor:
        if self.bank.capturing is not None:
            self.bank.capturing[self.path] = hidden_states
        return self.inner(attn, hidden_states, encoder_hidden_states, attention_mask, temb)


def injected_attention(
    attn: Attention,
    hidden_states: torch.Tensor,  # BxLxC: queries' input (the main U-Net's normalised states)
    context: torch.Tensor,  # B'xL'xC: keys' and values' input (the reference's normalised states); B' = B or 1
    bias: torch.Tensor | None = None,  # B'x1x1xL' additive attention bias, or None
) -> torch.Tensor:
    """softmax(Q K^T / sqrt(d) + bias) V with Q from `hidden_states` and K, V from `context`, all through the layer's
    own projections (the paper's eq. 3). Returns BxLxC."""
    batch = hidden_states.shape[0]
    if context.shape[0] != batch:
        context = context.expand(batch, -1, -1)
        bias = None if bias is None else bias.expand(batch, -1, -1, -1)
    query = attn.to_q(hidden_states)
    key = attn.to_k(context)
    value = attn.to_v(context)
    head_dim = key.shape[-1] // attn.heads
    query = query.view(batch, -1, attn.heads, head_dim).transpose(1, 2)  # BxheadsxLxd
    key = key.view(batch, -1, attn.heads, head_dim).transpose(1, 2)  # BxheadsxL'xd
    value = value.view(batch, -1, attn.heads, head_dim).transpose(1, 2)
    if attn.norm_q is not None:
        query = attn.norm_q(query)
    if attn.norm_k is not None:
        key = attn.norm_k(key)
    if bias is not None:
        bias = bias.to(query.dtype)
    out = F.scaled_dot_product_attention(query, key, value, attn_mask=bias, dropout_p=0.0, is_causal=False)
    out = out.transpose(1, 2).reshape(batch, -1, attn.heads * head_dim).to(query.dtype)  # BxLx(heads*d)
    out = attn.to_out[1](attn.to_out[0](out))
    if attn.residual_connection:
        out = out + hidden_states
    return out / attn.rescale_output_factor


class _ReferenceDone(Exception):
    """Raised by FinalCapture: the reference's pass has given everything the main U-Net reads."""


class FinalCapture(nn.Module):
    """Stands in for the reference's last self-attention: records its input (the block's norm1 output) and ends the
    reference's pass, so the unused remainder is neither computed nor kept as parameters without gradients."""

    def __init__(self, bank: _FeatureBank, path: str) -> None:
        super().__init__()
        self.bank = bank
        self.path = path

    def forward(self, hidden_states: torch.Tensor, *args: Any, **kwargs: Any) -> torch.Tensor:
        if self.bank.capturing is not None:
            self.bank.capturing[self.path] = hidden_states
        raise _ReferenceDone


class InjectionProcessor:
    """On the main U-Net's attn2: keys and values from the paired reference block instead of text embeddings."""

    def __init__(self, bank: _FeatureBank, path: str) -> None:
        self.bank = bank
        self.path = path

    def __call__(
        self,
        attn: Attention,
        hidden_states: torch.Tensor,
        encoder_hidden_states: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        temb: torch.Tensor | None = None,
        *args: Any,
        **kwargs: Any,
    ) -> torch.Tensor:
        features = self.bank.injecting
        if features is None:
            raise RuntimeError("the main U-Net ran without reference features; call DualUNet.denoise or forward")
        bias = None if features.bias is None else features.bias[self.path]
        return injected_attention(attn, hidden_states, features.hidden[self.path], bias)


# ---------------------------------------------------------------------------------------------------------------
# The model


def _unet(config: DualUNetConfig, in_channels: int, out_channels: int) -> Any:
    """A diffusers UNet2DConditionModel in Stable Diffusion's layout: attention at every level but the deepest.

    Typed Any: diffusers' model mixins hide nn.Module from mypy."""
    levels = len(config.block_out_channels)
    return UNet2DConditionModel(
        sample_size=32,
        in_channels=in_channels,
        out_channels=out_channels,
        down_block_types=("CrossAttnDownBlock2D",) * (levels - 1) + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * (levels - 1),
        block_out_channels=config.block_out_channels,
        layers_per_block=config.layers_per_block,
        norm_num_groups=config.norm_num_groups,
        # diffusers' `attention_head_dim` on this class is the number of heads (a historical misnomer).
        attention_head_dim=config.attention_heads,
        # Each level's attn2 reads the paired reference block's features, which have that level's width.
        cross_attention_dim=config.block_out_channels,
    )


def _predictor(config: DualUNetConfig) -> Any:
    """The predictor: condition latent + its mask (C + 1 channels) -> the maps' latents (num_maps * C), a plain
    convolutional U-Net (no attention: it only has to translate what is in place). Its timestep input is unused
    (always 0)."""
    from diffusers import UNet2DModel

    levels = len(config.predictor_channels)
    return UNet2DModel(
        sample_size=32,
        in_channels=config.latent_channels + 1,
        out_channels=config.map_channels,
        down_block_types=("DownBlock2D",) * levels,
        up_block_types=("UpBlock2D",) * levels,
        block_out_channels=config.predictor_channels,
        layers_per_block=config.layers_per_block,
        norm_num_groups=config.norm_num_groups,
        add_attention=False,
        # the context vector (DualUNet.predictor_context) is added to the timestep embedding as it is
        class_embed_type="identity" if config.predictor_context else None,
    )


def _context_encoder(config: DualUNetConfig) -> nn.Sequential:
    """Reference latent + its mask, Bx(C + 1)xh'xw' -> Bx(4 * first predictor width): three convolutions (two
    halving the grid), a global mean, and a linear map into the predictor's timestep embedding. The last layer
    starts at zero, so a predictor given a context starts as the same predictor without one."""
    width = config.predictor_context
    project = nn.Linear(width, 4 * config.predictor_channels[0])  # UNet2DModel's time_embed_dim
    nn.init.zeros_(project.weight)
    nn.init.zeros_(project.bias)
    return nn.Sequential(
        nn.Conv2d(config.latent_channels + 1, width, 3, padding=1),
        nn.SiLU(),
        nn.Conv2d(width, width, 3, stride=2, padding=1),
        nn.SiLU(),
        nn.Conv2d(width, width, 3, stride=2, padding=1),
        nn.SiLU(),
        nn.AdaptiveAvgPool2d(1),
        nn.Flatten(),
        project,
    )


def _transformer_blocks(unet: nn.Module) -> Iterator[tuple[str, BasicTransformerBlock]]:
    for name, module in unet.named_modules():
        if isinstance(module, BasicTransformerBlock):
            yield name, module


def _alphas_cumprod(schedule: NoiseScheduleConfig) -> torch.Tensor:
    """abar_t of the training noise process, T float32 (diffusers computes the betas, as the samplers do)."""
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    return DDPMScheduler(**schedule.diffusers_config()).alphas_cumprod.to(torch.float32)


def _lookup(table: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """table[t] for integer or fractional timesteps (some samplers step between training timesteps): B."""
    position = t.float().clamp(0, table.shape[0] - 1)
    low = position.floor().long()
    high = (low + 1).clamp_max(table.shape[0] - 1)
    return torch.lerp(table[low], table[high], position - low.float())


class DualUNet(nn.Module):
    """Reference + main U-Net with KV injection.

    Shapes: noisy Bx(num_maps*C)xhxw, timesteps B (or a scalar), reference BxCxh'xw', ref_mask Bx1xh'xw' in [0, 1].
    h, w must be multiples of `config.downsample_factor`; h', w' should be (any size works, odd sizes included).
    """

    def __init__(self, config: DualUNetConfig) -> None:
        super().__init__()
        self.config = config
        self._bank = _FeatureBank()
        self.main: Any = _unet(config, config.map_channels + config.concat_channels, config.map_channels)
        # The deterministic branch of predict-and-refine (a diffusers UNet2DModel), or None.
        self.predictor: Any = _predictor(config) if config.has_predictor else None
        self.context_encoder = _context_encoder(config) if config.predictor_context else None
        self.reference: Any = _unet(config, config.latent_channels, config.latent_channels)
        # Transformer blocks by module path, in execution order: down, mid, up (diffusers registers mid last).
        order = {"down_blocks": 0, "mid_block": 1, "up_blocks": 2}
        paths = [name for name, _ in _transformer_blocks(self.main)]
        self.block_paths = sorted(paths, key=lambda p: order[p.split(".")[0]])  # stable: keeps order within a group
        self.main.set_attn_processor(
            {
                f"{path}.{layer}.processor": InjectionProcessor(self._bank, path)
                if layer == "attn2"
                else AttnProcessor2_0()
                for path in self.block_paths
                for layer in ("attn1", "attn2")
            }
        )
        self.pruned_prefixes = self._strip_reference()
        self._alphas_cumprod = _alphas_cumprod(config.schedule)  # T, float32, for the preconditioning
        self.reference.set_attn_processor(
            {f"{path}.attn1.processor": CaptureProcessor(self._bank, path) for path in self.block_paths[:-1]}
        )

    def _strip_reference(self) -> list[str]:
        """Remove what the reference never uses, so every parameter it keeps gets a gradient (DDP needs that):
        its cross-attention (the paper), its output head, and everything after the last capture (the last block's
        self-attention on is replaced by a FinalCapture that ends the pass). Returns the state-dict prefixes
        removed after construction (older checkpoints may hold them; loading ignores them)."""
        for _, block in _transformer_blocks(self.reference):
            block.attn2 = None  # type: ignore[assignment]  # BasicTransformerBlock skips attn2 when None
            block.norm2 = None  # type: ignore[assignment]
        self.reference.conv_norm_out = None
        self.reference.conv_act = None
        self.reference.conv_out = nn.Identity()
        # Execution order is down, mid, up: the last transformer block runs last in the last up level.
        levels = len(self.reference.up_blocks)
        last_attention = f"up_blocks.{levels - 1}.attentions.{len(self.reference.up_blocks[-1].attentions) - 1}"
        transformer = self.reference.get_submodule(last_attention)
        last_path = f"{last_attention}.transformer_blocks.{len(transformer.transformer_blocks) - 1}"
        assert last_path == self.block_paths[-1], (last_path, self.block_paths[-1])
        block = transformer.transformer_blocks[-1]
        block.attn1 = FinalCapture(self._bank, last_path)
        block.ff = None
        block.norm3 = None
        transformer.proj_out = nn.Identity()
        return [
            f"reference.{last_path}.attn1.",
            f"reference.{last_path}.ff.",
            f"reference.{last_path}.norm3.",
            f"reference.{last_attention}.proj_out.",
            "reference.conv_norm_out.",
            "reference.conv_out.",
        ]

    @property
    def dtype(self) -> torch.dtype:
        return next(self.parameters()).dtype

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # -- the reference branch ----------------------------------------------------------------------------------

    def encode_reference(
        self,
        reference: torch.Tensor,  # BxCxh'xw' condition latent z_c = E(I * m)
        ref_mask: torch.Tensor | None = None,  # Bx1xh'xw' in [0, 1], or None
        timesteps: torch.Tensor | int | None = None,  # B or scalar; None: config.reference_timestep
    ) -> ReferenceFeatures:
        """Run the reference U-Net and collect each transformer block's normalised self-attention input."""
        if reference.ndim != 4 or reference.shape[1] != self.config.latent_channels:
            raise ValueError(f"reference must be Bx{self.config.latent_channels}xhxw, got {tuple(reference.shape)}")
        if timesteps is None:
            timesteps = self.config.reference_timestep
        t = torch.as_tensor(timesteps, device=reference.device).reshape(-1).expand(reference.shape[0])
        captured: dict[str, torch.Tensor] = {}
        self._bank.capturing = captured
        try:
            self.reference(reference, t, encoder_hidden_states=None)
        except _ReferenceDone:
            pass  # the last capture ends the pass: nothing after it is used
        finally:
            self._bank.capturing = None
        if len(captured) != len(self.block_paths):
            raise RuntimeError(f"the reference captured {len(captured)} of {len(self.block_paths)} blocks")
        bias = None
        if ref_mask is not None and self.config.mask_attention:
            if ref_mask.shape[0] != reference.shape[0] or ref_mask.shape[-2:] != reference.shape[-2:]:
                raise ValueError(f"ref_mask {tuple(ref_mask.shape)} does not match reference {tuple(reference.shape)}")
            grids = _block_grids(reference.shape[-2], reference.shape[-1], len(self.config.block_out_channels))
            bias = {path: mask_bias(ref_mask, grids[h.shape[1]]).to(h.dtype) for path, h in captured.items()}
        return ReferenceFeatures(hidden=captured, bias=bias, latent=reference)

    def null_reference(self, like: torch.Tensor) -> ReferenceFeatures:
        """The unconditional branch for classifier-free guidance: a zeroed reference, no mask."""
        return self.encode_reference(torch.zeros_like(like), None)

    def concat_condition(self, features: ReferenceFeatures, size: tuple[int, int]) -> torch.Tensor:
        """The condition latent resized to the output's latent grid, BxCxhxw (for concat_reference without an
        exact condition at the output's size; never with a predictor, which needs the exact one)."""
        if self.config.has_predictor:
            raise ValueError("a model with a predictor needs the condition encoded at the output's size")
        return F.interpolate(features.latent, size=size, mode="bilinear", align_corners=False)

    # -- the deterministic branch (predict-and-refine) ----------------------------------------------------------

    def predictor_context(
        self,
        reference: torch.Tensor,  # BxCxh'xw': the whole photo's condition latent (what the reference U-Net reads)
        ref_mask: torch.Tensor | None,  # Bx1xh'xw' in [0, 1], or None (all ones)
    ) -> torch.Tensor | None:
        """The whole photo's context for the predictor, Bx(time_embed_dim); None for a model without one."""
        if self.context_encoder is None:
            return None
        mask = torch.ones_like(reference[:, :1]) if ref_mask is None else ref_mask.to(reference.dtype)
        out: torch.Tensor = self.context_encoder(torch.cat([reference, mask], dim=1))
        return out

    def predict(
        self,
        condition: torch.Tensor,  # BxCxhxw: the condition encoded at the output's grid
        condition_mask: torch.Tensor,  # Bx1xhxw in [0, 1]: its mask pooled to that grid
        context: torch.Tensor | None = None,  # Bx(time_embed_dim) or 1x(...): `predictor_context` of the photo
    ) -> torch.Tensor:
        """The predictor's maps latents, Bx(num_maps*C)xhxw: the deterministic estimate the diffusion refines."""
        if self.predictor is None:
            raise RuntimeError("this model has no predictor (config.predictor_channels is empty)")
        if (context is None) != (self.context_encoder is None):
            raise ValueError("the predictor's context must be given exactly when the model has a context encoder")
        x = torch.cat([condition, condition_mask.to(condition.dtype)], dim=1)
        t = torch.zeros(condition.shape[0], device=condition.device)
        labels = None if context is None else context.to(x.dtype).expand(x.shape[0], -1)
        out: torch.Tensor = self.predictor(x, t, class_labels=labels).sample
        if not self.config.predictor_skip:
            return out
        c = self.config.latent_channels
        return torch.cat([out[:, :c] + condition, out[:, c:]], dim=1)

    def aligned_condition(
        self,
        condition: torch.Tensor,  # BxCxhxw: the condition encoded at the output's grid
        condition_mask: torch.Tensor,  # Bx1xhxw
        prediction: torch.Tensor | None = None,  # Bx(4C)xhxw when already computed
        context: torch.Tensor | None = None,  # the predictor's context (`predictor_context`), when it has one
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What the main U-Net reads beside its noisy input, Bx(concat_channels)xhxw, and the prediction
        (Bx(4C)xhxw, None without a predictor). The prediction enters detached: the predictor learns from its
        own loss only, so the diffusion loss cannot pull it toward being easy to refine."""
        if not self.config.has_predictor:
            return condition, None
        if prediction is None:
            prediction = self.predict(condition, condition_mask, context)
        return torch.cat([condition, prediction.detach().to(condition.dtype)], dim=1), prediction

    # -- the main branch ---------------------------------------------------------------------------------------

    def denoise(
        self,
        noisy: torch.Tensor,  # Bx(num_maps*C)xhxw
        timesteps: torch.Tensor | int,  # B or scalar
        features: ReferenceFeatures,  # batch B or 1
        concat: torch.Tensor | None = None,  # Bx(concat_channels)xhxw aligned with `noisy`; None: resize here
    ) -> torch.Tensor:
        """One main U-Net pass with the reference's features injected. Returns the prediction, Bx(num_maps*C)xhxw."""
        if noisy.ndim != 4 or noisy.shape[1] != self.config.map_channels:
            raise ValueError(f"noisy must be Bx{self.config.map_channels}xhxw, got {tuple(noisy.shape)}")
        x = noisy
        if self.config.concat_reference:
            if concat is None:
                concat = self.concat_condition(features, (noisy.shape[-2], noisy.shape[-1]))
            x = torch.cat([noisy, concat.to(noisy.dtype).expand(noisy.shape[0], -1, -1, -1)], dim=1)
        t = torch.as_tensor(timesteps, device=noisy.device).reshape(-1).expand(noisy.shape[0])
        self._bank.injecting = features
        try:
            out: torch.Tensor = self.main(x, t, encoder_hidden_states=None).sample
        finally:
            self._bank.injecting = None
        return self.precondition(noisy, t, out) if self.config.skip_connection else out

    def add_noise(self, clean: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) noise under the model's own schedule. Shapes BxCxhxw, t B."""
        abar = _lookup(self._alphas_cumprod.to(clean.device), t).view(-1, 1, 1, 1)
        return (abar.sqrt() * clean.float() + (1 - abar).sqrt() * noise.float()).to(clean.dtype)

    def velocity(self, clean: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """v = sqrt(abar_t) noise - sqrt(1 - abar_t) x_0 (the v_prediction target). Shapes BxCxhxw, t B."""
        abar = _lookup(self._alphas_cumprod.to(clean.device), t).view(-1, 1, 1, 1)
        return (abar.sqrt() * noise.float() - (1 - abar).sqrt() * clean.float()).to(clean.dtype)

    def precondition(self, noisy: torch.Tensor, t: torch.Tensor, net: torch.Tensor) -> torch.Tensor:
        """eps = c_skip x_t + c_out F: Karras et al. 2022's preconditioning (EDM, sec. 5) written for a noise output.

        With sigma^2 = (1 - abar) / abar and x = x_t / sqrt(abar), EDM's denoiser D = c_skip' x + c_out' F gives
        eps = (x - D) / sigma = sigma / (sigma^2 + s^2) x - s / sqrt(sigma^2 + s^2) F (s = data_std; the sign of F is
        free). Why: at high noise eps is almost x_t itself, and a U-Net whose first level is narrower than its input
        (the 192 channels of the lossless codec) cannot copy its input through; the skip term does that copy, so F
        only carries what is predictable (the maps), scaled to about unit variance. Shapes: Bx(4C)xhxw, t B."""
        abar = _lookup(self._alphas_cumprod.to(noisy.device), t).view(-1, 1, 1, 1)  # Bx1x1x1
        sigma2 = (1 - abar) / abar
        s2 = self.config.data_std**2
        c_skip = sigma2.sqrt() / (sigma2 + s2) / abar.sqrt()  # on x_t (= sqrt(abar) x)
        c_out = self.config.data_std / (sigma2 + s2).sqrt()
        return (c_skip * noisy.float() + c_out * net.float()).to(net.dtype)

    def forward(
        self,
        clean: torch.Tensor,  # Bx(num_maps*C)xhxw: the maps' latents x_0
        noise: torch.Tensor,  # like clean
        timesteps: torch.Tensor,  # B
        reference: torch.Tensor,  # BxCxh'xw'
        ref_mask: torch.Tensor | None = None,  # Bx1xh'xw'
        condition: torch.Tensor | None = None,  # BxCxhxw: the condition at the maps' grid (concat_reference)
        condition_mask: torch.Tensor | None = None,  # Bx1xhxw
        predictor_only: bool = False,  # run the predictor alone (output None): training it with the rest frozen
    ) -> TrainingOutputs:
        """The training path, every trained part in one call (so a DDP wrapper sees them all): the prediction
        (with a predictor), the residual `clean - prediction` noised at `timesteps` under the model's schedule,
        the reference (at the fixed timestep, or at `timesteps` in per_step mode), then the main U-Net."""
        concat, prediction = None, None
        if self.config.concat_reference and condition is not None:
            mask = condition_mask if condition_mask is not None else torch.ones_like(condition[:, :1])
            context = self.predictor_context(reference, ref_mask)
            concat, prediction = self.aligned_condition(condition, mask, context=context)
        residual = clean if prediction is None else clean - prediction.detach()
        if predictor_only:
            if prediction is None:
                raise ValueError("predictor_only needs a model with a predictor and the condition")
            return TrainingOutputs(output=None, residual=residual, prediction=prediction)
        ref_t = timesteps if self.config.reference_mode == "per_step" else None
        features = self.encode_reference(reference, ref_mask, ref_t)
        output = self.denoise(self.add_noise(residual, noise, timesteps), timesteps, features, concat)
        return TrainingOutputs(output=output, residual=residual, prediction=prediction)

    def parameter_counts(self) -> dict[str, int]:
        return {
            "main": sum(p.numel() for p in self.main.parameters()),
            "reference": sum(p.numel() for p in self.reference.parameters()),
        }
