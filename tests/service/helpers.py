"""Test inputs made on the spot (photos, masks, depth, decompression bombs) and the processes the tests drive."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------------------------------------------------------
# Inputs


def photo_png(width: int = 96, height: int = 80, seed: int = 0) -> bytes:
    """A textured RGB photo (bricks-like stripes plus noise)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    base = ((x // 12 + y // 8) % 2) * 80 + 90
    rgb = np.stack([base + rng.integers(0, 40, (height, width)) for _ in range(3)], axis=-1)
    return png_bytes(np.clip(rgb, 0, 255).astype(np.uint8))


def png_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def jpeg_bytes(width: int = 64, height: int = 48, exif_orientation: int | None = None) -> bytes:
    img = Image.new("RGB", (width, height), (120, 90, 60))
    buf = io.BytesIO()
    if exif_orientation is None:
        img.save(buf, format="JPEG")
    else:
        exif = Image.Exif()
        exif[0x0112] = exif_orientation
        img.save(buf, format="JPEG", exif=exif.tobytes())
    return buf.getvalue()


def mask_png(width: int, height: int, box: tuple[int, int, int, int] | None = None) -> bytes:
    """White inside `box` (x0, y0, x1, y1), black elsewhere; None = all black (an empty mask)."""
    mask = np.zeros((height, width), np.uint8)
    if box is not None:
        x0, y0, x1, y1 = box
        mask[y0:y1, x0:x1] = 255
    return png_bytes(mask)


def depth_npy(width: int, height: int, constant: bool = False) -> bytes:
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    depth = np.full((height, width), 0.5, np.float32) if constant else 0.3 + 0.5 * y / height + 0.1 * x / width
    buf = io.BytesIO()
    np.save(buf, depth.astype(np.float32))
    return buf.getvalue()


def object_npy(width: int, height: int) -> bytes:
    """A .npy of Python objects: loading it would unpickle, which the service must never do."""
    buf = io.BytesIO()
    np.save(buf, np.full((height, width), None, dtype=object), allow_pickle=True)
    return buf.getvalue()


def png_with_header_size(width: int, height: int) -> bytes:
    """A decompression bomb's calling card: a valid PNG whose header claims width x height pixels (the data is a
    few bytes, so nothing would stop a decoder from allocating it all)."""
    data = photo_png(8, 8)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    patched = struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk) & 0xFFFFFFFF)
    return data[:8] + patched + data[8 + 8 + 13 + 4 :]


def multipart(
    image: bytes | None,
    *,
    mask: bytes | None = None,
    depth: bytes | None = None,
    depth_name: str = "depth.npy",
    quad: str | None = None,
    box: str | None = None,
    options: dict[str, Any] | str | None = None,
) -> tuple[dict[str, tuple[str, bytes, str]], dict[str, str]]:
    """(files, data) for httpx's multipart upload."""
    files: dict[str, tuple[str, bytes, str]] = {}
    if image is not None:
        files["image"] = ("photo.png", image, "application/octet-stream")
    if mask is not None:
        files["mask"] = ("mask.png", mask, "image/png")
    if depth is not None:
        files["depth"] = (depth_name, depth, "application/octet-stream")
    data: dict[str, str] = {}
    if quad is not None:
        data["quad"] = quad
    if box is not None:
        data["box"] = box
    if options is not None:
        data["options"] = options if isinstance(options, str) else json.dumps(options)
    return files, data


# ---------------------------------------------------------------------------------------------------------------
# Processes


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Process:
    """A child process with its output in a log file; stopped by its own pid, never by name."""

    def __init__(self, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.log = log
        self._log_file = open(log, "wb")  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(
            argv, env=env, cwd=ROOT, stdout=self._log_file, stderr=subprocess.STDOUT, start_new_session=True
        )

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, n: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-n:]

    def stop(self, grace_s: float = 10.0) -> None:
        if self.alive():
            os.killpg(self.popen.pid, signal.SIGTERM)  # its own process group: the worker and its pool children
            try:
                self.popen.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        self._log_file.close()


def service_env(**values: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MATE_")}
    env.update({"PYTHONUNBUFFERED": "1", **values})
    return env


def start_gateway(env: dict[str, str], log: Path, timeout_s: float = 30.0, workers: int = 1) -> tuple[Process, str]:
    port = free_port()
    argv = [sys.executable, "-m", "service.cli", "api", "--host", "127.0.0.1", "--port", str(port)]
    argv += ["--workers", str(workers)]
    process = Process(argv, env, log)
    url = f"http://127.0.0.1:{port}"
    wait_http(url + "/livez", process, timeout_s)
    return process, url


def start_worker(env: dict[str, str], log: Path, concurrency: int = 1) -> Process:
    argv = [sys.executable, "-m", "service.cli", "worker", "--concurrency", str(concurrency), "--loglevel", "INFO"]
    return Process(argv, env, log)


def wait_http(url: str, process: Process, timeout_s: float, status: int = 200) -> httpx.Response:
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        if not process.alive():
            raise RuntimeError(f"process exited: {process.tail()}")
        try:
            response = httpx.get(url, timeout=2.0)
            if response.status_code == status:
                return response
        except httpx.HTTPError as e:
            last = e
        time.sleep(0.1)
    raise TimeoutError(f"{url} did not answer {status} in {timeout_s} s ({last}); log: {process.tail()}")


def wait_for(predicate: Any, timeout_s: float, what: str, interval_s: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


def sse_events(
    client: httpx.Client, url: str, headers: dict[str, str], timeout_s: float = 60.0
) -> Iterator[tuple[str, str]]:
    """(event, data) pairs of a Server-Sent Events stream, until it ends."""
    with client.stream("GET", url, headers=headers, timeout=timeout_s) as response:
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("text/event-stream")
        event, data = "message", []
        for line in response.iter_lines():
            if line == "":
                if data:
                    yield event, "\n".join(data)
                event, data = "message", []
            elif line.startswith(":"):
                yield "comment", line[1:].strip()
            elif line.startswith("event:"):
                event = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
