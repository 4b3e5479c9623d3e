"""Property tests (hypothesis) of the code that reads untrusted input: the gateway's sniffing, decoding and option
parsing (service.api.validation, service.api.uploads) and the engine's (mate_engine.cli.common.parse_numbers,
mate_engine.geometry.inputs.load_inputs).

Properties: nothing raises but the refusal it documents (ApiProblem with a 4xx status, InputError with a field);
what is accepted is inside its limits; and what the gateway accepts the engine loads too (docs/DESIGN.md section 6: bad
input never reaches a worker). Derandomized, so every run draws the same examples.
"""

from __future__ import annotations

import asyncio
import io
import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from PIL import Image
from starlette.exceptions import HTTPException
from starlette.requests import Request

from mate_engine import options as contract
from mate_engine.cli.common import parse_numbers as engine_parse_numbers
from mate_engine.errors import InputError
from mate_engine.geometry.inputs import checked_options, load_inputs
from service.api.problems import ApiProblem
from service.api.uploads import read_extraction_form
from service.api.validation import (
    DEPTH_KINDS,
    IMAGE_KINDS,
    Upload,
    parse_numbers,
    parse_options,
    read_npy_shape,
    sniff,
    validate_submission,
)
from service.settings import Settings

# Damaged TIFFs make Pillow warn about their EXIF before it refuses them; the refusal is what is tested.
pytestmark = pytest.mark.filterwarnings("ignore:Corrupt EXIF data:UserWarning")

SETTINGS = Settings(_env_file=None, max_pixels=64 * 64 * 4)  # type: ignore[call-arg]
FAST = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
SLOW = settings(FAST, max_examples=120)

MAGIC = {b"\x89PNG\r\n\x1a\n": "png", b"\xff\xd8\xff": "jpeg", b"II*\x00": "tiff", b"MM\x00*": "tiff",
         b"BM": "bmp", b"\x93NUMPY": "npy"}  # fmt: skip


def refused(error: BaseException, *statuses: int) -> bool:
    return isinstance(error, ApiProblem) and error.status in statuses


# ---------------------------------------------------------------------------------------------------------------
# Sniffing and number lists


@FAST
@given(st.binary(max_size=64))
def test_sniff_names_a_kind_or_none_from_the_bytes_alone(data: bytes) -> None:
    kind = sniff(data)
    assert kind in (*IMAGE_KINDS, *DEPTH_KINDS, None)
    for magic, expected in MAGIC.items():
        assert sniff(magic + data) == expected


numbers_text = st.one_of(
    st.text(max_size=60),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=10).map(lambda v: ",".join(map(str, v))),
    st.lists(st.integers(-(10**12), 10**12), max_size=10).map(lambda v: " , ".join(map(str, v))),
)


@FAST
@given(numbers_text, st.integers(1, 8))
def test_gateway_number_lists_are_exact_and_finite_or_a_422(text: str, count: int) -> None:
    try:
        values = parse_numbers(text, count, "quad")
    except ApiProblem as e:
        assert e.status == 422 and e.errors and e.errors[0].field == "quad"
        return
    assert len(values) == count and all(math.isfinite(v) for v in values)
    # And the engine reads the same text as the same numbers, unless they are beyond its 1e9 bound.
    if all(abs(v) < 1e9 for v in values):
        assert engine_parse_numbers(text, count, "quad") == values


@FAST
@given(numbers_text, st.integers(1, 8))
def test_engine_number_lists_are_exact_and_finite_or_an_input_error(text: str, count: int) -> None:
    try:
        values = engine_parse_numbers(text, count, "box")
    except InputError as e:
        assert e.field == "box" and e.message
        return
    if text == "":
        assert values is None
        return
    assert values is not None and len(values) == count and all(abs(v) < 1e9 for v in values)


# ---------------------------------------------------------------------------------------------------------------
# options


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
option_values = {
    "size": st.one_of(st.integers(-100, 10_000), st.sampled_from([64, 96, 128, 512, 2048, 4096]), json_values),
    "steps": st.one_of(st.integers(-5, 2000), json_values),
    "seed": st.one_of(st.integers(-5, 2**33), json_values),
    "tileable": st.one_of(st.booleans(), json_values),
    "rectify": st.one_of(st.sampled_from(["auto", "depth", "quad", "none", "AUTO"]), json_values),
    "depth_mode": st.one_of(st.sampled_from(["relative", "metric", "disparity"]), json_values),
    "d_shift": st.one_of(st.floats(-10, 200), st.just("auto"), json_values),
    "fov": st.one_of(st.floats(0, 200), st.just("auto"), json_values),
    "normal_convention": st.one_of(st.sampled_from(["opengl", "directx"]), json_values),
    "guidance": st.one_of(st.floats(0, 30), json_values),
}
options_objects = st.fixed_dictionaries({}, optional={**option_values, "unknown": json_values})
options_text = st.one_of(
    options_objects.map(json.dumps),
    json_values.map(json.dumps),
    st.text(max_size=40),
    st.integers(1, 3000).map(lambda n: "[" * n + "]" * n),
)


@FAST
@given(options_text)
def test_options_are_in_range_or_a_400_or_422(text: str) -> None:
    try:
        options = parse_options(text, SETTINGS)
    except ApiProblem as e:
        assert e.status in (400, 422) and e.errors, (e.status, e.detail)
        # each problem names the options or one option, as sent (no union member's tag: options.fov.float)
        assert all(p.field == "options" or p.field.count(".") == 1 for p in e.errors), [p.field for p in e.errors]
        assert len({p.field for p in e.errors}) == len(e.errors)
        return
    raw = json.loads(text) if text else {}
    assert isinstance(raw, dict) and set(raw) <= set(option_values)
    # in the contract's ranges (mate_engine.options) and under the deployment's caps
    assert contract.SIZE_MIN <= options.size <= SETTINGS.max_size and options.size % contract.SIZE_MULTIPLE == 0
    assert contract.STEPS_MIN <= options.steps <= SETTINGS.max_steps
    assert contract.SEED_MIN <= options.seed <= contract.SEED_MAX
    assert contract.GUIDANCE_MIN <= options.guidance <= contract.GUIDANCE_MAX
    assert options.d_shift == "auto" or contract.D_SHIFT_MIN <= float(options.d_shift) <= contract.D_SHIFT_MAX
    assert options.fov == "auto" or contract.FOV_MIN < float(options.fov) < contract.FOV_MAX
    # The JSON types the schema gives: no bool taken for a number, no string for a number or a bool.
    for name in ("size", "steps"):  # null: the deployment's default
        assert raw.get(name) is None or type(raw[name]) is int
    assert "seed" not in raw or type(raw["seed"]) is int
    assert "tileable" not in raw or type(raw["tileable"]) is bool
    # And the engine takes the same geometry options.
    checked_options(options.depth_mode, options.rectify, options.d_shift, 1.0, options.fov)


# ---------------------------------------------------------------------------------------------------------------
# Files: images, masks, depth


def encode(array: np.ndarray, kind: str) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format={"jpeg": "JPEG", "png": "PNG", "bmp": "BMP", "tiff": "TIFF",
                                             "webp": "WEBP"}[kind])  # fmt: skip
    return buf.getvalue()


@st.composite
def images(draw: st.DrawFn, width: int | None = None, height: int | None = None) -> bytes:
    w = width or draw(st.integers(4, 48))
    h = height or draw(st.integers(4, 48))
    channels = draw(st.sampled_from([1, 3, 4]))
    seed = draw(st.integers(0, 2**16))
    pixels = np.random.default_rng(seed).integers(0, 256, (h, w, channels) if channels > 1 else (h, w), np.uint8)
    kind = draw(st.sampled_from(["png", "jpeg", "bmp", "tiff", "webp"] if channels != 4 else ["png", "tiff", "webp"]))
    if kind == "jpeg" and channels == 4:
        kind = "png"
    return encode(pixels, kind)


@st.composite
def masks(draw: st.DrawFn, width: int, height: int) -> bytes:
    same = draw(st.booleans() | st.just(True))
    w, h = (width, height) if same else (draw(st.integers(4, 48)), draw(st.integers(4, 48)))
    mask = np.zeros((h, w), np.uint8)
    if draw(st.booleans() | st.just(True)):
        x0, y0 = draw(st.integers(0, w - 1)), draw(st.integers(0, h - 1))
        mask[y0 : y0 + draw(st.integers(1, h)), x0 : x0 + draw(st.integers(1, w))] = draw(st.integers(1, 255))
    return encode(mask, draw(st.sampled_from(["png", "bmp", "tiff"])))


@st.composite
def depths(draw: st.DrawFn, width: int, height: int) -> tuple[bytes, str]:
    same = draw(st.booleans() | st.just(True))
    w, h = (width, height) if same else (draw(st.integers(4, 48)), draw(st.integers(4, 48)))
    seed = draw(st.integers(0, 2**16))
    depth = 0.2 + np.random.default_rng(seed).random((h, w)).astype(np.float32)
    if draw(st.booleans()):
        buf = io.BytesIO()
        np.save(buf, depth)
        return buf.getvalue(), "depth.npy"
    return encode((depth * 40000).astype(np.uint16), "png"), "depth.png"


valid_options = st.fixed_dictionaries(
    {},
    optional={
        "size": st.sampled_from([64, 96, 128]),
        "steps": st.integers(1, 20),
        "seed": st.integers(0, 2**32 - 1),
        "tileable": st.booleans(),
        "rectify": st.sampled_from(["auto", "none", "depth", "quad"]),
        "depth_mode": st.sampled_from(["relative", "metric", "disparity"]),
        "d_shift": st.just("auto") | st.floats(0, 100),
        "normal_convention": st.sampled_from(["opengl", "directx"]),
        "guidance": st.floats(1, 20),
    },
)


@st.composite
def quads(draw: st.DrawFn, width: int, height: int) -> str:
    """Mostly a jittered rectangle inside the image (TL, TR, BR, BL: convex, clockwise), else any 8 numbers."""
    if draw(st.integers(0, 3)) == 0:
        return ",".join(f"{draw(st.floats(-10, 60, allow_nan=False)):.3f}" for _ in range(8))
    x0, y0 = draw(st.integers(0, width // 3)), draw(st.integers(0, height // 3))
    x1, y1 = draw(st.integers(2 * width // 3, width - 1)), draw(st.integers(2 * height // 3, height - 1))
    jitter = st.floats(-2, 2)
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return ",".join(f"{c + draw(jitter):.2f}" for corner in corners for c in corner)


@st.composite
def boxes(draw: st.DrawFn, width: int, height: int) -> str:
    if draw(st.integers(0, 3)) == 0:
        return ",".join(f"{draw(st.floats(-10, 60, allow_nan=False)):.1f}" for _ in range(4))
    x0, y0 = draw(st.integers(0, width // 2)), draw(st.integers(0, height // 2))
    return f"{x0},{y0},{draw(st.integers(x0 + 1, width))},{draw(st.integers(y0 + 1, height))}"


@st.composite
def submissions(draw: st.DrawFn) -> dict[str, Any]:
    small = draw(st.integers(0, 9)) == 0
    w, h = (draw(st.integers(4, 48)), draw(st.integers(4, 48))) if small else (draw(st.integers(16, 48)),) * 2
    if not small and draw(st.booleans()):
        h = draw(st.integers(16, 48))
    parts: dict[str, Any] = {"image": draw(images(w, h)), "mask": None, "depth": None, "quad": None, "box": None}
    region = draw(st.sampled_from(["none", "mask", "quad", "box"]))
    if region == "mask":
        parts["mask"] = draw(masks(w, h))
    elif region == "quad":
        parts["quad"] = draw(quads(w, h))
    elif region == "box":
        parts["box"] = draw(boxes(w, h))
    # A box's mask is decided by GrabCut in the worker, so depth is checked there as well: not part of this promise.
    if region != "box" and draw(st.booleans()):
        parts["depth"] = draw(depths(w, h))
    options = valid_options if draw(st.integers(0, 4)) else options_objects
    parts["options"] = json.dumps(draw(options))
    return parts


def _upload(field: str, data: bytes | None) -> Upload | None:
    return None if data is None else Upload(field=field, data=data)


@SLOW
@given(submissions())
def test_what_the_gateway_accepts_the_engine_loads(parts: dict[str, Any]) -> None:
    depth, _ = parts["depth"] or (None, None)
    try:
        submission = validate_submission(
            _upload("image", parts["image"]), _upload("mask", parts["mask"]), _upload("depth", depth),
            parts["quad"], parts["box"], parts["options"], "owner", None, SETTINGS,
        )  # fmt: skip
    except ApiProblem as e:
        assert 400 <= e.status < 500 and e.errors, e.detail
        event(f"refused: {e.errors[0].field}")
        return
    event(f"accepted: region {submission.region}")
    spec = submission.spec
    assert spec.image in submission.files and (spec.mask is None or spec.mask in submission.files)
    try:
        request = load_inputs(
            submission.files[spec.image],
            mask=submission.files[spec.mask] if spec.mask else None,
            quad=spec.quad,
            box=spec.box,
            depth=submission.files[spec.depth] if spec.depth else None,
            depth_filename=spec.depth,
            depth_mode=spec.options.depth_mode,
            mode=spec.options.rectify,
            d_shift=spec.options.d_shift,
        )
    except InputError as e:
        pytest.fail(f"the gateway accepted what the engine refuses: {e.field}: {e.message} ({parts})")
    assert request.mask.any()
    assert request.image.shape[:2] == request.mask.shape


@FAST
@given(images(), st.integers(0, 400), st.binary(max_size=16))
def test_truncated_or_damaged_images_are_refused_by_both(data: bytes, cut: int, junk: bytes) -> None:
    damaged = data[: max(0, len(data) - cut)] + junk
    try:
        validate_submission(Upload("image", damaged), None, None, None, None, None, "owner", None, SETTINGS)
        gateway_ok = True
    except ApiProblem as e:
        assert e.status in (413, 415, 422), e.detail
        gateway_ok = False
    try:
        load_inputs(damaged, max_pixels=SETTINGS.max_pixels)
        engine_ok = True
    except InputError as e:
        assert e.field == "image"
        engine_ok = False
    if gateway_ok:
        assert engine_ok, "the gateway accepted an image the engine cannot read"


@FAST
@given(st.binary(max_size=200), st.sampled_from([b"\x93NUMPY\x01\x00", b"\x93NUMPY\x02\x00", b"\x93NUMPY\x03\x00"]))
def test_npy_headers_never_unpickle_and_never_crash(body: bytes, magic: bytes) -> None:
    data = magic + body
    try:
        shape, dtype = read_npy_shape(data)
    except ApiProblem as e:
        assert e.status == 415
        return
    assert all(n >= 0 for n in shape) and isinstance(dtype, np.dtype)


# ---------------------------------------------------------------------------------------------------------------
# The multipart reader


def _request(body: bytes, content_type: str) -> Request:
    chunks = [body[i : i + 997] for i in range(0, len(body), 997)] or [b""]
    messages = [{"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)]

    async def receive() -> dict[str, Any]:
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    headers = [(b"content-type", content_type.encode("latin-1"))]
    # "app" in the scope: inside an application starlette turns a malformed multipart body into an HTTP 400.
    scope = {"type": "http", "method": "POST", "path": "/v1/extractions", "headers": headers, "query_string": b"",
             "app": object()}  # fmt: skip
    return Request(scope, receive)  # type: ignore[arg-type]


part_names = st.sampled_from(["image", "mask", "depth", "quad", "box", "options", "other", ""]) | st.text(max_size=6)


@st.composite
def multipart_bodies(draw: st.DrawFn) -> bytes:
    out = io.BytesIO()
    for _ in range(draw(st.integers(0, 6))):
        name = draw(part_names).replace('"', "").replace("\r", "").replace("\n", "")
        filename = draw(st.none() | st.text(max_size=8).map(lambda t: t.replace('"', "").replace("\r\n", "")))
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename is not None else "")
        out.write(b"--B\r\nContent-Disposition: " + disposition.encode() + b"\r\n\r\n")
        out.write(draw(st.binary(max_size=40)) + b"\r\n")
    if draw(st.booleans() | st.just(True)):
        out.write(b"--B--\r\n")
    return out.getvalue() + draw(st.binary(max_size=8))


@FAST
@given(multipart_bodies(), st.sampled_from(["multipart/form-data; boundary=B", "multipart/form-data",
                                            "multipart/form-data; boundary=", "text/plain"]))  # fmt: skip
def test_multipart_reader_returns_parts_or_a_problem(body: bytes, content_type: str) -> None:
    async def read() -> None:
        try:
            form = await read_extraction_form(_request(body, content_type), limit=4096)
        except ApiProblem as e:
            assert e.status in (400, 413, 422), e.detail
            return
        except HTTPException as e:  # starlette's own refusal of malformed multipart (the app makes it a problem)
            assert e.status_code == 400, repr(e)
            return
        for value in (form.quad, form.box, form.options):
            assert value is None or isinstance(value, str)
        for upload in (form.image, form.mask, form.depth):
            assert upload is None or isinstance(upload.data, bytes)

    asyncio.run(read())


@FAST
@given(st.binary(max_size=300) | st.sampled_from(list(MAGIC)).flatmap(lambda m: st.binary(max_size=300).map(m.__add__)))
def test_engine_load_inputs_reads_any_bytes_or_says_image(data: bytes) -> None:
    try:
        request = load_inputs(data)
    except InputError as e:
        assert e.field == "image" and e.message
        return
    assert request.image.ndim == 3 and min(request.image.shape[:2]) >= 8
