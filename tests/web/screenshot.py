"""Make docs/images/web_result.png: a real extraction through the web client, photographed (not a test).

    .venv/bin/python -m tests.web.screenshot [--checkpoint DIR] [--photo PNG] [--out docs/images/web_result.png]

Starts `mate serve` (the checkpoint: --checkpoint, else MATE_CHECKPOINT, else the shipped default, else a tiny
random-init one), opens the page in Chromium, chooses the photo, clicks the quad's corners, extracts, and saves the
page once the maps and the preview are in. The default photo is a material from the real data set, warped into
perspective and lit, when that folder exists; else the tests' generated bricks.
"""

from __future__ import annotations

import argparse
import io
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from playwright.sync_api import expect, sync_playwright

from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, start_server, stop_server, textured_photo

ROOT = Path(__file__).resolve().parents[2]
REAL_MATERIAL = Path("/work/shared/data/real/materials/3dt_stone_path_007")
QUAD = np.array([[0.26, 0.22], [0.8, 0.17], [0.88, 0.8], [0.17, 0.86]])  # TL, TR, BR, BL as fractions of the photo
MAX_BYTES = 500_000


def material_photo(folder: Path, width: int = 640, height: int = 480) -> np.ndarray:
    """HxWx3 uint8: the material's albedo on a tilted plane, shaded by its normal map under a light from the left."""
    albedo = read_rgb(folder / "albedo.jpg") / 255
    normal = read_rgb(folder / "normal.jpg") / 127.5 - 1
    light = np.array([-0.5, 0.45, 0.74]) / np.linalg.norm([-0.5, 0.45, 0.74])
    shade = np.clip(normal @ light, 0, 1)[..., None] * 0.85 + 0.2
    texture = np.clip(albedo * shade, 0, 1) * 255  # tile x tile x 3
    tile = texture.shape[0]
    source = np.array([[0, 0], [tile, 0], [tile, tile], [0, tile]], dtype=np.float32)
    target = (QUAD * [width, height]).astype(np.float32)
    warp = cv2.getPerspectiveTransform(source, target)
    y, x = np.mgrid[0:height, 0:width]
    wall = np.stack([96 + 30 * y / height, 90 + 26 * y / height, 82 + 20 * y / height], -1) + 0 * x[..., None]
    plane = cv2.warpPerspective(texture, warp, (width, height), flags=cv2.INTER_AREA)
    inside = cv2.warpPerspective(np.ones((tile, tile)), warp, (width, height))[..., None]
    return np.clip(inside * plane + (1 - inside) * wall, 0, 255).astype(np.uint8)


def read_rgb(path: Path) -> np.ndarray:
    """HxWx3 float64 RGB in [0, 255]."""
    bgr = cv2.imread(str(path))
    if bgr is None:
        raise SystemExit(f"cannot read {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64)


def default_checkpoint(scratch: Path) -> Path:
    if os.environ.get("MATE_CHECKPOINT"):
        return Path(os.environ["MATE_CHECKPOINT"])
    shipped = ROOT / "mate_engine" / "weights" / "diffusion"
    if (shipped / "config.json").is_file():
        return shipped
    from mate_engine.checkpoint import save_random_checkpoint

    return save_random_checkpoint(scratch / "random-tiny", preset="tiny")


def save_small_png(png: bytes, out: Path) -> None:
    """Write the screenshot, quantised to a palette if that is what keeps it under MAX_BYTES."""
    image = Image.open(io.BytesIO(png)).convert("RGB")
    for colors in (None, 256, 128):
        buffer = io.BytesIO()
        candidate = image if colors is None else image.quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
        candidate.save(buffer, format="PNG", optimize=True)
        if buffer.tell() <= MAX_BYTES:
            break
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(buffer.getvalue())
    print(f"{out}: {image.size[0]}x{image.size[1]}, {buffer.tell() / 1000:.0f} kB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--photo", type=Path)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "web_result.png")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        photo = args.photo
        if photo is None:
            pixels = material_photo(REAL_MATERIAL) if REAL_MATERIAL.is_dir() else textured_photo(640, 480)
            photo = scratch / "photo.png"
            Image.fromarray(pixels).save(photo)
        server = start_server(scratch, args.checkpoint or default_checkpoint(scratch))
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                page.goto(server.url + "/")
                page.get_by_label("Photo", exact=True).set_input_files(photo)
                canvas = page.locator("#photo-canvas")
                expect(canvas).to_be_visible()
                box = canvas.bounding_box()
                assert box is not None
                for fx, fy in QUAD:
                    page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
                page.get_by_label("Size (px)").fill(str(args.size))
                page.get_by_label("Steps").fill(str(args.steps))
                page.get_by_role("button", name="Extract").click()
                expect(page.get_by_alt_text("albedo map", exact=True)).to_be_visible(timeout=600_000)
                page.get_by_label("Tile 2×2").check()
                page.evaluate("() => window.scrollTo(0, 0)")
                page.wait_for_timeout(800)
                save_small_png(page.screenshot(full_page=True), args.out)
                browser.close()
        finally:
            stop_server(server)


if __name__ == "__main__":
    main()
