"""Training presets: a model layout paired with data, batch, resolution and the loop's settings, per target.

`tiny` is sized for this project's 2-core CPU (each target in minutes to about an hour or two), `small` for one GPU,
`paper` for the paper's recipe (supplement: AdamW at a fixed 6.4e-5, batch 32, about 400k iterations, 4 GPUs). The
model layouts themselves live with their models (`dual_unet.preset_config`, `codec.codec_preset`, the depth net's
widths); a preset names one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

from mate_engine.errors import InputError
from mate_engine.training.augment import FULL_AUGMENT, NO_AUGMENT, MapAugment
from mate_engine.training.loop import LoopConfig
from mate_engine.training.residual_warp import NO_WARP, ResidualWarp

Target = Literal["codec", "depth", "diffusion"]
PresetName = Literal["tiny", "small", "paper"]
TrainParts = Literal["all", "predictor", "refiner"]
TARGETS: tuple[str, ...] = ("codec", "depth", "diffusion")
PRESET_NAMES: tuple[str, ...] = ("tiny", "small", "paper")
LOOP_FIELDS = frozenset(f.name for f in fields(LoopConfig))
# the augmentation's strengths, also accepted by name; its on/off flags come as a whole MapAugment (`augment`)
AUGMENT_FIELDS = frozenset(("albedo_variation", "foreshorten"))


@dataclass(frozen=True)
class TrainPreset:
    """Everything `mate train --target T --preset P` fixes; `--steps`, `--lr` and the others override it."""

    target: str
    name: str
    model_preset: str  # the model's layout by name (dual_unet.preset_config / codec_preset / DepthNet widths)
    resolution: int  # pixel edge of the training frames (maps and images); latents are resolution / codec factor
    batch_size: int  # per process (DDP multiplies it by the world size)
    loop: LoopConfig  # steps, learning rate, warm-up, EMA, clipping, bookkeeping; the seed is the run's
    cond_dropout: float = 0.1  # diffusion: fraction of samples trained with a zeroed reference (for guidance)
    concat_reference: bool | None = None  # diffusion: override the layout's concat_reference (None: the layout's)
    codec: str = "trained"  # diffusion: "trained" (the `--target codec` autoencoder) or "space_to_depth" (lossless)
    latent_crop: int = 0  # diffusion: train on random crops of this many latent cells a side (0: whole frames)
    reference_resolution: int = 0  # diffusion: pixel edge of the reference's whole-frame condition (0: resolution)
    residual_warp: ResidualWarp = field(default=NO_WARP)  # diffusion: the bounded distortion of each condition
    predictor_weight: float = 1.0  # diffusion with a predictor: weight of its L1 loss beside the noise loss
    structure_weight: float = 0.0  # diffusion with a predictor: weight of its structure loss (losses.structure_loss)
    # diffusion with a predictor: the structure loss leaves out the normal of crops whose true normal X or Y spreads
    # (blurred, [-1, 1] units) less than this; 0: only flat ones (losses.FLAT_STD)
    normal_relief_std: float = 0.0
    augment: MapAugment = field(default=NO_AUGMENT)  # diffusion: flips/turns and colour swaps per sample (augment.py)
    # diffusion with a predictor: "all" trains every part; "predictor" only the predictor (the refining U-Nets are
    # frozen and not run: about a fifth of the step's time), the shipped default path (strength 0) being its output;
    # "refiner" the two refining U-Nets on a frozen predictor's residual (what `--strength` > 0 samples), with the
    # noise loss alone.
    train_parts: TrainParts = "all"
    predictor_context: int = 0  # diffusion with a predictor: width of its whole-photo context (DualUNetConfig)

    @property
    def steps(self) -> int:
        return self.loop.steps

    @property
    def reference_edge(self) -> int:
        """The reference condition's pixel edge in training, and so at inference (the checkpoint records it)."""
        return self.reference_resolution or self.resolution

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _loop(steps: int, lr: float, **settings: Any) -> LoopConfig:
    """A preset's loop: the project's usual warm-up (100 steps) and sheet cadence (every 500) unless given."""
    return LoopConfig(**{"steps": steps, "lr": lr, "warmup_steps": 100, "sample_every": 500, **settings})


_PRESETS: dict[tuple[str, str], TrainPreset] = {
    # -- codec: the small autoencoder on material maps and photos ---------------------------------------------------
    # tiny: 32-pixel crops (the network is convolutional; the crop only bounds the context it learns from).
    ("codec", "tiny"): TrainPreset(
        target="codec", name="tiny", model_preset="tiny", resolution=32, batch_size=16,
        loop=_loop(steps=1000, lr=1e-3, warmup_steps=50, ema_decay=0.99),
    ),
    ("codec", "small"): TrainPreset(
        target="codec", name="small", model_preset="small", resolution=128, batch_size=16,
        loop=_loop(steps=20_000, lr=4e-4, ema_decay=0.999),
    ),
    # The paper preset uses the frozen SD v1.4 VAE: nothing to train (the command refuses it).
    ("codec", "paper"): TrainPreset(
        target="codec", name="paper", model_preset="paper", resolution=256, batch_size=8, loop=_loop(steps=0, lr=0.0)
    ),
    # -- depth: the built-in relative-depth network ------------------------------------------------------------------
    ("depth", "tiny"): TrainPreset(
        target="depth", name="tiny", model_preset="tiny", resolution=64, batch_size=8,
        loop=_loop(steps=1000, lr=1e-3, warmup_steps=50, ema_decay=0.99),
    ),
    ("depth", "small"): TrainPreset(
        target="depth", name="small", model_preset="small", resolution=256, batch_size=16,
        loop=_loop(steps=30_000, lr=3e-4),
    ),
    ("depth", "paper"): TrainPreset(
        target="depth", name="paper", model_preset="small", resolution=384, batch_size=32,
        loop=_loop(steps=100_000, lr=2e-4),
    ),
    # -- diffusion: the dual-branch denoiser --------------------------------------------------------------------------
    # tiny, sized for this 2-core CPU (docs/TRAINING.md, "The tiny diffusion recipe, and why"): the "cpu" layout
    # (space-to-depth latents, predict-and-refine, see dual_unet.preset_config) on
    # - the lossless space-to-depth codec (4x, 48 channels a map): the CPU-trained autoencoder blurs held-out maps
    #   more than the baselines' own error;
    # - conditions rectified by the render's exact metric depth plus a bounded residual warp (0.5% corners, 0.25%
    #   bends: a few pixels at 512, what a good plane estimate leaves), so the photo's layout is the maps' layout
    #   (a deterministic predictor can only hedge against a warp it cannot see, by blurring);
    # - the scale of inference: 512 px frames (the default output size), 96 px crops (24x24 latents); the reference
    #   U-Net reads the whole photo at 128 px, as at inference;
    # - a structure term beside the predictor's L1 (losses.structure_loss): under L1 alone the flat normal is a
    #   strong minimum, and the normals came out flat;
    # - each sample turned, mirrored and colour-swapped (augment.py): six real training materials are few; without
    #   it a predictor-only fine-tune lost held-out albedo structure, with it albedo and height gained
    #   (docs/TRAINING.md, "The shipped model on held-out data").
    ("diffusion", "tiny"): TrainPreset(
        target="diffusion", name="tiny", model_preset="cpu", resolution=512, batch_size=8,
        loop=_loop(steps=10_000, lr=4e-4, warmup_steps=200, ema_decay=0.999, sample_every=1000),
        codec="space_to_depth", latent_crop=24, reference_resolution=128,
        residual_warp=ResidualWarp(corner_fraction=0.005, bend_fraction=0.0025), structure_weight=0.5,
        augment=FULL_AUGMENT,
    ),
    ("diffusion", "small"): TrainPreset(
        target="diffusion", name="small", model_preset="small", resolution=256, batch_size=16,
        loop=_loop(steps=100_000, lr=1e-4, sample_every=2000),
    ),
    ("diffusion", "paper"): TrainPreset(
        target="diffusion", name="paper", model_preset="paper", resolution=512, batch_size=32,
        loop=_loop(steps=400_000, lr=6.4e-5, warmup_steps=0, ema_decay=0.9999, sample_every=5000),
    ),
}  # fmt: skip


def get_preset(target: str, name: str, **overrides: Any) -> TrainPreset:
    """The preset of `target` named `name`, with fields replaced by `overrides` (None values are ignored); the
    loop's fields (steps, lr, warmup_steps, ...) and the augmentation's strengths (AUGMENT_FIELDS, applied to
    `augment` when that is given, else to the preset's) are accepted by name too."""
    key = (target, name)
    if key not in _PRESETS:
        raise ValueError(f"no preset {name!r} for target {target!r}; choose one of {PRESET_NAMES}")
    changes = {k: v for k, v in overrides.items() if v is not None}
    preset = _PRESETS[key]
    loop_changes = {k: changes.pop(k) for k in list(changes) if k in LOOP_FIELDS}
    if loop_changes:
        changes["loop"] = replace(preset.loop, **loop_changes)
    augment_changes = {k: changes.pop(k) for k in list(changes) if k in AUGMENT_FIELDS}
    if augment_changes:
        changes["augment"] = replace(changes.get("augment", preset.augment), **augment_changes)
    return replace(preset, **changes)


def check_foreshortening(preset: TrainPreset, frame_cells: int) -> None:
    """Foreshortening reads each crop from a wider window of the frame (`frame_cells` latent cells a side): an
    InputError for a preset without crops or a window larger than the frame."""
    strongest = preset.augment.foreshorten
    if strongest <= 0:
        return
    if not preset.latent_crop:
        raise InputError(f"foreshortening needs crops: the {preset.name} preset trains on whole frames",
                         "foreshorten")  # fmt: skip
    window = preset.augment.source_cells(preset.latent_crop)
    if window > frame_cells:
        raise InputError(
            f"foreshortening {strongest:g} reads {window}-cell windows for {preset.latent_crop}-cell crops, more "
            f"than the {frame_cells}-cell frame: lower it or raise --resolution", "foreshorten",
        )  # fmt: skip
