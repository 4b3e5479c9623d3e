"""The page downsizes a photo over the service's megapixel limit before it uploads (with a note), and shows and
previews the ambient occlusion of the result; against a `mate serve` whose limit is small (MATE_MAX_PIXELS)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest
from playwright.sync_api import expect

from tests.web.conftest import API_KEY, BrowserPage, Server, start_server, stop_server, textured_photo
from tests.web.test_page import JOB_S, api_log, canvas_pixels, choose_photo, next_frame, open_page, set_options

pytestmark = pytest.mark.browser

MAX_PIXELS = 10_000  # the bricks photo is 160 x 120 = 19 200 px, so it must shrink to fit


@pytest.fixture(scope="module")
def small_limit_server(tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint: Path) -> Iterator[Server]:
    env = {"MATE_API_KEYS": API_KEY, "MATE_MAX_PIXELS": str(MAX_PIXELS)}
    server = start_server(tmp_path_factory.mktemp("serve-small"), tiny_checkpoint, env)
    yield server
    stop_server(server)


def write_photo(path: Path, width: int, height: int) -> Path:
    cv2.imwrite(str(path), cv2.cvtColor(textured_photo(width, height), cv2.COLOR_RGB2BGR))
    return path


@pytest.mark.slow
def test_a_photo_over_the_pixel_limit_is_downsized_with_a_note_and_extracted(
    web: BrowserPage, small_limit_server: Server, tmp_path: Path
) -> None:
    page = web.page
    open_page(page, small_limit_server)
    choose_photo(page, write_photo(tmp_path / "bricks.png", 160, 120))
    note = page.locator("#photo-note")
    expect(note).to_be_visible()
    # sqrt(10 000 / 19 200) of each side, rounded down: 115 x 86 = 9 890 px.
    expect(note).to_contain_text("160 × 120")
    expect(note).to_contain_text("0.0 MP limit")  # 10 000 px is 0.01 MP: one decimal, as the page words it
    expect(note).to_contain_text("downsized to 115 × 86")
    assert "GET /v1/limits → 200" in api_log(page)
    # The region is marked on the photo that will be sent: the canvas holds the downsized one.
    expect(page.locator("#region-summary")).to_have_text("Whole photo (115 × 86)")

    set_options(page, size=64, steps=2)
    page.get_by_role("button", name="Extract").click()
    ao = page.get_by_alt_text("ambient occlusion map", exact=True)
    expect(ao).to_be_visible(timeout=JOB_S)
    assert "POST /v1/extractions → 202" in api_log(page)  # the original (19 200 px) would be a 413
    assert ao.evaluate("img => img.naturalWidth") == 64
    job = small_limit_server.get_json(f"/v1/extractions/{page.locator('#job-id').inner_text()}")
    assert job["status"] == "succeeded"
    material = job["result"]["material"]
    assert material["maps"]["ao"] == "ao.png" and material["height_scale"] == 0.02
    preview = page.locator("#preview-canvas")
    preview.scroll_into_view_if_needed()
    next_frame(page)
    assert canvas_pixels(page, "#preview-canvas").reshape(-1, 3).std(axis=0).max() > 5


def test_a_photo_within_the_limit_is_sent_as_it_is(
    web: BrowserPage, small_limit_server: Server, tmp_path: Path
) -> None:
    page = web.page
    open_page(page, small_limit_server)
    choose_photo(page, write_photo(tmp_path / "small.png", 96, 72))  # 6 912 px
    expect(page.locator("#region-summary")).to_have_text("Whole photo (96 × 72)")
    expect(page.locator("#photo-note")).to_be_hidden()
    # Choosing a large one then a small one again leaves no stale note.
    choose_photo(page, write_photo(tmp_path / "large.png", 160, 120))
    expect(page.locator("#photo-note")).to_be_visible()
    choose_photo(page, tmp_path / "small.png")
    expect(page.locator("#photo-note")).to_be_hidden()
    expect(page.locator("#region-summary")).to_have_text("Whole photo (96 × 72)")
