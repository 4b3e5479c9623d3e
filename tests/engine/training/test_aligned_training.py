"""The diffusion data and model are fit for extraction: conditions line up with their targets, and a small model
trained on a handful of rendered samples reproduces their albedo from their conditions (the sanity check of any
conditional generative model: if it cannot memorise 16 samples, it cannot generalise from 500)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from mate_engine.evaluation.metrics import ssim
from mate_engine.models.codec import SpaceToDepthCodec, decode_maps
from mate_engine.models.dual_unet import preset_config
from mate_engine.sampling.sampler import SamplerSettings, sample
from mate_engine.synth.dataset import RenderedDataset
from mate_engine.training.augment import NO_AUGMENT
from mate_engine.training.data import TensorBank
from mate_engine.training.diffusion_objective import DiffusionObjective, encode_bank
from mate_engine.training.loop import LoopConfig, train
from mate_engine.training.presets import get_preset
from mate_engine.training.residual_warp import NO_WARP, ResidualWarp, parse_residual_warp
from mate_engine.training.runner import aligned_rectifier, rectified_condition, sample_generator

MEMORISE_STEPS = 300


def blurred_ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray, sigma: float = 2.0) -> float:
    """Zero-lag NCC of two HxW images after a Gaussian blur, over `mask`."""
    x, y = gaussian_filter(a, sigma)[mask], gaussian_filter(b, sigma)[mask]
    x, y = x - x.mean(), y - y.mean()
    return float((x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum() + 1e-12))


def test_the_residual_warp_is_bounded_and_none_is_the_identity() -> None:
    warp = ResidualWarp(corner_fraction=0.02, bend_fraction=0.01)
    h, w = 48, 64
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    for seed in range(5):
        map_x, map_y = warp.displacement((h, w), np.random.default_rng(seed))
        moved = np.hypot(map_x - xs, map_y - ys)
        # A homography moves no pixel further than its farthest corner; the bend adds at most its own bound.
        assert moved.max() <= (0.02 * np.sqrt(2) + 0.01 * np.sqrt(2)) * w + 1e-3
        assert moved.max() > 0.1  # and it does move
    map_x, map_y = NO_WARP.displacement((h, w), np.random.default_rng(0))
    assert np.allclose(map_x, xs, atol=1e-3) and np.allclose(map_y, ys, atol=1e-3)


def test_the_residual_warp_of_a_run_can_be_chosen() -> None:
    """`mate train --residual-warp CORNER,BEND` reaches the preset: 0,0 is no warp at all."""
    assert parse_residual_warp("0,0") == NO_WARP
    chosen = get_preset("diffusion", "tiny", residual_warp=parse_residual_warp("0.01,0.002")).residual_warp
    assert chosen == ResidualWarp(corner_fraction=0.01, bend_fraction=0.002)
    assert get_preset("diffusion", "tiny", residual_warp=None).residual_warp == ResidualWarp(0.005, 0.0025)


def test_training_conditions_line_up_with_their_targets() -> None:
    """Rendered samples, rectified as training rectifies them (exact metric depth + the preset's bounded residual
    warp): the median blurred NCC of the grey condition with the grey true albedo is at least 0.45 (rectified by
    the depth read as relative with the automatic shift, the earlier recipe, it was about 0.2 on real materials)."""
    warp = get_preset("diffusion", "tiny").residual_warp
    dataset = RenderedDataset(size=128, seed=11, length=16)
    scores = []
    for i in range(len(dataset)):
        s = dataset[i]
        condition = rectified_condition(s, aligned_rectifier(warp), 128, sample_generator(0, i))
        mask = condition["rectified_mask"][0].numpy() > 0.5
        scores.append(blurred_ncc(condition["rectified"].mean(0).numpy(), s["albedo"].mean(0).numpy(), mask))
    assert float(np.median(scores)) >= 0.45, scores


@pytest.fixture(scope="module")
def memorised(tmp_path_factory: pytest.TempPathFactory) -> tuple[DiffusionObjective, Path]:
    """A small predict-and-refine model of the shipped layout trained on 16 samples (32 px, whole frames) of
    textured planes (tests/engine/training/conftest.py) photographed under a low light."""
    from tests.engine.training.conftest import textured_planes

    torch.manual_seed(0)
    planes = textured_planes(16, 32, seed=4).tensors
    # The photo: the albedo lit by a low sun over the relief (Lambert on the true normals) at a dim exposure, so
    # the photo itself is far from its albedo and the model has to learn the de-lighting.
    light = torch.nn.functional.normalize(torch.tensor([0.8, 0.3, 0.5]), dim=0).view(1, 3, 1, 1)
    shading = (planes["normal"] * light).sum(1, keepdim=True).clamp_min(0)
    photo = (planes["albedo"] * (0.15 + 0.85 * shading) * 0.8).clamp(0, 1)
    pixels = TensorBank({**planes, "rectified": photo, "rectified_mask": planes["mask"]})
    codec = SpaceToDepthCodec(4)
    # Memorising means fitting the samples as given: the preset's turns and colour swaps are left out.
    preset = get_preset(
        "diffusion", "tiny", resolution=32, reference_resolution=32, batch_size=16, latent_crop=0, cond_dropout=0.0,
        augment=NO_AUGMENT,
    )  # fmt: skip
    config = preset_config("cpu", block_out_channels=(32, 32), predictor_channels=(32, 64))
    objective = DiffusionObjective(encode_bank(codec, pixels, 32), preset, config, codec, pixels, codec.reference())
    run = tmp_path_factory.mktemp("memorise")
    loop = LoopConfig(steps=MEMORISE_STEPS, lr=2e-3, warmup_steps=20, ema_decay=0.9, log_every=50)
    train(objective, loop, run, progress=False)
    return objective, run


def objective_photo(objective: DiffusionObjective, i: int) -> np.ndarray:
    """Sample i's condition (the masked photo) decoded from the bank, HxWx3 in [0, 1]."""
    condition = objective.codec.decode(objective.latents.take(torch.tensor([i]))["cond"])
    return ((condition[0].permute(1, 2, 0) + 1) / 2).clamp(0, 1).numpy()


def test_a_model_trained_on_16_samples_reproduces_their_albedo(memorised: tuple[DiffusionObjective, Path]) -> None:
    from mate_engine import checkpoint

    objective, run = memorised
    model, _ = checkpoint.load_diffusion_model(run / "checkpoint")  # the exported EMA, as inference loads it
    bank = objective.latents.take(torch.arange(16))
    scores: list[float] = []
    identity: list[float] = []
    for i in range(16):
        latents = sample(
            model, bank["ref"][i : i + 1], bank["ref_mask"][i : i + 1], tuple(bank["latents"].shape[-2:]),
            SamplerSettings(steps=10, tileable=False, window=None), torch.Generator().manual_seed(i),
            concat_latent=bank["cond"][i : i + 1], concat_mask=bank["cond_mask"][i : i + 1],
        )  # fmt: skip
        albedo = decode_maps(objective.codec, latents).albedo[0].permute(1, 2, 0).numpy()
        true_albedo = decode_maps(objective.codec, bank["latents"][i : i + 1]).albedo[0].permute(1, 2, 0).numpy()
        scores.append(ssim(albedo, true_albedo))
        identity.append(ssim(objective_photo(objective, i), true_albedo))
    # The photo itself (the identity baseline) is far from its albedo: the model learned the de-lighting.
    print(f"albedo SSIM: model {np.mean(scores):.3f}, the photo itself {np.mean(identity):.3f}")
    assert float(np.mean(identity)) < 0.7, identity
    assert float(np.mean(scores)) >= 0.8, scores
