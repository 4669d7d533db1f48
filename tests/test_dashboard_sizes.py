"""The dashboard at any size, in a real headless Chromium (issue 10, item 3): the plant fills
the window, its legend is visible without scrolling, labels read the same at 8 and 30
modules and never overlap, the header speaks the run's time, a leaning module is drawn
leaning. Screenshots of each case go to ``tmp_path`` (and to ``$VMCBRAID_SHOTS`` when set,
to look at)."""

from __future__ import annotations

import os
import shutil
from itertools import combinations
from pathlib import Path

import pytest
from playwright.sync_api import sync_playwright

from conftest import BROWSER_WAIT_MS
from vmcbraid.twin.builtin import builtin_scenario_text
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import parse_scenario
from vmcbraid.views.dashboard import start_server
from vmcbraid.views.logs import load_log
from vmcbraid.views.replay import RecordedStation

# the timeout bounds a hang: the module's three twin runs (one to 30 modules) take minutes on a busy machine
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

SIZES = [(1280, 720), (1920, 1080)]

LABELS = """() => { const el = document.getElementById('plant'); const cy = el._cyreg.cy;
  const box = el.getBoundingClientRect();
  return {box: {x: box.left, y: box.top, w: box.width, h: box.height}, zoom: cy.zoom(),
    nodes: cy.nodes().map(n => ({id: n.id(), label: n.data('label'), fs: parseFloat(n.renderedStyle('font-size')),
      x: n.renderedPosition('x'), y: n.renderedPosition('y'),
      lb: n.data('label') ? n.renderedBoundingBox({includeNodes: false, includeLabels: true, includeOverlays: false}) : null}))};
}"""


def _run(tmp: Path, name: str, text: str) -> Path:
    out = tmp / name
    sc = parse_scenario(text, f"{name}.toml")
    twin = Twin(sc, open_run_files(sc, out))
    twin.run()
    twin.close()
    return out / "station.csv"


@pytest.fixture(scope="module")
def logs(tmp_path_factory, builtin_run):
    tmp = tmp_path_factory.mktemp("sizes")
    grow8 = builtin_scenario_text("autogrow")
    grow30 = (
        grow8.replace("max_modules = 8", "max_modules = 30\nmax_depth = 5")
        .replace("stable_for = 120.0", "stable_for = 40.0")
        .replace('name = "autogrow"', 'name = "autogrow30"')
    )
    return {
        8: builtin_run("autogrow") / "station.csv",
        30: _run(tmp, "grow30", grow30),
        "tilt": builtin_run("interactive-growth") / "station.csv",
    }


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


def _serve_end(csv: Path):
    station = RecordedStation(load_log(csv).entries)
    station.seek(station.end_time)
    return station, start_server(station, host="127.0.0.1", port=0, interval_ms=300)


def _shot(page, tmp_path: Path, name: str) -> Path:
    out = tmp_path / name
    page.screenshot(path=str(out))
    if os.environ.get("VMCBRAID_SHOTS"):
        Path(os.environ["VMCBRAID_SHOTS"]).mkdir(parents=True, exist_ok=True)
        shutil.copy(out, Path(os.environ["VMCBRAID_SHOTS"]) / name)
    return out


def _wait_drawn(page, modules: int) -> dict:
    page.wait_for_function(
        "(n) => { const el = document.getElementById('plant'); return el && el._cyreg && "
        "el._cyreg.cy.nodes().length === 3 * n; }",
        arg=modules,
        timeout=BROWSER_WAIT_MS,
    )
    # the canvas size is reported, then the labels are sized for it: wait until the drawing is stable
    # (three equal readings in a row: on a loaded machine one refresh can take longer than a reading's gap)
    state, same = page.evaluate(LABELS), 0
    for _ in range(40):
        page.wait_for_timeout(700)
        again = page.evaluate(LABELS)
        same = same + 1 if again == state else 0
        if same == 2:
            return state
        state = again
    return state


@pytest.mark.parametrize("modules", [8, 30])
@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_dashboard_fills_the_window_and_labels_read(logs, browser, tmp_path, modules, size):
    _station, srv = _serve_end(logs[modules])
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    try:
        page.goto(srv.url)
        state = _wait_drawn(page, modules)
        _shot(page, tmp_path, f"dashboard-{modules}-modules-{size[0]}x{size[1]}.png")
        box = state["box"]
        # the canvas fills what the header and legend leave of the window
        assert box["w"] >= 0.5 * size[0] and box["h"] >= size[1] - 200, box
        legend = page.locator("#legend").bounding_box()
        assert legend["y"] + legend["height"] <= size[1], "the legend is below the fold"
        assert page.evaluate("() => document.documentElement.scrollHeight") <= size[1] + 1  # no page scroll
        header = page.text_content("#health")
        assert header.startswith(f"{modules} modules")
        assert page.text_content("#clock") == "run time 1:00:00"
        # 31 growing tips at 30 modules, more than 1/sigma = 16: said in the header, the whole warning on hover
        warn = page.locator("#leaves-warning")
        if modules == 30:
            assert warn.is_visible() and warn.text_content() == "⚠ 31 free leaves > 1/σ"
            assert warn.get_attribute("title").startswith(
                "31 free leaves, more than 1/sigma with the default sigma = 1/16"
            )
        else:
            assert not warn.is_visible()
        labelled = [n for n in state["nodes"] if n["label"]]
        # every module is named, at a size one can read, and no two labels overlap
        assert {n["id"] for n in labelled if "-" not in n["id"]} == {f"RPN{i}" for i in range(1, modules + 1)}
        for n in labelled:
            assert n["fs"] >= 12.5, n
        for a, b in combinations(labelled, 2):
            la, lb = a["lb"], b["lb"]
            overlap = (
                la["x1"] < lb["x2"] - 1
                and lb["x1"] < la["x2"] - 1
                and la["y1"] < lb["y2"] - 1
                and lb["y1"] < la["y2"] - 1
            )
            assert not overlap, (a["id"], a["label"], b["id"], b["label"])
        # the drawing stays inside the canvas
        for n in state["nodes"]:
            assert -2 <= n["x"] <= box["w"] + 2 and -2 <= n["y"] <= box["h"] + 2, n
    finally:
        page.close()
        srv.stop()


def test_a_tilted_module_is_drawn_tilted(logs, browser, tmp_path):
    """In the interactive growth RPN3 is bent over by 120° at 30:00: its leaves hang below its root."""
    _station, srv = _serve_end(logs["tilt"])
    page = browser.new_page(viewport={"width": 1280, "height": 720})
    try:
        page.goto(srv.url)
        state = _wait_drawn(page, 4)
        _shot(page, tmp_path, "dashboard-tilt-1280x720.png")
        at = {n["id"]: (n["x"], n["y"]) for n in state["nodes"]}
        # screen y grows downward: an upright module's leaves are above its root, RPN3's below
        assert at["RPN2-1"][1] < at["RPN2"][1] and at["RPN2-2"][1] < at["RPN2"][1]
        assert at["RPN3-1"][1] > at["RPN3"][1] and at["RPN3-2"][1] > at["RPN3"][1]
        # the structure's last events are listed, not only the newest record's
        assert "last events of the structure" in page.text_content("#recent")
        assert page.locator("#recent-list li").count() >= 4
        assert page.text_content("#health").startswith("4 modules")
    finally:
        page.close()
        srv.stop()
