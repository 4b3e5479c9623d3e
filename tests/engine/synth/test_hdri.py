"""HDR environments: reading .hdr and .exr, refusing bad files, and prefiltering against closed-form answers."""

from __future__ import annotations

import itertools
import math
import os
from pathlib import Path

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

import cv2
import numpy as np
import pytest
import torch

from mate_engine.errors import InputError
from mate_engine.synth import hdri
from mate_engine.synth.random import SampleRng

torch.set_num_threads(1)


def sky_image(rows: int = 16) -> np.ndarray:
    """rows x 2 rows x 3 float32 (BGR): bright above the horizon, dim below, and a hot spot."""
    img = np.full((rows, 2 * rows, 3), 0.1, np.float32)
    img[: rows // 2] = (2.0, 1.0, 0.5)
    img[2, 5] = (40.0, 40.0, 40.0)
    return img


@pytest.mark.parametrize("suffix", [".hdr", ".exr"])
def test_hdr_and_exr_files_are_read_as_linear_rgb(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"sky{suffix}"
    assert cv2.imwrite(str(path), sky_image())
    env = hdri.load_hdri(path)
    assert env.radiance.shape == (3, 16, 32)
    top = env.radiance[:, 0, 0]
    assert torch.allclose(top, torch.tensor([0.5, 1.0, 2.0]), rtol=0.02)  # BGR on disk -> RGB
    assert float(env.radiance[:, 2, 5].max()) == pytest.approx(40.0, rel=0.02)
    assert hdri.find_hdris(tmp_path) == [path]


def test_unreadable_and_misshapen_hdris_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.hdr"
    bad.write_bytes(b"#?RADIANCE\ngarbage")
    with pytest.raises(InputError, match=r"bad\.hdr.*not a readable") as err:
        hdri.load_hdri(bad)
    assert err.value.field == "hdri"
    square = tmp_path / "square.exr"
    cv2.imwrite(str(square), np.ones((16, 16, 3), np.float32))
    with pytest.raises(InputError, match="twice as wide"):
        hdri.load_hdri(square)
    with pytest.raises(InputError, match=r"bad\.hdr"):
        hdri.validate_hdri_folder(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"no \.hdr or \.exr"):
        hdri.find_hdris(empty)


def test_a_uniform_environment_stays_uniform_at_every_level() -> None:
    pre = hdri.prefilter(hdri.uniform_environment((0.7, 1.1, 2.0), rows=16))
    for level in [*pre.specular, pre.irradiance]:
        expected = torch.tensor([0.7, 1.1, 2.0]).view(3, 1, 1).expand_as(level)
        assert torch.allclose(level, expected, rtol=1e-4)


def test_irradiance_of_a_bright_upper_hemisphere_is_the_cosine_integral() -> None:
    """L = 1 above the horizon, 0 below: E(n)/pi = (1 + cos theta_n) / 2 for a normal at polar angle theta_n."""
    rows = 32
    dirs, _ = hdri.equirect_directions(rows)
    radiance = (dirs[2] > 0).float().expand(3, rows, 2 * rows).clone()
    irr = hdri.irradiance_map(radiance)
    theta = (torch.arange(rows) + 0.5) / rows * math.pi
    expected = (1 + torch.cos(theta)) / 2
    assert torch.allclose(irr[0].mean(dim=1), expected, atol=0.03)
    assert float(irr[0].std(dim=1).max()) < 1e-4  # independent of azimuth


def test_prefiltering_keeps_energy_and_blurs_more_with_roughness(tmp_path: Path) -> None:
    env = hdri.Environment(torch.from_numpy(sky_image(32)[..., ::-1].copy()).permute(2, 0, 1), "sky")
    pre = hdri.prefilter(env)
    _, solid = hdri.equirect_directions(32)
    means, peaks = [], []
    for level in pre.specular:
        small = hdri.resample_equirect(level, 32)
        means.append(float((small[0] * solid).sum() / solid.sum()))
        peaks.append(float(level[0].max()))
    assert np.allclose(means, means[0], rtol=0.02)
    assert all(a >= b - 1e-6 for a, b in itertools.pairwise(peaks))


def test_direction_lookup_round_trips_and_rotation_turns_the_map() -> None:
    dirs, _ = hdri.equirect_directions(8)
    u, v = hdri.direction_to_equirect(dirs[None])
    cols = (torch.arange(16) + 0.5) / 16
    rows = (torch.arange(8) + 0.5) / 8
    assert torch.allclose(u[0], cols.expand(8, 16), atol=1e-5)
    assert torch.allclose(v[0], rows.view(8, 1).expand(8, 16), atol=1e-5)
    # Turning the environment by a quarter turn moves what was seen at +X to +Y.
    marker = torch.zeros(3, 8, 16)
    ux, vx = hdri.direction_to_equirect(torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1))
    marker[:, int(vx * 8), int(ux * 16)] = 1.0
    uy, vy = hdri.direction_to_equirect(torch.tensor([0.0, 1.0, 0.0]).view(1, 3, 1, 1), math.pi / 2)
    seen = hdri.sample_equirect(marker[None], ux, vx)[0, 0]
    turned = hdri.sample_equirect(marker[None], uy, vy)[0, 0]
    assert torch.allclose(seen, turned)


def test_procedural_skies_are_seeded_and_varied() -> None:
    a = hdri.procedural_sky(SampleRng(1, 2), rows=16)
    b = hdri.procedural_sky(SampleRng(1, 2), rows=16)
    assert torch.equal(a.radiance, b.radiance) and a.name == b.name
    kinds = {hdri.procedural_sky(SampleRng(1, k), rows=16).name.split("-")[0:2][-1] for k in range(12)}
    assert len(kinds) >= 3
    assert all(float(hdri.procedural_sky(SampleRng(2, k), rows=16).radiance.min()) >= 0 for k in range(4))
