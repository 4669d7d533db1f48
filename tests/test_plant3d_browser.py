"""The dashboard's 3D tab in a real headless Chromium with software WebGL (SwiftShader).

A twin run of the interactive-growth scenario (RPN3 bent over by 120° at 1800 s) is
replayed with its world log; the test opens the 3D tab, checks what Plotly draws (tubes,
markers, the suggestion, the lamp), that the bent branch hangs down, moves the time slider
back before the bend, switches the poses to the accelerometers, clicks through to a
module's time series, downloads a GLB, and takes screenshots (test-artifacts/plant3d-*.png).
A second test feeds the tab live from a running twin (its world log in memory).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import trimesh
from playwright.sync_api import Page, sync_playwright

from conftest import ARTIFACTS, BROWSER_WAIT_MS, ROOT
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.scenario import load_scenario
from vmcbraid.views.dashboard import start_server
from vmcbraid.views.replay import RecordedStation
from vmcbraid.views.run import load_run
from vmcbraid.views.timefmt import clock_text
from vmcbraid.views.twinview import TwinStationView

ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

FIGURE = """() => { const e = document.getElementById('plant3d'); const v = e && e.__plant3d;
  const st = v && v.state(); if (!st || !st.names.length) return null;
  return Object.assign(st, {caption: document.getElementById('plant3d-caption').textContent,
                            seconds: (document.getElementById('plant3d-clock') || {}).title}); }"""
"""What the 3D view draws (``plant3d.js``'s ``state()``: object names and kinds, the markers'
ids and positions, the tubes' values per vertex, the see-through objects, the labels drawn
over the canvas, the legend, the pixel ratio, the frame's key), the caption and the camera."""


SCREEN = """(node) => { const v = document.getElementById('plant3d').__plant3d;
  const o = v.objects.find(o => o.kind === 'points' && o.spec.name === 'modules and leaves');
  const i = o.spec.customdata.indexOf(node); const b = v.canvas.getBoundingClientRect();
  const s = v.project([o.pos[3 * i], o.pos[3 * i + 1], o.pos[3 * i + 2]]);
  return [b.left + s[0], b.top + s[1]]; }"""
"""Where a node's marker is on the page (x, y), as the view projects it."""


def _node(fig: dict, node: str) -> tuple[float, float, float]:
    k = fig["ids"].index(node)
    return fig["x"][k], fig["y"][k], fig["z"][k]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ig3d")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "vmcbraid",
            "twin",
            "run",
            str(ROOT / "examples" / "scenarios" / "interactive-growth.toml"),
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=ARGS)
        yield b
        b.close()


def _wait_caption(page: Page, text: str) -> dict:
    page.wait_for_function(
        "(t) => { const c = document.getElementById('plant3d-caption');"
        " const v = document.getElementById('plant3d').__plant3d;"
        " return c && c.textContent.includes(t) && v && v.frame; }",
        arg=text,
        timeout=BROWSER_WAIT_MS,
    )
    page.wait_for_timeout(800)
    return page.evaluate(FIGURE)


def test_the_3d_tab_shows_the_bent_branch_replayed(run_dir, browser, tmp_path):
    run = load_run(run_dir)
    station = RecordedStation(run.entries)
    station.seek(run.end)
    server = start_server(station, host="127.0.0.1", port=0, interval_ms=400, world_log=run.world)
    page = browser.new_page(viewport={"width": 1500, "height": 1000}, accept_downloads=True)
    urls: list[str] = []
    page.on("request", lambda r: urls.append(r.url))
    try:
        page.goto(server.url)
        page.wait_for_selector("#plant-view")
        page.locator("#plant-view .tab", has_text="3D").click()
        fig = _wait_caption(page, "poses from the twin's world")
        assert "mesh" in fig["types"] and fig["vertices"] > 0
        assert {"RPN1", "RPN2-1", "RPN3", "RPN4-2"} <= set(fig["ids"])
        assert any(n and n.startswith("suggested: ") for n in fig["names"])
        # the tubes' R, one value per vertex, on the R scale; the suggestion's label drawn as SVG
        assert len(fig["intensity"]) == fig["vertices"] and 0.0 <= min(fig["intensity"]) <= max(fig["intensity"]) <= 1.0
        assert any(t.startswith("★ RPN4-2 ") and t.endswith("%") for t in fig["labels"]), fig["labels"]
        # the WebGL canvas at the screen's pixel ratio; only the lamp's beam is see-through
        assert fig["ratio"] == fig["screen"] == 1
        assert fig["transparent"] == ["beam left"], fig["transparent"]
        assert any(n and n.startswith("lamp left") for n in fig["names"])
        # RPN3 is bent over by 120°: both its leaf tips hang below its base
        base = _node(fig, "RPN3")
        assert _node(fig, "RPN3-1")[2] < base[2] - 0.1 and _node(fig, "RPN3-2")[2] < base[2] - 0.1
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "plant3d-front.png"))
        assert "shades" not in " ".join(n or "" for n in fig["names"])  # this run has none
        assert fig["legend"][0].startswith("suggested: ") and any(n.startswith("lamp left") for n in fig["legend"])
        # hover over a leaf: its text (R_out, V) in the hover box
        leaf = page.evaluate(SCREEN, "RPN4-2")
        page.mouse.move(leaf[0], leaf[1])
        page.wait_for_function(
            "() => { const h = document.querySelector('#plant3d .plant3d-hover');"
            " return h && h.style.display === 'block' && h.textContent.startsWith('RPN4-2'); }",
            timeout=BROWSER_WAIT_MS,
        )
        assert "R_out" in page.text_content("#plant3d .plant3d-hover")
        # the legend hides and shows the lamp
        lamp = next(n for n in fig["names"] if n and n.startswith("lamp left"))
        page.locator("#plant3d .plant3d-legend-item", has_text="lamp left").click()
        assert lamp not in page.evaluate(FIGURE)["drawn"]
        page.locator("#plant3d .plant3d-legend-item", has_text="lamp left").click()
        assert lamp in page.evaluate(FIGURE)["drawn"]
        # orbit: drag to look from the side, where the bend is plain to see
        box = page.locator("#plant3d canvas").bounding_box()
        assert box is not None
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] / 2 - 200, box["y"] + box["height"] / 2, steps=5)
        page.mouse.up()
        turned = page.evaluate(FIGURE)["camera"]
        assert abs(turned["azimuth"] - fig["camera"]["azimuth"]) > 1.0, (turned, fig["camera"])
        page.wait_for_timeout(300)
        page.screenshot(path=str(ARTIFACTS / "plant3d-side.png"))

        # the time slider: back before the bend (at 28:20 of run time), follow switches off
        span = run.end - run.start
        _set_slider(page, (1700.0 - run.start) / span)
        page.wait_for_function(
            "() => !document.querySelector('#plant3d-follow input').checked", timeout=BROWSER_WAIT_MS
        )
        page.wait_for_function(
            "() => { const c = document.getElementById('plant3d-clock'); return c && c.textContent < 'run time 30:00'; }",
            timeout=BROWSER_WAIT_MS,
        )
        page.wait_for_timeout(800)
        fig2 = page.evaluate(FIGURE)
        assert fig2["camera"] == turned  # a new moment keeps the camera
        # the caption reads as the header's clock, the seconds in its tooltip
        clock = fig2["caption"].split(" · ")[0]
        t_shown = float(fig2["seconds"].split(" s since the run's start")[0])
        assert clock == f"run time {clock_text(t_shown)}", (clock, fig2["seconds"])
        assert t_shown < 1800.0 and "RPN4" not in fig2["ids"]
        base = _node(fig2, "RPN3")
        assert _node(fig2, "RPN3-1")[2] > base[2] and _node(fig2, "RPN3-2")[2] > base[2]  # upright before the bend

        # scrubbing from the browser's store of the slider's marks: with the server's answers
        # held back, a click on another mark draws its moment and its clock at once
        marks = page.evaluate("() => Array.from(document.querySelectorAll('#plant3d-time .dash-slider-mark')).length")
        page.wait_for_function(
            "(n) => { const v = document.getElementById('plant3d').__plant3d;"
            " return v.store && Object.keys(v.store.frames).length === n; }",
            arg=marks,
            timeout=BROWSER_WAIT_MS,
        )
        held: list = []
        holding = [True]
        page.route(
            lambda url: "_dash-update-component" in url,
            lambda route: held.append(route) if holding[0] else route.continue_(),
        )
        try:
            _set_slider(page, 0.0)
            page.wait_for_function(
                "(k) => { const v = document.getElementById('plant3d').__plant3d;"
                " return v.frame.key[0] !== k && v.frame.key[0] < k; }",
                arg=fig2["key"][0],
                timeout=BROWSER_WAIT_MS,
            )
            early = page.evaluate(FIGURE)
            assert early["caption"].split(" · ")[0] < fig2["caption"].split(" · ")[0], (
                early["caption"],
                fig2["caption"],
            )
            for _ in range(BROWSER_WAIT_MS // 100):  # the move goes to the server too (follow, the slider's end)
                if held:
                    break
                page.wait_for_timeout(100)
            assert held, "the slider's move never reached the server"
        finally:
            holding[0] = False
            for route in held:
                route.continue_()
            page.unroute_all()

        # poses from the accelerometers: the same bend (within the documented error)
        page.get_by_text("accelerometers").click()
        page.get_by_text(" follow").click()
        fig3 = _wait_caption(page, "accelerometers")
        for node in ("RPN3-1", "RPN3-2", "RPN4-2"):
            a, b = _node(fig, node), _node(fig3, node)
            assert sum((p - q) ** 2 for p, q in zip(a, b)) ** 0.5 < 0.03 * 2.5, node

        # click-through: a click on a leaf marker shows the module's time series, as in the graph
        page.evaluate(FIGURE)  # the camera back where the test left it: a person's click on RPN3-2
        at = page.evaluate(SCREEN, "RPN3-2")
        page.mouse.click(at[0], at[1])
        page.wait_for_function(
            "() => { const t = document.getElementById('selected-title'); return t && t.textContent.includes('RPN3-2'); }",
            timeout=BROWSER_WAIT_MS,
        )
        page.wait_for_function(
            "() => { const g = document.querySelector('#timeseries .js-plotly-plot'); return g && g.data && g.data.length === 11; }",
            timeout=BROWSER_WAIT_MS,
        )

        # download the structure as GLB
        with page.expect_download(timeout=BROWSER_WAIT_MS) as dl:
            page.click("#plant3d-download-button")
        path = tmp_path / "plant.glb"
        dl.value.save_as(path)
        back = trimesh.load(path)
        assert sorted(back.geometry) == ["RPN1", "RPN2", "RPN3", "RPN4"]
        page.screenshot(path=str(ARTIFACTS / "plant3d-dashboard.png"), full_page=True)
        base_url = server.url.rstrip("/")
        assert urls and all(u.startswith(base_url) for u in urls), [u for u in urls if not u.startswith(base_url)]
    finally:
        page.close()
        server.stop()


def _set_slider(page: Page, fraction: float) -> None:
    """Click the slider's track at ``fraction`` of its width (a person's click)."""
    box = page.locator("#plant3d-time").bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + 8 + fraction * (box["width"] - 16), box["y"] + box["height"] / 2)


def test_the_3d_tab_follows_a_live_twin(browser):
    sc = load_scenario(ROOT / "examples" / "scenarios" / "interactive-growth.toml")
    view = TwinStationView(stale_after=10.0)
    twin = Twin(sc, on_record=view.record)
    stop = threading.Event()

    def sync(_t: float) -> None:
        view.update(
            twin.clock.now(),
            {m.id: [str(p) for p in m.parents] for m in twin.structure if m.parents},
            set(twin.modules),
        )

    runner = threading.Thread(
        target=twin.run, kwargs={"speed": 200.0, "stop": stop, "progress": sync, "progress_every": 0.1}
    )
    server = start_server(view, host="127.0.0.1", port=0, interval_ms=300, world_log=twin.world_log)
    runner.start()
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    try:
        page.goto(server.url)
        page.locator("#plant-view .tab", has_text="3D").click()
        # after the bend at 1800 s (9 s real): RPN3's tips hang below its base, live
        page.wait_for_function(
            """() => { const v = document.getElementById('plant3d').__plant3d; const n = v && v.state();
            if (!n) return false; const k = n.ids.indexOf('RPN3'), a = n.ids.indexOf('RPN3-1');
            return k >= 0 && a >= 0 && n.z[a] < n.z[k] - 0.1; }""",
            timeout=BROWSER_WAIT_MS,
        )
        fig = page.evaluate(FIGURE)
        assert "the twin's world" in fig["caption"]
        page.screenshot(path=str(ARTIFACTS / "plant3d-live.png"))
    finally:
        page.close()
        stop.set()
        runner.join(timeout=10)
        server.stop()
        twin.close()
