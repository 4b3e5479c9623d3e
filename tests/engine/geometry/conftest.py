"""Analytic plane scenes shared by the geometry tests (rendered once per session, small)."""

import cv2
import numpy as np
import pytest

from mate_engine.geometry.plane_scene import PlaneScene, dot_texture, render_plane

SPACING = 0.25  # plane units between dots
WALL_QUAD = np.array([[70.0, 50.0], [250.0, 40.0], [270.0, 200.0], [60.0, 190.0]])  # in a 320x240 photo


def quad_coverage(height: int, width: int, quad: np.ndarray, fine: int = 8) -> np.ndarray:
    """HxWx1 float32: each pixel's share inside the 4x2 `quad` (pixel centres at integers), drawn `fine` times finer
    and averaged down, as a camera's pixels along an outline mix the two sides."""
    outline = np.zeros((height * fine, width * fine), np.float32)
    cv2.fillConvexPoly(outline, np.round((quad + 0.5) * fine - 0.5).astype(np.int32), 1.0)
    return cv2.resize(outline, (width, height), interpolation=cv2.INTER_AREA)[..., None]


@pytest.fixture(scope="session")
def tilted_scene() -> PlaneScene:
    """A 256x192 photo of a dot grid on a plane tilted 45 degrees (and turned 15), seen with a 55 degree lens."""
    return render_plane(256, 192, dot_texture(SPACING), tilt_deg=45.0, yaw_deg=15.0, fov_deg=55.0, distance=3.0)


@pytest.fixture(scope="session")
def steep_scene() -> PlaneScene:
    """A 60 degree tilt with a 40 degree lens: relative depth's true shift (0.56) is far from the paper's 0.8."""
    return render_plane(256, 192, dot_texture(SPACING), tilt_deg=60.0, fov_deg=40.0, distance=4.0)


def relative_from_metric(depth: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """What a relative depth estimator might give: an arbitrary affine map of Z, larger = farther."""
    return np.where(hit, 7.0 * depth - 2.0, 0.0).astype(np.float32)


def true_relative_shift(depth: np.ndarray, hit: np.ndarray) -> float:
    """The shift s with Z proportional to D' + s, D' = Z normalised to [0, 1] over the region."""
    z = depth[hit]
    return float(z.min() / (z.max() - z.min()))
