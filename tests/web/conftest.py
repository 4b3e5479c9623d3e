"""Browser tests of the web client: a real `mate serve` on a free port (tiny random-init checkpoint, artefacts in a
temporary folder) and Debian's Chromium driven by Playwright, headless, WebGL through SwiftShader."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, Playwright, sync_playwright

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",  # the tests may run as root
    "--use-angle=swiftshader",  # WebGL 2 on the CPU, so the preview renders headless
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]
MATE = Path(sys.executable).with_name("mate")
SERVER_START_S = 180.0  # a cold start imports torch and loads the checkpoint on a shared 2-core machine
STEP_DELAY_S = 0.1
API_KEY = "web-test-key"  # the service under test requires it: the page must send it on every call, streams too


@dataclass
class Server:
    url: str
    process: subprocess.Popen[bytes]
    log: Path

    def get_json(self, path: str) -> dict:
        request = urllib.request.Request(self.url + path, headers={"Authorization": f"Bearer {API_KEY}"})
        with urllib.request.urlopen(request, timeout=10) as response:
            return json.loads(response.read())

    def log_tail(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]


@dataclass
class BrowserPage:
    """A page plus the JavaScript errors it raised (a test fails on any)."""

    page: Page
    errors: list[str] = field(default_factory=list)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(root: Path, checkpoint: Path, extra_env: dict[str, str] | None = None) -> Server:
    """`mate serve` in its own process group, ready (a live worker) before it is handed out."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("MATE_")}
    env.update(
        MATE_CHECKPOINT=str(checkpoint),
        MATE_ARTIFACT_DIR=str(root / "artifacts"),
        MATE_DEVICE="cpu",
        MATE_HEARTBEAT_INTERVAL_S="1",
        # Test-only: each diffusion step sleeps 0.1 s first, so a 200-step job runs 20 s at least on any machine
        # and can be watched and canceled mid-way (docs/RELIABILITY.md, "Fault injection").
        MATE_FAULT_INJECTION=json.dumps({"step_delay_s": STEP_DELAY_S}),
        **(extra_env or {}),
    )
    log = root / "serve.log"
    process = subprocess.Popen(
        [str(MATE), "serve", "--host", "127.0.0.1", "--port", str(port)],
        env=env,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    server = Server(f"http://127.0.0.1:{port}", process, log)
    deadline = time.monotonic() + SERVER_START_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"mate serve exited with {process.returncode}:\n{server.log_tail()}")
        try:
            with urllib.request.urlopen(server.url + "/readyz", timeout=2) as response:
                if response.status == 200:
                    return server
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.5)
    stop_server(server)
    pytest.fail(f"mate serve was not ready after {SERVER_START_S:.0f} s:\n{server.log_tail()}")


def stop_server(server: Server) -> None:
    if server.process.poll() is not None:
        return
    os.killpg(server.process.pid, signal.SIGTERM)
    try:
        server.process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(server.process.pid, signal.SIGKILL)
        server.process.wait(timeout=10)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mate_engine.checkpoint import save_random_checkpoint

    return save_random_checkpoint(tmp_path_factory.mktemp("checkpoint"), preset="tiny")


@pytest.fixture(scope="session")
def mate_server(tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint: Path) -> Iterator[Server]:
    server = start_server(tmp_path_factory.mktemp("serve"), tiny_checkpoint, {"MATE_API_KEYS": API_KEY})
    yield server
    stop_server(server)


@pytest.fixture(scope="session")
def playwright() -> Iterator[Playwright]:
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="session")
def browser(playwright: Playwright) -> Iterator[Browser]:
    browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
    yield browser
    browser.close()


def new_page(browser: Browser, api_key: str | None) -> Iterator[BrowserPage]:
    context = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    if api_key is not None:
        # As if the user had entered it once: the page keeps the key in localStorage.
        context.add_init_script(f"localStorage.setItem('mate.apiKey', {json.dumps(api_key)})")
    page = context.new_page()
    page.set_default_timeout(20_000)
    watched = BrowserPage(page)
    page.on("pageerror", lambda error: watched.errors.append(str(error)))
    yield watched
    context.close()
    assert not watched.errors, f"JavaScript errors on the page: {watched.errors}"


@pytest.fixture
def web(browser: Browser) -> Iterator[BrowserPage]:
    """A fresh page whose browser has the service's API key stored."""
    yield from new_page(browser, API_KEY)


@pytest.fixture
def web_without_key(browser: Browser) -> Iterator[BrowserPage]:
    """A fresh page in a browser that has never been given a key."""
    yield from new_page(browser, None)


def textured_photo(width: int = 160, height: int = 120, seed: int = 0) -> np.ndarray:
    """A photo-like test image (HxWx3 uint8 RGB): a brick pattern seen in perspective on a noisy background."""
    rng = np.random.default_rng(seed)
    tile = 96
    y, x = np.mgrid[0:tile, 0:tile]
    rows = y // 12
    mortar = (y % 12 < 2) | (((x + (rows % 2) * 12) % 24) < 2)
    bricks = np.where(mortar[..., None], [170, 165, 155], [150, 70, 45]).astype(np.float64)  # tile x tile x 3
    bricks += rng.normal(0, 12, bricks.shape)
    corners_src = np.array([[0, 0], [tile, 0], [tile, tile], [0, tile]], dtype=np.float32)
    corners_dst = np.array([[0.3, 0.2], [0.85, 0.15], [0.9, 0.85], [0.2, 0.8]], dtype=np.float32) * [width, height]
    warp = cv2.getPerspectiveTransform(corners_src, corners_dst.astype(np.float32))
    background = rng.normal(90, 20, (height, width, 3))
    warped = cv2.warpPerspective(bricks, warp, (width, height))
    inside = cv2.warpPerspective(np.ones((tile, tile)), warp, (width, height))[..., None]
    photo = inside * warped + (1 - inside) * background
    return np.clip(photo, 0, 255).astype(np.uint8)


@pytest.fixture(scope="session")
def photo_png(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("photo") / "bricks.png"
    cv2.imwrite(str(path), cv2.cvtColor(textured_photo(), cv2.COLOR_RGB2BGR))
    return path
