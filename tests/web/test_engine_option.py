"""The page's options come from GET /v1/options (the contract `mate extract` follows too) and it can choose the
engine: a classical job from the browser, seamless at the asked size."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.sync_api import expect

from tests.web.conftest import BrowserPage, Server
from tests.web.test_page import JOB_S, choose_photo, open_page, set_options, submitted_job

pytestmark = pytest.mark.browser


def test_the_form_reads_the_contract_and_sends_the_engine(
    web: BrowserPage, mate_server: Server, photo_png: Path
) -> None:
    page = web.page
    open_page(page, mate_server)
    size = page.get_by_label("Size (px)")
    # The contract's granularity and this deployment's cap (MATE_MAX_SIZE's default), read from the service.
    expect(size).to_have_attribute("step", "16")
    expect(size).to_have_attribute("max", "2048")
    expect(page.locator("#opt-size-help")).to_have_text("Edge of the square maps, a multiple of 16 from 16 to 2048.")
    choose_photo(page, photo_png)
    page.get_by_label("Engine").select_option("classical")
    set_options(page, size=48, steps=1)  # 48: a multiple of 16 that the old rule (32) refused
    page.get_by_role("button", name="Extract").click()
    job = submitted_job(page, mate_server)
    assert job["options"]["engine"] == "classical" and job["options"]["size"] == 48
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=JOB_S)
    material = mate_server.get_json(f"/v1/extractions/{job['id']}")["result"]["material"]
    assert material["model"]["name"] == "classical" and material["tileable"] is True and material["size"] == [48, 48]
    assert not web.errors
