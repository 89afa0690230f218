"""The demo's report.html rendered in headless Chromium: it draws, every image loads, no errors, it fits any width.

Playwright drives Debian's Chromium (``executable_path``; Playwright's own browser download is never used).
Without a Chromium on the machine the tests skip and say why.
"""

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from lensmotion.demo import DemoConfig, run_demo

SMALL = dict(shape=(360, 720), exposure_s=0.3, displacement_positions=250.0, n_segments=14,
             head_velocity_m_per_s=0.1, iterations=25)
#: Chromium options for a machine without outside network (background services would only fail to connect).
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage", "--disable-extensions",
         "--hide-scrollbars", "--mute-audio"]
TIMEOUT_MS = 30_000
#: Every image on the page: how it loaded and how it is drawn (CSS px).
IMAGES_JS = """Array.from(document.images).map(img => ({src: img.getAttribute('src'), alt: img.alt,
    complete: img.complete, naturalWidth: img.naturalWidth, naturalHeight: img.naturalHeight,
    width: img.getBoundingClientRect().width, height: img.getBoundingClientRect().height}))"""
LAYOUT_JS = """(() => {
    const width = selector => { const node = document.querySelector(selector);
                                return node ? node.getBoundingClientRect().width : 0; };
    const crops = document.querySelector('.crops');
    return {scrollWidth: document.documentElement.scrollWidth, innerWidth: window.innerWidth,
            scrollHeight: document.documentElement.scrollHeight, main: width('main') || width('body'),
            design: width('img[src="design.png"]'),
            cropColumns: crops ? getComputedStyle(crops).gridTemplateColumns.split(' ').length : 0};
})()"""


def find_chromium():
    """The Chromium binary: ``LENSMOTION_CHROMIUM``, else ``chromium``/``chromium-browser`` on PATH or in /usr/bin."""
    for candidate in (os.environ.get("LENSMOTION_CHROMIUM"), shutil.which("chromium"), shutil.which("chromium-browser"),
                      "/usr/bin/chromium"):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


def render(report, *, width_px, height_px=900):
    """Open ``report`` at a viewport of ``width_px`` CSS px and return what the page shows.

    Returns
    -------
    dict
        ``images`` (IMAGES_JS), ``layout`` (LAYOUT_JS), ``screenshot`` (PNG bytes of the whole page),
        ``errors`` (console errors, exceptions and failed requests, as text).
    """
    from playwright.sync_api import sync_playwright

    errors = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=find_chromium(), headless=True, args=FLAGS,
                                             timeout=TIMEOUT_MS)
        try:
            page = browser.new_page(viewport={"width": width_px, "height": height_px}, device_scale_factor=1)
            page.on("console", lambda message: errors.append(f"console: {message.text}")
                    if message.type in ("error", "assert") else None)
            page.on("pageerror", lambda error: errors.append(f"exception: {error}"))
            page.on("requestfailed", lambda request: errors.append(f"request failed: {request.url} "
                                                                   f"({request.failure})"))
            page.goto(report.resolve().as_uri(), wait_until="load", timeout=TIMEOUT_MS)
            page.evaluate("Promise.all(Array.from(document.images).map(img => img.decode().catch(() => null)))")
            images = page.evaluate(IMAGES_JS)
            layout = page.evaluate(LAYOUT_JS)
            screenshot = page.screenshot(full_page=True, timeout=TIMEOUT_MS)
        finally:
            browser.close()
    return {"images": images, "layout": layout, "screenshot": screenshot, "errors": errors}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    if find_chromium() is None:
        pytest.skip("Chromium not found: install Debian's chromium (scripts/install-toolchains.sh does as root), "
                    "or point LENSMOTION_CHROMIUM at a Chromium binary")
    out = tmp_path_factory.mktemp("demo-report")
    run_demo(out, DemoConfig(path_source="ideal", **SMALL), progress=False)
    return out / "report.html"


@pytest.fixture(scope="module")
def desktop(report):
    return render(report, width_px=1280)


def test_the_page_draws_something(desktop, tmp_path):
    import imageio.v3 as iio

    shot = iio.imread(io.BytesIO(desktop["screenshot"]))
    (tmp_path / "report.png").write_bytes(desktop["screenshot"])
    assert shot.shape[1] == 1280 and shot.shape[0] > 3000, "the whole page, not one screen"
    grey = shot[..., :3].astype(float).mean(axis=2)
    assert grey.std() > 20, "the screenshot is (nearly) blank"
    rows_with_content = np.mean(grey.std(axis=1) > 5)
    assert rows_with_content > 0.5, "most of the page's height shows something"


def test_every_image_loads_with_alt_text_and_keeps_its_aspect_ratio(desktop):
    images = desktop["images"]
    assert len(images) >= 20
    for image in images:
        assert image["complete"] and image["naturalWidth"] > 0, f"{image['src']} did not load"
        assert image["alt"].strip(), f"{image['src']} has no alt text"
        assert image["width"] > 0 and image["height"] > 0, f"{image['src']} is not drawn"
        drawn, natural = image["width"] / image["height"], image["naturalWidth"] / image["naturalHeight"]
        assert drawn == pytest.approx(natural, rel=0.03), f"{image['src']} is distorted"


def test_no_console_error_and_no_failed_request(desktop):
    assert desktop["errors"] == []


def test_wide_plots_take_the_full_width_and_crops_sit_side_by_side(desktop):
    layout = desktop["layout"]
    assert layout["design"] >= 0.9 * layout["main"], "the three-panel design plot is shown at full width"
    assert layout["cropColumns"] >= 3, "the before/after crops are compared side by side on a wide screen"
    assert layout["scrollWidth"] <= layout["innerWidth"]


def test_a_phone_sized_window_needs_no_sideways_scrolling(report, tmp_path):
    phone = render(report, width_px=390, height_px=844)
    layout = phone["layout"]
    assert layout["scrollWidth"] <= layout["innerWidth"], "the page is wider than a phone screen"
    assert layout["cropColumns"] == 1
    for image in phone["images"]:
        assert image["width"] <= 390, f"{image['src']} overflows a phone screen"
    assert phone["errors"] == []
