"""The camera rig: a pinhole camera on a sphere around the surface, looking at a point on a smaller sphere.

Frames: world Z is up and the undeformed surface is the XY plane. The camera frame is OpenCV's (x right, y down,
z forward); `world_from_camera` (4x4) maps camera coordinates to world coordinates. Intrinsics K follow OpenCV too:
pixel (row i, column j) has its centre at (u, v) = (j, i), so the ray of that pixel is K^-1 (j, i, 1), and
cx = cy = (S - 1) / 2 for an S x S image.

The camera's roll is fixed by its viewing vector v = target - eye: with azimuth alpha = atan2(v_y, v_x), the image's
x axis is the horizontal unit vector (sin alpha, -cos alpha, 0) (what a tripod levelled to world Z gives), and the
image's up (-y) projects onto the plane as (cos alpha, sin alpha). A straight-down view has alpha = atan2(0, 0) = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from mate_engine.synth.random import SampleRng


@dataclass
class Camera:
    """One pinhole camera (float64 NumPy, small)."""

    eye: np.ndarray  # 3, world
    target: np.ndarray  # 3, world
    fov_deg: float  # full field of view across the image (square images: both axes)
    size: int  # image edge in pixels

    @property
    def viewing_vector(self) -> np.ndarray:
        return self.target - self.eye

    @property
    def azimuth(self) -> float:
        """alpha = atan2(y, x) of the viewing vector, radians (the paper's rotation angle)."""
        v = self.viewing_vector
        return math.atan2(float(v[1]), float(v[0]))

    @property
    def intrinsics(self) -> np.ndarray:
        """K, 3x3."""
        f = (self.size / 2) / math.tan(math.radians(self.fov_deg) / 2)
        c = (self.size - 1) / 2
        return np.array([[f, 0, c], [0, f, c], [0, 0, 1]], np.float64)

    @property
    def world_from_camera(self) -> np.ndarray:
        """4x4: columns are the camera's x (right), y (down), z (forward) axes in world, then the eye."""
        return look_at(self.eye, self.target)

    @property
    def plane_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The image's right and up directions projected onto the XY plane (unit 2-vectors): the frame that the
        ground-truth maps are drawn in."""
        a = self.azimuth
        return np.array([math.sin(a), -math.cos(a)]), np.array([math.cos(a), math.sin(a)])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """world_from_camera (4x4) of a level camera at `eye` looking at `target` (see the module docstring)."""
    forward = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    forward = forward / np.linalg.norm(forward)
    a = math.atan2(forward[1], forward[0])
    right = np.array([math.sin(a), -math.cos(a), 0.0])
    right = right - forward * float(right @ forward)  # already orthogonal; this guards rounding
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


@dataclass
class RigConfig:
    """Where cameras may stand (world units; the surface's half-size is drawn separately)."""

    radius: float = 4.0  # the camera sphere, centred on the surface's centroid
    target_radius: float = 0.6  # the sphere the look-at point lies on
    min_elevation_deg: float = 40.0  # above the plane: the surface is seen from its front, not edge-on
    max_elevation_deg: float = 90.0
    fov_deg: tuple[float, float] = (25.0, 55.0)


def sample_camera(rng: SampleRng, size: int, rig: RigConfig | None = None) -> Camera:
    """A random camera: eye uniform on the sphere's cap between the elevation limits, target uniform on the small
    sphere, field of view uniform in the range."""
    rig = rig or RigConfig()
    lo, hi = (math.sin(math.radians(e)) for e in (rig.min_elevation_deg, rig.max_elevation_deg))
    z = rng.uniform(lo, hi)  # uniform in z = uniform area on the sphere
    phi = rng.uniform(-math.pi, math.pi)
    ring = math.sqrt(max(0.0, 1 - z * z))
    eye = rig.radius * np.array([ring * math.cos(phi), ring * math.sin(phi), z])
    t = rng.np.normal(size=3)
    target = rig.target_radius * t / np.linalg.norm(t)
    return Camera(eye=eye, target=target, fov_deg=rng.uniform(*rig.fov_deg), size=size)


def camera_rays(cameras: list[Camera], device: str | torch.device = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Ray origins (Bx3) and directions (Bx3xHxW, world) scaled so that the camera-z component is 1: a hit at
    o + t d has depth (camera z) t."""
    size = cameras[0].size
    j = torch.arange(size, dtype=torch.float64)
    i = torch.arange(size, dtype=torch.float64)
    ii, jj = torch.meshgrid(i, j, indexing="ij")
    origins, dirs = [], []
    for cam in cameras:
        k = cam.intrinsics
        d_cam = torch.stack([(jj - k[0, 2]) / k[0, 0], (ii - k[1, 2]) / k[1, 1], torch.ones_like(ii)])  # 3xHxW
        rot = torch.from_numpy(cam.world_from_camera[:3, :3])
        dirs.append(torch.einsum("ac,chw->ahw", rot, d_cam))
        origins.append(torch.from_numpy(cam.eye))
    return torch.stack(origins).float().to(device), torch.stack(dirs).float().to(device)
