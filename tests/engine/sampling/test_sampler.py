"""The denoising loop: schedulers by name, seeding, guidance, cached vs per-step reference, cancellation, windows,
and the seams of tileable sampling."""

from __future__ import annotations

import math

import pytest
import torch

from mate_engine.errors import Canceled
from mate_engine.models.codec import MapTensors, SmallAutoencoder, codec_preset, decode_maps
from mate_engine.models.dual_unet import DualUNet, DualUNetConfig, NoiseScheduleConfig, preset_config
from mate_engine.sampling.sampler import SCHEDULERS, SamplerSettings, make_scheduler, predict_maps, sample
from mate_engine.sampling.tiling import decode_latents, seam_ratio


def tiny(**overrides: object) -> DualUNet:
    torch.manual_seed(0)
    return DualUNet(preset_config("tiny", **overrides)).eval()


class Calls:
    """Counts calls of a module and the batch sizes it saw (a plain forward pre-hook, nothing replaced; a pre-hook
    because the reference's pass ends by an exception after its last capture)."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.batches: list[int] = []
        module.register_forward_pre_hook(lambda m, args: self.batches.append(int(args[0].shape[0])))


@pytest.mark.parametrize("name", sorted(SCHEDULERS))
def test_every_scheduler_builds_and_steps(name: str) -> None:
    scheduler = make_scheduler(name, NoiseScheduleConfig())
    scheduler.set_timesteps(4)
    x = torch.randn(1, 4, 4, 4)
    t = scheduler.timesteps[0]
    out = scheduler.step(torch.zeros_like(x), t, scheduler.scale_model_input(x, t)).prev_sample
    assert out.shape == x.shape and torch.isfinite(out).all()


def test_unknown_scheduler() -> None:
    with pytest.raises(ValueError, match="unknown scheduler"):
        make_scheduler("magic", NoiseScheduleConfig())


def test_seeded_and_one_pass_per_step_without_guidance() -> None:
    model = tiny()
    main, ref = Calls(model.main), Calls(model.reference)
    reference = torch.randn(1, 4, 8, 8)
    settings = SamplerSettings(steps=3)
    a = sample(model, reference, None, (16, 16), settings, torch.Generator().manual_seed(5))
    b = sample(model, reference, None, (16, 16), settings, torch.Generator().manual_seed(5))
    c = sample(model, reference, None, (16, 16), settings, torch.Generator().manual_seed(6))
    assert a.shape == (1, 16, 16, 16) and torch.equal(a, b) and not torch.allclose(a, c)
    assert main.batches == [1] * 9  # three runs of three steps, one pass each
    assert ref.batches == [1] * 3  # cached: the reference once per run


def test_guidance_adds_the_zeroed_reference_in_the_same_batch() -> None:
    model = tiny()
    main = Calls(model.main)
    reference = torch.randn(1, 4, 8, 8)
    gen = torch.Generator().manual_seed(1)
    guided = sample(model, reference, None, (16, 16), SamplerSettings(steps=2, guidance=3.0), gen)
    plain = sample(model, reference, None, (16, 16), SamplerSettings(steps=2), torch.Generator().manual_seed(1))
    assert main.batches == [2, 2, 1, 1]
    assert not torch.allclose(guided, plain)


def test_per_step_reference_runs_every_step() -> None:
    model = tiny(reference_mode="per_step")
    ref = Calls(model.reference)
    sample(model, torch.randn(1, 4, 8, 8), None, (16, 16), SamplerSettings(steps=4), torch.Generator())
    assert ref.batches == [1] * 4


def test_progress_and_cancellation_between_steps() -> None:
    model = tiny()
    seen: list[tuple[int, int]] = []
    on_step = lambda i, n: seen.append((i, n))  # noqa: E731
    sample(model, torch.randn(1, 4, 8, 8), None, (16, 16), SamplerSettings(steps=3), torch.Generator(), on_step)
    assert seen == [(1, 3), (2, 3), (3, 3)]
    main = Calls(model.main)
    with pytest.raises(Canceled):
        sample(
            model,
            torch.randn(1, 4, 8, 8),
            None,
            (16, 16),
            SamplerSettings(steps=5),
            torch.Generator(),
            should_cancel=lambda: len(main.batches) >= 2,
        )
    assert len(main.batches) == 2  # stopped before the third step


def test_windowed_denoising_bounds_the_pass_size() -> None:
    model = tiny()
    sizes: list[tuple[int, int]] = []
    model.main.register_forward_hook(lambda m, args, out: sizes.append(tuple(args[0].shape[-2:])))
    settings = SamplerSettings(steps=2, window=16, overlap=4)
    out = sample(model, torch.randn(1, 4, 8, 8), None, (32, 48), settings, torch.Generator())
    assert out.shape == (1, 16, 32, 48) and torch.isfinite(out).all()
    assert len(sizes) == 2 * 2 * 3 and max(max(s) for s in sizes) <= 16 + 4 + 4


def test_latent_size_must_fit_the_unet() -> None:
    with pytest.raises(ValueError, match="multiple"):
        sample(tiny(), torch.randn(1, 4, 8, 8), None, (18, 16), SamplerSettings(steps=1), torch.Generator())


# ---------------------------------------------------------------------------------------------------------------
# Seams. A random-init U-Net predicts white noise, in which no seam can show; so this fits a small dual U-Net for
# a few dozen steps to denoise smooth periodic fields (what a trained model does: smooth content, and at a zero-
# padded border an edge). The fitted model predicts x0 ("sample"), which it learns fastest.


def smooth_fields(batch: int, channels: int, size: int, generator: torch.Generator) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    out = torch.zeros(batch, channels, size, size)
    for _ in range(3):
        fy, fx = torch.randint(0, 3, (2, batch, channels, 1, 1), generator=generator)
        phase = torch.rand(batch, channels, 1, 1, generator=generator) * 2 * math.pi
        out += torch.cos(2 * math.pi * (fy * yy / size + fx * xx / size) + phase)
    return out / 2


@pytest.fixture(scope="module")
def fitted() -> DualUNet:
    torch.manual_seed(0)
    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    config = DualUNetConfig(
        block_out_channels=(16, 32),
        attention_heads=1,
        norm_num_groups=4,
        schedule=NoiseScheduleConfig(prediction_type="sample"),
    )
    model = DualUNet(config)
    noising = make_scheduler("ddpm", config.schedule)
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    data = torch.Generator().manual_seed(0)
    reference = torch.zeros(4, 4, 8, 8)
    for _ in range(30):
        x0 = smooth_fields(4, 16, 16, data)
        t = torch.randint(0, 1000, (4,), generator=data)
        noisy = noising.add_noise(x0, torch.randn(x0.shape, generator=data), t)
        loss = (model.denoise(noisy, t, model.encode_reference(reference)) - x0).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    torch.set_num_threads(saved)
    return model.eval()


def sampled_seams(model: DualUNet, settings: SamplerSettings, seamless: bool) -> tuple[float, float]:
    """(latent seam ratio, pixel seam ratio) pooled over four seeds and the four maps."""
    torch.manual_seed(1)
    codec = SmallAutoencoder(codec_preset("tiny")).eval()
    latents, pixels = [], []
    for seed in range(4):
        z = sample(model, torch.zeros(1, 4, 8, 8), None, (16, 16), settings, torch.Generator().manual_seed(seed))
        with torch.no_grad():
            maps: MapTensors = decode_maps(codec, z, lambda x: decode_latents(codec, x, seamless))
        latents.append(z)
        pixels += [maps.albedo, maps.normal, maps.roughness.expand(-1, 3, -1, -1), maps.height.expand(-1, 3, -1, -1)]
    return seam_ratio(torch.cat(latents)), seam_ratio(torch.cat(pixels), period=codec.downsample_factor)


def test_tileable_sampling_has_no_wrap_seam(fitted: DualUNet) -> None:
    tile_latent, tile_pixels = sampled_seams(fitted, SamplerSettings(steps=8, tileable=True), seamless=True)
    plain_latent, plain_pixels = sampled_seams(fitted, SamplerSettings(steps=8, tileable=False), seamless=False)
    roll_latent, _ = sampled_seams(fitted, SamplerSettings(steps=8, tileable=True, circular_unet=False), True)
    assert tile_latent <= 1.1 and tile_pixels <= 1.1
    assert plain_latent >= 1.3 and plain_pixels >= 1.5
    assert roll_latent < plain_latent  # noise rolling alone already moves toward seamless


def test_strength_zero_is_the_prediction_and_partial_strength_runs_the_last_steps() -> None:
    torch.manual_seed(0)
    model = tiny(concat_reference=True, predictor_channels=(16, 32))
    reference, condition, mask = torch.randn(1, 4, 8, 8), torch.randn(1, 4, 16, 16), torch.ones(1, 1, 16, 16)
    with torch.no_grad():
        prediction = model.predict(condition, mask)

    def run(strength: float) -> tuple[torch.Tensor, int]:
        calls = []
        out = sample(
            model, reference, None, (16, 16), SamplerSettings(steps=10, tileable=False, strength=strength),
            torch.Generator().manual_seed(1), on_step=lambda i, n: calls.append(n),
            concat_latent=condition, concat_mask=mask,
        )  # fmt: skip
        return out, len(calls)

    alone, steps_run = run(0.0)
    assert steps_run == 0 and torch.allclose(alone, prediction, atol=1e-6)  # no diffusion: the prediction itself
    partial, steps_run = run(0.3)
    assert steps_run == 3 and not torch.allclose(partial, prediction)
    full, steps_run = run(1.0)
    assert steps_run == 10
    # Starting lower in the schedule leaves the result nearer the prediction than sampling from pure noise.
    assert (partial - prediction).abs().mean() < (full - prediction).abs().mean()
    with pytest.raises(ValueError, match="strength"):
        run(1.5)


def test_a_crop_trained_predictor_runs_over_windows_of_its_crops() -> None:
    """predictor_window: the predictor sees inputs of its training crops' size, laid on the torus when tileable
    (so the prediction tiles), and the whole frame when the output is no larger than a crop."""
    model = tiny(concat_reference=True, predictor_channels=(16, 32), predictor_window=8)
    sizes: list[tuple[int, int]] = []
    model.predictor.register_forward_pre_hook(lambda m, args: sizes.append(tuple(args[0].shape[-2:])))
    condition = torch.randn(1, 4, 24, 24, generator=torch.Generator().manual_seed(2))
    mask = torch.ones(1, 1, 24, 24)
    with torch.no_grad():
        tiled = predict_maps(model, condition, mask, SamplerSettings(overlap=2), circular=True)
        assert sizes and set(sizes) == {(8, 8)}
        assert seam_ratio(tiled) <= 1.2
        sizes.clear()
        predict_maps(model, condition[..., :8, :8], mask[..., :8, :8], SamplerSettings(), circular=True)
    assert sizes == [(8, 8)]
    assert DualUNetConfig.from_dict(model.config.to_dict()).predictor_window == 8


def test_maps_asked_for_come_from_one_pass_over_the_whole_frame() -> None:
    """predictor_whole_frame: those maps' latent channels are the whole frame's prediction (one 24 x 24 pass,
    circularly padded when tileable, so still seamless), the others the windows' blend, unchanged."""
    model = tiny(concat_reference=True, predictor_channels=(16, 32), predictor_window=8)
    sizes: list[tuple[int, int]] = []
    model.predictor.register_forward_pre_hook(lambda m, args: sizes.append(tuple(args[0].shape[-2:])))
    condition = torch.randn(1, 4, 24, 24, generator=torch.Generator().manual_seed(2))
    mask = torch.ones(1, 1, 24, 24)
    chunk = model.config.map_channels // 4
    with torch.no_grad():
        windows = predict_maps(model, condition, mask, SamplerSettings(overlap=2), circular=True)
        sizes.clear()
        mixed = predict_maps(
            model, condition, mask, SamplerSettings(overlap=2, predictor_whole_frame=("roughness",)), circular=True
        )
        assert (24, 24) in sizes and (8, 8) in sizes
        model.config = DualUNetConfig.from_dict({**model.config.to_dict(), "predictor_window": 0})
        whole = predict_maps(model, condition, mask, SamplerSettings(overlap=2), circular=True)
    rough = slice(2 * chunk, 3 * chunk)
    assert torch.equal(mixed[:, rough], whole[:, rough])
    assert not torch.allclose(whole[:, rough], windows[:, rough], atol=1e-4)  # the two passes differ
    others = [i for i in range(mixed.shape[1]) if not rough.start <= i < rough.stop]
    assert torch.equal(mixed[:, others], windows[:, others])
    assert seam_ratio(mixed) <= 1.2


def test_every_predictor_window_reads_the_whole_photos_context() -> None:
    """predictor_context: the sampler computes the context once from the whole reference and gives it to every
    window, so the prediction is the windows' blend with that one context, and it changes with the reference."""
    model = tiny(concat_reference=True, predictor_channels=(16, 32), predictor_window=8, predictor_context=8)
    with torch.no_grad():
        for p in model.context_encoder.parameters():  # away from its silent start
            p.add_(torch.randn_like(p) * 0.05)
    contexts: list[torch.Tensor] = []
    model.predictor.register_forward_pre_hook(lambda m, args, kwargs: contexts.append(kwargs["class_labels"]),
                                              with_kwargs=True)  # fmt: skip
    generator = torch.Generator().manual_seed(3)
    condition, mask = torch.randn(1, 4, 24, 24, generator=generator), torch.ones(1, 1, 24, 24)
    ref_a, ref_b = torch.randn(1, 4, 8, 8, generator=generator), torch.randn(1, 4, 8, 8, generator=generator)

    def predicted(reference: torch.Tensor) -> torch.Tensor:
        return sample(
            model, reference, None, (24, 24), SamplerSettings(steps=4, tileable=False, strength=0.0),
            torch.Generator().manual_seed(1), concat_latent=condition, concat_mask=mask,
        )  # fmt: skip

    a = predicted(ref_a)
    whole = model.predictor_context(ref_a, None)
    assert contexts and all(torch.allclose(c, whole.expand(c.shape[0], -1)) for c in contexts)
    assert not torch.allclose(a, predicted(ref_b), atol=1e-4)
