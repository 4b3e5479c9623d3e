"""synth.film.develop: a photo from radiance, as a camera makes it."""

from __future__ import annotations

import numpy as np
import torch

from mate_engine.synth.film import FilmSettings, develop


def _flat(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.full((3, height, width), 0.5), torch.ones(height, width, dtype=torch.bool)


def test_a_vignette_darkens_every_corner_of_a_wide_photo_alike() -> None:
    radiance, mask = _flat(48, 96)
    image, _ = develop(radiance, mask, FilmSettings(vignette=0.3), torch.Generator().manual_seed(0))
    assert image.shape == (48, 96, 3) and image.dtype == np.uint8
    grey = image.astype(np.float64).mean(axis=2)
    corners = [grey[0, 0], grey[0, -1], grey[-1, 0], grey[-1, -1]]
    assert max(corners) - min(corners) <= 1.0
    assert grey[24, 48] - max(corners) >= 20.0  # the centre is untouched, the corners lose 30% of their light
    assert abs(grey[24, 0] - grey[0, 48]) <= 1.0  # an edge's middle is as dark on the long side as on the short


def test_the_same_generator_gives_the_same_noisy_jpeg() -> None:
    radiance, mask = _flat(32, 40)
    film = FilmSettings(read_noise=0.01, shot_noise=0.004, blur_sigma=0.5, jpeg_quality=60)
    first, _ = develop(radiance, mask, film, torch.Generator().manual_seed(3))
    again, _ = develop(radiance, mask, film, torch.Generator().manual_seed(3))
    other, _ = develop(radiance, mask, film, torch.Generator().manual_seed(4))
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)
    assert first.astype(np.float64).std() > 0.5  # the noise is there
