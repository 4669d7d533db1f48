"""The live dashboard in a real headless Chromium (Debian's), driven by Playwright.

The dashboard is served on 127.0.0.1 from a thread, fed by a RecordedStation replaying
the sample growth run (every value computed by vmcbraid.model.vmc.step). The test moves
the replay to chosen moments and checks what the browser shows.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import urllib.request

import pytest
from playwright.sync_api import Page, sync_playwright

from conftest import ARTIFACTS, BROWSER_WAIT_MS, ROOT, wait_for
from helpers.sample import run_sample
from vmcbraid.model.advisor import rank_free_leaves
from vmcbraid.views.dashboard import start_server
from vmcbraid.views.plant import resource_colour
from vmcbraid.views.replay import RecordedStation

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

CY_STATE = """() => {
  const cy = document.getElementById('plant')._cyreg.cy;
  const box = cy.container().getBoundingClientRect();
  return {
    box: {left: box.left, top: box.top, right: box.right, bottom: box.bottom},
    nodes: cy.nodes().map(n => ({id: n.id(), classes: n.classes(), colour: n.style('background-color'),
      border: n.style('border-color'), label: n.data('label'), R: n.data('R'), opacity: Number(n.style('opacity')),
      x: box.left + n.renderedPosition('x'), y: box.top + n.renderedPosition('y')})),
    edges: cy.edges().map(e => ({id: e.id(), classes: e.classes(), width: parseFloat(e.style('width')),
      V: e.data('V'), line: e.style('line-style')})),
  };
}"""


def _rgb(hex_colour: str) -> str:
    r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgb({r},{g},{b})"


@pytest.fixture(scope="module")
def run():
    return run_sample()


@pytest.fixture(scope="module")
def station(run):
    return RecordedStation(run.entries)


@pytest.fixture(scope="module")
def server(station):
    srv = start_server(station, host="127.0.0.1", port=0, interval_ms=500)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=chromium, args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
        )
        yield b
        b.close()


def _at(run, iteration: int) -> float:
    """Station time just after the station's snapshot of ``iteration``."""
    return run.script.start + iteration * run.script.period + 0.75 * run.script.period


def _wait_for_time(page: Page, station: RecordedStation, t: float) -> dict:
    """Move the replay to ``t`` and wait until the page shows that snapshot."""
    station.seek(t)
    snap = station.snapshot()
    want = {m: r.R_out[0] for m, r in snap.records.items()}
    page.wait_for_function(
        """(want) => { const el = document.getElementById('plant');
          if (!el || !el._cyreg) return false; const cy = el._cyreg.cy;
          return Object.entries(want).every(([m, r]) => cy.$id(m + '-1').nonempty() && cy.$id(m + '-1').data('R') === r)
                 && cy.nodes().length === 3 * Object.keys(want).length; }""",
        arg=want,
        timeout=BROWSER_WAIT_MS,
    )
    return page.evaluate(CY_STATE)


def test_dashboard_in_chromium(run, station, server, browser):
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    urls: list[str] = []
    page.on("request", lambda r: urls.append(r.url))
    page.goto(server.url)

    # 1. four modules grown, lamp on the left
    t1 = _at(run, 60)
    s1 = _wait_for_time(page, station, t1)
    snap1 = station.snapshot()
    assert sorted(snap1.records) == ["RPN1", "RPN2", "RPN3", "RPN4"]
    nodes1 = {n["id"]: n for n in s1["nodes"]}
    edges1 = {e["id"]: e for e in s1["edges"]}
    assert len(nodes1) == 3 * 4  # root + 2 leaves per module
    assert len(edges1) == 2 * 4 + 3  # 2 vessels per module + 3 plugs
    assert {e for e in edges1 if "plug" in edges1[e]["classes"]} == {"RPN1-1>RPN2", "RPN2-1>RPN3", "RPN3-1>RPN4"}
    # labels by module and port; the root module is at the bottom, its child above
    assert {"RPN2", "RPN2-1", "RPN2-2"} <= set(nodes1)
    assert nodes1["RPN1"]["y"] > nodes1["RPN1-1"]["y"] > nodes1["RPN2"]["y"] > nodes1["RPN4-1"]["y"]
    assert nodes1["RPN1-1"]["x"] < nodes1["RPN1"]["x"] < nodes1["RPN1-2"]["x"]

    # the suggestion: the free leaf with the most resource, highlighted with its share
    free = {}
    for rec in snap1.records.values():
        free.update(rec.free_leaf_R())
    best = rank_free_leaves(free)[0]
    highlighted = [n for n in nodes1.values() if "suggested" in n["classes"]]
    assert [n["id"] for n in highlighted] == [best.port]
    assert f"{100 * best.share:.0f}%" in highlighted[0]["label"]
    assert highlighted[0]["border"] == "rgb(255,191,0)"
    assert best.port in page.text_content("#suggestion")

    # node colours are R on the paper's scale; vessel widths in the order of V
    for n in nodes1.values():
        assert n["colour"] == _rgb(resource_colour(n["R"])), n
    vessels = [e for e in edges1.values() if "vessel" in e["classes"]]
    by_V = sorted(vessels, key=lambda e: e["V"])
    assert [e["width"] for e in by_V] == sorted(e["width"] for e in vessels)
    assert by_V[-1]["width"] > 3 * by_V[0]["width"]

    # 2. the lamp moved to the right (and RPN5 grew on RPN4-2): R and V change, and so do colour and width
    s2 = _wait_for_time(page, station, _at(run, 110))
    nodes2 = {n["id"]: n for n in s2["nodes"]}
    edges2 = {e["id"]: e for e in s2["edges"]}
    assert len(nodes2) == 3 * 5 and len(edges2) == 2 * 5 + 4
    box = s2["box"]  # the view refits when the structure grows: every node is in sight
    assert all(box["left"] < n["x"] < box["right"] and box["top"] < n["y"] < box["bottom"] for n in nodes2.values())
    changed = max(nodes1, key=lambda k: abs(nodes2[k]["R"] - nodes1[k]["R"]))
    assert abs(nodes2[changed]["R"] - nodes1[changed]["R"]) > 0.1
    assert nodes2[changed]["colour"] != nodes1[changed]["colour"]
    assert nodes2[changed]["colour"] == _rgb(resource_colour(nodes2[changed]["R"]))
    v_changed = max(
        (k for k in edges1 if edges1[k]["V"] is not None),
        key=lambda k: abs(edges2[k]["V"] - edges1[k]["V"]) / max(edges1[k]["V"], 1e-12),
    )
    assert edges2[v_changed]["V"] != edges1[v_changed]["V"]
    assert (edges2[v_changed]["width"] - edges1[v_changed]["width"]) * (
        edges2[v_changed]["V"] - edges1[v_changed]["V"]
    ) > 0

    # 3. click a leaf: its module's time series and status appear
    target = nodes2["RPN2-1"]
    page.mouse.click(target["x"], target["y"])
    page.wait_for_selector("#selected-title", timeout=BROWSER_WAIT_MS)
    assert "RPN2-1" in page.text_content("#selected-title")
    page.wait_for_function(
        "() => { const g = document.querySelector('#timeseries .js-plotly-plot'); return g && g.data && g.data.length === 11; }",
        timeout=BROWSER_WAIT_MS,
    )
    plot = page.evaluate(
        """() => { const g = document.querySelector('#timeseries .js-plotly-plot');
            return {names: g.data.map(d => d.name), n: g.data[0].y.filter(y => y !== null).length,
                    breaks: g.data[0].y.filter(y => y === null).length,
                    titles: g.layout.annotations.map(a => a.text)}; }"""
    )
    assert plot["titles"][:3] == ["S (success)", "V (vessel)", "R (resource)"]
    assert plot["titles"][3].startswith("λ (light): mean of the leaf's 4 photoresistors")  # one-line help
    assert plot["titles"][4].startswith("φ (tilt): 1 − arm's angle from vertical")
    assert set(plot["names"]) == {"RPN2-1", "RPN2-2", "RPN2 R"}
    assert plot["n"] == len(station.history("RPN2")) > 50
    assert plot["breaks"] == 1  # the line breaks where RPN2's telemetry was lost
    status = page.text_content("#status-table")
    for word in ("live", "last seen", "gaps", "restarts", "parent port 1 ← RPN1-1", "RPN2-1: child RPN3"):
        assert word in status, status

    # 4. RPN2's telemetry is lost for a while: it is drawn stale, and its status says so
    s3 = _wait_for_time(page, station, _at(run, 96))
    for n in s3["nodes"]:
        if n["id"].startswith("RPN2"):
            assert "stale" in n["classes"] and n["opacity"] < 0.5, n
        else:
            assert "stale" not in n["classes"] and n["opacity"] == 1.0, n
    assert "stale: RPN2" in page.text_content("#health")
    page.wait_for_function(
        "() => document.getElementById('status-table').textContent.includes('STALE')", timeout=BROWSER_WAIT_MS
    )

    # back to live for the screenshot of the whole plant with a module selected
    _wait_for_time(page, station, _at(run, 115))
    page.wait_for_timeout(700)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)

    # everything came from the dashboard's own server: no CDN, no other host
    base = server.url.rstrip("/")
    assert urls and all(u.startswith(base) for u in urls), [u for u in urls if not u.startswith(base)]
    page.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dashboard_command_serves_a_replay(browser):
    """`vmcbraid station dashboard --replay` as a real process, opened in the browser."""
    port = _free_port()
    log = ROOT / "examples" / "logs" / "growth-station.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vmcbraid",
            "station",
            "dashboard",
            "--replay",
            str(log),
            "--port",
            str(port),
            "--start",
            "1000",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        url = f"http://127.0.0.1:{port}/"

        def page_text() -> str | None:
            try:
                return urllib.request.urlopen(url, timeout=10).read().decode()
            except OSError:
                return None

        html = wait_for(
            page_text,
            what="the dashboard's page",
            check=lambda: proc.poll() is None or pytest.fail(proc.stderr.read().decode()),
        )
        assert "https://" not in html and "cdn" not in html.lower()
        page = browser.new_page()
        page.goto(url)
        # --start past the end holds the last state: 5 modules, 15 nodes, 14 edges
        page.wait_for_function(
            "() => { const el = document.getElementById('plant'); return el && el._cyreg && el._cyreg.cy.nodes().length === 15; }",
            timeout=BROWSER_WAIT_MS,
        )
        assert page.evaluate("() => document.getElementById('plant')._cyreg.cy.edges().length") == 14
        page.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
