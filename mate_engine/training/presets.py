"""Training presets: a model preset paired with optimiser, batch, steps and resolution, per target.

`tiny` is sized for this project's 2-core CPU (each target in minutes to about an hour), `small` for one GPU,
`paper` for the paper's recipe (supplement: AdamW at a fixed 6.4e-5, batch 32, about 400k iterations, 4 GPUs).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from mate_engine.training.residual_warp import NO_WARP, ResidualWarp

Target = Literal["codec", "depth", "diffusion"]
PresetName = Literal["tiny", "small", "paper"]
TARGETS: tuple[str, ...] = ("codec", "depth", "diffusion")
PRESET_NAMES: tuple[str, ...] = ("tiny", "small", "paper")


@dataclass(frozen=True)
class TrainPreset:
    """Everything `mate train --target T --preset P` fixes; `--steps` overrides `steps`."""

    target: str
    name: str
    model_preset: str  # the model's own preset (DualUNet / codec layout); depth: a DepthNet width name
    resolution: int  # pixel edge of the training crops (maps and images); latents are resolution / codec factor
    batch_size: int  # per process (DDP multiplies it by the world size)
    steps: int
    lr: float
    weight_decay: float = 0.01
    warmup_steps: int = 100
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    cond_dropout: float = 0.1  # diffusion: fraction of samples trained with a zeroed reference (for guidance)
    concat_reference: bool = False  # diffusion: also concatenate the condition latent to the main input
    codec: str = "trained"  # diffusion: "trained" (the `--target codec` autoencoder) or "space_to_depth" (lossless)
    latent_crop: int = 0  # diffusion: train on random crops of this many latent cells a side (0: whole frames)
    reference_resolution: int = 0  # diffusion: pixel edge of the reference's whole-frame condition (0: resolution)
    residual_warp: ResidualWarp = NO_WARP  # diffusion: the bounded distortion added to each rectified condition
    predictor_weight: float = 1.0  # diffusion with a predictor: weight of its L1 loss beside the noise loss
    model_overrides: dict[str, Any] = field(default_factory=dict)  # DualUNetConfig fields over the model preset
    log_every: int = 10
    save_every: int = 250
    sample_every: int = 500

    @property
    def reference_edge(self) -> int:
        """The reference condition's pixel edge in training, and so at inference (the checkpoint records it)."""
        return self.reference_resolution or self.resolution

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_PRESETS: dict[tuple[str, str], TrainPreset] = {
    # -- codec: the small autoencoder on material maps and photos ---------------------------------------------------
    # tiny: 32-pixel crops (the network is convolutional; the crop only bounds the context it learns from).
    ("codec", "tiny"): TrainPreset("codec", "tiny", "tiny", 32, 16, 1000, 1e-3, warmup_steps=50, ema_decay=0.99),
    ("codec", "small"): TrainPreset("codec", "small", "small", 128, 16, 20_000, 4e-4, ema_decay=0.999),
    # The paper preset uses the frozen SD v1.4 VAE: nothing to train (the command refuses it).
    ("codec", "paper"): TrainPreset("codec", "paper", "paper", 256, 8, 0, 0.0),
    # -- depth: the built-in relative-depth network ------------------------------------------------------------------
    ("depth", "tiny"): TrainPreset("depth", "tiny", "tiny", 64, 8, 1000, 1e-3, warmup_steps=50, ema_decay=0.99),
    ("depth", "small"): TrainPreset("depth", "small", "small", 256, 16, 30_000, 3e-4),
    ("depth", "paper"): TrainPreset("depth", "paper", "small", 384, 32, 100_000, 2e-4),
    # -- diffusion: the dual-branch denoiser --------------------------------------------------------------------------
    # tiny, sized for this 2-core CPU (docs/TRAINING.md, "The tiny diffusion recipe, and why"):
    # - the lossless space-to-depth codec (4x, 48 channels a map): the CPU-trained autoencoder blurs held-out maps
    #   more than the baselines' own error;
    # - predict-and-refine: a deterministic U-Net maps the aligned condition to the maps, the dual U-Net samples the
    #   residual; the condition (and the prediction) are concatenated to the main input, the reference U-Net reads
    #   the whole photo at 128 px and injects its features as in the paper;
    # - conditions rectified by the render's exact metric depth plus a bounded residual warp (1.5% corners, 0.5%
    #   bends), so the photo's layout is the maps' layout;
    # - trained at the scale of inference: 512 px frames (the default output size), 96 px crops (24x24 latents);
    # - a 64-wide first level (it emits 4 x 48 channels) with the skip preconditioning, the DDPM linear schedule.
    ("diffusion", "tiny"): TrainPreset(
        "diffusion",
        "tiny",
        "tiny",
        512,
        8,
        10_000,
        4e-4,
        warmup_steps=200,
        ema_decay=0.999,
        concat_reference=True,
        codec="space_to_depth",
        latent_crop=24,
        reference_resolution=128,
        residual_warp=ResidualWarp(corner_fraction=0.015, bend_fraction=0.005),
        model_overrides={
            "block_out_channels": (64, 64, 64),
            "predictor_channels": (64, 128, 128),
            # The first level (64) is narrower than the input, so the U-Net cannot copy noise through: the skip term
            # does (DualUNet.precondition). A small data_std leans it toward predicting the clean residual, so
            # little noise leaks into samples (at most data_std / 2).
            "skip_connection": True,
            "data_std": 0.1,
            "schedule": {"beta_schedule": "linear", "beta_start": 0.0001, "beta_end": 0.02},
        },
        save_every=250,
        sample_every=1000,
    ),
    ("diffusion", "small"): TrainPreset("diffusion", "small", "small", 256, 16, 100_000, 1e-4, sample_every=2000),
    ("diffusion", "paper"): TrainPreset(
        "diffusion", "paper", "paper", 512, 32, 400_000, 6.4e-5, warmup_steps=0, ema_decay=0.9999, sample_every=5000
    ),
}


def get_preset(target: str, name: str, **overrides: Any) -> TrainPreset:
    """The preset of `target` named `name`, with fields replaced by `overrides` (None values are ignored)."""
    key = (target, name)
    if key not in _PRESETS:
        raise ValueError(f"no preset {name!r} for target {target!r}; choose one of {PRESET_NAMES}")
    changes = {k: v for k, v in overrides.items() if v is not None}
    return replace(_PRESETS[key], **changes)
