"""Checkpoints: a folder of safetensors weights + config.json + MODEL_CARD.md, versioned and hashed.

Layout of one checkpoint folder (any kind: "diffusion", "codec", "depth"):

    config.json        {"format": "mate-checkpoint/1", "kind", "name", "version", "sha256", "weights", "model": {...},
                        ...kind-specific keys (a diffusion checkpoint: "codec" reference, "inference" defaults)}
    model.safetensors  the weights; `sha256` is the hash of this file's bytes (checked on load)
    MODEL_CARD.md      what it is, how it was made (the exact command), its numbers

A diffusion checkpoint names its codec: {"kind": "small_autoencoder", "path": "codec"} (a codec checkpoint folder,
relative to the diffusion folder or absolute), {"kind": "sd_vae", "path": "/models/sd-v1-4/vae"} (a diffusers
AutoencoderKL folder on disk) or {"kind": "space_to_depth", "factor": 4} (lossless, no weights). The shipped defaults
live in mate_engine/weights/{diffusion,codec,depth}/.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from mate_engine.errors import InputError
from mate_engine.maps import atomic_path
from mate_engine.models.codec import (
    Codec,
    SDVAECodec,
    SmallAutoencoder,
    SmallAutoencoderConfig,
    SpaceToDepthCodec,
    codec_preset,
)
from mate_engine.models.dual_unet import DualUNet, DualUNetConfig, PresetName, preset_config

CHECKPOINT_FORMAT = "mate-checkpoint/1"
WEIGHTS_FILE = "model.safetensors"
DEFAULT_WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


@dataclass
class CheckpointInfo:
    """What a checkpoint says about itself; `model_record()` is what material.json's `model` holds."""

    path: Path
    kind: str
    name: str
    version: str
    sha256: str
    config: dict[str, Any] = field(default_factory=dict)  # the whole config.json

    def model_record(self) -> dict[str, str]:
        return {"name": self.name, "version": self.version, "sha256": self.sha256}


def file_sha256(path: str | os.PathLike[str]) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------------------------
# Any kind


def write_checkpoint(
    folder: str | os.PathLike[str],
    *,
    kind: str,
    name: str,
    version: str,
    weights: dict[str, torch.Tensor],
    model_config: dict[str, Any],
    extra: dict[str, Any] | None = None,
    card: str | None = None,
) -> CheckpointInfo:
    """Write weights, config.json and MODEL_CARD.md into `folder` (each file atomically; weights first, so a
    config.json never names weights that are not complete). `card` is Markdown appended to the generated card
    (how it was trained: the exact command, data, measured numbers)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / WEIGHTS_FILE) as tmp:
        save_file({k: v.detach().contiguous().cpu() for k, v in weights.items()}, str(tmp))
    sha = file_sha256(folder / WEIGHTS_FILE)
    config: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "kind": kind,
        "name": name,
        "version": version,
        "weights": WEIGHTS_FILE,
        "sha256": sha,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "model": model_config,
        **(extra or {}),
    }
    with atomic_path(folder / "config.json") as tmp:
        tmp.write_text(json.dumps(config, indent=2) + "\n")
    parameters = sum(v.numel() for v in weights.values())
    with atomic_path(folder / "MODEL_CARD.md") as tmp:
        tmp.write_text(_model_card(config, parameters, card))
    return CheckpointInfo(folder, kind, name, version, sha, config)


def _model_card(config: dict[str, Any], parameters: int, body: str | None) -> str:
    lines = [
        f"# {config['name']} {config['version']}",
        "",
        f"- kind: {config['kind']}",
        f"- weights: `{config['weights']}`, sha256 `{config['sha256']}`",
        f"- parameters: {parameters:,}",
        f"- created: {config['created']}",
        "",
        "## Configuration",
        "",
        "```json",
        json.dumps({k: v for k, v in config.items() if k not in ("sha256", "created")}, indent=2),
        "```",
        "",
    ]
    if body:
        lines += [body.strip(), ""]
    return "\n".join(lines)


def read_checkpoint_config(folder: str | os.PathLike[str], kind: str | None = None) -> dict[str, Any]:
    """config.json of a checkpoint folder, checked for format and (when given) kind; problems are InputErrors."""
    folder = Path(folder)
    path = folder / "config.json"
    if not path.is_file():
        raise InputError(f"{str(folder)!r} is not a MatE checkpoint (no config.json there)", field="checkpoint")
    try:
        config: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{str(path)!r} is not readable JSON ({e})", field="checkpoint") from None
    if config.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{str(path)!r} is not a {CHECKPOINT_FORMAT} config", field="checkpoint")
    if kind is not None and config.get("kind") != kind:
        raise InputError(
            f"{str(folder)!r} holds a {config.get('kind')!r} checkpoint, expected {kind!r}", field="checkpoint"
        )
    return config


def read_checkpoint(
    folder: str | os.PathLike[str], kind: str | None = None
) -> tuple[CheckpointInfo, dict[str, torch.Tensor]]:
    """config and weights of a checkpoint; the weights' sha256 must match the one recorded."""
    folder = Path(folder)
    config = read_checkpoint_config(folder, kind)
    weights_path = folder / config.get("weights", WEIGHTS_FILE)
    if not weights_path.is_file():
        raise InputError(f"checkpoint {str(folder)!r} has no weights file {weights_path.name!r}", field="checkpoint")
    sha = file_sha256(weights_path)
    if config.get("sha256") and config["sha256"] != sha:
        raise InputError(
            f"checkpoint {str(folder)!r}: {weights_path.name} does not match the sha256 in config.json (corrupt or "
            "replaced); re-copy the checkpoint",
            field="checkpoint",
        )
    info = CheckpointInfo(folder, str(config["kind"]), str(config["name"]), str(config["version"]), sha, config)
    return info, load_file(str(weights_path))


# ---------------------------------------------------------------------------------------------------------------
# Codec checkpoints


def save_codec_checkpoint(
    folder: str | os.PathLike[str],
    codec: SmallAutoencoder,
    *,
    name: str = "mate-codec",
    version: str = "0.0.0",
    card: str | None = None,
    extra: dict[str, Any] | None = None,
) -> CheckpointInfo:
    return write_checkpoint(
        folder,
        kind="codec",
        name=name,
        version=version,
        weights=codec.state_dict(),
        model_config={"codec": "small_autoencoder", **codec.config.to_dict()},
        extra=extra,
        card=card,
    )


def load_small_autoencoder(folder: str | os.PathLike[str]) -> tuple[SmallAutoencoder, CheckpointInfo]:
    info, weights = read_checkpoint(folder, "codec")
    model_config = dict(info.config["model"])
    model_config.pop("codec", None)
    codec = SmallAutoencoder(SmallAutoencoderConfig.from_dict(model_config))
    codec.load_state_dict(weights)
    return codec.eval(), info


def load_codec(reference: dict[str, Any], base: str | os.PathLike[str] | None = None) -> tuple[Codec, str]:
    """The codec a diffusion checkpoint names. Returns (codec, an identity string: sha256 of our codec's weights, or
    the SD VAE folder). A relative `path` is taken from `base` (the diffusion checkpoint folder)."""
    kind = reference.get("kind")
    if kind == "space_to_depth":
        factor = int(reference.get("factor", 4))
        return SpaceToDepthCodec(factor), f"space_to_depth:{factor}"
    raw = reference.get("path")
    if not raw:
        raise InputError(f"the checkpoint's codec reference {reference} has no path", field="checkpoint")
    path = Path(raw)
    if not path.is_absolute() and base is not None:
        path = Path(base) / path
    if kind == "small_autoencoder":
        codec, info = load_small_autoencoder(path)
        return codec, info.sha256
    if kind == "sd_vae":
        return SDVAECodec.from_folder(path), str(path)
    raise InputError(
        f"unknown codec kind {kind!r} (expected small_autoencoder, sd_vae or space_to_depth)", field="checkpoint"
    )


# ---------------------------------------------------------------------------------------------------------------
# Diffusion checkpoints


def save_diffusion_checkpoint(
    folder: str | os.PathLike[str],
    model: DualUNet,
    *,
    codec: dict[str, Any],
    name: str = "mate-diffusion",
    version: str = "0.0.0",
    reference_size: int = 128,
    card: str | None = None,
    extra: dict[str, Any] | None = None,
) -> CheckpointInfo:
    """`codec` is the codec reference ({"kind", "path"}; a relative path is taken from `folder`).
    `reference_size` is the edge, in pixels, the condition image is resized to at inference (the training size).
    The noise schedule is written once more as scheduler_config.json, the diffusers scheduler config every sampler
    of the model is built from (`NoiseScheduleConfig.diffusers_config`), so other diffusers tools can read it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "scheduler_config.json") as tmp:
        scheduler = {"_class_name": "DDPMScheduler", **model.config.schedule.diffusers_config()}
        tmp.write_text(json.dumps(scheduler, indent=2) + "\n")
    return write_checkpoint(
        folder,
        kind="diffusion",
        name=name,
        version=version,
        weights=model.state_dict(),
        model_config=model.config.to_dict(),
        extra={"codec": codec, "inference": {"reference_size": reference_size}, **(extra or {})},
        card=card,
    )


def load_diffusion_model(
    folder: str | os.PathLike[str], device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
) -> tuple[DualUNet, CheckpointInfo]:
    info, weights = read_checkpoint(folder, "diffusion")
    config = DualUNetConfig.from_dict(info.config["model"])
    model = DualUNet(config)
    # Checkpoints written before the reference was pruned hold weights it no longer has: drop exactly those.
    weights = {k: v for k, v in weights.items() if not k.startswith(tuple(model.pruned_prefixes))}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise InputError(
            f"checkpoint {str(folder)!r} does not fit its own config ({len(missing)} missing, "
            f"{len(unexpected)} unexpected weights)",
            field="checkpoint",
        )
    return model.to(device=device, dtype=dtype).eval(), info


def resolve_checkpoint(checkpoint: str | os.PathLike[str] | None) -> Path:
    """The diffusion checkpoint folder to use: `checkpoint` (or its `diffusion/` subfolder), else the shipped default.

    No silent random weights: when nothing is there, an InputError tells the user to pass --checkpoint."""
    if checkpoint is None:
        default = DEFAULT_WEIGHTS_DIR / "diffusion"
        if not (default / "config.json").is_file():
            raise InputError(
                f"no trained model is installed yet ({default} is empty); pass `checkpoint` DIR with a folder "
                "made by `mate train --target diffusion` (or set MATE_CHECKPOINT for the service)",
                field="checkpoint",
            )
        return default
    folder = Path(checkpoint)
    if not folder.is_dir():
        raise InputError(f"checkpoint folder {str(folder)!r} does not exist", field="checkpoint")
    if not (folder / "config.json").is_file() and (folder / "diffusion" / "config.json").is_file():
        return folder / "diffusion"
    return folder


# ---------------------------------------------------------------------------------------------------------------
# Random checkpoints for tests


def save_random_checkpoint(
    folder: str | os.PathLike[str],
    preset: PresetName = "tiny",
    seed: int = 0,
    *,
    codec: str = "tiny",
    reference_size: int = 64,
    **model_overrides: Any,
) -> Path:
    """A complete, loadable, random-init diffusion checkpoint (with its small codec in `folder/codec/`) for tests.

    `preset` names the DualUNet layout, `codec` the SmallAutoencoder preset (or "space_to_depth"); `model_overrides`
    replace DualUNetConfig fields (for example concat_reference=True). Returns `folder`. Its outputs are noise-like:
    for plumbing only."""
    folder = Path(folder)
    torch.manual_seed(seed)
    if codec == "space_to_depth":
        lossless = SpaceToDepthCodec(4)
        latent_channels, reference = lossless.latent_channels, lossless.reference()
    else:
        autoencoder = SmallAutoencoder(codec_preset(codec))
        save_codec_checkpoint(folder / "codec", autoencoder, name=f"random-codec-{codec}", version=f"seed{seed}")
        latent_channels, reference = autoencoder.latent_channels, {"kind": "small_autoencoder", "path": "codec"}
    config = preset_config(preset, latent_channels=latent_channels, **model_overrides)
    model = DualUNet(config)
    save_diffusion_checkpoint(
        folder,
        model,
        codec=reference,
        name=f"random-{preset}",
        version=f"seed{seed}",
        reference_size=reference_size,
        card="Random initialisation, for tests: `mate_engine.checkpoint.save_random_checkpoint`. Not a trained model.",
    )
    return folder
