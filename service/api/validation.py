"""Everything the gateway checks before a job exists, with Pillow and NumPy only (no engine, no torch).

Bad input never reaches a worker: the type is sniffed from the bytes (never from the client's Content-Type or file
name), the pixel count is read from the header before anything is decoded (decompression bombs), the mask and the
depth must have the image's size (after its EXIF orientation, as the engine sees it), the mask must not be empty,
the quad must be a convex clockwise quadrilateral, the box a real rectangle, the options in range. The rules mirror
the engine's `load_inputs`, so what passes here also loads there.
"""

from __future__ import annotations

import ast
import hashlib
import io
import json
import math
import warnings
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageOps, UnidentifiedImageError
from pydantic import ValidationError

from mate_engine import options as contract
from mate_engine.errors import InputError
from mate_engine.options import MIN_BOX_SIDE, MIN_IMAGE_SIDE, MIN_QUAD_AREA, QUAD_MARGIN
from service.api.problems import ApiProblem
from service.jobs import Submission
from service.schemas import ExtractionOptions, ExtractionSpec, FieldProblem, ResolvedOptions, api_field
from service.settings import Settings

IMAGE_KINDS = ("png", "jpeg", "webp", "tiff", "bmp")
DEPTH_KINDS = ("png", "tiff", "npy")
_EXIF_ORIENTATION = 0x0112
_TRANSPOSING_ORIENTATIONS = (5, 6, 7, 8)  # EXIF orientations that swap width and height


@dataclass
class Upload:
    field: str
    data: bytes


def sniff(data: bytes) -> str | None:
    """The file's type from its first bytes: png, jpeg, webp, tiff, bmp, npy, or None."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return "tiff"
    if data[:2] == b"BM":
        return "bmp"
    if data.startswith(b"\x93NUMPY"):
        return "npy"
    return None


def _unsupported(field: str, kinds: tuple[str, ...]) -> ApiProblem:
    return ApiProblem(
        "unsupported-media-type",
        f"{field}: not a supported file; send one of {', '.join(kinds)}",
        [FieldProblem(field=field, message=f"not one of {', '.join(kinds)} (judged by its bytes)")],
    )


def _open_image(upload: Upload, kinds: tuple[str, ...], max_pixels: int) -> tuple[Image.Image, str]:
    """Open without decoding, refuse by type and by pixel count; (image, kind)."""
    kind = sniff(upload.data)
    if kind not in kinds:
        raise _unsupported(upload.field, kinds)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(upload.data))
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise ApiProblem.field("too-large", upload.field, f"is over the {max_pixels / 1e6:.1f} MP limit") from None
    except (UnidentifiedImageError, OSError, ValueError):
        raise _unsupported(upload.field, kinds) from None
    w, h = img.size
    if w * h > max_pixels:
        raise ApiProblem.field(
            "too-large",
            upload.field,
            f"{w}x{h} = {w * h / 1e6:.1f} MP is over the {max_pixels / 1e6:.1f} MP limit; downscale it",
        )
    return img, kind


def _decode(img: Image.Image, field: str) -> Image.Image:
    """Decode fully (inside the pixel limit already): a truncated or corrupt file is refused here, not in a worker."""
    try:
        img.load()
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError):
        raise ApiProblem(
            "unsupported-media-type",
            f"{field}: could not be decoded (truncated or corrupt file)",
            [FieldProblem(field=field, message="truncated or corrupt")],
        ) from None
    return img


def upright_size(img: Image.Image) -> tuple[int, int]:
    """(width, height) after the EXIF orientation is applied, which is the size the engine works at."""
    w, h = img.size
    try:
        orientation = img.getexif().get(_EXIF_ORIENTATION, 1)
    except Exception:  # unreadable EXIF: the engine falls back to the stored orientation too
        orientation = 1
    return (h, w) if orientation in _TRANSPOSING_ORIENTATIONS else (w, h)


def parse_numbers(text: str, count: int, field: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        message = f"expected {count} comma-separated numbers, got {text!r}"
        raise ApiProblem.field("invalid-input", field, message) from None
    if len(values) != count:
        raise ApiProblem.field("invalid-input", field, f"expected {count} comma-separated numbers, got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise ApiProblem.field("invalid-input", field, "values must be finite numbers")
    return values


def check_quad(values: list[float], width: int, height: int) -> np.ndarray:
    """8 numbers -> 4x2 corners (TL, TR, BR, BL), convex and clockwise on screen, inside the image's margin."""
    quad = np.asarray(values, np.float64).reshape(4, 2)  # 4x2
    mx, my = QUAD_MARGIN * width, QUAD_MARGIN * height
    x, y = quad[:, 0], quad[:, 1]
    inside = (x >= -mx) & (x <= width - 1 + mx) & (y >= -my) & (y <= height - 1 + my)
    if not inside.all():
        raise ApiProblem.field("invalid-input", "quad", f"corners must lie inside the {width}x{height} image")
    edges = np.roll(quad, -1, axis=0) - quad  # 4x2: corner i -> i+1
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]  # 4
    area = 0.5 * float(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1]))
    if abs(area) < MIN_QUAD_AREA:
        raise ApiProblem.field(
            "invalid-input", "quad", f"is degenerate (area {abs(area):.1f} px^2); give four distinct corners"
        )
    if (turns < 0).all():
        raise ApiProblem.field("invalid-input", "quad", "corners go counter-clockwise; give them as TL, TR, BR, BL")
    if not (turns > 0).all():
        raise ApiProblem.field("invalid-input", "quad", "is not convex (or corners are out of order: TL, TR, BR, BL)")
    return quad


def check_box(values: list[float], width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = values
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ApiProblem.field(
            "invalid-input", "box", f"must satisfy 0 <= X0 < X1 <= {width} and 0 <= Y0 < Y1 <= {height}"
        )
    box = (round(x0), round(y0), round(x1), round(y1))
    if box[2] - box[0] < MIN_BOX_SIDE or box[3] - box[1] < MIN_BOX_SIDE:
        raise ApiProblem.field("invalid-input", "box", f"is too small; each side must be at least {MIN_BOX_SIDE} px")
    return box


def mask_pixels(img: Image.Image) -> np.ndarray:
    """A decoded mask -> HxW bool, read as the engine reads it (nonzero = material; RGBA: alpha when used)."""
    arr = np.asarray(img)
    if arr.ndim == 2:
        return arr > 0
    if arr.shape[2] == 4 and bool((arr[..., 3] < arr[..., 3].max()).any()):
        return arr[..., 3] > 0
    return np.asarray((arr[..., :3] > 0).any(axis=2))


def cut_out_pixels(img: Image.Image) -> np.ndarray | None:
    """The opaque part (HxW bool) of a photo `img`, upright, when it is a cut-out, its alpha not the same everywhere:
    the region the engine reads when none is given (`mate_engine.geometry.camera.cut_out`); else None."""
    if img.mode not in ("RGBA", "LA", "PA", "RGBa", "La") and not (img.mode == "P" and "transparency" in img.info):
        return None
    alpha = np.asarray(img.convert("RGBA"))[..., 3]
    return alpha > 0 if bool((alpha < alpha.max()).any()) else None


def read_npy_shape(data: bytes) -> tuple[tuple[int, ...], np.dtype]:
    """The shape and dtype in a .npy header, without reading (or unpickling) the array."""
    try:
        stream = io.BytesIO(data)
        version = np.lib.format.read_magic(stream)
        header_len_size = 2 if version == (1, 0) else 4
        header_len = int.from_bytes(stream.read(header_len_size), "little")
        header = ast.literal_eval(stream.read(header_len).decode("latin1"))
        shape = tuple(int(n) for n in header["shape"])
        dtype = np.dtype(header["descr"])
    except (ValueError, KeyError, TypeError, SyntaxError):
        raise ApiProblem(
            "unsupported-media-type",
            "depth: not a readable .npy array",
            [FieldProblem(field="depth", message="unreadable .npy header")],
        ) from None
    return shape, dtype


def read_npy(data: bytes) -> np.ndarray:
    try:
        return np.asarray(np.load(io.BytesIO(data), allow_pickle=False))
    except (ValueError, OSError, EOFError):
        raise ApiProblem(
            "unsupported-media-type",
            "depth: not a readable .npy array",
            [FieldProblem(field="depth", message="unreadable .npy data")],
        ) from None


def check_depth(
    upload: Upload,
    width: int,
    height: int,
    mode: str,
    region: np.ndarray | None,
    settings: Settings,
    check_finite: bool = True,
) -> str:
    """The depth file's size, numbers and range (as the engine checks them over the region: HxW bool, None = the
    whole image); its kind. `check_finite` is off for a box, whose mask only the worker knows."""
    kind = sniff(upload.data)
    if kind not in DEPTH_KINDS:
        raise _unsupported("depth", DEPTH_KINDS)
    if kind == "npy":
        shape, dtype = read_npy_shape(upload.data)
        if len(shape) not in (2, 3) or dtype.kind not in "uif":
            raise ApiProblem.field("invalid-input", "depth", f"must be a 2-D numeric map, got shape {shape} ({dtype})")
        size = (shape[1], shape[0])
        if size[0] * size[1] > settings.max_pixels:
            raise ApiProblem.field("too-large", "depth", f"{size[0]}x{size[1]} is over the pixel limit")
        check_size("depth", size, width, height)
        depth = read_npy(upload.data)
    else:
        img, _ = _open_image(upload, DEPTH_KINDS, settings.max_pixels)
        check_size("depth", img.size, width, height)
        depth = np.asarray(_decode(img, "depth"))
    if depth.ndim == 3:
        depth = depth[..., 0]
    values = depth.astype(np.float64)[region] if region is not None else depth.astype(np.float64).ravel()
    if check_finite and not np.all(np.isfinite(values)):
        raise ApiProblem.field("invalid-input", "depth", "has NaN or infinite values inside the region")
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        raise ApiProblem.field("invalid-input", "depth", "has no finite value")
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo <= 1e-6 * max(abs(hi), abs(lo), 1e-12):
        raise ApiProblem.field("invalid-input", "depth", "is constant over the region, so it carries no geometry")
    if mode == "metric" and lo <= 0:
        raise ApiProblem.field("invalid-input", "depth", "metric depth must be positive inside the region")
    return str(kind)


def check_size(field: str, size: tuple[int, int], width: int, height: int) -> None:
    if tuple(size) != (width, height):
        raise ApiProblem.field(
            "invalid-input", field, f"is {size[0]}x{size[1]} but the image is {width}x{height}; give it that size"
        )


def problem_of(error: InputError) -> ApiProblem:
    """An engine InputError in the API's words: problem+json with the field, every input named as the API names it."""
    return ApiProblem.field("invalid-input", api_field(error.field or "options"), error.worded(api_field))


def parse_options(text: str | None, settings: Settings) -> ResolvedOptions:
    """The `options` JSON -> options with the service's defaults, or 400 (not JSON) / 422 (out of range)."""
    raw: object = {}
    if text not in (None, ""):
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as e:
            raise ApiProblem.field("malformed-request", "options", f"is not valid JSON ({e.msg})") from None
        except RecursionError:  # json's C parser recurses once per nesting level
            raise ApiProblem.field("malformed-request", "options", "is nested too deeply to be options") from None
    if not isinstance(raw, dict):
        raise ApiProblem.field("invalid-input", "options", "must be a JSON object")
    try:
        # Strict: JSON types as the schema gives them (true is not 1 step, "yes" is not tileable).
        options = ExtractionOptions.model_validate(raw, strict=True)
    except ValidationError as e:
        # One problem per option, named as the contract names it: a union (fov: a number or "auto") is reported by
        # pydantic once per member, under the member's tag (options.fov.float), which names no field of ours.
        messages: dict[str, list[str]] = {}
        for err in e.errors():
            messages.setdefault(f"options.{err['loc'][0]}" if err["loc"] else "options", []).append(err["msg"])
        errors = [FieldProblem(field=field, message="; ".join(msgs)) for field, msgs in messages.items()]
        raise ApiProblem("invalid-input", "; ".join(f"{p.field}: {p.message}" for p in errors), errors) from None
    try:  # the ranges: the extraction contract's own check, the one `mate extract` runs
        contract.check_options(options.model_dump(exclude_none=True))
    except InputError as e:
        raise problem_of(e) from None
    problems = []
    size = options.size or settings.default_size
    steps = options.steps or settings.default_steps
    if size > settings.max_size:  # the operator's caps, below the contract's ranges
        problems.append(FieldProblem(field="options.size", message=f"must be at most {settings.max_size}"))
    if steps > settings.max_steps:
        problems.append(FieldProblem(field="options.steps", message=f"must be at most {settings.max_steps}"))
    if problems:
        raise ApiProblem("invalid-input", "; ".join(f"{p.field}: {p.message}" for p in problems), problems)
    return ResolvedOptions.model_validate({**options.model_dump(), "size": size, "steps": steps})


def validate_submission(
    image: Upload | None,
    mask: Upload | None,
    depth: Upload | None,
    quad: str | None,
    box: str | None,
    options_text: str | None,
    owner: str,
    idempotency_key: str | None,
    settings: Settings,
) -> Submission:
    """A request's parts -> a Submission, or the ApiProblem that says what is wrong. Writes nothing."""
    if image is None:
        raise ApiProblem.field("invalid-input", "image", "is required: send the photo as the file field 'image'")
    options = parse_options(options_text, settings)
    quad = quad.strip() if quad else None
    box = box.strip() if box else None
    given = [name for name, v in (("mask", mask), ("quad", quad), ("box", box)) if v]
    if len(given) > 1:
        raise ApiProblem.field("invalid-input", "region", f"give one region, not {' and '.join(given)}")
    if options.rectify == "quad" and not quad:
        raise ApiProblem.field("invalid-input", "options.rectify", "'quad' needs the quad field")

    img, image_kind = _open_image(image, IMAGE_KINDS, settings.max_pixels)
    if min(img.size) < MIN_IMAGE_SIDE:
        raise ApiProblem.field("invalid-input", "image", f"{img.size[0]}x{img.size[1]} is too small (at least 8x8)")
    width, height = upright_size(img)
    _decode(img, "image")
    # The orientation must be readable as the engine will apply it.
    try:
        upright = ImageOps.exif_transpose(img)
    except Exception:
        raise ApiProblem.field("unsupported-media-type", "image", "its EXIF orientation cannot be applied") from None

    files = {f"image.{image_kind}": image.data}
    spec: dict[str, object] = {}
    region_pixels: np.ndarray | None = None
    region = "none"
    if mask is not None:
        mask_img, mask_kind = _open_image(mask, IMAGE_KINDS, settings.max_pixels)
        check_size("mask", mask_img.size, width, height)
        region_pixels = mask_pixels(_decode(mask_img, "mask"))
        if not region_pixels.any():
            raise ApiProblem.field("invalid-input", "mask", "is empty (no nonzero pixel); paint the material white")
        files[f"mask.{mask_kind}"] = mask.data
        spec["mask"] = f"mask.{mask_kind}"
        region = "mask"
    elif quad:
        corners = check_quad(parse_numbers(quad, 8, "quad"), width, height)
        spec["quad"] = corners.ravel().tolist()
        polygon = Image.new("1", (width, height), 0)
        ImageDraw.Draw(polygon).polygon([tuple(p) for p in corners.tolist()], fill=1)
        region_pixels = np.asarray(polygon, bool)
        if not region_pixels.any():
            raise ApiProblem.field("invalid-input", "quad", "covers no pixel of the image")
        region = "quad"
    elif box:
        spec["box"] = list(check_box(parse_numbers(box, 4, "box"), width, height))
        region = "box"
    elif depth is not None:  # the depth is judged over what the engine will read: a cut-out's opaque part
        region_pixels = cut_out_pixels(upright)  # None: the whole image
    if depth is not None:
        # GrabCut decides a box's mask in the worker: only the box's checks that hold for any part of it apply here.
        depth_kind = check_depth(
            depth, width, height, options.depth_mode, region_pixels, settings, check_finite=region != "box"
        )
        files[f"depth.{depth_kind}"] = depth.data
        spec["depth"] = f"depth.{depth_kind}"

    if idempotency_key is not None and not 1 <= len(idempotency_key) <= 255:
        raise ApiProblem.field("invalid-input", "Idempotency-Key", "must be 1 to 255 characters")
    return Submission(
        owner=owner,
        spec=ExtractionSpec(
            image=f"image.{image_kind}",
            image_sha256=hashlib.sha256(image.data).hexdigest(),
            options=options,
            **spec,  # type: ignore[arg-type]
        ),
        files=files,
        region=region,
        idempotency_key=idempotency_key,
    )
