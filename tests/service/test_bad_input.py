"""Every bad input gets its RFC 9457 problem, over real HTTP, and leaves no job record and no file behind."""

from __future__ import annotations

import json
import socket
from typing import Any
from urllib.parse import urlparse

import pytest

from tests.service.conftest import AUTH_A, Deployment
from tests.service.helpers import (
    depth_npy,
    jpeg_bytes,
    mask_png,
    multipart,
    object_npy,
    photo_png,
    png_with_header_size,
)

pytestmark = pytest.mark.integration

W, H = 96, 80
PHOTO = photo_png(W, H)

# (name, multipart arguments, status, field named in `errors`)
CASES: list[tuple[str, dict[str, Any], int, str]] = [
    ("no image", {"image": None, "mask": mask_png(W, H, (0, 0, 10, 10))}, 422, "image"),
    ("image is text", {"image": b"hello, not an image"}, 415, "image"),
    ("image truncated", {"image": PHOTO[: len(PHOTO) // 2]}, 415, "image"),
    ("decompression bomb", {"image": png_with_header_size(100_000, 100_000)}, 413, "image"),
    ("image too small", {"image": photo_png(4, 4)}, 422, "image"),
    ("mask of another size", {"mask": mask_png(W + 1, H, (0, 0, 10, 10))}, 422, "mask"),
    ("mask empty", {"mask": mask_png(W, H, None)}, 422, "mask"),
    ("mask not an image", {"mask": b"GIF89a nope"}, 415, "mask"),
    ("depth of another size", {"depth": depth_npy(W, H - 1)}, 422, "depth"),
    ("depth constant", {"depth": depth_npy(W, H, constant=True)}, 422, "depth"),
    ("depth as JPEG", {"depth": jpeg_bytes(W, H), "depth_name": "d.jpg"}, 415, "depth"),
    ("depth of objects (pickle)", {"depth": object_npy(W, H)}, 422, "depth"),
    ("depth not numbers", {"depth": b"\x93NUMPY\x01\x00garbage"}, 415, "depth"),
    ("quad not numbers", {"quad": "1,2,three,4,5,6,7,8"}, 422, "quad"),
    ("quad too few numbers", {"quad": "1,2,3,4,5,6"}, 422, "quad"),
    ("quad degenerate", {"quad": "10,10,20,20,30,30,40,40"}, 422, "quad"),
    ("quad counter-clockwise", {"quad": "10,10,10,60,80,60,80,10"}, 422, "quad"),
    ("quad outside", {"quad": "10,10,500,10,500,70,10,70"}, 422, "quad"),
    ("box inverted", {"box": "50,50,10,10"}, 422, "box"),
    ("box tiny", {"box": "10,10,12,12"}, 422, "box"),
    ("two regions", {"mask": mask_png(W, H, (0, 0, 10, 10)), "box": "0,0,50,50"}, 422, "region"),
    ("options not JSON", {"options": "{steps: 2"}, 400, "options"),
    ("options not an object", {"options": "[1, 2]"}, 422, "options"),
    ("steps zero", {"options": {"steps": 0}}, 422, "options.steps"),
    ("size not a multiple of 32", {"options": {"size": 100}}, 422, "options.size"),
    ("size over the limit", {"options": {"size": 4096}}, 422, "options.size"),
    ("unknown option", {"options": {"stepz": 3}}, 422, "options.stepz"),
    ("guidance out of range", {"options": {"guidance": 30.5}}, 422, "options.guidance"),
    ("unknown engine", {"options": {"engine": "magic"}}, 422, "options.engine"),
    ("unknown scheduler", {"options": {"scheduler": "magic"}}, 422, "options.scheduler"),
    ("bad normal convention", {"options": {"normal_convention": "vulkan"}}, 422, "options.normal_convention"),
    ("rectify quad without quad", {"options": {"rectify": "quad"}}, 422, "options.rectify"),
    ("d_shift out of range", {"options": {"d_shift": 1000}}, 422, "options.d_shift"),
    ("d_shift neither a number nor auto", {"options": {"d_shift": "far"}}, 422, "options.d_shift"),
    ("fov out of range", {"options": {"fov": 170}}, 422, "options.fov"),
    ("fov neither a number nor auto", {"options": {"fov": "wide"}}, 422, "options.fov"),
]


def assert_problem(response: Any, status: int, field: str | None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["status"] == status
    assert body["type"].startswith("urn:mate:problem:")
    assert body["title"]
    if field is not None:
        assert field in [e["field"] for e in body["errors"]], body
        assert body["detail"]
    return body


@pytest.mark.parametrize(("name", "parts", "status", "field"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_refused_and_leaves_nothing(
    deployment: Deployment, name: str, parts: dict[str, Any], status: int, field: str
) -> None:
    before = deployment.jobs()
    args = {"image": PHOTO, **parts}
    image = args.pop("image")
    files, data = multipart(image, **args)
    with deployment.client() as client:
        response = client.post("/v1/extractions", files=files, data=data, headers=AUTH_A)
    assert_problem(response, status, field)
    assert deployment.left_since(before) == (set(), set())


def test_exif_rotated_photo_wants_its_mask_upright(deployment: Deployment) -> None:
    """A JPEG stored 64x48 with orientation 6 is 48x64 as seen: a 64x48 mask is refused, a 48x64 one accepted."""
    photo = jpeg_bytes(64, 48, exif_orientation=6)
    with deployment.client() as client:
        files, data = multipart(photo, mask=mask_png(64, 48, (0, 0, 30, 30)), options={"steps": 1, "size": 64})
        assert_problem(client.post("/v1/extractions", files=files, data=data, headers=AUTH_A), 422, "mask")
        files, data = multipart(photo, mask=mask_png(48, 64, (0, 0, 30, 30)), options={"steps": 1, "size": 64})
        accepted = client.post("/v1/extractions", files=files, data=data, headers=AUTH_A)
        assert accepted.status_code == 202, accepted.text
        client.delete(f"/v1/extractions/{accepted.json()['id']}", headers=AUTH_A)


def test_json_body_is_malformed(deployment: Deployment) -> None:
    before = deployment.jobs()
    with deployment.client() as client:
        response = client.post("/v1/extractions", json={"image": "x"}, headers=AUTH_A)
        assert_problem(response, 400, "Content-Type")
        broken = client.post(
            "/v1/extractions",
            content=b"--xyz\r\nContent-Type: text/plain\r\n\r\nno name\r\n--xyz--\r\n",
            headers={**AUTH_A, "Content-Type": "multipart/form-data; boundary=xyz"},
        )
        assert_problem(broken, 400, None)
        no_boundary = client.post(
            "/v1/extractions", content=b"abc", headers={**AUTH_A, "Content-Type": "multipart/form-data"}
        )
        assert_problem(no_boundary, 400, None)
        unknown = client.post("/v1/extractions", files=multipart(PHOTO)[0], data={"colour": "red"}, headers=AUTH_A)
        assert_problem(unknown, 422, "colour")
        as_text = client.post(
            "/v1/extractions",
            data={"image": "not a file"},
            files={"mask": ("m.png", mask_png(W, H, (0, 0, 9, 9)), "image/png")},
            headers=AUTH_A,
        )
        assert_problem(as_text, 422, "image")
    assert deployment.left_since(before)[0] == set()


def _raw_request(url: str, head: str, body_chunks: list[bytes]) -> tuple[int, dict[str, str], bytes]:
    """One HTTP/1.1 request over a plain socket (so the test controls exactly what is sent and when)."""
    parsed = urlparse(url)
    with socket.create_connection((parsed.hostname, parsed.port), timeout=10) as sock:
        sock.sendall(head.encode())
        try:
            for chunk in body_chunks:
                sock.sendall(chunk)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server may answer and close before the body is all sent: that is the point
        raw = b""
        while b"\r\n\r\n" not in raw:
            part = sock.recv(65536)
            if not part:
                break
            raw += part
    header_block, _, rest = raw.partition(b"\r\n\r\n")
    lines = header_block.decode().split("\r\n")
    status = int(lines[0].split()[1])
    headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:])}
    return status, headers, rest


def test_declared_body_over_the_limit_is_refused_before_reading(deployment: Deployment) -> None:
    limit = 32 * 1024 * 1024
    before = deployment.jobs()
    head = (
        "POST /v1/extractions HTTP/1.1\r\nHost: x\r\n"
        f"Authorization: {AUTH_A['Authorization']}\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n"
        f"Content-Length: {limit + 1}\r\n\r\n"
    )
    status, headers, _ = _raw_request(deployment.url, head, [])  # not one byte of the body is sent
    assert status == 413
    assert headers["content-type"].startswith("application/problem+json")
    assert deployment.left_since(before) == (set(), set())
    assert not list(deployment.artifact_dir.glob(".staging-*"))


def test_chunked_body_over_the_limit_is_cut_off(deployment: Deployment) -> None:
    """No Content-Length: the gateway counts the bytes as they arrive and stops at the limit."""
    before = deployment.jobs()
    boundary = "b0undary"
    preamble = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="p.png"\r\n'
        "Content-Type: application/octet-stream\r\n\r\n"
    ).encode()
    block = b"\0" * (1024 * 1024)
    chunks = [preamble] + [block] * 34  # 34 MiB of file data, over the 32 MiB limit
    encoded = [f"{len(c):x}\r\n".encode() + c + b"\r\n" for c in chunks]
    head = (
        "POST /v1/extractions HTTP/1.1\r\nHost: x\r\n"
        f"Authorization: {AUTH_A['Authorization']}\r\n"
        f"Content-Type: multipart/form-data; boundary={boundary}\r\n"
        "Transfer-Encoding: chunked\r\n\r\n"
    )
    status, headers, _ = _raw_request(deployment.url, head, encoded)
    assert status == 413
    assert headers["content-type"].startswith("application/problem+json")
    assert deployment.left_since(before) == (set(), set())


def test_unknown_ids_of_any_form_are_404(deployment: Deployment) -> None:
    ids = ["abc", "0" * 32, "f" * 31, "F" * 32, "..%2F..%2Fetc", "12345678-1234-1234-1234-123456789012", "%00"]
    with deployment.client() as client:
        for job_id in ids:
            for path in ("", "/result", "/maps/albedo.png", "/events"):
                response = client.get(f"/v1/extractions/{job_id}{path}", headers=AUTH_A)
                assert response.status_code == 404, (job_id, path, response.text)
                assert response.headers["content-type"].startswith("application/problem+json")
            assert client.delete(f"/v1/extractions/{job_id}", headers=AUTH_A).status_code == 404


def test_unknown_route_and_method_are_problems(deployment: Deployment) -> None:
    with deployment.client() as client:
        missing = client.get("/v2/nothing")
        assert_problem(missing, 404, None)
        wrong = client.put("/v1/extractions", headers=AUTH_A)
        assert_problem(wrong, 405, None)
        assert json.loads(wrong.text)["title"]
