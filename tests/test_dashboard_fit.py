"""The dashboard fits the screen, in a real headless Chromium at 1280×720, 1440×900 and 1920×1080.

A twin run of the interactive-growth scenario is replayed at its end with its world log. At
each size the test measures the bounding boxes of what a person needs: every control of the 3D
tab (time slider, follow, poses, export format, lamps and shades, download, caption) lies inside
the window with no scrolling; the page does not scroll and scrolling over the plant column
leaves the tabs where they are; the labels drawn over the scene, its legend and colour bar lie
inside the canvas; the plant takes the width the details do
not need; every time on the page reads as the header's clock (``mm:ss``) with the seconds in
tooltips. Then a click on a leaf opens its time series beside the plant, and everything still
fits. Screenshots go to test-artifacts/dashboard-fit-*.png.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from playwright.sync_api import Page, sync_playwright

from conftest import ARTIFACTS, BROWSER_WAIT_MS, ROOT
from vmcbraid.views.dashboard import start_server
from vmcbraid.views.replay import RecordedStation
from vmcbraid.views.run import load_run

ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

SIZES = [(1280, 720), (1440, 900), (1920, 1080)]
CONTROLS = [
    "plant3d-slider-box",
    "plant3d-follow",
    "plant3d-poses",
    "plant3d-format",
    "plant3d-env",
    "plant3d-download-button",
    "plant3d-caption",
]
CLOCK = r"\d+:\d\d(:\d\d)?"

BOXES = """(ids) => { const box = e => { if (!e) return null; const b = e.getBoundingClientRect();
    return {x: b.left, y: b.top, w: b.width, h: b.height}; };
  const out = {}; for (const id of ids) out[id] = box(document.getElementById(id));
  out.tabs = Array.from(document.querySelectorAll('#plant-view .tab')).map(box);
  out.graph = box(document.getElementById('plant3d'));
  out.column = box(document.getElementById('plant-column'));
  out.details = box(document.getElementById('details'));
  out.labels = Array.from(document.querySelectorAll('#plant3d .annotation-scene')).map(e => Object.assign(box(e),
    {text: e.textContent}));
  out.legend = box(document.querySelector('#plant3d .legend'));
  out.colorbar = box(document.querySelector('#plant3d .colorbar'));
  out.scroll = [document.documentElement.scrollWidth, document.documentElement.scrollHeight];
  return out; }"""

SETTLED = """() => { const e = document.getElementById('plant3d'), v = e && e.__plant3d;
  if (!v || !v.frame || !v.size) return false;
  const b = e.getBoundingClientRect(), c = v.canvas.getBoundingClientRect();
  const key = [b.width, b.height, v.size.w, v.size.h, c.width, c.height].map(Math.round).join();
  const same = window.__settled === key; window.__settled = key;
  return same && Math.abs(v.size.w - b.width) < 2 && Math.abs(v.size.h - b.height) < 2
    && Math.abs(c.width - b.width) < 2 && Math.abs(c.height - b.height) < 2; }"""
"""The 3D view has been drawn at the size of its box (it redraws when the box is resized, which
comes after the page's own layout, later on a busy machine): the size it drew at and its
canvas's are its box's, and the box, that size and the canvas are as they were at the last poll."""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fit")
    p = subprocess.run(
        [sys.executable, "-m", "vmcbraid", "twin", "run", "interactive-growth", "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def server(run_dir):
    run = load_run(run_dir)
    station = RecordedStation(run.entries)
    station.seek(run.end)
    srv = start_server(station, host="127.0.0.1", port=0, interval_ms=500, world_log=run.world)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=ARGS)
        yield b
        b.close()


def _inside(box: dict, x0: float, y0: float, x1: float, y1: float, what: str) -> None:
    assert box is not None, f"{what} is not on the page"
    assert box["w"] > 0 and box["h"] > 0, f"{what} is not shown: {box}"
    assert box["x"] >= x0 - 1 and box["y"] >= y0 - 1, f"{what} starts outside: {box}"
    assert box["x"] + box["w"] <= x1 + 1 and box["y"] + box["h"] <= y1 + 1, f"{what} ends outside: {box}"


def _check_fits(page: Page, size: tuple[int, int], selected: bool) -> dict:
    w, h = size
    boxes = page.evaluate(BOXES, CONTROLS)
    for name in CONTROLS:
        _inside(boxes[name], 0, 0, w, h, name)
    assert boxes["scroll"][0] <= w + 1 and boxes["scroll"][1] <= h + 1, f"the page scrolls: {boxes['scroll']}"
    # the labels over the scene, its legend and colour bar inside the canvas
    g = boxes["graph"]
    gx0, gy0, gx1, gy1 = g["x"], g["y"], g["x"] + g["w"], g["y"] + g["h"]
    texts = [lb["text"] for lb in boxes["labels"]]
    assert any(t.startswith("★ RPN4-2") for t in texts) and "lamp left" in texts, texts
    for lb in boxes["labels"]:
        _inside(lb, gx0, gy0, gx1, gy1, f"the label {lb['text']!r}")
    _inside(boxes["legend"], gx0, gy0, gx1, gy1, "the legend")
    _inside(boxes["colorbar"], gx0, gy0, gx1, gy1, "the colour bar")
    # the plant takes the width: all of it but the hint's column, or 55 % beside a time series
    share = boxes["column"]["w"] / w
    assert share >= (0.55 if selected else 0.68), (share, boxes["column"], boxes["details"])
    _inside(boxes["details"], 0, 0, w, h, "the details column")
    return boxes


def _shot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / name))


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_3d_tab_fits_the_window(server, browser, size):
    w, h = size
    page = browser.new_page(viewport={"width": w, "height": h})
    try:
        page.goto(server.url)
        page.wait_for_function(
            "() => { const e = document.getElementById('plant'); return e && e._cyreg && e._cyreg.cy.nodes().length; }",
            timeout=BROWSER_WAIT_MS,
        )
        # the graph tab: its legend under the plant, no page scroll
        legend = page.locator("#legend").bounding_box()
        assert legend is not None and legend["y"] + legend["height"] <= h
        assert page.evaluate("() => document.documentElement.scrollHeight") <= h + 1
        tabs = page.evaluate(BOXES, [])["tabs"]

        page.locator("#plant-view .tab", has_text="3D").click()
        page.wait_for_function(
            "() => { const c = document.getElementById('plant3d-caption'); return c && c.textContent.includes('poses from')"
            " && document.getElementById('plant3d-format') && document.querySelector('#plant3d .annotation-scene'); }",
            timeout=BROWSER_WAIT_MS,
        )
        page.wait_for_function(SETTLED, timeout=BROWSER_WAIT_MS, polling=500)
        boxes = _check_fits(page, size, selected=False)
        assert boxes["tabs"] == tabs  # the tabs stay where they were

        # scrolling over the plant column (its controls, the tabs) moves nothing
        c = boxes["plant3d-caption"]
        page.mouse.move(c["x"] + 5, c["y"] + c["h"] / 2)
        page.mouse.wheel(0, 800)
        page.evaluate("() => { document.getElementById('plant-column').scrollTop = 500; window.scrollBy(0, 500); }")
        page.wait_for_timeout(300)
        after = page.evaluate(BOXES, CONTROLS)
        assert after["tabs"] == tabs, (tabs, after["tabs"])
        assert after["plant3d-download-button"] == boxes["plant3d-download-button"]

        # one time format: the header's clock, the caption's, the slider's marks; seconds in tooltips
        clock = page.locator("#clock")
        assert re.fullmatch(f"run time {CLOCK}", clock.text_content()), clock.text_content()
        assert re.fullmatch(r"\d+\.\d s since the run's start", clock.get_attribute("title") or "")
        shown = page.locator("#plant3d-clock")
        assert re.fullmatch(f"run time {CLOCK}", shown.text_content()), shown.text_content()
        assert re.fullmatch(r"\d+\.\d s since the run's start", shown.get_attribute("title") or "")
        marks = page.locator("#plant3d-time .dash-slider-mark").all_text_contents()
        assert len(marks) >= 3 and all(re.fullmatch(CLOCK, m) for m in marks), marks
        page.locator("#plant3d-time [role=slider]").hover()
        tip = page.locator("#plant3d-time-tooltip-1-content")
        assert re.fullmatch(r"\d+(\.\d)? s", tip.text_content()), tip.text_content()
        _shot(page, f"dashboard-fit-3d-{w}x{h}.png")

        # a click on a leaf: its time series beside the plant, whose ticks read as the clock too
        page.evaluate("() => document.getElementById('plant3d').__plant3d.select({points: [{customdata: 'RPN2-1'}]})")
        page.wait_for_function(
            "() => { const g = document.querySelector('#timeseries .js-plotly-plot');"
            " return g && g.data && g.data.length === 11 && g.querySelector('.x5tick'); }",
            timeout=BROWSER_WAIT_MS,
        )
        page.wait_for_function(SETTLED, timeout=BROWSER_WAIT_MS, polling=500)
        assert "RPN2-1" in page.text_content("#selected-title")
        _check_fits(page, size, selected=True)
        ticks = [t for t in page.locator("#timeseries .x5tick text").all_text_contents() if t]  # the bottom axis
        assert ticks and all(re.fullmatch(CLOCK, t) for t in ticks), ticks
        series = page.locator("#timeseries .main-svg").first.bounding_box()
        details = page.locator("#details").bounding_box()
        assert series is not None and details is not None
        assert series["x"] + series["width"] <= details["x"] + details["width"] + 1, (series, details)
        _shot(page, f"dashboard-fit-3d-{w}x{h}-selected.png")
    finally:
        page.close()
