"""The extraction contract, written once: every option's name, type, range, default and choices, and the region rules.

`mate extract`, the pipeline (`ExtractOptions`, `ExtractionPipeline.check_options`), the HTTP schemas and the
gateway's validation read it, and the web page reads it through `GET /v1/options`. `check_options` is the one
function that judges a mapping of options: it raises the engine's InputError naming the field (a contract name such
as "size"), and each front end words it for its users (the CLI as `--size`, the API as `options.size`).

Plain Python on purpose (no torch, no numpy): the torch-free gateway imports it.

Size granularity, one rule: `size` is a multiple of `size_multiple(m)` = lcm(SIZE_MULTIPLE, m) from it to SIZE_MAX,
where m is the loaded model's own granularity (codec factor x U-Net factor; `ExtractionPipeline.size_multiple`).
Front ends that judge before a model is loaded (the gateway, the CLI, the classical engine) use m = 1, that is 16;
the shipped model's m is 16 too, so they agree with it exactly. A model with a coarser granularity (the SD VAE: 64)
raises the rule once loaded and refuses the rest naming `size`; no model lowers it below 16.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal, get_args

from mate_engine.errors import InputError

Engine = Literal["diffusion", "classical"]
Scheduler = Literal["ddim", "ddpm", "euler", "euler_a", "heun", "dpm++", "unipc", "pndm"]
NormalConvention = Literal["opengl", "directx"]
RectifyMode = Literal["auto", "depth", "quad", "none"]
DepthMode = Literal["relative", "metric", "disparity"]

ENGINES: tuple[str, ...] = get_args(Engine)
SCHEDULERS: tuple[str, ...] = get_args(Scheduler)  # mate_engine.sampling.sampler.SCHEDULERS implements each
NORMAL_CONVENTIONS: tuple[str, ...] = get_args(NormalConvention)
RECTIFY_MODES: tuple[str, ...] = get_args(RectifyMode)
# What `rectify` "auto" does, in the words every front end shows (docs/RECTIFY.md, "Options and conventions").
RECTIFY_AUTO = (
    "auto: the quad if given, else the depth map, else a depth model's depth (a model folder), else the plane "
    "estimated from the photo, or none when that estimate cannot be trusted (a note says which)."
)
DEPTH_MODES: tuple[str, ...] = get_args(DepthMode)

SIZE_MULTIPLE = 16  # the contract's granularity: the shipped model's (a 4x codec times a 4x U-Net)
SIZE_MIN = SIZE_MULTIPLE
SIZE_MAX = 4096  # output edge in pixels
STEPS_MIN, STEPS_MAX = 1, 1000
SEED_MIN, SEED_MAX = 0, 2**63 - 1  # torch.Generator.manual_seed takes any of these
GUIDANCE_MIN, GUIDANCE_MAX = 0.0, 30.0  # classifier-free guidance; 1 = none (no unconditional pass)
# How much of the diffusion schedule refines the model's deterministic prediction (SDEdit-style): 1 = sample the
# residual from pure noise, 0 = the prediction alone; a model without a predictor always samples from pure noise.
# The default is the value `mate eval` measured best on the structure measures (docs/TRAINING.md, "Refinement
# strength").
STRENGTH_MIN, STRENGTH_MAX = 0.0, 1.0
D_SHIFT_MIN, D_SHIFT_MAX = 0.0, 100.0  # depth shift on [0, 1] depth, or "auto"
# The camera's horizontal field of view in degrees, both ends excluded, or "auto": the EXIF focal length, else a
# typical phone's. Rectification reads the plane through it (docs/RECTIFY.md).
FOV_MIN, FOV_MAX = 5.0, 170.0
FOV_FALLBACK_DEG = 55.0  # when neither the user nor EXIF says (a typical phone main camera)
FOV_AUTO = f"auto: the photo's EXIF focal length (35 mm equivalent), else {FOV_FALLBACK_DEG:g} degrees"
REFERENCE_SIZE_MIN, REFERENCE_SIZE_MAX = 16, 2048  # engine-only: the condition image's longest edge
# Export options: how the zip stores and a viewer shows the maps (the maps themselves do not change).
NORMAL_BITS: tuple[int, ...] = (8, 16)  # normal.png's bit depth
NORMAL_STRENGTH_MIN, NORMAL_STRENGTH_MAX = 0.0, 10.0  # glTF normalTexture.scale, three.js normalScale; 1 = as made
# The relief from height 0 to 1 in material widths (displacement on a unit quad; it also shapes ao.png).
HEIGHT_SCALE_MIN, HEIGHT_SCALE_MAX = 0.0, 1.0

# The user-facing options with their defaults (what every front end starts from).
DEFAULTS: dict[str, Any] = {
    "engine": "diffusion",
    "size": 512,
    "steps": 20,
    "seed": 0,
    "tileable": True,
    "fill_highlights": True,  # clipped specular highlights filled from the region before any map is read
    "normal_convention": "opengl",
    "guidance": 1.0,
    "strength": 0.0,
    "scheduler": "ddim",
    "rectify": "auto",
    "depth_mode": "relative",
    "d_shift": "auto",
    "fov": "auto",
    "normal_bits": 8,
    "normal_strength": 1.0,
    "height_scale": 0.02,  # 2 cm on a 1 m sample, about what a stone wall or a floor shows
}
# Options of the engine's Python API only (no CLI flag, no HTTP field): None means "the checkpoint's" / "one pass".
ENGINE_ONLY = ("reference_size", "window")
OPTION_NAMES: tuple[str, ...] = (*DEFAULTS, *ENGINE_ONLY)

# The region: a quad's corners may lie this fraction of the image size outside it (a rectangle cut by the frame);
# smaller quads (pixels^2) carry no usable texture; a box's sides are at least this many pixels.
QUAD_MARGIN = 0.10
MIN_QUAD_AREA = 64.0
MIN_BOX_SIDE = 4
MIN_IMAGE_SIDE = 8  # pixels: a smaller photo holds no texture


def size_multiple(model_multiple: int = 1) -> int:
    """The granularity `size` must be a multiple of, given the loaded model's own (1: no model loaded)."""
    return math.lcm(SIZE_MULTIPLE, max(1, int(model_multiple)))


def describe(model_multiple: int = 1) -> dict[str, Any]:
    """The contract as data (what GET /v1/options serves): for each option its type, default and range or choices."""
    m = size_multiple(model_multiple)
    return {
        "engine": {"type": "string", "default": DEFAULTS["engine"], "choices": list(ENGINES)},
        "size": {"type": "integer", "default": DEFAULTS["size"], "minimum": m, "maximum": SIZE_MAX, "multiple_of": m},
        "steps": {"type": "integer", "default": DEFAULTS["steps"], "minimum": STEPS_MIN, "maximum": STEPS_MAX},
        "seed": {"type": "integer", "default": DEFAULTS["seed"], "minimum": SEED_MIN, "maximum": SEED_MAX},
        "tileable": {"type": "boolean", "default": DEFAULTS["tileable"]},
        "fill_highlights": {"type": "boolean", "default": DEFAULTS["fill_highlights"]},
        "normal_convention": {
            "type": "string",
            "default": DEFAULTS["normal_convention"],
            "choices": list(NORMAL_CONVENTIONS),
        },
        "guidance": {
            "type": "number",
            "default": DEFAULTS["guidance"],
            "minimum": GUIDANCE_MIN,
            "maximum": GUIDANCE_MAX,
        },
        "strength": {
            "type": "number",
            "default": DEFAULTS["strength"],
            "minimum": STRENGTH_MIN,
            "maximum": STRENGTH_MAX,
        },
        "scheduler": {"type": "string", "default": DEFAULTS["scheduler"], "choices": list(SCHEDULERS)},
        "rectify": {"type": "string", "default": DEFAULTS["rectify"], "choices": list(RECTIFY_MODES)},
        "depth_mode": {"type": "string", "default": DEFAULTS["depth_mode"], "choices": list(DEPTH_MODES)},
        "d_shift": {
            "type": "number or 'auto'",
            "default": DEFAULTS["d_shift"],
            "minimum": D_SHIFT_MIN,
            "maximum": D_SHIFT_MAX,
        },
        "fov": {
            "type": "number or 'auto'",
            "description": FOV_AUTO,
            "default": DEFAULTS["fov"],
            "exclusive_minimum": FOV_MIN,
            "exclusive_maximum": FOV_MAX,
        },
        "normal_bits": {"type": "integer", "default": DEFAULTS["normal_bits"], "choices": list(NORMAL_BITS)},
        "normal_strength": {
            "type": "number",
            "default": DEFAULTS["normal_strength"],
            "minimum": NORMAL_STRENGTH_MIN,
            "maximum": NORMAL_STRENGTH_MAX,
        },
        "height_scale": {
            "type": "number",
            "default": DEFAULTS["height_scale"],
            "minimum": HEIGHT_SCALE_MIN,
            "maximum": HEIGHT_SCALE_MAX,
        },
    }


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)  # True is an int to Python, not a size


def _is_number(value: object) -> bool:
    return (isinstance(value, int | float) and not isinstance(value, bool)) and math.isfinite(float(value))


def _choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"{value!r} is not one of {', '.join(choices)}", field=name)


def _integer(name: str, value: object, low: int, high: int, hint: str = "") -> None:
    if not _is_int(value) or not low <= value <= high:  # type: ignore[operator]
        raise InputError(f"{value!r} is out of range; use an integer from {low} to {high}{hint}", field=name)


def _number(name: str, value: object, low: float, high: float, hint: str = "") -> None:
    if not _is_number(value) or not low <= float(value) <= high:  # type: ignore[arg-type]
        raise InputError(f"{value!r} is out of range; use {low:g} to {high:g}{hint}", field=name)


def check_options(options: Mapping[str, Any], *, model_multiple: int = 1) -> None:
    """Every option in `options` (names of OPTION_NAMES; any may be left out, None leaves an engine-only one at its
    default) is of its type and in its range, else an InputError naming the first bad one. `model_multiple`: the
    loaded model's size granularity (see the module's docstring)."""
    for name in options:
        if name not in OPTION_NAMES:
            raise InputError(f"is not an option; the options are {', '.join(OPTION_NAMES)}", field=str(name))

    def get(name: str) -> Any:  # Any, not Any | None: each check judges the value's type itself
        return options.get(name)

    if "engine" in options:
        _choice("engine", get("engine"), ENGINES)
    if "size" in options:
        m = size_multiple(model_multiple)
        size = get("size")
        if not _is_int(size) or not m <= size <= SIZE_MAX or size % m:
            raise InputError(f"{size!r} px is not supported; use a multiple of {m} from {m} to {SIZE_MAX}", "size")
    if "steps" in options:
        _integer("steps", get("steps"), STEPS_MIN, STEPS_MAX)
    if "seed" in options:
        _integer("seed", get("seed"), SEED_MIN, SEED_MAX, " (2^63 - 1)")
    if "tileable" in options and not isinstance(get("tileable"), bool):
        raise InputError(f"{get('tileable')!r} is not true or false", field="tileable")
    if "fill_highlights" in options and not isinstance(get("fill_highlights"), bool):
        raise InputError(f"{get('fill_highlights')!r} is not true or false", field="fill_highlights")
    if "normal_convention" in options:
        _choice("normal_convention", get("normal_convention"), NORMAL_CONVENTIONS)
    if "guidance" in options:
        guidance = get("guidance")
        if not _is_number(guidance) or not GUIDANCE_MIN <= float(guidance) <= GUIDANCE_MAX:
            raise InputError(
                f"{guidance!r} is out of range; use {GUIDANCE_MIN:g} to {GUIDANCE_MAX:g} (1 = none)", "guidance"
            )
    if "strength" in options:
        _number("strength", get("strength"), STRENGTH_MIN, STRENGTH_MAX, " (1 = from pure noise, 0 = no diffusion)")
    if "scheduler" in options:
        _choice("scheduler", get("scheduler"), SCHEDULERS)
    if "rectify" in options:
        _choice("rectify", get("rectify"), RECTIFY_MODES)
    if "depth_mode" in options:
        _choice("depth_mode", get("depth_mode"), DEPTH_MODES)
    if "d_shift" in options:
        shift = get("d_shift")
        if shift != "auto" and (not _is_number(shift) or not D_SHIFT_MIN <= float(shift) <= D_SHIFT_MAX):
            raise InputError(f"{shift!r} is out of range; use 'auto' or a number in [0, {D_SHIFT_MAX:g}]", "d_shift")
    if "fov" in options:
        fov = get("fov")
        if fov != "auto" and (not _is_number(fov) or not FOV_MIN < float(fov) < FOV_MAX):
            shown = f"{float(fov):g}" if _is_number(fov) else repr(fov)
            raise InputError(f"{shown} is out of range; use 'auto' or degrees in ({FOV_MIN:g}, {FOV_MAX:g})", "fov")
    if "normal_bits" in options and (not _is_int(get("normal_bits")) or get("normal_bits") not in NORMAL_BITS):
        raise InputError(f"{get('normal_bits')!r} is not a normal bit depth; use 8 or 16", field="normal_bits")
    if "normal_strength" in options:
        _number("normal_strength", get("normal_strength"), NORMAL_STRENGTH_MIN, NORMAL_STRENGTH_MAX, " (1 = as made)")
    if "height_scale" in options:
        _number("height_scale", get("height_scale"), HEIGHT_SCALE_MIN, HEIGHT_SCALE_MAX, " (in material widths)")
    if get("reference_size") is not None:
        _integer("reference_size", get("reference_size"), REFERENCE_SIZE_MIN, REFERENCE_SIZE_MAX)
    window = get("window")
    if window is not None and (not _is_int(window) or window < size_multiple(model_multiple)):
        raise InputError(f"{window!r} is too small; use at least {size_multiple(model_multiple)} pixels", "window")
