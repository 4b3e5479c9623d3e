"""The dual-branch U-Net: KV injection against stock attention, pairing by path, masks, resolution freedom."""

from __future__ import annotations

import pytest
import torch
from diffusers.models.attention import BasicTransformerBlock
from diffusers.models.attention_processor import Attention, AttnProcessor2_0

from mate_engine.models.dual_unet import (
    DualUNet,
    DualUNetConfig,
    NoiseScheduleConfig,
    ReferenceFeatures,
    injected_attention,
    mask_bias,
    preset_config,
)


def denoised(
    model: DualUNet, noisy: torch.Tensor, t: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """The main U-Net's output for `noisy` given the reference (encoded as the model's mode says)."""
    ref_t = t if model.config.reference_mode == "per_step" else None
    return model.denoise(noisy, t, model.encode_reference(ref, mask, ref_t))


def tiny_model(seed: int = 0, **overrides: object) -> DualUNet:
    torch.manual_seed(seed)
    model = DualUNet(preset_config("tiny", **overrides)).eval()
    # Random-init diffusers zero-inits output projections; perturb every weight so nothing is trivially zero.
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


def test_injected_attention_equals_self_attention_on_own_features() -> None:
    torch.manual_seed(0)
    attn = Attention(query_dim=32, cross_attention_dim=32, heads=2, dim_head=16)
    x = torch.randn(2, 40, 32)
    stock = AttnProcessor2_0()(attn, x)  # self-attention: K, V from x through to_k, to_v
    assert torch.allclose(injected_attention(attn, x, x), stock, atol=1e-6)


def test_unet_with_own_features_injected_equals_self_attention_unet() -> None:
    """Pairing by module path: if each block's attn2 gets its own input as the reference, the main U-Net computes
    exactly what it computes with stock self-attention in attn2."""
    model = tiny_model()
    noisy, t = torch.randn(1, 16, 16, 16), torch.tensor([321])
    inputs: dict[str, torch.Tensor] = {}
    hooks = []
    for path in model.block_paths:
        block = model.main.get_submodule(path)
        hooks.append(
            block.attn2.register_forward_pre_hook(lambda m, args, p=path: inputs.__setitem__(p, args[0].detach()))
        )
        block.attn2.set_processor(AttnProcessor2_0())  # stock: attn2 attends to its own input
    with torch.no_grad():
        expected = model.main(noisy, t, encoder_hidden_states=None).sample
    for h in hooks:
        h.remove()
    model = tiny_model()  # fresh processors (injection), same weights
    features = ReferenceFeatures(hidden=inputs, bias=None, latent=torch.zeros(1, 4, 16, 16))
    with torch.no_grad():
        got = model.denoise(noisy, t, features)
    assert len(inputs) == len(model.block_paths) == 7
    assert torch.allclose(got, expected, atol=1e-5)


def test_reference_captures_norm1_output_of_every_block() -> None:
    model = tiny_model()
    seen: dict[str, torch.Tensor] = {}
    for name, module in model.reference.named_modules():
        if isinstance(module, BasicTransformerBlock):
            module.norm1.register_forward_hook(lambda m, i, out, n=name: seen.__setitem__(n, out.detach()))
            assert module.attn2 is None  # the reference has no cross-attention
    with torch.no_grad():
        features = model.encode_reference(torch.randn(1, 4, 12, 20))
    assert set(features.hidden) == set(seen) == set(model.block_paths)
    for path, h in features.hidden.items():
        assert torch.equal(h, seen[path])


def test_changing_the_reference_changes_the_output() -> None:
    model = tiny_model()
    noisy = torch.randn(1, 16, 16, 16)
    with torch.no_grad():
        a = denoised(model, noisy, torch.tensor([500]), torch.randn(1, 4, 16, 16))
        b = denoised(model, noisy, torch.tensor([500]), torch.randn(1, 4, 16, 16))
        a2 = denoised(model, noisy, torch.tensor([500]), torch.zeros(1, 4, 16, 16))
    assert (a - b).abs().mean() > 1e-3 * a.abs().mean()
    assert not torch.allclose(a, a2)


@pytest.mark.parametrize("ref_hw", [(8, 8), (12, 20), (9, 7)])
def test_output_resolution_is_free_of_the_reference(ref_hw: tuple[int, int]) -> None:
    model = tiny_model()
    with torch.no_grad():
        features = model.encode_reference(torch.randn(1, 4, *ref_hw), torch.ones(1, 1, *ref_hw))
        for hw in [(16, 16), (24, 32)]:
            out = model.denoise(torch.randn(1, 16, *hw), 10, features)
            assert out.shape == (1, 16, *hw)


def test_mask_bias_all_ones_is_no_mask_and_zeros_drop_tokens() -> None:
    torch.manual_seed(1)
    attn = Attention(query_dim=32, cross_attention_dim=32, heads=2, dim_head=16)
    x, ctx = torch.randn(1, 10, 32), torch.randn(1, 6 * 4, 32)
    ones = mask_bias(torch.ones(1, 1, 6, 4), (6, 4))
    assert torch.allclose(injected_attention(attn, x, ctx, ones), injected_attention(attn, x, ctx), atol=1e-6)
    mask = torch.ones(1, 1, 6, 4)
    mask[..., :3, :] = 0  # the first 12 tokens are masked out
    got = injected_attention(attn, x, ctx, mask_bias(mask, (6, 4)))
    assert torch.allclose(got, injected_attention(attn, x, ctx[:, 12:]), atol=1e-5)
    # An all-zero mask degrades to uniform attention, never NaN.
    assert torch.isfinite(injected_attention(attn, x, ctx, mask_bias(torch.zeros(1, 1, 6, 4), (6, 4)))).all()


def test_mask_changes_output_and_is_ignored_when_disabled() -> None:
    noisy, ref = torch.randn(1, 16, 16, 16), torch.randn(1, 4, 16, 16)
    half = torch.ones(1, 1, 16, 16)
    half[..., :8] = 0
    for enabled in (True, False):
        model = tiny_model(mask_attention=enabled)
        with torch.no_grad():
            a = denoised(model, noisy, torch.tensor([3]), ref, None)
            b = denoised(model, noisy, torch.tensor([3]), ref, half)
        assert torch.allclose(a, b) != enabled


def test_cached_reference_uses_fixed_timestep_per_step_uses_the_step() -> None:
    ref = torch.randn(1, 4, 16, 16)
    noisy = torch.randn(1, 16, 16, 16)
    cached = tiny_model(reference_mode="cached")
    with torch.no_grad():
        f0 = cached.encode_reference(ref)
        clean, noise, t = torch.randn_like(noisy), noisy, torch.tensor([700])
        trained = cached(clean, noise, t, ref).output  # the training path noises clean by the model's schedule
        assert torch.allclose(trained, cached.denoise(cached.add_noise(clean, noise, t), 700, f0))
        f700 = cached.encode_reference(ref, timesteps=700)
        assert not torch.allclose(f0.hidden[cached.block_paths[-1]], f700.hidden[cached.block_paths[-1]])
    per_step = tiny_model(reference_mode="per_step")
    with torch.no_grad():
        f700 = per_step.encode_reference(ref, timesteps=700)
        trained = per_step(clean, noise, t, ref).output
        assert torch.allclose(trained, per_step.denoise(per_step.add_noise(clean, noise, t), 700, f700))


def test_concat_reference_adds_condition_channels() -> None:
    model = tiny_model(concat_reference=True)
    assert model.main.conv_in.in_channels == 20
    noisy = torch.randn(2, 16, 16, 16)
    with torch.no_grad():
        a = denoised(model, noisy, torch.tensor([5, 5]), torch.randn(2, 4, 8, 8))
        b = denoised(model, noisy, torch.tensor([5, 5]), torch.randn(2, 4, 8, 8))
    assert a.shape == (2, 16, 16, 16) and not torch.allclose(a, b)


def test_batch_broadcast_and_cat_of_features() -> None:
    model = tiny_model()
    ref = torch.randn(1, 4, 8, 8)
    noisy = torch.randn(2, 16, 16, 16)
    with torch.no_grad():
        cond = model.encode_reference(ref, torch.ones(1, 1, 8, 8))
        null = model.null_reference(ref)
        both = ReferenceFeatures.cat([cond, null])
        assert both.batch_size == 2 and both.bias is not None
        joint = model.denoise(noisy, 50, both)
        assert torch.allclose(joint[:1], model.denoise(noisy[:1], 50, cond), atol=1e-5)
        assert torch.allclose(joint[1:], model.denoise(noisy[1:], 50, null), atol=1e-5)
        broadcast = model.denoise(noisy, 50, cond)  # batch-1 features serve a batch of 2
        assert torch.allclose(broadcast[1:], model.denoise(noisy[1:], 50, cond), atol=1e-5)


def test_every_parameter_gets_a_gradient() -> None:
    """What the reference computes after its last capture is pruned, so DDP needs no find_unused_parameters."""
    model = tiny_model().train()
    clean, noise = torch.randn(2, 16, 16, 16), torch.randn(2, 16, 16, 16)
    loss = model(clean, noise, torch.tensor([10, 900]), torch.randn(2, 4, 16, 16)).output.square().mean()
    loss.backward()
    unused = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert unused == []


def test_checkpoints_with_the_unpruned_reference_still_load(tmp_path) -> None:
    from mate_engine import checkpoint as C

    model = tiny_model()
    weights = dict(model.state_dict())
    path = model.block_paths[-1]
    weights[f"reference.{path}.attn1.to_q.weight"] = torch.zeros(32, 32)  # as an older layout saved it
    C.write_checkpoint(
        tmp_path, kind="diffusion", name="old", version="0", weights=weights, model_config=model.config.to_dict(),
        extra={"codec": {"kind": "small_autoencoder", "path": "codec"}},
    )  # fmt: skip
    loaded, _ = C.load_diffusion_model(tmp_path)
    assert torch.equal(loaded.state_dict()["main.conv_in.weight"], weights["main.conv_in.weight"])


def test_config_roundtrip_and_preset_sizes() -> None:
    config = preset_config("tiny", concat_reference=True)
    again = DualUNetConfig.from_dict(config.to_dict())
    assert again == config
    with pytest.raises(ValueError):
        DualUNetConfig.from_dict({**config.to_dict(), "bogus": 1})
    with torch.device("meta"):
        small = DualUNet(preset_config("small")).parameter_counts()
        paper = DualUNet(preset_config("paper"))
    assert 30e6 < small["main"] < 40e6 and 30e6 < small["reference"] < 40e6
    assert paper.config.block_out_channels == (256, 512, 1024, 1024)


def test_skip_connection_copies_the_input_at_high_noise_and_fades_at_low_noise() -> None:
    """With F = 0 (a zeroed output conv) the preconditioned prediction is c_skip x_t: about x_t where the input is
    almost all noise, and small where it is almost clean; F enters with c_out from about 0 to about 1."""
    schedule = NoiseScheduleConfig(beta_schedule="linear", beta_start=0.0001, beta_end=0.02)  # the tiny preset's
    config = DualUNetConfig(skip_connection=True, data_std=0.5, schedule=schedule)
    model = DualUNet(config).eval()
    torch.nn.init.zeros_(model.main.conv_out.weight)
    torch.nn.init.zeros_(model.main.conv_out.bias)
    noisy = torch.randn(2, config.map_channels, 8, 8)
    with torch.no_grad():
        features = model.encode_reference(torch.randn(2, config.latent_channels, 8, 8))
        high = model.denoise(noisy, 999, features)
        low = model.denoise(noisy, 0, features)
        between = model.denoise(noisy, torch.tensor([499.5, 499.5]), features)
        a, b = model.denoise(noisy, 499, features), model.denoise(noisy, 500, features)
    assert torch.allclose(high, noisy, rtol=1e-3, atol=1e-3)
    assert float(low.abs().mean() / noisy.abs().mean()) < 0.05
    assert torch.allclose(between, (a + b) / 2, atol=1e-4)  # fractional timesteps interpolate abar
    net = torch.ones(1, config.map_channels, 4, 4)
    zero = torch.zeros_like(net)
    c_out = [float(model.precondition(zero, torch.tensor([t]), net).mean()) for t in (0, 999)]
    assert c_out[0] > 0.99 and c_out[1] < 0.01


def test_predictor_predicts_the_maps_and_the_diffusion_sees_only_the_residual() -> None:
    model = tiny_model(concat_reference=True, predictor_channels=(16, 32)).train()
    assert model.config.concat_channels == 4 + 16  # the condition, then the prediction
    clean, noise = torch.randn(2, 16, 16, 16), torch.randn(2, 16, 16, 16)
    cond, cond_mask = torch.randn(2, 4, 16, 16), torch.ones(2, 1, 16, 16)
    out = model(clean, noise, torch.tensor([10, 900]), torch.randn(2, 4, 8, 8), None, cond, cond_mask)
    assert out.prediction is not None and out.prediction.shape == clean.shape
    assert torch.allclose(out.residual, clean - out.prediction.detach())
    # The noise loss reaches the main U-Net but not the predictor: the prediction enters detached.
    out.output.square().mean().backward()
    assert all(p.grad is None or not p.grad.any() for p in model.predictor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.main.parameters())
    (out.prediction - clean).abs().mean().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.predictor.parameters())
    with pytest.raises(ValueError, match="concat_reference"):
        preset_config("tiny", predictor_channels=(16, 32))


def test_the_predictors_context_starts_silent_then_carries_the_whole_photo() -> None:
    """A context encoder starts at zero (a fine-tune from a model without one starts as that model); once trained
    away from zero, the prediction depends on the whole photo's reference, and the loss reaches the encoder."""
    layout = {"concat_reference": True, "predictor_channels": (16, 32)}
    plain = tiny_model(**layout)
    torch.manual_seed(1)
    model = DualUNet(preset_config("tiny", predictor_context=8, **layout)).eval()
    missing, unexpected = model.load_state_dict(plain.state_dict(), strict=False)
    assert unexpected == [] and missing and all(key.startswith("context_encoder.") for key in missing)
    cond, cond_mask = torch.randn(2, 4, 16, 16), torch.ones(2, 1, 16, 16)
    ref_a, ref_b = torch.randn(2, 4, 8, 8), torch.randn(2, 4, 8, 8)
    context = model.predictor_context(ref_a, None)
    assert context is not None and context.shape == (2, 4 * 16)
    assert torch.equal(model.predict(cond, cond_mask, context), plain.predict(cond, cond_mask))
    with torch.no_grad():
        for p in model.context_encoder.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    a = model.predict(cond, cond_mask, model.predictor_context(ref_a, None))
    b = model.predict(cond, cond_mask, model.predictor_context(ref_b, None))
    assert not torch.allclose(a, b, atol=1e-4)
    with pytest.raises(ValueError, match="context"):
        model.predict(cond, cond_mask)
    with pytest.raises(ValueError, match="context"):
        plain.predict(cond, cond_mask, context)
    out = model.train()(torch.randn(2, 16, 16, 16), torch.randn(2, 16, 16, 16), torch.tensor([0, 0]), ref_a, None,
                        cond, cond_mask, predictor_only=True)  # fmt: skip
    out.prediction.abs().mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.context_encoder.parameters())
    with pytest.raises(ValueError, match="predictor_context needs a predictor"):
        preset_config("tiny", predictor_context=8)
