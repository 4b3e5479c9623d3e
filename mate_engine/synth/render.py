"""The synthetic-data renderer: one seeded scene per sample index, rendered in batches with torch.

A scene (paper section 3.4): a material mapped by UV (random scale, rotation, offset) onto a plane deformed by a
thin-plate spline (`mesh`), seen by a camera on a sphere looking at a point on a smaller sphere (`camera`), lit by an
HDR environment with random rotation (files or procedural skies, optional sun; `hdri`), shaded with GGX
Cook-Torrance (`shading`), developed into a photo (`film`). Rays are cast per pixel against the height field; the
material is sampled with trilinear mip-mapping from per-pixel UV footprints, so minified textures do not alias.

Ground truth (what the model learns to produce from the rectified image), per sample, S x S texels:

- Frame: the camera's image axes projected onto the XY plane. With alpha = atan2(v_y, v_x) of the viewing vector
  v = target - eye, image right is r = (sin alpha, -cos alpha) and image up is u = (cos alpha, sin alpha). A GT
  texel's column grows along r and its row grows along -u, so the GT is upright the way the photo is upright.
- Region: the bounding square, in that frame, of the plane points (x, y) seen under the sample's mask: centred on
  the bounding box of their (p.r, p.u) coordinates, side = the box's longer side. It covers the masked region and,
  around it where the box is not square, the same material continued.
- Content: the material as laid on the plane (through the sample's UV transform) over that square, mip-filtered to
  the texel size. Normal XY vectors are expressed in (r, u), so they turn with the content. Relative to the
  canonical material the GT is turned counter-clockwise by gt_rotation = 90 deg - alpha - beta (beta: the UV
  rotation), i.e. "rotated by the camera azimuth" of the paper up to the fixed 90 degrees and the UV rotation.
- Height is the material's own [0, 1] height (normalised over the whole material, not stretched per crop).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from mate_engine.maps import MaterialMaps
from mate_engine.synth import film, hdri, mesh, noise
from mate_engine.synth.camera import Camera, RigConfig, camera_rays, sample_camera
from mate_engine.synth.materials import FAMILIES, MaterialTextures, procedural_material
from mate_engine.synth.noise import length
from mate_engine.synth.random import SampleRng
from mate_engine.synth.real import MaterialLibrary
from mate_engine.synth.shading import shade

SURFACE_GRID = 96


@dataclass
class SynthConfig:
    """What a data set varies and by how much (the defaults are the shipped data recipe)."""

    size: int = 256  # image edge = GT map edge, pixels
    texture_resolution: int | None = None  # material texels; None: the image size within [256, 1024]
    real_material_chance: float = 0.7  # with a materials folder: share of samples drawn from it
    real_hdri_chance: float = 0.8  # with an HDRI folder: share lit by it (the rest: procedural skies)
    sky_pool: int = 32  # procedural skies per data set seed (each is prefiltered once, then reused)
    sky_rows: int = 128  # procedural sky resolution (rows; columns = 2 x rows)
    views_per_material: int = 4  # consecutive samples sharing one material (the paper renders 20 views of each)
    sub_mask_chance: float = 0.4  # share whose mask is a random blob inside the visible material
    half_size: tuple[float, float] = (3.0, 8.0)  # surface half-size range (world units; the camera is 4 away)
    tiles_across_view: tuple[float, float] = (1.0, 3.5)  # material tiles across the view's footprint (>= 1 keeps
    # a tile within the image's width, so `size` texels a tile are enough)
    uv_rotation: bool = True  # random UV rotation in [0, 360)
    flat_chance: float = 0.1  # share of undeformed planes
    min_mask_fraction: float = 0.03  # scenes whose mask is smaller are redrawn
    rig: RigConfig = field(default_factory=RigConfig)

    @property
    def texels(self) -> int:
        if self.texture_resolution is not None:
            return self.texture_resolution
        return int(min(1024, max(256, self.size)))


@dataclass
class Scene:
    """One sample's random choices, ready to render."""

    index: int
    material: MaterialTextures
    levels: list[torch.Tensor]  # the material's mip pyramid (`texture_stack`), on the render device
    environment: hdri.PrefilteredEnvironment
    env_rotation: float  # radians about Z
    surface: mesh.Surface
    camera: Camera
    uv_scale: float  # tiles per world unit
    uv_rotation: float  # radians
    uv_offset: tuple[float, float]
    film: film.FilmSettings
    sub_mask: bool
    rng: SampleRng  # for the noise drawn while rendering (sensor noise, mask blob)
    hdri_name: str


@dataclass
class Sample:
    """One rendered sample (NumPy, CPU)."""

    image: np.ndarray  # SxSx3 uint8 sRGB
    mask: np.ndarray  # SxS bool
    depth: np.ndarray  # SxS float32 camera z, 0 where no material
    maps: MaterialMaps  # SxS ground truth (module docstring)
    intrinsics: np.ndarray  # 3x3
    world_from_camera: np.ndarray  # 4x4
    azimuth_deg: float
    meta: dict[str, Any]
    radiance: np.ndarray | None = None  # SxSx3 float32 linear, before the film (kept when asked)


# ---------------------------------------------------------------------------------------------------------------
# Textures: the material as a mip pyramid of linear channels


def texture_stack(mat: MaterialTextures) -> torch.Tensor:
    """10xNxN: linear albedo (3), normal (3), roughness, metalness, height, cavity occlusion."""
    albedo = film.srgb_to_linear(mat.albedo)
    metal = mat.metalness if mat.metalness is not None else torch.zeros_like(mat.roughness)
    n = mat.resolution
    # Cavities (lower than their surroundings) see less of the sky: a cheap ambient occlusion from the height.
    local = noise.blur_periodic(mat.height, max(1, n // 48))
    bump = float((1 - mat.normal[2]).mean()) * 8  # flat materials get none
    ao = (1 - min(1.0, bump) * 3 * (local - mat.height).clamp_min(0)).clamp(0.3, 1.0)
    return torch.cat([albedo, mat.normal, mat.roughness, metal, mat.height, ao])


def mip_pyramid(stack: torch.Tensor, smallest: int = 4) -> list[torch.Tensor]:
    """The box-filtered levels of a tileable CxNxN stack, each padded by one wrapped texel on every side (so lookups
    need no padding per call): CxN+2xN+2, Cx(N/2+2)x(N/2+2), ... down to `smallest` texels."""
    levels = [stack]
    while levels[-1].shape[-1] // 2 >= smallest:
        levels.append(F.avg_pool2d(levels[-1][None], 2)[0])
    return [F.pad(level[None], (1, 1, 1, 1), mode="circular")[0] for level in levels]


def _lookup_padded(padded: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear, wrapping lookup in one padded level (C x n+2 x n+2) at texture coordinates x, y (HxW, y down)."""
    n = padded.shape[-1] - 2
    gx = (noise.fract(x) * n + 1) / (n + 2) * 2 - 1
    gy = (noise.fract(y) * n + 1) / (n + 2) * 2 - 1
    grid = torch.stack([gx, gy], dim=-1)[None]
    return F.grid_sample(padded[None], grid, mode="bilinear", padding_mode="border", align_corners=False)[0]


def sample_mip(levels: list[torch.Tensor], u: torch.Tensor, v: torch.Tensor, lod: torch.Tensor) -> torch.Tensor:
    """Trilinear lookup of a padded tileable pyramid (`mip_pyramid`) at UV (v up; HxW each, any real values) and
    level of detail (HxW): CxHxW. Only the levels some pixel uses are read."""
    lod = lod.clamp(0, len(levels) - 1)
    x, y = u, -v  # texture rows grow downward
    lo, hi = int(torch.floor(lod.min())), int(torch.ceil(lod.max()))
    out = torch.zeros(levels[0].shape[0], *u.shape, device=u.device)
    for k in range(lo, hi + 1):
        weight = (1 - (lod - k).abs()).clamp_min(0)
        out += weight * _lookup_padded(levels[k], x, y)
    return out


# ---------------------------------------------------------------------------------------------------------------
# The renderer


class SynthRenderer:
    """Draws and renders the samples of one data set: `render([i, j, ...])` gives the same samples for the same
    seed, config and folders, whatever the batch they are rendered in (bit for bit on the CPU; tested)."""

    def __init__(
        self,
        config: SynthConfig | None = None,
        seed: int = 0,
        materials_dir: str | Path | None = None,
        hdri_dir: str | Path | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.config = config or SynthConfig()
        self.seed = int(seed)
        self.device = torch.device(device)
        self.library = MaterialLibrary(materials_dir, self.config.texels) if materials_dir is not None else None
        self.hdri_files = hdri.validate_hdri_folder(hdri_dir) if hdri_dir is not None else []
        self._env_cache: OrderedDict[str, hdri.PrefilteredEnvironment] = OrderedDict()
        self._material_cache: OrderedDict[int, tuple[MaterialTextures, list[torch.Tensor]]] = OrderedDict()

    # -- scene drawing -----------------------------------------------------------------------------------------

    def _environment(self, rng: SampleRng) -> tuple[hdri.PrefilteredEnvironment, str]:
        if self.hdri_files and rng.chance(self.config.real_hdri_chance):
            path = self.hdri_files[rng.integer(0, len(self.hdri_files) - 1)]
            key = f"file:{path}"
            if key not in self._env_cache:
                self._env_cache[key] = hdri.prefilter(hdri.load_hdri(path))
            return self._env_cache[key], path.name
        sky = rng.integer(0, self.config.sky_pool - 1)
        key = f"sky:{sky}"
        if key not in self._env_cache:
            env = hdri.procedural_sky(SampleRng(self.seed, 7_000_000 + sky), self.config.sky_rows)
            self._env_cache[key] = hdri.prefilter(env)
            limit = self.config.sky_pool + len(self.hdri_files)
            while len(self._env_cache) > limit:
                self._env_cache.popitem(last=False)
        env_p = self._env_cache[key]
        return env_p, env_p.name

    def warm_up(self) -> None:
        """Prefilter every HDRI and every procedural sky of the pool now (otherwise each is done on first use)."""
        for path in self.hdri_files:
            key = f"file:{path}"
            if key not in self._env_cache:
                self._env_cache[key] = hdri.prefilter(hdri.load_hdri(path))
        for sky in range(self.config.sky_pool):
            key = f"sky:{sky}"
            if key not in self._env_cache:
                env = hdri.procedural_sky(SampleRng(self.seed, 7_000_000 + sky), self.config.sky_rows)
                self._env_cache[key] = hdri.prefilter(env)

    def _material(self, index: int) -> tuple[MaterialTextures, list[torch.Tensor]]:
        """The material of sample `index` and its mip pyramid: one per `views_per_material` consecutive samples."""
        group = index // max(1, self.config.views_per_material)
        if group in self._material_cache:
            self._material_cache.move_to_end(group)
            return self._material_cache[group]
        rng = SampleRng(self.seed, 5_000_000 + group)
        if self.library is not None and rng.chance(self.config.real_material_chance):
            mat = self.library.get(rng.integer(0, len(self.library) - 1))
        else:
            mat = procedural_material(rng, self.config.texels, rng.choice(sorted(FAMILIES)))
        with torch.no_grad():
            entry = (mat, mip_pyramid(texture_stack(mat.to(self.device))))
        self._material_cache[group] = entry
        while len(self._material_cache) > 8:
            self._material_cache.popitem(last=False)
        return entry

    def scene(self, index: int, attempt: int = 0) -> Scene:
        """The scene of sample `index` (a redraw when `attempt` > 0)."""
        cfg = self.config
        rng = SampleRng(self.seed, index, attempt)
        material, levels = self._material(index)
        env, env_name = self._environment(rng)
        half = rng.uniform(*cfg.half_size)
        surface = mesh.sample_surface(rng, half, cfg.flat_chance)
        camera = sample_camera(rng, cfg.size, cfg.rig)
        distance = float(np.linalg.norm(camera.viewing_vector))
        footprint = 2 * distance * math.tan(math.radians(camera.fov_deg) / 2)
        scale = rng.log_uniform(*cfg.tiles_across_view) / footprint
        return Scene(
            index=index,
            material=material,
            levels=levels,
            environment=env,
            env_rotation=rng.uniform(0, 2 * math.pi),
            surface=surface,
            camera=camera,
            uv_scale=scale,
            uv_rotation=rng.uniform(0, 2 * math.pi) if cfg.uv_rotation else 0.0,
            uv_offset=(rng.uniform(), rng.uniform()),
            film=film.sample_film(rng),
            sub_mask=rng.chance(cfg.sub_mask_chance),
            rng=rng.child(2),
            hdri_name=env_name,
        )

    # -- rendering ---------------------------------------------------------------------------------------------

    def render(self, indices: list[int], keep_radiance: bool = False) -> list[Sample]:
        """Render the samples `indices` in one batch; scenes whose mask comes out too small are redrawn."""
        scenes = [self.scene(i) for i in indices]
        samples = render_scenes(scenes, self.device, keep_radiance=keep_radiance)
        for k, s in enumerate(samples):
            attempt = 0
            while s.mask.mean() < self.config.min_mask_fraction and attempt < 8:
                attempt += 1
                s = render_scenes([self.scene(indices[k], attempt)], self.device, keep_radiance=keep_radiance)[0]
            samples[k] = s
        return samples


def make_scene(
    material: MaterialTextures,
    environment: hdri.Environment | hdri.PrefilteredEnvironment,
    camera: Camera,
    surface: mesh.Surface | None = None,
    uv_scale: float = 1.0,
    uv_rotation_deg: float = 0.0,
    uv_offset: tuple[float, float] = (0.0, 0.0),
    env_rotation_deg: float = 0.0,
    film_settings: film.FilmSettings | None = None,
    device: str | torch.device = "cpu",
    index: int = 0,
) -> Scene:
    """A scene chosen by hand (tests, figures): a flat 10 x 10 plane and a clean film unless told otherwise."""
    env = environment if isinstance(environment, hdri.PrefilteredEnvironment) else hdri.prefilter(environment)
    with torch.no_grad():
        levels = mip_pyramid(texture_stack(material.to(device)))
    return Scene(
        index=index,
        material=material,
        levels=levels,
        environment=env,
        env_rotation=math.radians(env_rotation_deg),
        surface=surface or mesh.flat_surface(5.0),
        camera=camera,
        uv_scale=uv_scale,
        uv_rotation=math.radians(uv_rotation_deg),
        uv_offset=uv_offset,
        film=film_settings or film.FilmSettings(read_noise=0.0, shot_noise=0.0, jpeg_quality=None),
        sub_mask=False,
        rng=SampleRng(index, 0),
        hdri_name=env.name,
    )


def _uv(scene: Scene, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """UV of world plane points: uv = s R(beta) (x, y) + offset (unwrapped; the texture repeats)."""
    c, s = math.cos(scene.uv_rotation), math.sin(scene.uv_rotation)
    k = scene.uv_scale
    return k * (c * x - s * y) + scene.uv_offset[0], k * (s * x + c * y) + scene.uv_offset[1]


def _tangent_axes(scene: Scene) -> tuple[tuple[float, float], tuple[float, float]]:
    """Unit plane directions of increasing u and of increasing v."""
    c, s = math.cos(scene.uv_rotation), math.sin(scene.uv_rotation)
    return (c, -s), (s, c)


def _screen_footprint(u: torch.Tensor, v: torch.Tensor, hit: torch.Tensor, texels: int) -> torch.Tensor:
    """Mip level per pixel (HxW) from finite differences of UV between neighbouring hit pixels."""

    def diffs(a: torch.Tensor, dim: int) -> torch.Tensor:
        fwd = a.diff(dim=dim)
        ok = hit.narrow(dim, 1, a.shape[dim] - 1) & hit.narrow(dim, 0, a.shape[dim] - 1)
        fwd = torch.where(ok, fwd, torch.full_like(fwd, float("nan")))
        pad_shape = list(a.shape)
        pad_shape[dim] = 1
        nan = torch.full(pad_shape, float("nan"), device=a.device)
        ahead, behind = torch.cat([fwd, nan], dim=dim), torch.cat([nan, fwd], dim=dim)
        both = torch.stack([ahead.abs(), behind.abs()])
        return torch.nan_to_num(both.nanmean(dim=0) if both.numel() else both[0], nan=0.0)

    du_dx, dv_dx = diffs(u, 1), diffs(v, 1)
    du_dy, dv_dy = diffs(u, 0), diffs(v, 0)
    along_x = torch.sqrt(du_dx**2 + dv_dx**2) * texels
    along_y = torch.sqrt(du_dy**2 + dv_dy**2) * texels
    major, minor = torch.maximum(along_x, along_y), torch.minimum(along_x, along_y)
    # Like 2x anisotropic filtering: blur to the minor axis unless the footprint is more than twice as long.
    size = torch.maximum(minor, major / 2).clamp_min(1e-6)
    return torch.log2(size).clamp_min(0)


def _sub_mask(hit: np.ndarray, rng: SampleRng) -> np.ndarray | None:
    """A random blob inside the visible material, shaped like a segmentation mask (one connected piece)."""
    size = hit.shape[0]
    ys, xs = np.nonzero(hit)
    if len(ys) == 0:
        return None
    pick = rng.integer(0, len(ys) - 1)
    cy, cx = ys[pick], xs[pick]
    radius = rng.uniform(0.2, 0.55) * size
    yy, xx = np.mgrid[0:size, 0:size]
    aspect = rng.uniform(0.5, 1.5)
    r = np.sqrt(((yy - cy) * aspect) ** 2 + ((xx - cx) / aspect) ** 2) / radius
    wobble = noise.fbm(rng.torch, size, 3, 4)[0].numpy()
    blob = ((1 - r) + 0.35 * wobble > 0) & hit
    count, labels = cv2.connectedComponents(blob.astype(np.uint8))
    if count <= 1:
        return None
    label = labels[cy, cx] if labels[cy, cx] > 0 else int(np.bincount(labels.ravel())[1:].argmax() + 1)
    return labels == label


def _sun_visibility(
    position: torch.Tensor, sun_dir: torch.Tensor, grid: torch.Tensor, half: float, steps: int = 12
) -> torch.Tensor:
    """1 where the sun is not hidden by the surface itself (1xHxW from position 3xHxW): march towards the sun
    through the height field's slab and look for surface above the ray."""
    top = float(grid[0].max())
    if top - float(grid[0].min()) < 1e-6 or sun_dir[2] <= 0:
        return torch.ones_like(position[:1])
    reach = ((top - position[2]) / sun_dir[2]).clamp_min(0)  # HxW ray length to leave the slab
    worst = torch.full_like(position[0], 1e9)
    half_t = torch.tensor([half], device=position.device)
    for k in range(1, steps + 1):
        t = reach * k / steps
        px, py = position[0] + t * sun_dir[0], position[1] + t * sun_dir[1]
        pz = position[2] + t * sun_dir[2]
        surf = mesh.surface_lookup(grid[None], half_t, px[None], py[None])[0, 0]
        inside = (px.abs() <= half) & (py.abs() <= half)
        worst = torch.where(inside, torch.minimum(worst, pz - surf), worst)
    return noise.smoothstep(-0.01, 0.01, worst)[None]


def render_scenes(scenes: list[Scene], device: torch.device | str = "cpu", keep_radiance: bool = False) -> list[Sample]:
    """Render scenes of one image size as one batch."""
    with torch.no_grad():
        return _render(scenes, torch.device(device), keep_radiance)


def _render(scenes: list[Scene], device: torch.device, keep_radiance: bool) -> list[Sample]:
    size = scenes[0].camera.size
    origins, dirs = camera_rays([s.camera for s in scenes], device)  # Bx3, Bx3xSxS
    grids = torch.stack(
        [
            F.interpolate(s.surface.grid[None], size=(SURFACE_GRID, SURFACE_GRID), mode="bilinear", align_corners=True)[
                0
            ]
            for s in scenes
        ]
    ).to(device)
    halves = torch.tensor([s.surface.half_size for s in scenes], device=device)
    hits = mesh.intersect(origins, dirs, grids, halves)
    unit_dirs = dirs / length(dirs, 1)

    samples = []
    for b, scene in enumerate(scenes):
        hit = hits.hit[b]
        pos = hits.position[b]
        u, v = _uv(scene, pos[0], pos[1])
        texels = scene.material.resolution
        levels = scene.levels
        lod = _screen_footprint(u, v, hit, texels)
        tex = sample_mip(levels, u, v, lod)  # 10xSxS
        albedo, n_tex, rough, metal, _height, ao = tex[0:3], tex[3:6], tex[6:7], tex[7:8], tex[8:9], tex[9:10]
        n_tex = n_tex / length(n_tex, 0).clamp_min(1e-6)

        # Shading frame: the surface normal from the spline's gradient, the tangent along increasing u.
        gx, gy = hits.gradient[b, 0], hits.gradient[b, 1]
        n_geo = torch.stack([-gx, -gy, torch.ones_like(gx)])
        n_geo = n_geo / length(n_geo, 0)
        (eux, euy), _ = _tangent_axes(scene)
        tangent = torch.stack([torch.full_like(gx, eux), torch.full_like(gx, euy), gx * eux + gy * euy])
        tangent = tangent - (tangent * n_geo).sum(0, keepdim=True) * n_geo
        tangent = tangent / length(tangent, 0).clamp_min(1e-8)
        bitangent = torch.cross(n_geo, tangent, dim=0)
        normal = n_tex[0:1] * tangent + n_tex[1:2] * bitangent + n_tex[2:3] * n_geo
        normal = normal / length(normal, 0).clamp_min(1e-8)
        view = -unit_dirs[b]
        n_dot_v = (normal * view).sum(0, keepdim=True)
        # Normal-mapped normals that face away from the eye are bent back to the horizon of the view.
        normal = torch.where(n_dot_v < 0.02, normal + (0.02 - n_dot_v) * view, normal)
        normal = normal / length(normal, 0).clamp_min(1e-8)
        reflected = 2 * (normal * view).sum(0, keepdim=True) * normal - view

        env = scene.environment
        rot = scene.env_rotation
        spec_env = _specular_lookup(env, reflected[None], rough[None], rot, device)
        ru, rv = hdri.direction_to_equirect(normal[None], rot)
        irradiance = hdri.sample_equirect(env.irradiance[None].to(device), ru, rv)
        sun_dir = sun_e = vis = None
        if env.sun is not None:
            c, s = math.cos(rot), math.sin(rot)
            d = env.sun.direction
            sun_dir = torch.tensor([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]], device=device)
            sun_e = torch.tensor(env.sun.irradiance, device=device)
            vis = _sun_visibility(pos, sun_dir, grids[b], scene.surface.half_size)[None]
            sun_dir, sun_e = sun_dir[None], sun_e[None]
        radiance = shade(
            albedo[None], metal[None], rough[None], normal[None], view[None], spec_env, irradiance,
            sun_dir, sun_e, vis, ao[None],
        )[0]  # fmt: skip

        bu, bv = hdri.direction_to_equirect(unit_dirs[b : b + 1], rot)
        background = hdri.sample_equirect(env.background[None].to(device), bu, bv)[0]
        radiance = torch.where(hit[None], radiance, background)

        mask = hit.cpu().numpy()
        if scene.sub_mask:
            blob = _sub_mask(mask, scene.rng)
            if blob is not None and blob.sum() >= 0.05 * mask.sum():
                mask = blob
        mask_t = torch.from_numpy(mask).to(device)
        light = list(env.zenith_irradiance)
        if env.sun is not None:
            light = [
                c + e * max(env.sun.direction[2], 0.0) / math.pi for c, e in zip(light, env.sun.irradiance, strict=True)
            ]
        image, exposure = film.develop(radiance, mask_t, scene.film, scene.rng.torch, (light[0], light[1], light[2]))
        maps, region = ground_truth(scene, pos, mask_t, levels, size)
        depth = torch.where(hit, hits.t[b], torch.zeros_like(hits.t[b]))
        cam = scene.camera
        samples.append(
            Sample(
                image=image,
                mask=mask,
                depth=depth.cpu().numpy().astype(np.float32),
                maps=maps,
                intrinsics=cam.intrinsics,
                world_from_camera=cam.world_from_camera,
                azimuth_deg=math.degrees(cam.azimuth),
                meta=_metadata(scene, exposure, region),
                radiance=radiance.permute(1, 2, 0).cpu().numpy() if keep_radiance else None,
            )
        )
    return samples


def _specular_lookup(
    env: hdri.PrefilteredEnvironment,
    direction: torch.Tensor,
    roughness: torch.Tensor,
    rotation: float,
    device: torch.device,
) -> torch.Tensor:
    """Prefiltered radiance along `direction` (1x3xHxW) blended between the two nearest roughness levels."""
    u, v = hdri.direction_to_equirect(direction, rotation)
    stops = torch.tensor([r for r, _ in hdri.SPECULAR_LEVELS], device=device)
    r = roughness.clamp(0, 1)
    out = torch.zeros_like(direction)
    for k, level in enumerate(env.specular):
        lo = stops[k - 1] if k > 0 else stops[0] - 1
        hi = stops[k + 1] if k + 1 < len(stops) else stops[-1] + 1
        up = ((r - lo) / (stops[k] - lo)).clamp(0, 1)
        down = ((hi - r) / (hi - stops[k])).clamp(0, 1)
        weight = torch.minimum(up, down)  # the hat function of level k over roughness
        if not bool((weight > 0).any()):
            continue
        out = out + weight * hdri.sample_equirect(level[None].to(device), u, v)
    return out


def ground_truth(
    scene: Scene, position: torch.Tensor, mask: torch.Tensor, levels: list[torch.Tensor], size: int
) -> tuple[MaterialMaps, dict[str, Any]]:
    """The SxS GT maps of a scene (module docstring) from hit positions (3xHxW) under the mask (HxW)."""
    right, up = scene.camera.plane_axes
    px, py = position[0][mask], position[1][mask]
    if px.numel() == 0:
        px = py = torch.zeros(1, device=position.device)
    a = px * right[0] + py * right[1]
    b = px * up[0] + py * up[1]
    a0, a1, b0, b1 = float(a.min()), float(a.max()), float(b.min()), float(b.max())
    side = max(a1 - a0, b1 - b0, 1e-3)
    ac, bc = (a0 + a1) / 2, (b0 + b1) / 2
    device = position.device
    steps = (torch.arange(size, device=device, dtype=torch.float32) + 0.5 - size / 2) / size * side
    bb, aa = torch.meshgrid(bc - steps, ac + steps, indexing="ij")  # rows go down = along -up
    x = aa * right[0] + bb * up[0]
    y = aa * right[1] + bb * up[1]
    u, v = _uv(scene, x, y)
    lod = torch.full_like(u, max(0.0, math.log2(max(scene.material.resolution * scene.uv_scale * side / size, 1e-6))))
    tex = sample_mip(levels, u, v, lod)
    albedo = film.linear_to_srgb(tex[0:3])
    (eux, euy), (evx, evy) = _tangent_axes(scene)
    nx, ny, nz = tex[3], tex[4], tex[5]
    wx, wy = nx * eux + ny * evx, nx * euy + ny * evy  # the normal's plane part, world XY
    normal = torch.stack([wx * right[0] + wy * right[1], wx * up[0] + wy * up[1], nz])
    normal = normal / length(normal, 0).clamp_min(1e-6)
    metal = tex[7] if scene.material.metalness is not None else None

    def hw(t: torch.Tensor) -> np.ndarray:
        return t.cpu().numpy().astype(np.float32)

    maps = MaterialMaps(
        albedo=hw(albedo.permute(1, 2, 0)),
        normal=hw(normal.permute(1, 2, 0)),
        roughness=hw(tex[6]).clip(0, 1),
        height=hw(tex[8]).clip(0, 1),
        metalness=None if metal is None else hw(metal).clip(0, 1),
    )
    region = {
        "frame_right": [float(right[0]), float(right[1])],
        "frame_up": [float(up[0]), float(up[1])],
        "center": [ac, bc],
        "side": side,
        "center_xy": [float(ac * right[0] + bc * up[0]), float(ac * right[1] + bc * up[1])],
    }
    return maps, region


def _metadata(scene: Scene, exposure: float, region: dict[str, Any]) -> dict[str, Any]:
    cam = scene.camera
    k = cam.intrinsics
    alpha = math.degrees(cam.azimuth)
    beta = math.degrees(scene.uv_rotation)
    return {
        "index": scene.index,
        "intrinsics": {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]},
        "world_from_camera": cam.world_from_camera.tolist(),
        "azimuth_deg": alpha,
        "gt_rotation_deg": (90.0 - alpha - beta + 180.0) % 360.0 - 180.0,
        "camera": {"eye": cam.eye.tolist(), "target": cam.target.tolist(), "fov_deg": cam.fov_deg},
        "material": {"name": scene.material.name, "family": scene.material.family},
        "metallic": scene.material.metalness is not None,
        "hdri": scene.hdri_name,
        "env_rotation_deg": math.degrees(scene.env_rotation),
        "sun": None if scene.environment.sun is None else {
            "direction": list(scene.environment.sun.direction),
            "irradiance": list(scene.environment.sun.irradiance),
        },
        "exposure": exposure,
        "uv": {"scale": scene.uv_scale, "rotation_deg": beta, "offset": list(scene.uv_offset)},
        "surface": {"half_size": scene.surface.half_size, "control_points": scene.surface.control_points.tolist()},
        "film": scene.film.as_dict(),
        "gt_region": region,
        "sub_mask": scene.sub_mask,
    }  # fmt: skip
