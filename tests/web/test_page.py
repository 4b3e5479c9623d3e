"""The web client end to end: Chromium drives the page served by a real `mate serve` (tiny random-init model)."""

from __future__ import annotations

import base64
import io
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import FloatRect, Page, expect

from tests.engine.test_highlights import marble, with_highlight
from tests.web.conftest import API_KEY, BrowserPage, Server

pytestmark = pytest.mark.browser

JOB_S = 120_000  # ms: a whole extraction (the first one also loads the model in the worker)
LONG_JOB = {"size": 256, "steps": 200}  # 200 x STEP_DELAY_S (conftest) = 20 s at least: canceled mid-way
MAP_ALTS = ["albedo map", "normal map", "roughness map", "height map"]


def open_page(page: Page, server: Server) -> None:
    page.goto(server.url + "/")
    # app.js writes the region summary once it has wired the page up.
    expect(page.locator("#region-summary")).to_have_text("No photo yet")


def choose_photo(page: Page, photo: Path) -> FloatRect:
    page.get_by_label("Photo", exact=True).set_input_files(photo)
    canvas = page.locator("#photo-canvas")
    expect(canvas).to_be_visible()
    box = canvas.bounding_box()
    assert box is not None
    return box


def click_at(page: Page, box: FloatRect, fx: float, fy: float) -> None:
    page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])


def set_options(page: Page, size: int, steps: int) -> None:
    page.get_by_label("Size (px)").fill(str(size))
    page.get_by_label("Steps").fill(str(steps))


def set_range(page: Page, label: str, value: int) -> None:
    page.get_by_label(label, exact=True).evaluate(
        "(input, v) => { input.value = v; input.dispatchEvent(new Event('input', { bubbles: true })); }", value
    )


def canvas_pixels(page: Page, selector: str) -> np.ndarray:
    """The canvas as drawn, HxWx3 uint8 (the preview keeps its drawing buffer, so toDataURL sees the last frame)."""
    data_url = page.eval_on_selector(selector, "c => c.toDataURL('image/png')")
    png = base64.b64decode(data_url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def next_frame(page: Page) -> None:
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def api_log(page: Page) -> str:
    """The page's list of the calls it made (inside a closed <details>, so read as text content)."""
    return "\n".join(page.locator("#api-log li").all_text_contents())


def submitted_job(page: Page, server: Server) -> dict:
    """The job the page just submitted, as the service reports it."""
    expect(page.locator("#job-id")).not_to_have_text("–")
    return server.get_json(f"/v1/extractions/{page.locator('#job-id').inner_text()}")


def cancel_and_wait(page: Page) -> None:
    page.get_by_role("button", name="Cancel").click()
    expect(page.locator("#job-status")).to_have_text("canceled", timeout=30_000)


@pytest.mark.slow
def test_quad_extraction_shows_maps_preview_and_downloads_the_zip(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    # Four corners clicked out of order: the page sends them as TL, TR, BR, BL in image pixels (160 x 120).
    clicks = [(0.85, 0.15), (0.2, 0.8), (0.3, 0.2), (0.9, 0.85)]
    for fx, fy in clicks:
        click_at(page, box, fx, fy)
    summary = page.locator("#region-summary")
    expect(summary).to_have_text(re.compile(r"^quad "))
    quad = np.array([float(v) for v in summary.inner_text().removeprefix("quad ").split(",")]).reshape(4, 2)
    expected = np.array([[0.3, 0.2], [0.85, 0.15], [0.9, 0.85], [0.2, 0.8]]) * [160, 120]
    np.testing.assert_allclose(quad, expected, atol=1.5)

    set_options(page, size=64, steps=2)
    page.get_by_role("button", name="Extract").click()

    for alt in MAP_ALTS:
        image = page.get_by_alt_text(alt, exact=True)
        expect(image).to_be_visible(timeout=JOB_S)
        assert image.evaluate("img => img.naturalWidth") == 64
    expect(page.get_by_alt_text("rectified input")).to_be_visible()
    # how the region was rectified, and why, from material.json (the default path may leave it as it is)
    expect(page.locator("#rectify-note")).to_have_text("Rectification: rectified by the four corners.")
    expect(page.locator("#job-status")).to_have_text("succeeded")
    expect(page.locator("#progress")).to_have_attribute("value", "1")
    job_id = page.locator("#job-id").inner_text()
    job = mate_server.get_json(f"/v1/extractions/{job_id}")
    assert job["status"] == "succeeded" and job["region"] == "quad"
    assert f"GET /v1/extractions/{job_id}/events → 200" in api_log(page)

    # The preview renders the maps: not one colour, and tiling 2x2 changes it (it would not with flat textures).
    preview = page.locator("#preview-canvas")
    preview.scroll_into_view_if_needed()
    next_frame(page)
    single = canvas_pixels(page, "#preview-canvas")
    assert single.reshape(-1, 3).std(axis=0).max() > 5
    assert len(np.unique(single.reshape(-1, 3), axis=0)) > 100
    page.get_by_label("Tile 2×2").check()
    next_frame(page)
    tiled = canvas_pixels(page, "#preview-canvas")
    assert np.abs(tiled.astype(int) - single.astype(int)).mean() > 1

    # Dragging on the preview moves the light and relights it; so do the arrow keys.
    light_before = page.locator("#light-value").inner_text()
    area = preview.bounding_box()
    assert area is not None
    page.mouse.move(area["x"] + area["width"] * 0.5, area["y"] + area["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(area["x"] + area["width"] * 0.8, area["y"] + area["height"] * 0.4, steps=5)
    page.mouse.up()
    next_frame(page)
    relit = canvas_pixels(page, "#preview-canvas")
    assert page.locator("#light-value").inner_text() != light_before
    assert np.abs(relit.astype(int) - tiled.astype(int)).mean() > 1
    preview.focus()
    light_dragged = page.locator("#light-value").inner_text()
    page.keyboard.press("ArrowLeft")
    assert page.locator("#light-value").inner_text() != light_dragged

    with page.expect_download() as download_info:
        page.get_by_role("link", name="Download").click()
    with zipfile.ZipFile(download_info.value.path()) as archive:
        names = set(archive.namelist())
        assert {"albedo.png", "normal.png", "roughness.png", "height.png", "material.json"} <= names
        albedo = Image.open(io.BytesIO(archive.read("albedo.png")))
        assert albedo.size == (64, 64) and albedo.mode == "RGB"


def test_a_file_that_is_not_an_image_is_refused_next_to_the_photo_field(web: BrowserPage, mate_server: Server) -> None:
    page = web.page
    open_page(page, mate_server)
    page.get_by_label("Photo", exact=True).set_input_files(
        {"name": "notes.txt", "mimeType": "text/plain", "buffer": b"these are notes, not a photo\n"}
    )
    page.get_by_role("button", name="Extract").click()
    error = page.locator("#photo-error")
    expect(error).to_be_visible()
    expect(error).not_to_be_empty()
    expect(page.get_by_label("Photo", exact=True)).to_have_attribute("aria-invalid", "true")
    assert "POST /v1/extractions → 415" in api_log(page)  # the service's verdict, not the page's guess
    expect(page.locator("#job-id")).to_have_text("–")
    # Choosing a real photo clears it.
    page.get_by_label("Photo", exact=True).set_input_files(
        {"name": "ok.png", "mimeType": "image/png", "buffer": png_bytes(np.full((32, 32, 3), 128, np.uint8))}
    )
    expect(error).to_be_hidden()


def test_an_option_out_of_range_is_shown_next_to_its_field(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    open_page(page, mate_server)
    choose_photo(page, photo_png)
    set_options(page, size=100, steps=2)  # not a multiple of 16
    page.get_by_role("button", name="Extract").click()
    error = page.locator("#opt-size-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("a multiple of 16")
    expect(page.get_by_label("Size (px)")).to_have_attribute("aria-invalid", "true")
    assert "POST /v1/extractions → 422" in api_log(page)
    expect(page.locator("#photo-error")).to_be_hidden()


def test_a_field_of_view_reaches_the_service_and_one_out_of_range_is_shown_at_its_field(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    """The lens's field of view (the contract's `fov`; empty is auto): its help comes from GET /v1/options, a value
    out of range is refused next to it, and a good one is the job's."""
    page = web.page
    open_page(page, mate_server)
    choose_photo(page, photo_png)
    expect(page.locator("#opt-fov-help")).to_contain_text("between 5 and 170")
    expect(page.locator("#opt-fov-help")).to_contain_text("EXIF focal length")
    set_options(page, **LONG_JOB)
    page.get_by_label("Field of view (°)").fill("200")
    page.get_by_role("button", name="Extract").click()
    error = page.locator("#opt-fov-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("out of range")
    expect(page.get_by_label("Field of view (°)")).to_have_attribute("aria-invalid", "true")
    page.get_by_label("Field of view (°)").fill("70")
    page.get_by_role("button", name="Extract").click()
    assert submitted_job(page, mate_server)["options"]["fov"] == 70
    cancel_and_wait(page)


def test_cancel_ends_a_running_job_as_canceled(web: BrowserPage, mate_server: Server, photo_png: Path) -> None:
    page = web.page
    open_page(page, mate_server)
    choose_photo(page, photo_png)
    set_options(page, **LONG_JOB)
    page.get_by_role("button", name="Extract").click()
    # Progress comes from the events: the stage by name, and the step.
    expect(page.locator("#progress-text")).to_have_text(re.compile(r"Sampling: step \d+ of 200"), timeout=JOB_S)
    assert float(page.locator("#progress").get_attribute("value") or 0) > 0
    cancel_and_wait(page)
    expect(page.locator("#progress-text")).to_have_text("Canceled.")
    expect(page.get_by_role("button", name="Extract")).to_be_enabled()
    job_id = page.locator("#job-id").inner_text()
    assert mate_server.get_json(f"/v1/extractions/{job_id}")["status"] == "canceled"
    assert f"DELETE /v1/extractions/{job_id}" in api_log(page)


@pytest.mark.parametrize("tool", ["Box", "Brush"])
def test_box_and_brush_regions_reach_the_service(
    web: BrowserPage, mate_server: Server, photo_png: Path, tool: str
) -> None:
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    page.get_by_label(tool, exact=True).check()
    x0, y0 = box["x"] + box["width"] * 0.25, box["y"] + box["height"] * 0.25
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + box["width"] * 0.5, y0 + box["height"] * 0.5, steps=8)
    page.mouse.up()
    summary = page.locator("#region-summary")
    if tool == "Box":
        expect(summary).to_have_text(re.compile(r"^box \d+,\d+,\d+,\d+$"))
        x_lo, y_lo, x_hi, y_hi = map(int, summary.inner_text().removeprefix("box ").split(","))
        assert abs(x_lo - 40) <= 2 and abs(y_lo - 30) <= 2 and abs(x_hi - 120) <= 2 and abs(y_hi - 90) <= 2
    else:
        expect(summary).to_have_text("mask painted")
    set_options(page, **LONG_JOB)
    page.get_by_role("button", name="Extract").click()
    # Accepted (202): the service checked the region at the door (a mask of the photo's size, not empty).
    assert submitted_job(page, mate_server)["region"] == ("box" if tool == "Box" else "mask")
    cancel_and_wait(page)


@pytest.mark.slow
def test_a_brushed_region_that_does_not_fill_the_tile_is_noted(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    """A diagonal brush stroke fills little of its tile: the page says so beside the rectification, from
    material.json's engine.tile_note."""
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    page.get_by_label("Brush", exact=True).check()
    page.mouse.move(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.8, box["y"] + box["height"] * 0.8, steps=8)
    page.mouse.up()
    set_options(page, size=64, steps=2)
    page.get_by_role("button", name="Extract").click()
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=JOB_S)
    expect(page.locator("#rectify-note")).to_contain_text(re.compile(r"Tile: the region covers \d+% of the tile"))
    # a stroke this thin shows the plane no cue can read: left as it is, with what to do about it
    expect(page.locator("#rectify-note")).to_contain_text(
        "not rectified (too few straight edges for two vanishing points"
    )
    expect(page.locator("#rectify-note")).to_contain_text("mark four corners of a rectangle on it (a quad)")


def test_a_box_over_the_whole_photo_is_noted(web: BrowserPage, mate_server: Server, photo_png: Path) -> None:
    """A box from the photo's corner drawn past its other edges leaves GrabCut no background: the service uses the
    rectangle and says so, and the page shows that note (material.json's engine.notes) under the maps."""
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    page.get_by_label("Box", exact=True).check()
    page.mouse.move(box["x"] + 0.5, box["y"] + 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] + 4, box["y"] + box["height"] + 4, steps=8)
    page.mouse.up()
    expect(page.locator("#region-summary")).to_have_text(re.compile(r"^box 0,0,\d+,\d+$"))
    set_options(page, size=64, steps=2)
    page.get_by_role("button", name="Extract").click()
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=JOB_S)
    job = mate_server.get_json(f"/v1/extractions/{page.locator('#job-id').inner_text()}")
    assert job["region"] == "box"
    expect(page.locator("#rectify-note")).to_contain_text(
        "Box: GrabCut needs background around the box; used the rectangle as the mask."
    )


@pytest.mark.slow
def test_a_filled_highlight_is_noted(web: BrowserPage, mate_server: Server, tmp_path: Path) -> None:
    """A glossy photo with a clipped highlight inside the quad: the page says it was filled, from material.json's
    engine.highlights.note; with "Fill highlights" unticked the job asks to keep it."""
    photo = with_highlight(marble(6), (90.0, 80.0), 9.0, 4.0)
    path = tmp_path / "glossy.png"
    Image.fromarray(np.round(photo * 255).astype(np.uint8)).save(path)
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, path)
    for fx, fy in [(0.05, 0.05), (0.95, 0.05), (0.95, 0.95), (0.05, 0.95)]:
        click_at(page, box, fx, fy)
    set_options(page, size=64, steps=2)
    page.get_by_role("button", name="Extract").click()
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=JOB_S)
    expect(page.locator("#rectify-note")).to_contain_text("Highlights: filled 1 specular highlight")
    # unticked, the next job keeps the photo as it is, and the page says nothing of highlights
    first = page.locator("#job-id").inner_text()
    page.get_by_label("Fill highlights").uncheck()
    page.get_by_role("button", name="Extract").click()
    expect(page.locator("#job-id")).not_to_have_text(first, timeout=JOB_S)
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=JOB_S)
    job = mate_server.get_json(f"/v1/extractions/{page.locator('#job-id').inner_text()}")
    assert job["options"]["fill_highlights"] is False
    expect(page.locator("#rectify-note")).not_to_contain_text("Highlights")


def test_an_erased_mask_is_refused_next_to_the_region_tools(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    page.get_by_label("Brush", exact=True).check()
    click_at(page, box, 0.5, 0.5)  # one dab...
    page.get_by_label("Erase").check()
    set_range(page, "Brush size", 120)
    click_at(page, box, 0.5, 0.5)  # ...erased again: the mask is empty
    page.get_by_role("button", name="Extract").click()
    error = page.locator("#region-error")
    expect(error).to_be_visible()
    expect(error).not_to_be_empty()
    assert "POST /v1/extractions → 422" in api_log(page)


def test_keyboard_alone_marks_a_quad_extracts_and_cancels(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    open_page(page, mate_server)
    choose_photo(page, photo_png)
    page.get_by_label("Photo", exact=True).focus()
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "photo-canvas"
    # The cursor starts at the centre; Shift+arrow moves 10% of the long edge (16 px here).
    corner_moves = (["ArrowLeft", "ArrowUp"], ["ArrowRight"] * 2, ["ArrowDown"] * 2, ["ArrowLeft"] * 2)
    for moves in corner_moves:
        for key in moves:
            page.keyboard.press(f"Shift+{key}")
        page.keyboard.press("Enter")
    expect(page.locator("#region-summary")).to_have_text("quad 64,44,96,44,96,76,64,76")
    set_options(page, **LONG_JOB)
    page.get_by_role("button", name="Extract").focus()
    page.keyboard.press("Enter")
    expect(page.locator("#job-status")).to_have_text(re.compile("queued|running"), timeout=JOB_S)
    page.get_by_role("button", name="Cancel").focus()
    page.keyboard.press("Enter")
    expect(page.locator("#job-status")).to_have_text("canceled", timeout=30_000)


def test_without_the_key_the_refusal_is_shown_at_the_key_field_and_the_key_entered_is_kept_and_sent(
    web_without_key: BrowserPage, mate_server: Server
) -> None:
    page = web_without_key.page
    open_page(page, mate_server)
    photo = png_bytes(np.random.default_rng(1).integers(0, 255, (40, 60, 3), dtype=np.uint8))
    # A photo dropped on the canvas is taken like a chosen one.
    transfer = page.evaluate_handle(
        """b64 => {
            const bytes = Uint8Array.from(atob(b64), c => c.charCodeAt(0));
            const transfer = new DataTransfer();
            transfer.items.add(new File([bytes], "dropped.png", { type: "image/png" }));
            return transfer;
        }""",
        base64.b64encode(photo).decode(),
    )
    page.dispatch_event("#drop-zone", "drop", {"dataTransfer": transfer})
    expect(page.locator("#region-summary")).to_have_text("Whole photo (60 × 40)")
    assert page.get_by_label("Photo", exact=True).evaluate("input => input.files[0].name") == "dropped.png"

    page.get_by_role("button", name="Extract").click()
    key_field = page.get_by_label("API key (optional)")
    expect(page.locator("#api-key-error")).to_be_visible()  # the key's <details> opens to show it
    expect(key_field).to_have_attribute("aria-invalid", "true")
    assert "POST /v1/extractions → 401" in api_log(page)

    key_field.fill(API_KEY)
    page.reload()
    expect(page.get_by_label("API key (optional)")).to_have_value(API_KEY)
    page.get_by_label("Photo", exact=True).set_input_files({"name": "p.png", "mimeType": "image/png", "buffer": photo})
    set_options(page, **LONG_JOB)
    with page.expect_request(lambda r: r.url.endswith("/events")) as events_info:
        page.get_by_role("button", name="Extract").click()
    assert events_info.value.all_headers().get("authorization") == f"Bearer {API_KEY}"
    expect(page.locator("#job-status")).to_have_text(re.compile("queued|running"))
    cancel_and_wait(page)


def test_the_page_fits_a_phone_and_every_control_has_a_name(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    page.set_viewport_size({"width": 375, "height": 740})
    open_page(page, mate_server)
    box = choose_photo(page, photo_png)
    assert box["width"] <= 375 - 16
    assert page.evaluate("document.documentElement.scrollWidth") <= 375  # no sideways scrolling
    source = page.locator("section.source").bounding_box()
    options = page.locator("section.options").bounding_box()
    assert source is not None and options is not None
    assert options["y"] >= source["y"] + source["height"]  # one column: the options come below the photo
    unnamed = page.evaluate(
        """() => [...document.querySelectorAll("input, select, button, canvas[tabindex]")]
            .filter(el => !(el.labels?.length || el.getAttribute("aria-label") || el.textContent.trim()))
            .map(el => el.id || el.outerHTML)"""
    )
    assert unnamed == []


def png_bytes(rgb: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG")
    return buffer.getvalue()
