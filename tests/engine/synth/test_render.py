"""The renderer against answers worked out independently: furnace radiance, sun radiance, ray-plane depth, and the
rotation identities the ground truth relies on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mate_engine.synth import hdri, mesh
from mate_engine.synth.camera import Camera
from mate_engine.synth.materials import constant_material, rotate_material
from mate_engine.synth.render import make_scene, render_scenes
from mate_engine.synth.shading import shade

from .helpers import ggx_specular_albedo, head_on_camera, smooth_material, srgb_to_linear

torch.set_num_threads(1)


@pytest.mark.parametrize(("metal", "roughness"), [(0.0, 0.5), (0.0, 0.8), (1.0, 0.5)])
def test_flat_plane_in_uniform_light_gives_the_analytic_radiance(metal: float, roughness: float) -> None:
    albedo = (0.6, 0.4, 0.2)
    light = (1.5, 1.0, 0.5)
    mat = constant_material(16, albedo=albedo, roughness=roughness, metalness=metal)
    scene = make_scene(mat, hdri.uniform_environment(light), head_on_camera(8, fov=8.0))
    out = render_scenes([scene], keep_radiance=True)[0]
    assert out.mask.all()
    a = srgb_to_linear(np.array(albedo))
    f0 = 0.04 * (1 - metal) + a * metal
    # Uniform light L: L_out = L * int f cos = L * [(1 - m)(1 - E_s(0.04)) a + E_s(F0)], E_s by quadrature here.
    e_dielectric = ggx_specular_albedo(1.0, roughness, 0.04)
    e_spec = np.array([ggx_specular_albedo(1.0, roughness, float(f)) for f in np.broadcast_to(f0, 3)])
    expected = np.array(light) * ((1 - metal) * (1 - e_dielectric) * a + e_spec)
    got = out.radiance.reshape(-1, 3)
    np.testing.assert_allclose(got, np.broadcast_to(expected, got.shape), rtol=0.02)


def test_sunlit_metal_plane_matches_the_brdf_pixel_by_pixel() -> None:
    size, fov, roughness = 8, 30.0, 0.4
    f0 = np.array([0.9, 0.6, 0.3])
    albedo_srgb = tuple(float(x) for x in np.where(f0 <= 0.0031308, f0 * 12.92, 1.055 * f0 ** (1 / 2.4) - 0.055))
    mat = constant_material(16, albedo=albedo_srgb, roughness=roughness, metalness=1.0)  # type: ignore[arg-type]
    sun_dir = np.array([0.3, -0.2, 0.93])
    sun_dir /= np.linalg.norm(sun_dir)
    e_sun = np.array([3.0, 2.5, 2.0])
    env = hdri.Environment(torch.zeros(3, 8, 16), "black", hdri.Sun(tuple(sun_dir), tuple(e_sun)))  # type: ignore[arg-type]
    cam = head_on_camera(size, fov=fov)
    out = render_scenes([make_scene(mat, env, cam)], keep_radiance=True)[0]

    # Independent per-pixel evaluation: hit point on z = 0, view towards the eye, GGX with Smith and Schlick.
    k = cam.intrinsics
    pose = cam.world_from_camera
    jj, ii = np.meshgrid(np.arange(size), np.arange(size))
    d = pose[:3, :3] @ np.stack([(jj - k[0, 2]) / k[0, 0], (ii - k[1, 2]) / k[1, 1], np.ones_like(jj)]).reshape(3, -1)
    t = -cam.eye[2] / d[2]
    hit = cam.eye[:, None] + t * d
    v = cam.eye[:, None] - hit
    v /= np.linalg.norm(v, axis=0)
    h = v + sun_dir[:, None]
    h /= np.linalg.norm(h, axis=0)
    alpha = roughness**2
    a2 = alpha**2
    n_dot_v, n_dot_l, n_dot_h, v_dot_h = v[2], sun_dir[2], h[2], (v * h).sum(0)
    dist = a2 / (math.pi * (n_dot_h**2 * (a2 - 1) + 1) ** 2)
    vis = 0.5 / (n_dot_l * np.sqrt(n_dot_v**2 * (1 - a2) + a2) + n_dot_v * np.sqrt(n_dot_l**2 * (1 - a2) + a2))
    fresnel = f0[:, None] + (1 - f0[:, None]) * (1 - v_dot_h) ** 5
    expected = (dist * vis * fresnel * n_dot_l * e_sun[:, None]).T.reshape(size, size, 3)
    np.testing.assert_allclose(out.radiance, expected, rtol=1e-3, atol=1e-5)


def test_depth_is_the_ray_plane_intersection_and_the_mask_the_plane() -> None:
    size = 24
    cam = Camera(eye=np.array([2.5, -1.5, 2.0]), target=np.array([0.3, 0.2, 0.0]), fov_deg=60.0, size=size)
    half = 1.2
    scene = make_scene(constant_material(8), hdri.uniform_environment(), cam, surface=mesh.flat_surface(half))
    out = render_scenes([scene])[0]
    k, pose = cam.intrinsics, cam.world_from_camera
    jj, ii = np.meshgrid(np.arange(size), np.arange(size))
    d_cam = np.stack([(jj - k[0, 2]) / k[0, 0], (ii - k[1, 2]) / k[1, 1], np.ones_like(jj, dtype=float)])
    d = np.einsum("ab,bhw->ahw", pose[:3, :3], d_cam)
    t = -cam.eye[2] / d[2]
    x, y = cam.eye[0] + t * d[0], cam.eye[1] + t * d[1]
    inside = (t > 0) & (np.abs(x) <= half) & (np.abs(y) <= half)
    edge = (np.abs(np.abs(x) - half) < 0.02) | (np.abs(np.abs(y) - half) < 0.02)  # pixels on the border may go
    assert inside.any() and (~inside).any()
    assert np.array_equal(out.mask[~edge], inside[~edge])
    np.testing.assert_allclose(out.depth[inside & ~edge], t[inside & ~edge], rtol=1e-4)
    assert np.all(out.depth[~inside & ~edge] == 0)


def test_rays_stop_at_the_first_crossing_of_a_deformed_surface() -> None:
    rng = np.random.default_rng(3)
    points = np.c_[rng.uniform(-1.5, 1.5, (8, 2)), rng.normal(0, 1, (8, 1))]
    surface = mesh.thin_plate_surface(points, half_size=1.5, max_slope=0.8)
    cam = Camera(eye=np.array([3.0, 0.5, 1.6]), target=np.zeros(3), fov_deg=50.0, size=20)
    scene = make_scene(constant_material(8), hdri.uniform_environment(), cam, surface=surface)
    out = render_scenes([scene])[0]
    assert out.mask.mean() > 0.3
    k, pose = cam.intrinsics, cam.world_from_camera
    grid = surface.grid[None]
    half = torch.tensor([1.5])
    ii, jj = np.nonzero(out.mask)
    d = pose[:3, :3] @ np.stack([(jj - k[0, 2]) / k[0, 0], (ii - k[1, 2]) / k[1, 1], np.ones(len(ii))])
    t = out.depth[ii, jj]
    # The hit lies on the surface ...
    hit = cam.eye[:, None] + t * d
    h = mesh.surface_lookup(
        grid, half, torch.tensor(hit[0])[None, None].float(), torch.tensor(hit[1])[None, None].float()
    )
    assert np.abs(hit[2] - h[0, 0, 0].numpy()).max() < 2e-3
    # ... and every point of the ray before it is above the surface (or off the plane).
    for frac in np.linspace(0.05, 0.97, 40):
        p = cam.eye[:, None] + frac * t * d
        hp = mesh.surface_lookup(
            grid, half, torch.tensor(p[0])[None, None].float(), torch.tensor(p[1])[None, None].float()
        )
        over = (np.abs(p[0]) <= 1.5) & (np.abs(p[1]) <= 1.5)
        assert np.all((p[2] - hp[0, 0, 0].numpy())[over] > -2e-3)


def _sunlit(material, uv_rotation_deg=0.0, uv_offset=(0.0, 0.0), size=32, azimuth=None, uv_scale=0.35):
    sun = hdri.Sun((0.55, 0.25, 0.8), (3.0, 3.0, 3.0))
    env = hdri.Environment(torch.full((3, 8, 16), 0.05), "dim", sun)
    cam = head_on_camera(size, fov=40.0, azimuth_deg=azimuth)
    scene = make_scene(material, env, cam, uv_scale=uv_scale, uv_rotation_deg=uv_rotation_deg, uv_offset=uv_offset)
    return render_scenes([scene], keep_radiance=True)[0]


def test_rotating_the_maps_equals_rotating_the_uv_mapping() -> None:
    mat = smooth_material(64)
    turned = _sunlit(rotate_material(mat, 90.0)).radiance
    mapped = _sunlit(mat, uv_rotation_deg=-90.0).radiance
    np.testing.assert_allclose(turned, mapped, atol=2e-3 * float(mapped.max()))

    # A general angle: rotate_material turns about the tile centre c, the UV mapping about UV (0, 0), and a turned
    # tile no longer tiles; so both views are centred on c and stay inside one tile. UV (0, 0) is the texture's
    # top-left corner (v grows upwards and wraps), so c = (0.5, -0.5).
    c = (0.5, -0.5)
    turned = _sunlit(rotate_material(mat, 35.0), uv_offset=c, uv_scale=0.25).radiance
    mapped = _sunlit(mat, uv_rotation_deg=-35.0, uv_offset=c, uv_scale=0.25).radiance
    assert np.abs(turned - mapped).mean() < 0.01 * mapped.mean()

    # Turning the texels without turning the normal vectors shades differently: the test can tell.
    wrong = rotate_material(mat, 90.0)
    wrong.normal = torch.rot90(mat.normal, 1, dims=(-2, -1))
    bad = _sunlit(wrong).radiance
    assert np.abs(bad - mapped).mean() > 0.05 * mapped.mean()


@pytest.mark.parametrize(("azimuth", "uv_rotation"), [(30.0, 50.0), (-120.0, 10.0)])
def test_shading_the_ground_truth_in_its_frame_reproduces_a_head_on_photo(azimuth: float, uv_rotation: float) -> None:
    """The GT maps are drawn in the camera's frame, so a head-on flat view of them shades like the photo."""
    mat = smooth_material(64, depth=0.05)
    size = 32
    out = _sunlit(mat, uv_rotation_deg=uv_rotation, size=size, azimuth=azimuth)
    assert out.mask.all()
    cam = head_on_camera(size, fov=40.0, azimuth_deg=azimuth)
    right, up = cam.plane_axes
    r3, u3 = np.r_[right, 0.0], np.r_[up, 0.0]
    sun = np.array([0.55, 0.25, 0.8])
    sun /= np.linalg.norm(sun)
    l_gt = torch.tensor([sun @ r3, sun @ u3, sun[2]], dtype=torch.float32)
    # The view of each pixel, expressed in the GT frame.
    k, pose = cam.intrinsics, cam.world_from_camera
    jj, ii = np.meshgrid(np.arange(size), np.arange(size))
    d = np.einsum(
        "ab,bhw->ahw", pose[:3, :3], np.stack([(jj - k[0, 2]) / k[0, 0], (ii - k[1, 2]) / k[1, 1], 1 + 0 * jj])
    )
    v = -d / np.linalg.norm(d, axis=0)
    v_gt = torch.tensor(np.stack([np.einsum("a,ahw->hw", r3, v), np.einsum("a,ahw->hw", u3, v), v[2]]))[None].float()
    maps = out.maps

    def t(a: np.ndarray) -> torch.Tensor:
        a = a[..., None] if a.ndim == 2 else a
        return torch.from_numpy(a).permute(2, 0, 1)[None].float()

    albedo = t(srgb_to_linear(maps.albedo).astype(np.float32))
    zeros = torch.zeros(1, 1, size, size)
    shaded = shade(
        albedo, zeros, t(maps.roughness), t(maps.normal), v_gt, torch.full((1, 3, size, size), 0.05),
        torch.full((1, 3, size, size), 0.05), l_gt[None], torch.tensor([[3.0, 3.0, 3.0]]),
    )[0].permute(1, 2, 0).numpy()  # fmt: skip
    photo = out.radiance
    assert np.abs(shaded - photo).mean() < 0.03 * photo.mean()
    # The same maps not turned into the camera's frame would not match.
    flipped = np.abs(shaded[::-1] - photo).mean()
    assert flipped > 3 * np.abs(shaded - photo).mean()
