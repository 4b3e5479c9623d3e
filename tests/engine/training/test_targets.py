"""Each target trains on tiny data, lowers its loss on a fixed batch and exports a checkpoint that loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mate_engine import checkpoint
from mate_engine.errors import InputError
from mate_engine.models.codec import SmallAutoencoder, codec_preset
from mate_engine.models.depth_net import BuiltinDepthProvider, load_depth_net
from mate_engine.models.dual_unet import DualUNet, preset_config
from mate_engine.training.augment import CROP_ORIGIN_KEY, FRAME_KEY
from mate_engine.training.codec_objective import CodecObjective, codec_images
from mate_engine.training.data import TensorBank
from mate_engine.training.depth_objective import DepthObjective
from mate_engine.training.diffusion_objective import DiffusionObjective, draw_crops, encode_bank
from mate_engine.training.loop import LoopConfig, Objective, read_metrics, train
from mate_engine.training.losses import scale_shift_invariant_loss, structure_loss
from mate_engine.training.presets import get_preset


def fixed_batch_loss_drops(objective: Objective, steps: int, lr: float) -> tuple[float, float]:
    """Loss on one fixed batch (and fixed noise) before and after `steps` AdamW steps on that batch."""
    gen = torch.Generator().manual_seed(0)
    batch = objective.batch(0, gen, "cpu")
    model = objective.model
    opt = torch.optim.AdamW(model.parameters(), lr=lr)

    def loss() -> torch.Tensor:
        return objective.loss(model, batch, torch.Generator().manual_seed(7))[0]

    with torch.no_grad():
        before = float(loss())
    for _ in range(steps):
        opt.zero_grad()
        loss().backward()
        opt.step()
    with torch.no_grad():
        after = float(loss())
    return before, after


def test_scale_shift_invariant_loss_ignores_affine_changes() -> None:
    depth = torch.rand(2, 1, 16, 16) + 0.5
    mask = torch.ones_like(depth, dtype=torch.bool)
    same, _ = scale_shift_invariant_loss(3.0 * depth - 1.0, depth, mask)
    other, _ = scale_shift_invariant_loss(torch.rand(2, 1, 16, 16), depth, mask)
    assert float(same) < 1e-4 < float(other)


def test_structure_loss_rewards_structure_not_contrast() -> None:
    """A copy at a tenth of the contrast scores as the truth itself; a flat map or an unrelated texture scores about
    1 (no structure); an inverted copy 2. A flat truth channel is left out rather than rewarding anything."""
    gen = torch.Generator().manual_seed(3)
    truth = [torch.rand(2, 3, 32, 32, generator=gen) * 2 - 1 for _ in range(4)]

    def score(pred: list[torch.Tensor], true: list[torch.Tensor] = truth) -> float:
        return float(structure_loss(pred, true)[0])

    faint = [0.1 * t + 0.3 for t in truth]
    assert score(faint) < 0.01
    assert score([torch.zeros_like(t) for t in truth]) == pytest.approx(1.0, abs=1e-3)
    assert score([torch.rand(t.shape, generator=gen) for t in truth]) == pytest.approx(1.0, abs=0.1)
    assert score([-t for t in truth]) == pytest.approx(2.0, abs=1e-3)
    flat_normal = [truth[0], torch.zeros_like(truth[1]), truth[2], truth[3]]
    loss, metrics = structure_loss(faint, flat_normal)
    assert "ncc_normal" not in metrics and float(loss) < 0.01


def test_structure_loss_can_leave_out_faint_relief() -> None:
    """With a relief threshold, a truth normal that spreads less than it no longer asks for its shape (an inverted
    copy costs nothing there), while one above it still does; the other maps are untouched."""
    gen = torch.Generator().manual_seed(4)
    truth = [torch.rand(2, 3, 32, 32, generator=gen) * 2 - 1 for _ in range(4)]
    faint_relief = [truth[0], 0.05 * truth[1], truth[2], truth[3]]  # blurred spread about 0.006
    inverted_normal = [truth[0], -truth[1], truth[2], truth[3]]
    asked, asked_metrics = structure_loss(inverted_normal, faint_relief)
    assert asked_metrics["ncc_normal"] < -0.95 and float(asked) > 0.4
    left_out, metrics = structure_loss(inverted_normal, faint_relief, normal_relief_std=0.02)
    assert "ncc_normal" not in metrics and float(left_out) < 0.01
    assert metrics["ncc_albedo"] == pytest.approx(asked_metrics["ncc_albedo"])
    kept, kept_metrics = structure_loss(inverted_normal, truth, normal_relief_std=0.02)  # spread about 0.2
    assert kept_metrics["ncc_normal"] == pytest.approx(-1.0, abs=1e-3) and float(kept) > 0.4


def test_depth_target(planes: TensorBank, tmp_path: Path) -> None:
    preset = get_preset("depth", "tiny", resolution=32, batch_size=4)
    before, after = fixed_batch_loss_drops(DepthObjective(planes, preset), steps=15, lr=2e-3)
    assert after < 0.7 * before
    train(DepthObjective(planes, preset), LoopConfig(steps=3, log_every=1), tmp_path, progress=False)
    net = load_depth_net(tmp_path / "checkpoint")
    provider = BuiltinDepthProvider(tmp_path / "checkpoint")
    depth = provider.estimate(np.zeros((20, 28, 3), np.uint8) + 100)
    assert depth.shape == (20, 28) and depth.dtype == np.float32 and 0 <= depth.min() <= depth.max() <= 1
    assert net.config.input_size == 32
    assert checkpoint.read_checkpoint_config(tmp_path / "checkpoint", "depth")["model"]["input_size"] == 32


def test_codec_target(planes: TensorBank, tmp_path: Path) -> None:
    preset = get_preset("codec", "tiny", resolution=16, batch_size=4)
    pool = codec_images(planes)
    assert pool.shape == (5 * len(planes), 3, 32, 32) and pool.min() >= -1 and pool.max() <= 1
    before, after = fixed_batch_loss_drops(CodecObjective(pool, preset), steps=10, lr=1e-3)
    assert after < 0.8 * before
    train(CodecObjective(pool, preset), LoopConfig(steps=2, log_every=1), tmp_path, progress=False)
    codec, info = checkpoint.load_small_autoencoder(tmp_path / "checkpoint")
    with torch.no_grad():
        z = codec.encode(pool[:8])
    assert abs(float(z.mean())) < 0.5 and 0.5 < float(z.std()) < 2.0  # calibrated to about unit variance
    assert info.kind == "codec"


def diffusion_objective(planes: TensorBank, tmp_path: Path, concat: bool) -> DiffusionObjective:
    torch.manual_seed(0)
    codec = SmallAutoencoder(codec_preset("tiny"))
    checkpoint.save_codec_checkpoint(tmp_path / "codec", codec)
    pixels = TensorBank(
        {**planes.tensors, "rectified": planes.tensors["image"], "rectified_mask": planes.tensors["mask"]}
    )
    latents = encode_bank(codec, pixels, reference_edge=16)
    assert latents.tensors["latents"].shape == (len(planes), 16, 8, 8)
    assert latents.tensors["ref"].shape == (len(planes), 4, 4, 4)  # the whole frame at the reference's edge
    preset = get_preset("diffusion", "tiny", resolution=32, reference_resolution=16, batch_size=4)
    config = preset_config(
        "tiny", latent_channels=4, concat_reference=concat, block_out_channels=(16, 32), norm_num_groups=8
    )
    ref = {"kind": "small_autoencoder", "path": str(tmp_path / "codec")}
    return DiffusionObjective(latents, preset, config, codec, pixels, ref)


def test_diffusion_target(planes: TensorBank, tmp_path: Path) -> None:
    before, after = fixed_batch_loss_drops(diffusion_objective(planes, tmp_path, concat=True), steps=12, lr=2e-3)
    assert after < 0.8 * before
    objective = diffusion_objective(planes, tmp_path, concat=False)
    train(objective, LoopConfig(steps=2, log_every=1), tmp_path / "run", progress=False)
    model, info = checkpoint.load_diffusion_model(tmp_path / "run" / "checkpoint")
    assert info.config["inference"]["reference_size"] == 16  # the reference's training edge
    codec, _ = checkpoint.load_codec(info.config["codec"], tmp_path / "run" / "checkpoint")
    assert codec.latent_channels == model.config.latent_channels
    assert (tmp_path / "run" / "samples" / "step_000002.png").is_file()


def test_crops_keep_maps_and_condition_aligned_and_the_reference_whole() -> None:
    n, h = 5, 8
    grid = torch.arange(n * h * h, dtype=torch.float32).view(n, 1, h, h)
    bank = TensorBank(
        {
            "latents": grid.repeat(1, 4, 1, 1).half(),
            "cond": (grid.repeat(1, 2, 1, 1) + 1000).half(),
            "cond_mask": grid.clone().half(),
            "ref": torch.randn(n, 2, 3, 3).half(),
            "ref_mask": torch.ones(n, 1, 3, 3).half(),
        }
    )
    out = draw_crops(bank, 6, 4, torch.Generator().manual_seed(3), "cpu")
    assert out["latents"].shape == (6, 4, 4, 4) and out["cond"].shape == (6, 2, 4, 4)
    assert out["ref"].shape == (6, 2, 3, 3) and all(out[k].dtype == torch.float32 for k in bank.tensors)
    assert out[FRAME_KEY].tolist() == [[h, h]] * 6
    for i in range(6):
        origin = out["cond_mask"][i, 0]
        assert torch.equal(out["latents"][i, 0], origin) and torch.equal(out["cond"][i, 1], origin + 1000)
        sample, rest = divmod(int(origin[0, 0]), h * h)
        y0, x0 = divmod(rest, h)
        assert torch.equal(origin, grid[sample, 0, y0 : y0 + 4, x0 : x0 + 4])  # a true window of one frame
        assert out[CROP_ORIGIN_KEY][i].tolist() == [y0, x0]  # where it says it was cut
        assert any(torch.equal(out["ref"][i], r.float()) for r in bank.tensors["ref"])  # a whole reference
    assert len({int(out["cond_mask"][i, 0, 0, 0]) for i in range(6)}) > 1  # a window per sample
    assert draw_crops(bank, 2, 0, torch.Generator(), "cpu")["latents"].shape == (2, 4, 8, 8)  # 0: whole frames


def test_tiny_preset_trains_on_the_lossless_codec(planes: TensorBank, tmp_path: Path) -> None:
    from mate_engine.training.runner import diffusion_codec

    preset = get_preset("diffusion", "tiny")
    codec, reference, identity = diffusion_codec(None, preset)
    assert reference == {"kind": "space_to_depth", "factor": 4} and identity == "space_to_depth:4"
    assert codec.latent_channels == 48
    with pytest.raises(InputError, match="space_to_depth"):
        diffusion_codec(str(tmp_path / "missing"), preset)


def test_the_tiny_preset_as_shipped_lowers_its_loss(planes: TensorBank) -> None:
    """The tiny preset's own layout (lossless codec, skip preconditioning, its schedule), not a test-sized one."""
    from mate_engine.training.runner import diffusion_codec

    preset = get_preset("diffusion", "tiny", batch_size=4)
    codec, reference, _ = diffusion_codec(None, preset)
    pixels = TensorBank(
        {**planes.tensors, "rectified": planes.tensors["image"], "rectified_mask": planes.tensors["mask"]}
    )
    latents = encode_bank(codec, pixels, reference_edge=32)
    config = preset_config(preset.model_preset)  # type: ignore[arg-type]
    assert config.skip_connection and config.schedule.beta_schedule == "linear" and config.has_predictor
    torch.manual_seed(0)
    objective = DiffusionObjective(latents, preset, config, codec, pixels, reference)
    before, after = fixed_batch_loss_drops(objective, steps=10, lr=1e-3)
    assert after < 0.8 * before


def _predictor_objective(planes: TensorBank, **preset_fields: object) -> DiffusionObjective:
    """The tiny preset's kind of layout (lossless codec, predictor), test-sized, over `planes`."""
    from mate_engine.training.runner import diffusion_codec

    preset = get_preset("diffusion", "tiny", **{"batch_size": 4, "latent_crop": 0, **preset_fields})
    codec, reference, _ = diffusion_codec(None, preset)
    pixels = TensorBank(
        {**planes.tensors, "rectified": planes.tensors["image"], "rectified_mask": planes.tensors["mask"]}
    )
    latents = encode_bank(codec, pixels, reference_edge=32)
    config = preset_config("cpu", block_out_channels=(16, 16), predictor_channels=(16, 16))
    return DiffusionObjective(latents, preset, config, codec, pixels, reference)


def test_training_the_predictor_alone_leaves_the_rest_as_initialised(planes: TensorBank, tmp_path: Path) -> None:
    from mate_engine.training.augment import MapAugment
    from mate_engine.training.runner import initialise_from

    torch.manual_seed(0)
    trained = _predictor_objective(planes)
    checkpoint.save_diffusion_checkpoint(tmp_path / "init", trained.model, codec=trained.codec_reference)
    torch.manual_seed(1)  # another random start, so loading the checkpoint is seen to replace it
    objective = _predictor_objective(planes, train_parts="predictor", augment=MapAugment(True, True))
    initialise_from(objective.model, str(tmp_path / "init"))
    start = {k: v.clone() for k, v in objective.model.state_dict().items()}
    assert all(torch.equal(start[k], v) for k, v in trained.model.state_dict().items())
    train(objective, LoopConfig(steps=3, log_every=1, lr=1e-3, warmup_steps=0), tmp_path / "run", progress=False)
    after = objective.model.state_dict()
    moved = {k for k in start if not torch.equal(start[k], after[k])}
    assert moved and all(k.startswith("predictor.") for k in moved)
    assert "noise_loss" not in read_metrics(tmp_path / "run")[-1]  # the refining U-Net did not run
    with pytest.raises(InputError, match="another layout"):
        wider = DualUNet(preset_config("cpu", block_out_channels=(16, 32), predictor_channels=(16, 16)))
        initialise_from(wider, str(tmp_path / "init"))
    with pytest.raises(InputError, match="not a MatE checkpoint"):
        initialise_from(objective.model, str(tmp_path / "missing"))


def test_training_the_refiner_alone_leaves_the_predictor_as_initialised(planes: TensorBank, tmp_path: Path) -> None:
    torch.manual_seed(0)
    objective = _predictor_objective(planes, train_parts="refiner")
    start = {k: v.clone() for k, v in objective.model.state_dict().items()}
    train(objective, LoopConfig(steps=3, log_every=1, lr=1e-3, warmup_steps=0), tmp_path / "run", progress=False)
    after = objective.model.state_dict()
    moved = {k for k in start if not torch.equal(start[k], after[k])}
    assert any(k.startswith("main.") for k in moved) and any(k.startswith("reference.") for k in moved)
    assert not any(k.startswith("predictor.") for k in moved)
    last = read_metrics(tmp_path / "run")[-1]
    assert "noise_loss" in last and "predictor_l1" not in last  # the noise loss alone


def test_foreshortened_training_draws_wider_windows_and_trains_on_its_crops(planes: TensorBank, tmp_path: Path) -> None:
    from mate_engine.training.augment import MapAugment

    augment = MapAugment(foreshorten=0.5)
    objective = _predictor_objective(planes, train_parts="predictor", augment=augment, latent_crop=2)
    batch = objective.batch(0, torch.Generator().manual_seed(0), "cpu")
    assert augment.source_cells(2) == 5 and batch["latents"].shape[-2:] == (2, 2) == batch["cond_mask"].shape[-2:]
    train(objective, LoopConfig(steps=2, log_every=1, lr=1e-3, warmup_steps=0), tmp_path / "run", progress=False)
    assert read_metrics(tmp_path / "run")[-1]["predictor_l1"] > 0
    with pytest.raises(ValueError, match="foreshortening needs crops"):
        _predictor_objective(planes, augment=augment)  # whole frames: no wider window to read
