"""The demo's live dashboard in a real headless Chromium, fed by a running twin.

The interactive-growth scenario runs in a thread at 150x (virtual seconds per second); its
modules publish over ZeroMQ to the station aggregator on loopback, as in ``vmcbraid demo``
(and, in a second test, into the in-process view of ``demo --in-process``). The browser must
show the structure grow (the modules the twin added appear) and star one leaf.
"""

from __future__ import annotations

import shutil
import threading

import pytest
from playwright.sync_api import sync_playwright

from conftest import BROWSER_WAIT_MS, ROOT
from vmcbraid.cli._twinstation import open_twin_station
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.runfiles import connectivity_toml, open_run_files
from vmcbraid.twin.scenario import load_scenario
from vmcbraid.views.dashboard import start_server

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

NODES = """() => {
  const reg = document.getElementById('plant') && document.getElementById('plant')._cyreg;
  if (!reg) return [];
  return reg.cy.nodes().map(n => ({id: n.id(), module: n.data('module'), classes: n.classes()}));
}"""


@pytest.mark.parametrize("prefer_station", [True, False], ids=["station", "in-process"])
def test_dashboard_shows_the_twin_growing(tmp_path, prefer_station):
    sc = load_scenario(ROOT / "examples" / "scenarios" / "interactive-growth.toml")
    conn = tmp_path / "connectivity.toml"
    station = open_twin_station(
        10.0, str(tmp_path), conn, connectivity_toml({m.id: m.parents for m in sc.modules}), prefer_station
    )
    assert station.kind == ("station" if prefer_station else "in-process")
    view = station.view
    twin = Twin(
        sc, open_run_files(sc, None, conn), publisher_factory=station.publisher_factory, on_record=station.on_record
    )
    stop = threading.Event()

    def sync(_t: float) -> None:
        if station.kind != "station":
            view.update(
                twin.clock.now(),
                {m.id: [str(p) for p in m.parents] for m in twin.structure if m.parents},
                set(twin.modules),
            )

    runner = threading.Thread(
        target=twin.run, kwargs={"speed": 150.0, "stop": stop, "progress": sync, "progress_every": 0.1}
    )
    server = start_server(view, host="127.0.0.1", port=0, interval_ms=300)
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    runner.start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=chromium, args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
            )
            page = browser.new_page()
            page.goto(server.url)
            # phase C (from 1200 s virtual, 8 s real): RPN3 is on the plant
            page.wait_for_function(
                "() => { const r = document.getElementById('plant') && document.getElementById('plant')._cyreg;"
                " return !!r && r.cy.nodes().some(n => n.data('module') === 'RPN3'); }",
                timeout=BROWSER_WAIT_MS,
            )
            nodes = page.evaluate(NODES)
            modules = {n["module"] for n in nodes}
            assert {"RPN1", "RPN2", "RPN3"} <= modules
            starred = [n for n in nodes if "suggested" in n["classes"]]
            assert len(starred) == 1 and starred[0]["module"] in modules
            browser.close()
    finally:
        stop.set()
        runner.join(timeout=10)
        server.stop()
        twin.close()
        station.close()
