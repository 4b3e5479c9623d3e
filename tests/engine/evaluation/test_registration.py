"""Registration of an output to the truth's frame through the photo (evaluation/registration.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mate_engine.evaluation.baselines import identity_maps
from mate_engine.evaluation.metrics import NORMAL_NCC_CHANNELS, compare_maps, structure_ncc
from mate_engine.evaluation.registration import (
    Registration,
    _local_rotation,
    coordinate_codes,
    decode_positions,
    register,
)
from mate_engine.evaluation.report import frame_is_cut, letterbox, load_eval_samples, output_frame
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import rectify_request
from mate_engine.maps import MaterialMaps
from mate_engine.synth.dataset import write_dataset


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    write_dataset(out, 2, size=96, seed=5)
    return out


def test_coordinate_codes_decode_to_positions() -> None:
    codes = coordinate_codes(40, 70)
    positions = decode_positions(*(c.astype(np.float64) for c in codes), (40, 70))
    y, x = np.mgrid[0:40, 0:70]
    assert np.abs(positions[..., 0] - x).max() < 0.2 and np.abs(positions[..., 1] - y).max() < 0.2


def test_an_output_in_the_truth_frame_registers_to_itself(synth_dir: Path) -> None:
    sample = load_eval_samples(synth_dir, real_only=False)[0]
    exact = sample.user_request("exact")
    size = sample.truth.albedo.shape[:2]
    reg = register(exact, exact, None, size)
    maps, covered = reg.to_truth(sample.truth, size)
    assert covered.mean() > 0.97
    assert structure_ncc(maps.albedo, sample.truth.albedo) > 0.97
    assert np.allclose(reg.rotation, np.eye(2), atol=1e-3)


def test_the_unrectified_photo_lines_up_once_registered(synth_dir: Path) -> None:
    """Without rectification the output is the photo's bounding box, not the truth's frame: at zero lag its albedo
    does not correlate with the truth; carried into the truth's frame it does, nearly as well as the exact path's."""
    sample = load_eval_samples(synth_dir, real_only=False)[0]
    size = sample.truth.albedo.shape[:2]
    exact, plain = sample.user_request("exact"), sample.request(None)
    unrectified = identity_maps(*output_frame(rectify_request(plain)))
    by_exact = compare_maps(identity_maps(*letterbox(rectify_request(exact))), sample.truth)["albedo"]["ncc"]
    raw = compare_maps(unrectified, sample.truth)["albedo"]["ncc"]
    registered, covered = register(plain, exact, None, size).to_truth(unrectified, size)
    ncc = compare_maps(registered, sample.truth)["albedo"]["ncc"]
    assert covered.mean() > 0.3
    assert ncc > raw + 0.2 and ncc > by_exact - 0.2, (raw, ncc, by_exact)


def test_a_tileable_output_cut_from_a_filled_region_registers_into_the_letterbox() -> None:
    """A 2:1 rectangle region: the truth's frame is its letterbox (80 px a side, bands above and below), a default
    (tileable) output its centred 40 px square. Registered, the output covers that square of the truth's frame and
    lines up with it."""
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur((rng.random((60, 90, 3)) * 255).astype(np.uint8), (0, 0), 2.0)
    mask = np.zeros((60, 90), bool)
    mask[10:50, 5:85] = True
    req = RectifyRequest(image=image, mask=mask, mode="none")
    rect = rectify_request(req)
    assert frame_is_cut(rect)
    truth = identity_maps(*letterbox(rect))
    size = truth.albedo.shape[:2]
    assert size == (80, 80)
    cut = identity_maps(*output_frame(rect))
    assert cut.albedo.shape[:2] == (40, 40)
    registered, covered = register(req, req, None, size).to_truth(cut, size)
    assert abs(covered.mean() - 0.25) < 0.03
    assert covered[20:60, 20:60].mean() > 0.95
    ncc = structure_ncc(registered.albedo[22:58, 22:58], truth.albedo[22:58, 22:58])
    assert ncc > 0.95, ncc


def _normals_of(height: np.ndarray) -> np.ndarray:
    """OpenGL normals (Y up) of an HxW height field in pixel units, HxWx3."""
    dy, dx = np.gradient(height)
    n = np.dstack([-dx, dy, np.ones_like(height)])
    return (n / np.linalg.norm(n, axis=2, keepdims=True)).astype(np.float32)


def test_a_rotated_output_gets_its_normals_turned_back() -> None:
    """An output that is the truth turned a quarter (its normals computed in its own frame) comes back as the truth,
    normal X and Y included: turning only the layout would swap and negate them."""
    edge = 64
    y, x = np.mgrid[0:edge, 0:edge].astype(np.float64)
    height = np.sin(x / 5.0) + 0.5 * np.cos(y / 3.0 + x / 11.0)
    turned = np.rot90(height).copy()  # turned[r, c] = height[c, edge - 1 - r]

    def maps_of(h: np.ndarray) -> MaterialMaps:
        grey = ((h - h.min()) / np.ptp(h)).astype(np.float32)
        return MaterialMaps(albedo=np.dstack([grey] * 3), normal=_normals_of(h), roughness=grey, height=grey)

    truth, output = maps_of(height), maps_of(turned)
    # truth pixel (x, y) is output pixel (y, edge - 1 - x); in the output's unit square (i + 0.5) / edge
    to_output = np.array([[0, 1, 0.5], [-1, 0, edge - 0.5], [0, 0, 1]]) / np.array([[edge], [edge], [1]])
    reg = Registration(truth_to_output=to_output, rotation=_local_rotation(to_output, (edge, edge)))
    back, covered = reg.to_truth(output, (edge, edge))
    assert covered.mean() > 0.95
    assert structure_ncc(back.height[..., None], truth.height[..., None]) > 0.99
    assert structure_ncc(back.normal, truth.normal, NORMAL_NCC_CHANNELS) > 0.95
    unturned = Registration(truth_to_output=to_output, rotation=np.eye(2)).to_truth(output, (edge, edge))[0]
    assert structure_ncc(unturned.normal, truth.normal, NORMAL_NCC_CHANNELS) < 0.3
