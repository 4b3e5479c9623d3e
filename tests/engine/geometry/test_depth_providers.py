"""Depth providers: a transformers depth model from a local folder (a tiny random-init Depth Anything the test saves),
and the registry the built-in network plugs into."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from mate_engine.errors import InputError
from mate_engine.geometry.depth import (
    TransformersDepthProvider,
    make_depth_provider,
    register_depth_provider,
    registered_depth_providers,
)
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import rectify_request


@pytest.fixture(scope="module")
def tiny_depth_anything(tmp_path_factory: pytest.TempPathFactory) -> Path:
    os.environ["HF_HUB_OFFLINE"] = "1"
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    torch.manual_seed(0)
    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=64,
        image_size=56,
        patch_size=14,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
    )
    config = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[8, 16, 32, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        patch_size=14,
    )
    folder = tmp_path_factory.mktemp("tiny-depth-anything")
    DepthAnythingForDepthEstimation(config).save_pretrained(folder)
    DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=False, ensure_multiple_of=14).save_pretrained(
        folder
    )
    return folder


def test_transformers_provider_estimates_a_map_of_the_image_size(tiny_depth_anything: Path) -> None:
    provider = make_depth_provider(tiny_depth_anything)
    assert isinstance(provider, TransformersDepthProvider)
    assert provider.depth_mode == "disparity"  # Depth Anything (relative) predicts relative disparity
    image = np.random.default_rng(0).integers(0, 255, (45, 70, 3), dtype=np.uint8)
    depth = provider.estimate(image)
    assert depth.shape == (45, 70) and depth.dtype == np.float32 and np.isfinite(depth).all()
    assert depth.std() > 0  # the random network still gives a non-constant map
    assert np.array_equal(provider.estimate(image), depth)  # deterministic (eval mode)


def test_rectify_auto_uses_the_provider(tiny_depth_anything: Path) -> None:
    provider = make_depth_provider(tiny_depth_anything)
    image = np.random.default_rng(1).integers(0, 255, (40, 56, 3), dtype=np.uint8)
    result = rectify_request(RectifyRequest(image=image, mask=np.ones((40, 56), bool)), depth_provider=provider)
    assert result.method == "depth"
    assert any("depth estimated by transformers:" in n for n in result.notes)
    assert result.mask.any() and np.isfinite(result.image).all()


def test_missing_or_bad_folder_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        make_depth_provider(tmp_path / "nowhere")
    assert err.value.field == "depth_model"
    with pytest.raises(InputError) as err:
        TransformersDepthProvider(tmp_path)  # exists, holds no model
    assert err.value.field == "depth_model"


class ConstantSlope:
    name = "slope"
    depth_mode = "relative"

    def estimate(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        return np.tile(np.linspace(0, 1, h, dtype=np.float32)[:, None], (1, w))


def test_registry_builds_named_providers() -> None:
    assert make_depth_provider(None) is None and make_depth_provider("") is None
    register_depth_provider("test-slope", ConstantSlope)
    assert "test-slope" in registered_depth_providers()
    provider = make_depth_provider("test-slope")
    assert isinstance(provider, ConstantSlope)


def broken_factory() -> ConstantSlope:
    raise FileNotFoundError("no weights in /nowhere")


def test_registered_provider_that_cannot_load_is_an_input_error() -> None:
    register_depth_provider("test-broken", broken_factory)
    with pytest.raises(InputError) as err:
        make_depth_provider("test-broken")
    assert err.value.field == "depth_model" and "no weights" in err.value.message


def test_a_depth_model_folder_without_transformers_installed_says_which_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """transformers is the optional `depth-anything` extra: without it a folder is refused in one clear line."""
    monkeypatch.setitem(sys.modules, "transformers", None)  # what `import transformers` meets when not installed
    with pytest.raises(InputError) as err:
        TransformersDepthProvider(tmp_path)
    assert err.value.field == "depth_model"
    assert "mate[depth-anything]" in str(err.value)
