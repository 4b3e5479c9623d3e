"""What `mate train` does: build the target's data and objective from a preset, then run the loop.

Prepared data (resized samples, rectified conditions, pre-encoded latents) is cached in RUN_DIR/cache, so a resumed
run starts at once and sees exactly the data the first invocation saw.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate_engine import checkpoint
from mate_engine.errors import InputError
from mate_engine.models.codec import letterbox_square
from mate_engine.runtime import flush_denormals
from mate_engine.training.data import TensorBank, load_bank, open_samples, resize_sample
from mate_engine.training.ddp import DistContext, barrier, init_distributed, shutdown
from mate_engine.training.loop import LoopConfig, Objective, has_state, train
from mate_engine.training.presets import TrainPreset, check_foreshortening, get_preset
from mate_engine.training.residual_warp import ResidualWarp

MAP_KEYS = ("albedo", "normal", "roughness", "height")
# A rectifier: (image HxWx3 uint8, mask HxW bool, depth HxW float32, K 3x3, the sample's generator)
# -> (rectified HxWx3 [0, 1], mask HxW).
Rectifier = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.random.Generator], tuple[np.ndarray, np.ndarray]
]


def loop_config(preset: TrainPreset, seed: int) -> LoopConfig:
    """The preset's loop with the run's seed."""
    return replace(preset.loop, seed=seed)


def data_identity(data: str) -> str:
    """What names a --data value in a cache key: its absolute folder(s), or the render spec."""
    if data.startswith("render:"):
        return data
    return ",".join(os.path.abspath(d) for d in data.split(","))


def _cache_key(**parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cached_bank(run_dir: Path, name: str, key: str, build: Callable[[], TensorBank]) -> TensorBank:
    """RUN_DIR/cache/NAME-KEY.pt when present, else `build()` saved there."""
    path = run_dir / "cache" / f"{name}-{key}.pt"
    if path.is_file():
        return TensorBank(torch.load(path, weights_only=True))
    bank = build()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(bank.tensors, tmp)
    os.replace(tmp, path)
    return bank


# ---------------------------------------------------------------------------------------------------------------
# Rectifying the synthetic photos for the diffusion condition


def metric_rectification(
    image: np.ndarray, mask: np.ndarray, depth: np.ndarray, k: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The product's own rectification on the render's exact metric depth: the condition in its target's frame."""
    from mate_engine.geometry.inputs import RectifyRequest
    from mate_engine.geometry.rectify import rectify_request

    w = mask.shape[1]
    fov = float(np.degrees(2 * np.arctan(w / (2 * float(k[0, 0])))))
    valid = mask & np.isfinite(depth) & (depth > 0)
    if valid.sum() < 16:
        return image.astype(np.float32) / 255.0, mask
    d = np.where(valid, depth, float(np.median(depth[valid]))).astype(np.float32)
    request = RectifyRequest(image=image, mask=valid, depth=d, depth_mode="metric", mode="depth", fov_deg=fov)
    rect = rectify_request(request)
    return rect.image, rect.mask


def aligned_rectifier(warp: ResidualWarp) -> Rectifier:
    """Rectify by the exact metric depth, then distort by a bounded residual drawn from the sample's generator.

    Why not the depth read as relative depth with the automatic shift (what an estimate gives): on rendered
    samples that leaves half the conditions nearly unrelated to their targets (the median blurred NCC of the grey
    condition with the grey albedo is about 0.2, against 0.55 with the metric depth), and a model trained on them
    learns that the photo's layout carries little information. The residual warp teaches tolerance instead."""

    def rectify(
        image: np.ndarray, mask: np.ndarray, depth: np.ndarray, k: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        rect, rect_mask = metric_rectification(image, mask, depth, k)
        return warp.apply(rect, rect_mask, rng)

    return rectify


def sample_generator(seed: int, index: int) -> np.random.Generator:
    """The generator of sample `index`'s residual warp: the same draw whichever chunk or run prepares it."""
    return np.random.default_rng([seed, index])


def rectified_condition(
    sample: dict[str, Any], rectify: Rectifier, resolution: int, rng: np.random.Generator
) -> dict[str, torch.Tensor]:
    """{"rectified": 3xRxR, "rectified_mask": 1xRxR} of one synth sample: rectified by its depth, letterboxed."""
    image = np.round(torch.as_tensor(sample["image"]).permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    mask = torch.as_tensor(sample["mask"]).reshape(image.shape[:2]).numpy() > 0.5
    depth = torch.as_tensor(sample["depth"]).reshape(image.shape[:2]).numpy().astype(np.float32)
    rect, rect_mask = letterbox_square(*rectify(image, mask, depth, np.asarray(sample["K"], np.float64), rng))
    pair = resize_sample(
        {"rectified": torch.from_numpy(np.ascontiguousarray(rect.transpose(2, 0, 1))).float(),
         "mask": torch.from_numpy(rect_mask.astype(np.float32))[None]},
        resolution,
        ("rectified", "mask"),
    )  # fmt: skip
    return {"rectified": pair["rectified"], "rectified_mask": pair["mask"]}


def diffusion_pixels(
    samples: Any, indices: list[int], resolution: int, rectify: Rectifier, seed: int = 0
) -> TensorBank:
    """The maps (resized to RxR) and the letterboxed rectified photo (RxR) of the samples at `indices`."""
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in (*MAP_KEYS, "rectified", "rectified_mask")}
    for i in indices:
        s = samples[i]
        condition = rectified_condition(s, rectify, resolution, sample_generator(seed, i))
        for k, v in {**resize_sample(s, resolution, MAP_KEYS), **condition}.items():
            rows[k].append(v)
    return TensorBank({k: torch.stack(v) for k, v in rows.items()})


def diffusion_latents(
    samples: Any, count: int, preset: TrainPreset, rectify: Rectifier, codec: Any, seed: int
) -> TensorBank:
    """Rectify and encode every sample in chunks (the pixels of a whole data set need not fit in memory)."""
    from tqdm import tqdm

    from mate_engine.training.diffusion_objective import encode_bank

    parts: list[TensorBank] = []
    chunk = 64
    for start in tqdm(range(0, count, chunk), desc="rectify + encode", file=sys.stderr):
        indices = list(range(start, min(start + chunk, count)))
        pixels = diffusion_pixels(samples, indices, preset.resolution, rectify, seed)
        parts.append(encode_bank(codec, pixels, preset.reference_edge))
    return TensorBank({k: torch.cat([p.tensors[k] for p in parts]) for k in parts[0].tensors})


# ---------------------------------------------------------------------------------------------------------------
# Objectives per target


def depth_objective(
    preset: TrainPreset, data: str, run: Path, seed: int, materials: str | None, hdri: str | None
) -> Objective:
    from mate_engine.training.depth_objective import DEPTH_KEYS, DepthObjective

    key = _cache_key(data=data_identity(data), res=preset.resolution, keys=DEPTH_KEYS, m=materials, h=hdri, s=seed)
    bank = cached_bank(
        run, "depth", key,
        lambda: load_bank(data, preset.resolution, DEPTH_KEYS, seed=seed, materials=materials, hdri=hdri),
    )  # fmt: skip
    return DepthObjective(bank, preset)


def codec_pool(data: str, resolution: int, seed: int, materials: str | None, hdri: str | None) -> torch.Tensor:
    """Nx3xHxW in [-1, 1]: the synth samples' maps and masked photos, plus crops of the `materials` folders (the
    real maps themselves, besides their renders)."""
    from mate_engine.training.codec_objective import CODEC_KEYS, codec_images
    from mate_engine.training.data import material_folder_bank

    size = max(resolution * 2, 128)
    pools = [codec_images(load_bank(data, size, CODEC_KEYS, seed=seed, materials=materials, hdri=hdri))]
    if materials:
        pools.append(codec_images(material_folder_bank(materials, size)))
        # And at twice the detail: each material at 2S, cut into four SxS tiles.
        fine = codec_images(material_folder_bank(materials, 2 * size))  # Nx3x2Sx2S
        pools.append(torch.cat([fine[..., y : y + size, x : x + size] for y in (0, size) for x in (0, size)]))
    return torch.cat(pools)


def codec_objective(
    preset: TrainPreset, data: str, run: Path, seed: int, materials: str | None, hdri: str | None
) -> Objective:
    from mate_engine.training.codec_objective import CodecObjective

    if preset.steps <= 0:
        raise InputError(
            "the paper preset uses the frozen SD VAE (a local diffusers folder): nothing to train", "preset"
        )
    key = _cache_key(data=data_identity(data), res=preset.resolution, m=materials, h=hdri, s=seed)
    bank = cached_bank(
        run, "codec", key,
        lambda: TensorBank({"pool": codec_pool(data, preset.resolution, seed, materials, hdri)}),
    )  # fmt: skip
    return CodecObjective(bank.tensors["pool"], preset)


def diffusion_objective(
    preset: TrainPreset,
    data: str,
    run: Path,
    seed: int,
    materials: str | None,
    hdri: str | None,
    codec_dir: str | None,
    init_from: str | None = None,
) -> Objective:
    from mate_engine.models.dual_unet import preset_config
    from mate_engine.training.diffusion_objective import DiffusionObjective

    codec, reference, codec_id = diffusion_codec(codec_dir, preset)
    layout: dict[str, Any] = {"latent_channels": codec.latent_channels}
    if preset.concat_reference is not None:
        layout["concat_reference"] = preset.concat_reference
    config = preset_config(preset.model_preset, **layout)  # type: ignore[arg-type]
    if config.has_predictor and preset.latent_crop:
        config.predictor_window = preset.latent_crop  # inference runs the predictor over windows of its crops
    if preset.predictor_context:
        if not config.has_predictor:
            raise InputError(
                f"--predictor-context needs a layout with a predictor ({preset.name} has none)", "predictor_context"
            )
        config.predictor_context = preset.predictor_context
    check_foreshortening(preset, preset.resolution // codec.downsample_factor)  # before any data is prepared
    samples, n = open_samples(data, size=preset.resolution * 2, seed=seed, materials=materials, hdri=hdri)
    rectify = aligned_rectifier(preset.residual_warp)
    key = _cache_key(
        data=data_identity(data), res=preset.resolution, ref=preset.reference_edge, m=materials, h=hdri,
        s=seed, codec=codec_id, warp=preset.residual_warp,
    )  # fmt: skip
    latents = cached_bank(run, "latents", key, lambda: diffusion_latents(samples, n, preset, rectify, codec, seed))
    pixels = diffusion_pixels(samples, list(range(min(3, n))), preset.resolution, rectify, seed)
    objective = DiffusionObjective(latents, preset, config, codec, pixels, reference)
    if init_from is not None:
        initialise_from(objective.model, init_from)
    return objective


def initialise_from(model: Any, folder: str) -> None:
    """Load the weights of the diffusion checkpoint in `folder` into `model` (a DualUNet), which must have its
    layout: a fine-tune starts from a trained model with a fresh optimiser. The window the predictor runs over at
    inference is the new run's to set, so it may differ; so may the predictor's context: a context encoder the
    checkpoint lacks starts as built (its output zero, so the predictor starts as trained)."""
    try:
        trained, _ = checkpoint.load_diffusion_model(folder)
    except (InputError, FileNotFoundError, ValueError) as err:
        raise InputError(str(err), field="init_from") from err
    free = {"predictor_window": 0}
    if not trained.config.predictor_context:
        free["predictor_context"] = 0
    mine = {**model.config.to_dict(), **free}
    theirs = {**trained.config.to_dict(), **free}
    if mine != theirs:
        changed = sorted(k for k in mine if mine.get(k) != theirs.get(k))
        raise InputError(f"{folder!r} has another layout ({', '.join(changed)} differ)", field="init_from")
    missing, unexpected = model.load_state_dict(trained.state_dict(), strict=False)
    if unexpected or any(not key.startswith("context_encoder.") for key in missing):
        raise InputError(f"{folder!r} does not hold this model's weights", field="init_from")


def diffusion_codec(codec_dir: str | None, preset: TrainPreset) -> tuple[Any, dict[str, Any], str]:
    """The frozen codec the diffusion model trains on: (codec, its reference for the checkpoint, an identity for the
    latent cache). `codec_dir`: a codec checkpoint folder or "space_to_depth"; None: the preset's choice."""
    from mate_engine.models.codec import SpaceToDepthCodec

    choice = codec_dir or ("space_to_depth" if preset.codec == "space_to_depth" else None)
    if choice == "space_to_depth":
        lossless = SpaceToDepthCodec(4)
        return lossless, lossless.reference(), "space_to_depth:4"
    codec_path = Path(choice) if choice else checkpoint.DEFAULT_WEIGHTS_DIR / "codec"
    if not codec_path.is_dir():
        raise InputError(f"--codec {choice!r} is neither a codec checkpoint folder nor 'space_to_depth'", "codec")
    codec, info = checkpoint.load_small_autoencoder(codec_path)
    return codec, {"kind": "small_autoencoder", "path": str(codec_path.resolve())}, info.sha256


def run_training(
    target: str,
    preset_name: str,
    data: str,
    out: str | os.PathLike[str],
    *,
    steps: int | None = None,
    resume: bool = False,
    materials: str | None = None,
    hdri: str | None = None,
    codec_dir: str | None = None,
    init_from: str | None = None,
    seed: int = 0,
    device: str | None = None,
    overrides: dict[str, Any] | None = None,
    command: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train `target` with preset `preset_name` on `data` into `out`; returns the run summary (rank 0)."""
    flush_denormals()
    preset = get_preset(target, preset_name, steps=steps, **(overrides or {}))
    run = Path(out)
    if resume and not has_state(run):
        raise InputError(f"{run} holds no saved state to resume (drop --resume to start a run)", field="resume")
    if not resume and has_state(run):
        raise InputError(f"{run} already holds a run: add --resume to continue it, or pick another --out", "out")
    if init_from is not None:
        if target != "diffusion":
            raise InputError("a checkpoint to start from applies to --target diffusion only", field="init_from")
        try:  # before any data is prepared
            checkpoint.read_checkpoint_config(init_from, "diffusion")
        except InputError as err:
            raise InputError(err.message, field="init_from") from None
    ctx: DistContext = init_distributed(device)
    try:
        if target == "depth":
            objective = depth_objective(preset, data, run, seed, materials, hdri)
        elif target == "codec":
            objective = codec_objective(preset, data, run, seed, materials, hdri)
        elif target == "diffusion":
            objective = diffusion_objective(preset, data, run, seed, materials, hdri, codec_dir, init_from)
        else:
            raise InputError(f"unknown target {target!r}; choose codec, depth or diffusion", field="target")
        barrier(ctx)
        info = {"target": target, "preset": preset.to_dict(), "data": data, "materials": materials, "hdri": hdri}
        if command:
            info["command"] = command
        return train(objective, loop_config(preset, seed), run, resume=resume, ctx=ctx, info=info, progress=progress)
    finally:
        shutdown(ctx)
