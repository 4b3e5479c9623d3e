"""A cut-out photo (its alpha not the same everywhere, as `mate rectify` writes) sent with no region: the gateway
judges the depth over the cut-out's opaque part, the region the engine will read, so the two agree."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from mate_engine.geometry.inputs import load_inputs
from service.api.problems import ApiProblem
from service.api.validation import Upload, validate_submission
from service.settings import Settings

SETTINGS = Settings(_env_file=None)  # type: ignore[call-arg]
W, H = 64, 48


def photo_bytes(alpha: np.ndarray) -> bytes:
    rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    out = io.BytesIO()
    Image.fromarray(np.dstack([rgb, alpha]), "RGBA").save(out, format="PNG")
    return out.getvalue()


def metric_depth_on_the_right() -> bytes:
    """Metric depth, positive on the right half only (what a cut-out of that half could come with)."""
    depth = np.zeros((H, W), np.float32)
    depth[:, W // 2 :] = 2.0 + np.linspace(0.0, 1.0, W - W // 2, dtype=np.float32)
    out = io.BytesIO()
    np.save(out, depth)
    return out.getvalue()


def submit(image: bytes, depth: bytes) -> None:
    options = '{"depth_mode": "metric"}'
    validate_submission(
        Upload("image", image), None, Upload("depth", depth), None, None, options, "owner", None, SETTINGS
    )


def test_the_depth_is_judged_over_the_cut_outs_opaque_part() -> None:
    alpha = np.zeros((H, W), np.uint8)
    alpha[:, W // 2 :] = 255
    cut_out, depth = photo_bytes(alpha), metric_depth_on_the_right()
    submit(cut_out, depth)  # accepted: the depth is positive over the opaque part
    request = load_inputs(cut_out, depth=depth, depth_filename="depth.npy", depth_mode="metric")
    assert request.mask.sum() == H * (W - W // 2)  # and the engine loads it, with that region
    with pytest.raises(ApiProblem) as refused:  # opaque everywhere: the whole image, where the depth is 0
        submit(photo_bytes(np.full((H, W), 255, np.uint8)), depth)
    assert refused.value.errors[0].field == "depth"


def test_the_gateways_cut_out_is_the_engines_on_every_image_mode() -> None:
    """The gateway may not import the engine's geometry, so it mirrors `camera.cut_out`; the two must agree on what
    carries an alpha and what a cut-out is (varying alpha), for every mode PIL reads a photo in."""
    from mate_engine.geometry.camera import cut_out
    from service.api.validation import cut_out_pixels

    alpha = np.zeros((H, W), np.uint8)
    alpha[:, W // 2 :] = 255
    rgb = np.random.default_rng(1).integers(0, 255, (H, W, 3), dtype=np.uint8)
    rgba = Image.fromarray(np.dstack([rgb, alpha]), "RGBA")
    palette = Image.fromarray(rgb).convert("P")
    palette.info["transparency"] = 0
    images = {
        "RGBA cut-out": rgba,
        "RGBA opaque": Image.fromarray(np.dstack([rgb, np.full((H, W), 255, np.uint8)]), "RGBA"),
        "LA cut-out": rgba.convert("LA"),
        "P with a transparent entry": palette,
        "RGB": Image.fromarray(rgb),
        "L": Image.fromarray(rgb[..., 0]),
    }
    for name, img in images.items():
        engine, gateway = cut_out(img), cut_out_pixels(img)
        assert (engine is None) == (gateway is None), name
        if engine is not None and gateway is not None:
            assert np.array_equal(engine, gateway), name
    assert cut_out(rgba) is not None and cut_out(images["RGB"]) is None  # the check can tell the cases apart
