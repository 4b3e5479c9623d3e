"""`mate train --init-from`: a fine-tune loads a checkpoint of the same layout; a predictor's context may be new."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mate_engine import checkpoint
from mate_engine.errors import InputError
from mate_engine.models.dual_unet import DualUNet, preset_config
from mate_engine.training.runner import initialise_from

LAYOUT = {"concat_reference": True, "predictor_channels": (16, 32)}


def saved(folder: Path, model: DualUNet) -> str:
    checkpoint.write_checkpoint(
        folder, kind="diffusion", name="t", version="0", weights=dict(model.state_dict()),
        model_config=model.config.to_dict(), extra={"codec": {"kind": "space_to_depth", "factor": 4}},
    )  # fmt: skip
    return str(folder)


def test_a_new_predictor_context_starts_from_a_checkpoint_without_one(tmp_path: Path) -> None:
    torch.manual_seed(0)
    plain = DualUNet(preset_config("tiny", **LAYOUT))
    folder = saved(tmp_path / "plain", plain)
    model = DualUNet(preset_config("tiny", predictor_context=8, **LAYOUT))
    initialise_from(model, folder)
    assert torch.equal(model.predictor.conv_in.weight, plain.predictor.conv_in.weight)
    cond, mask = torch.randn(1, 4, 16, 16), torch.ones(1, 1, 16, 16)
    context = model.predictor_context(torch.randn(1, 4, 8, 8), None)
    assert torch.equal(model.predict(cond, mask, context), plain.predict(cond, mask))
    # The other way round the checkpoint's context would be dropped: another layout.
    with pytest.raises(InputError, match="predictor_context"):
        initialise_from(DualUNet(preset_config("tiny", **LAYOUT)), saved(tmp_path / "context", model))
    with pytest.raises(InputError, match="predictor_context"):
        initialise_from(DualUNet(preset_config("tiny", predictor_context=4, **LAYOUT)), str(tmp_path / "context"))
