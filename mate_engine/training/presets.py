"""Training presets: a model preset paired with optimiser, batch, steps and resolution, per target.

`tiny` is sized for this project's 2-core CPU (each target in minutes to about an hour), `small` for one GPU,
`paper` for the paper's recipe (supplement: AdamW at a fixed 6.4e-5, batch 32, about 400k iterations, 4 GPUs).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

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
    model_overrides: dict[str, Any] = field(default_factory=dict)  # DualUNetConfig fields over the model preset
    log_every: int = 10
    save_every: int = 250
    sample_every: int = 500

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
    # tiny, sized so that about 10k steps fit in an hour of this 2-core CPU (docs/TRAINING.md has the numbers):
    # - the lossless space-to-depth codec (4x, 48 channels a map): the CPU-trained autoencoder blurs held-out maps
    #   more than the baselines' own error, so no model on its latents could beat them;
    # - the condition also concatenated to the main input: within a CPU budget the KV injection alone barely starts
    #   to carry the condition; the small and paper presets keep the paper's design;
    # - 64 px crops (16x16 latents) of 128 px frames, a 64-wide first level (it emits 4 x 48 channels), the DDPM
    #   linear noise schedule (the usual one for pixel-space diffusion), a higher rate than the paper's.
    ("diffusion", "tiny"): TrainPreset(
        "diffusion",
        "tiny",
        "tiny",
        128,
        16,
        10_000,
        4e-4,
        warmup_steps=200,
        ema_decay=0.999,
        concat_reference=True,
        codec="space_to_depth",
        latent_crop=16,
        model_overrides={
            "block_out_channels": (64, 64, 64),
            # The first level (64) is narrower than the input (192), so the U-Net cannot copy noise through: the
            # skip term does (DualUNet.precondition). A small data_std leans it toward predicting the clean maps, so
            # little noise leaks into samples (at most data_std / 2; 0.25 at EDM's 0.5, measured as grain).
            "skip_connection": True,
            "data_std": 0.1,
            "schedule": {"beta_schedule": "linear", "beta_start": 0.0001, "beta_end": 0.02},
        },
        save_every=250,
        sample_every=500,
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
