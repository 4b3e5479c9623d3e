"""A hand-made corpus of hostile uploads, over real HTTP against the gateway: each is refused with its status as a
problem+json, and nothing is kept (no job record in Redis, no folder or staging file on the artefact volume).

Uses the service tests' session deployment (tests/service/conftest.py: gateway with two API keys + one worker).
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from typing import Any

import httpx
import numpy as np
import pytest

from tests.service.conftest import AUTH_A, Deployment
from tests.service.helpers import jpeg_bytes, mask_png, multipart, photo_png, png_bytes, png_with_header_size

pytestmark = pytest.mark.integration

W, H = 96, 80
PHOTO = photo_png(W, H)
JPEG = jpeg_bytes(W, H)


def bmp_with_header_size(width: int, height: int) -> bytes:
    """A BMP whose header claims width x height 24-bit pixels, with 12 bytes of data."""
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, 0, 2835, 2835, 0, 0)
    data = b"\0" * 12
    head = b"BM" + struct.pack("<IHHI", 14 + len(info) + len(data), 0, 0, 14 + len(info))
    return head + info + data


def png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def png_idat_bomb() -> bytes:
    """A 6000x6000 (36 MP, at the limit) PNG header with a few bytes of zlib data: it must not decode into 108 MB of
    zeros in the gateway; it is refused as truncated."""
    ihdr = png_chunk(b"IHDR", struct.pack(">IIBBBBB", 6000, 6000, 8, 2, 0, 0, 0))
    idat = png_chunk(b"IDAT", zlib.compress(b"\0" * 100_000))
    return b"\x89PNG\r\n\x1a\n" + ihdr + idat + png_chunk(b"IEND", b"")


def rgba_png(alpha: int, rgb: int) -> bytes:
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., :3] = rgb
    rgba[..., 3] = alpha
    return png_bytes(rgba)


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


# (name, multipart arguments, status, field named in `errors` or None)
CORPUS: list[tuple[str, dict[str, Any], int, str | None]] = [
    # Zero-byte and truncated files
    ("zero-byte image", {"image": b""}, 415, "image"),
    ("zero-byte mask", {"mask": b""}, 415, "mask"),
    ("zero-byte depth", {"depth": b""}, 415, "depth"),
    ("PNG signature only", {"image": PHOTO[:8]}, 415, "image"),
    ("PNG cut inside IHDR", {"image": PHOTO[:20]}, 415, "image"),
    ("PNG cut in the pixel data", {"image": PHOTO[: len(PHOTO) * 3 // 4]}, 415, "image"),
    ("PNG with its last IDAT cut", {"image": PHOTO[:-40] + PHOTO[-12:]}, 415, "image"),
    ("JPEG cut in half", {"image": JPEG[: len(JPEG) // 2]}, 415, "image"),
    ("mask PNG truncated", {"mask": mask_png(W, H, (0, 0, 40, 40))[:60]}, 415, "mask"),
    ("npy header only", {"depth": npy_bytes(np.ones((H, W), np.float32))[:128]}, 415, "depth"),
    # Polyglots and lying names / content types: the bytes decide
    ("PNG signature, JPEG body", {"image": b"\x89PNG\r\n\x1a\n" + JPEG}, 415, "image"),
    ("JPEG signature, HTML body", {"image": b"\xff\xd8\xff<html><script>alert(1)</script></html>"}, 415, "image"),
    ("GIF/JavaScript polyglot", {"image": b"GIF89a/*\x01\x00\x01\x00*/=1;alert(1)//"}, 415, "image"),
    ("PDF with a PNG inside", {"image": b"%PDF-1.4\n" + PHOTO}, 415, "image"),
    ("SVG image", {"image": b"<svg xmlns='http://www.w3.org/2000/svg'><image href='http://x/y'/></svg>"}, 415, "image"),
    ("npy as the image", {"image": npy_bytes(np.zeros((H, W, 3), np.uint8))}, 415, "image"),
    ("ZIP as the mask", {"mask": b"PK\x03\x04" + b"\0" * 64}, 415, "mask"),
    ("JPEG as the depth", {"depth": JPEG, "depth_name": "depth.png"}, 415, "depth"),
    # Decompression bombs: refused from the header, before any decoding
    ("PNG header 50000x50000", {"image": png_with_header_size(50_000, 50_000)}, 413, "image"),
    ("PNG header 1x2^31-1", {"image": png_with_header_size(1, 2**31 - 1)}, 413, "image"),
    ("BMP header 50000x50000", {"image": bmp_with_header_size(50_000, 50_000)}, 413, "image"),
    ("mask header 50000x50000", {"mask": png_with_header_size(50_000, 50_000)}, 413, "mask"),
    (
        "depth npy 50000x50000",
        {"depth": npy_bytes(np.zeros((1, 1), np.float32)).replace(b"(1, 1)", b"(50000, 50000)")},
        413,
        "depth",
    ),
    ("PNG with a tiny IDAT for 36 MP", {"image": png_idat_bomb()}, 415, "image"),
    # Masks that do not fit the image
    ("mask one pixel wider", {"mask": mask_png(W + 1, H, (0, 0, 10, 10))}, 422, "mask"),
    ("mask one pixel shorter", {"mask": mask_png(W, H - 1, (0, 0, 10, 10))}, 422, "mask"),
    ("mask transposed", {"mask": mask_png(H, W, (0, 0, 10, 10))}, 422, "mask"),
    ("mask all zero", {"mask": mask_png(W, H, None)}, 422, "mask"),
    ("mask RGBA all transparent black", {"mask": rgba_png(alpha=0, rgb=0)}, 422, "mask"),
    (
        "depth of another size",
        {"depth": npy_bytes(np.random.default_rng(0).random((H, W + 3)).astype(np.float32))},
        422,
        "depth",
    ),
    ("depth all NaN", {"depth": npy_bytes(np.full((H, W), np.nan, np.float32))}, 422, "depth"),
    ("depth complex numbers", {"depth": npy_bytes(np.ones((H, W), np.complex64))}, 422, "depth"),
    ("depth 4-D", {"depth": npy_bytes(np.ones((1, H, W, 1), np.float32))}, 422, "depth"),
    # options: malformed, out of range, oversized
    ("options not JSON", {"options": "{'steps': 2}"}, 400, "options"),
    ("options truncated JSON", {"options": '{"steps": 2'}, 400, "options"),
    ("options JSON null", {"options": "null"}, 422, "options"),
    ("options JSON string", {"options": '"steps=2"'}, 422, "options"),
    ("options nested 30000 deep", {"options": "[" * 30_000 + "]" * 30_000}, 400, "options"),
    ("options object nested 10000 deep", {"options": '{"a":' * 10_000 + "1" + "}" * 10_000}, 400, "options"),
    ("options NaN", {"options": '{"d_shift": NaN}'}, 422, "options.d_shift"),
    ("options Infinity steps", {"options": '{"steps": Infinity}'}, 422, "options.steps"),
    ("options huge integer", {"options": '{"seed": ' + "9" * 4000 + "}"}, 422, None),
    ("options negative seed", {"options": {"seed": -1}}, 422, "options.seed"),
    ("options steps as bool", {"options": {"steps": True, "size": 64}}, 422, "options.steps"),
    ("options 3000 unknown keys", {"options": {f"k{i}": i for i in range(3000)}}, 422, None),
    ("options steps as a string", {"options": {"steps": "2"}}, 422, "options.steps"),
    ("options tileable as a string", {"options": {"tileable": "yes"}}, 422, "options.tileable"),
    ("options over 64 KiB", {"options": json.dumps({"steps": 2, "pad": "x" * 70_000})}, 400, None),
    ("options steps over max", {"options": {"steps": 10**6}}, 422, "options.steps"),
    ("options size 0", {"options": {"size": 0}}, 422, "options.size"),
    ("options d_shift negative", {"options": {"d_shift": -0.1}}, 422, "options.d_shift"),
    # Region text fields
    ("quad of 8000 numbers", {"quad": ",".join(["1"] * 8000)}, 422, "quad"),
    ("quad with inf", {"quad": "0,0,inf,0,50,50,0,50"}, 422, "quad"),
    ("box with NaN", {"box": "nan,0,50,50"}, 422, "box"),
    ("box of empty parts", {"box": ",,,"}, 422, "box"),
]


def assert_problem(response: httpx.Response, status: int, field: str | None) -> dict[str, Any]:
    assert response.status_code == status, (response.status_code, response.text[:500])
    assert response.headers["content-type"].startswith("application/problem+json"), response.headers
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["type"].startswith("urn:mate:problem:") and body["title"]
    if field is not None:
        assert field in [e["field"] for e in body.get("errors") or []], body
    return body


@pytest.mark.parametrize(("name", "parts", "status", "field"), CORPUS, ids=[c[0] for c in CORPUS])
def test_hostile_upload_is_refused_and_nothing_is_kept(
    deployment: Deployment, name: str, parts: dict[str, Any], status: int, field: str | None
) -> None:
    before = deployment.jobs()  # job records in Redis, entries on the artefact volume
    args = {"image": PHOTO, **parts}
    files, data = multipart(args.pop("image"), **args)
    with deployment.client() as client:
        response = client.post("/v1/extractions", files=files, data=data, headers=AUTH_A)
    assert_problem(response, status, field)
    assert deployment.left_since(before) == (set(), set())


def _raw_multipart(parts: list[tuple[str, str | None, bytes]], boundary: str = "xyz") -> bytes:
    """A multipart body from (name, filename or None, bytes) parts, written by hand so anything can be sent."""
    out = io.BytesIO()
    for name, filename, body in parts:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename is not None else "")
        out.write(f"--{boundary}\r\nContent-Disposition: {disposition}\r\n\r\n".encode())
        out.write(body + b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue()


# (name, Content-Type header, body, status)
RAW: list[tuple[str, str | None, bytes, int]] = [
    ("no content type", None, PHOTO, 400),
    ("JSON body", "application/json", b'{"image": "aGVsbG8="}', 400),
    ("raw PNG body", "image/png", PHOTO, 400),
    ("urlencoded form", "application/x-www-form-urlencoded", b"image=x&options=%7B%7D", 400),
    ("text/plain", "text/plain", b"image", 400),
    ("multipart without a boundary", "multipart/form-data", _raw_multipart([("image", "p.png", PHOTO)]), 400),
    (
        "multipart with a wrong boundary",
        "multipart/form-data; boundary=other",
        _raw_multipart([("image", "p.png", PHOTO)]),
        400,
    ),
    ("multipart empty body", "multipart/form-data; boundary=xyz", b"", 422),
    # python-multipart drops a part that never ends, so this one reads as a request without its image.
    (
        "multipart no closing boundary",
        "multipart/form-data; boundary=xyz",
        _raw_multipart([("image", "p.png", PHOTO)])[:-8],
        422,
    ),
    (
        "10000 text fields",
        "multipart/form-data; boundary=xyz",
        _raw_multipart([(f"f{i}", None, b"1") for i in range(10_000)]),
        400,
    ),
    (
        "10000 quad fields",
        "multipart/form-data; boundary=xyz",
        _raw_multipart([("quad", None, b"1,2,3,4,5,6,7,8")] * 10_000),
        400,
    ),
    (
        "1000 file parts",
        "multipart/form-data; boundary=xyz",
        _raw_multipart([("image", f"{i}.png", PHOTO[:100]) for i in range(1000)]),
        400,
    ),
    (
        "1000 parts of unknown names",
        "multipart/form-data; boundary=xyz",
        _raw_multipart([(f"file{i}", f"{i}.png", b"x") for i in range(1000)]),
        400,
    ),
]


@pytest.mark.parametrize(("name", "content_type", "body", "status"), RAW, ids=[r[0] for r in RAW])
def test_malformed_request_body_is_refused_and_nothing_is_kept(
    deployment: Deployment, name: str, content_type: str | None, body: bytes, status: int
) -> None:
    before = deployment.jobs()  # job records in Redis, entries on the artefact volume
    headers = {**AUTH_A, **({"Content-Type": content_type} if content_type else {})}
    with deployment.client() as client:
        response = client.post("/v1/extractions", content=body, headers=headers)
    assert_problem(response, status, None)
    assert deployment.left_since(before) == (set(), set())
