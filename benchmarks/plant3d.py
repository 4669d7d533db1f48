"""The plant in space: pose estimation, export and the 3D view's frame rate in Chromium.

    .venv/bin/python benchmarks/plant3d.py

1. estimate_poses for random trees of 100 and 1000 modules (noise-free twin readings),
   without and with the poses' uncertainty;
2. the accuracy of the estimate on 300 random 8-module trees (leans up to 120° in any
   direction, no twist), with the twin's accelerometer noise (0.01 g per axis) on single
   readings and averaged over 8 (the 3D view's default), as tip error per metre of path;
   and how well the uncertainty tells it: the share of modules whose worse tip is within 3
   times its uncertainty, and how many modules more than 10 cm off are flagged
   ill-conditioned (and how many are flagged that are not);
3. vmcbraid export of 500 modules to GLB, OBJ, PLY;
4. the 3D view in headless Chromium (SwiftShader, the browser test's flags): the Plotly
   figure in a dcc.Graph (vmcbraid.views.plant3d, what the 3D tab drew until 2026-12-22) and
   the three.js view (vmcbraid.views.view3d and views/assets/plant3d.js, what it
   draws now) side by side, taking turns so that the machine's other load falls on both
   alike; for 50 modules without and with an environment (a lamp, a shade, the sun) and for
   500 modules with it:
   a. the pipeline, frame after frame over 12 different moments: the server's part (build
      the scene, the figure or frame, its JSON) and the browser's (JSON.parse, Plotly.react
      or the view's show, and waiting until the frame is painted: the next animation frame,
      a timeout (Plotly's picking pass), the WebGL work finished — a one-pixel readPixels —
      and one more animation frame);
   b. the dashboard itself, end to end: a replay of 40 moments, the 3D tab open, the time
      slider clicked to another moment 12 times; from the click (pointerdown) to the new
      picture painted, through the Dash callback, HTTP, dash-renderer and the view.
   Frames per second = 1000 / (ms per update).
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _report import Report, add_json_option, load  # beside this file
from test_poses import path_length, random_world, true_tips
from vmcbraid.model.geometry import Placement
from vmcbraid.telemetry.schema import IterationRecord
from vmcbraid.twin.sun import Sun
from vmcbraid.twin.world import Environment, Lamp, Shade, World
from vmcbraid.views.dashboard3d import head_3d
from vmcbraid.views.export import export_scene
from vmcbraid.views.plant3d import figure_dict
from vmcbraid.views.poses import ILL_CONDITIONED_M, estimate_poses
from vmcbraid.views.scene import build_scene
from vmcbraid.views.view import StationSnapshot

ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"]
ROOM = Environment(
    ambient=0.1,
    lamps={"left": Lamp("left", (-4.0, -1.0, 4.0), 0.8, (1.0, 0.3, -0.4), 70.0)},
    shades={"screen": Shade("screen", (2.5, 0.0, 2.0), (1.0, 0.0, 0.0), (2.0, 2.0), 0.8)},
    sun=Sun(48.2, 16.4, date(2025, 6, 21), time=10.0, utc_offset=2.0),
)
"""The environment of the second 3D-view measurement: a lamp with its beam, a shade, the sun."""
REPORT = Report("plant3d")


def tree(n: int, seed: int = 0, environment: Environment | None = None) -> tuple[World, list[str], dict, dict]:
    rng = np.random.default_rng(seed)
    w = World(environment or Environment())
    w.place(Placement("RPN1", "L0"))
    ids, parents, levels = ["RPN1"], {"RPN1": []}, {"RPN1": "L0"}
    free = [("RPN1", 1), ("RPN1", 2)]
    for k in range(2, n + 1):
        pm, leaf = free.pop(int(rng.integers(len(free))))
        m = f"RPN{k}"
        lv = "L1" if levels[pm] == "L0" else "L2"
        w.place(
            Placement(
                m,
                lv,
                (pm, leaf),
                lean=float(rng.uniform(0, 60)) if rng.random() < 0.3 else 0.0,
                lean_azimuth=float(rng.uniform(-180, 180)),
            )
        )
        ids.append(m)
        parents[m] = [f"{pm}-{leaf}"]
        levels[m] = lv
        free += [(m, 1), (m, 2)]
    return w, ids, parents, levels


def snapshot(w: World, ids: list[str], parents: dict, rng: np.random.Generator, k: int = 1) -> StationSnapshot:
    """Every module's record at moment ``k`` (iteration ``k``, time ``k`` s): random R and V."""
    snap = StationSnapshot(time=float(k))
    for m in ids:
        R = float(rng.uniform(0, 1))
        snap.records[m] = IterationRecord(
            m,
            "b",
            k,
            float(k),
            "x",
            [None] * 3,
            R,
            False,
            [0.1, 0.1],
            [float(x) for x in 10 ** rng.uniform(-3, 0, 2)],
            [R / 2, R / 2],
            0.1,
            [None] * 3,
            [bool(parents[m])] + [False] * 2,
            [False, False],
            accel=w.up(m).tolist(),
        )
        if parents[m]:
            snap.parents[m] = parents[m]
    for m in ids:
        for p in parents[m]:
            pm, _, leaf = p.rpartition("-")
            snap.records[pm].child_connected[int(leaf) - 1] = True
    return snap


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--parts", default="1234", help="which of the parts 1-4 to run (default: 1234)")
    ap.add_argument("--quick", action="store_true", help="fewer trees, moments and clicks (a bounded run)")
    add_json_option(ap)
    args = ap.parse_args()
    parts = args.parts
    REPORT.start("vmcbraid benchmark: the plant in space")
    print(f"system: {platform.system()} {platform.release()}")
    if "1" in parts:
        poses()
    if "2" in parts:
        accuracy(100 if args.quick else 300)
    if "3" in parts:
        export()
    if "4" in parts:
        view(args.quick)
    REPORT.finish(args.json)
    return 0


def poses() -> None:
    print("\n1. pose estimation (estimate_poses, median of 20)")
    for n in (100, 1000):
        w, ids, parents, levels = tree(n)
        acc = {m: w.up(m).tolist() for m in ids}
        times = []
        with_unc = []
        for _ in range(20):
            t = time.perf_counter()
            est = estimate_poses(parents, acc, levels, modules=ids, uncertainty=False)
            times.append(time.perf_counter() - t)
            t = time.perf_counter()
            estimate_poses(parents, acc, levels, modules=ids)
            with_unc.append(time.perf_counter() - t)
        err = float(np.abs(est.tips() - true_tips(w, ids)).max())
        print(
            f"   {n:5d} modules: {1000 * np.median(times):6.1f} ms, with the uncertainty "
            f"{1000 * np.median(with_unc):6.1f} ms   (max tip error noise-free {err:.1e} m)"
        )
        REPORT.add(
            "poses",
            modules=n,
            ms=1000 * np.median(times),
            ms_with_uncertainty=1000 * np.median(with_unc),
            max_tip_error_m=err,
        )


def accuracy(count: int = 300) -> None:
    print(f"\n2. accuracy: tip error per metre of tube path, {count} random 8-module trees, leans <= 120°, no twist")
    rng = np.random.default_rng(7)
    trees = [random_world(rng, 8) for _ in range(count)]
    for noise, label in ((0.01, "single readings, 0.01 g"), (0.01 / np.sqrt(8), "mean of 8 readings")):
        nr = np.random.default_rng(3)
        ratios = []
        off, unc, ill = [], [], []  # per module: its worse tip's error, its uncertainty, flagged
        for w, ids, parents, levels in trees:
            est = estimate_poses(
                parents, {m: (w.up(m) + nr.normal(0, noise, (2, 3))).tolist() for m in ids}, levels, modules=ids
            )
            err = np.linalg.norm(est.tips() - true_tips(w, ids), axis=2)
            for i, m in enumerate(ids):
                ratios.extend(err[i] / path_length(m, parents, levels))
            off.extend(err.max(axis=1))
            unc.extend(est.uncertainty)
            ill.extend(est.ill_conditioned())
        r = np.array(ratios) * 100
        e, u, b = np.array(off), np.array(unc), np.array(ill, dtype=bool)
        far = e > ILL_CONDITIONED_M
        unc_line = (
            f"   {'':26s} the uncertainty: error within 3x it for {100 * np.mean(e <= 3 * u):.1f} % of modules; "
            f"{int(far.sum())} modules more than {100 * ILL_CONDITIONED_M:.0f} cm off, "
            f"{int((far & b).sum())} of them flagged ill-conditioned; {int((b & ~far).sum())} flagged within it"
        )
        REPORT.add(
            "uncertainty",
            readings=label,
            within_3x_share=float(np.mean(e <= 3 * u)),
            off_modules=int(far.sum()),
            off_flagged=int((far & b).sum()),
            flagged_not_off=int((b & ~far).sum()),
            modules=len(e),
        )
        print(
            f"   {label:26s} median {np.median(r):.2f}  p95 {np.percentile(r, 95):.2f}  p99 {np.percentile(r, 99):.2f}  "
            f"max {r.max():.1f} cm/m"
        )
        REPORT.add(
            "accuracy_cm_per_m",
            readings=label,
            trees=count,
            median=np.median(r),
            p95=np.percentile(r, 95),
            p99=np.percentile(r, 99),
            max=r.max(),
        )
        print(unc_line)


def export() -> None:
    print("\n3. export (build the meshes and write the file, median of 3)")
    w, ids, parents, _levels = tree(500, 1)
    snap = snapshot(w, ids, parents, np.random.default_rng(1))
    from vmcbraid.twin.worldlog import WorldState

    scene = build_scene(snap, world=WorldState.of(w, 0.0))
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".glb", ".obj", ".ply"):
            times = []
            for _ in range(3):
                t = time.perf_counter()
                info = export_scene(scene, Path(tmp) / f"p{suffix}")
                times.append(time.perf_counter() - t)
            size = (Path(tmp) / f"p{suffix}").stat().st_size
            print(
                f"   500 modules {suffix}: {np.median(times):5.2f} s  ({info['vertices']} vertices, {size / 1e6:.1f} MB)"
            )
            REPORT.add("export", modules=500, format=suffix, s=np.median(times), vertices=info["vertices"], bytes=size)


CASES = [(50, "no environment", None), (50, "a lamp, a shade, the sun", ROOM), (500, "a lamp, a shade, the sun", ROOM)]
"""Part 4's plants: modules and environment."""
WAYS = {"plotly": "Plotly figure (dcc.Graph)", "three": "three.js view (plant3d.js)"}


def view(quick: bool = False) -> None:
    print(f"\n4. the 3D view in Chromium ({chromium_version()}, SwiftShader): the Plotly figure vs the three.js view")
    print("   ms per update (median), frames/s = 1000 / ms; Plotly figure | three.js view | speed-up")
    for n, env_name, env in CASES:
        big = n > 100
        print(f"   {n} modules, {env_name} (load average before: {load()}):", flush=True)
        if quick:  # the large plant's pipeline only: its dashboard takes minutes to fill its store here
            pipe, dash = pipeline(n, env, moments=4, rounds=1), None if big else dashboard(n, env, clicks=4, rounds=1)
        else:
            pipe, dash = pipeline(n, env, rounds=2 if big else 3), dashboard(n, env, rounds=1 if big else 2)
        for label, key in (
            ("server: scene + figure/frame + JSON", "server"),
            ("browser: parse + draw + painted", "browser"),
            ("pipeline, both", "total"),
        ):
            a, b = pipe["plotly"][key], pipe["three"][key]
            print(f"     {label:42s} {a:6.0f} | {b:6.0f} ms | {a / b:4.1f}x")
        a, b = pipe["plotly"]["total"], pipe["three"]["total"]
        print(f"     {'pipeline frames/s':42s} {1000 / a:6.1f} | {1000 / b:6.1f}")
        print(f"     {'JSON per update (kB)':42s} {pipe['plotly']['kB']:6.0f} | {pipe['three']['kB']:6.0f}")
        if dash is not None:
            (a, a90), (b, b90) = dash["plotly"], dash["three"]
            print(f"     {'dashboard: slider click to painted':42s} {a:6.0f} | {b:6.0f} ms | {a / b:4.1f}x")
            print(f"     {'  (9 in 10 updates within)':42s} {a90:6.0f} | {b90:6.0f} ms")
            print(f"     {'dashboard frames/s':42s} {1000 / a:6.1f} | {1000 / b:6.1f}")
        print(f"     (load average after: {load()})", flush=True)
        for way in WAYS:
            figures = {
                "server_ms": pipe[way]["server"],
                "browser_ms": pipe[way]["browser"],
                "pipeline_ms": pipe[way]["total"],
                "pipeline_frames_per_s": 1000 / pipe[way]["total"],
                "update_kB": pipe[way]["kB"],
            }
            if dash is not None:
                figures.update(
                    dashboard_ms=dash[way][0], dashboard_p90_ms=dash[way][1], dashboard_frames_per_s=1000 / dash[way][0]
                )
            REPORT.add("view", modules=n, environment=env_name, view=way, **figures)


def chromium_version() -> str:
    try:
        out = subprocess.run(["/usr/bin/chromium", "--version"], capture_output=True, text=True, timeout=30).stdout
    except OSError:
        return "chromium"
    return out.split(" built")[0].strip() or "chromium"


SYNC_JS = """
window.__raf = () => new Promise(r => requestAnimationFrame(() => r()));
window.__painted = async (gd) => {
  // the next animation frame (Plotly's WebGL redraw), its picking pass (a timeout), the WebGL
  // work finished (a one-pixel readPixels waits for it), and the frame after that on screen;
  // the three.js view (gd.__plant3d) has drawn already when its show() returns
  await window.__raf(); await new Promise(r => setTimeout(r, 0));
  const s = gd._fullLayout && gd._fullLayout.scene && gd._fullLayout.scene._scene;
  const gl = gd.__plant3d ? gd.__plant3d.gl : (s && s.glplot ? s.glplot.gl : null);
  if (gl) { gl.bindFramebuffer(gl.FRAMEBUFFER, null);
            gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4)); }
  await window.__raf();
};
"""

FRAMES_JS = {
    "plotly": """async ([frames, config]) => {
  const gd = document.getElementById('g'); const out = [];
  for (const f of frames) { const t0 = performance.now(); const d = JSON.parse(f);
    await Plotly.react(gd, d.data, d.layout, config); await window.__painted(gd); out.push(performance.now() - t0); }
  return out; }""",
    "three": """async ([frames, config]) => {
  const gd = document.getElementById('g'); const out = [];
  for (const f of frames) { const t0 = performance.now();
    window.vmcbraid3d.show('g', JSON.parse(f)); await window.__painted(gd); out.push(performance.now() - t0); }
  return out; }""",
}
FIRST_JS = {
    "plotly": "([f, c]) => { const d = JSON.parse(f); return Plotly.newPlot('g', d.data, d.layout, c); }",
    "three": "([f, c]) => { window.vmcbraid3d.show('g', JSON.parse(f)); }",
}
CONFIG = {"plotGlPixelRatio": 1}
"""The Plotly config of the pipeline: the pixel ratio the dashboard asks for on this headless screen."""


def _json(way: str, scene) -> str:
    """An update as the dashboard sends it: the Plotly figure or the three.js view's frame."""
    from plotly.io.json import to_json_plotly

    from vmcbraid.views.view3d import frame_of_figure

    fig = figure_dict(scene)
    return to_json_plotly(fig if way == "plotly" else frame_of_figure(fig))


def pipeline(n: int, env: Environment | None, moments: int = 12, rounds: int = 3) -> dict[str, dict[str, float]]:
    """4a: server and browser ms per frame (medians), the two ways taking turns."""
    import plotly.offline
    from playwright.sync_api import sync_playwright

    from vmcbraid.twin.worldlog import WorldState

    w, ids, parents, _ = tree(n, 2, env)
    world = WorldState.of(w, 0.0)
    snaps = [snapshot(w, ids, parents, np.random.default_rng(100 + k), k + 1) for k in range(moments + 1)]
    server: dict[str, list[float]] = {way: [] for way in WAYS}
    frames: dict[str, list[str]] = {way: [] for way in WAYS}
    for snap in snaps:
        for way in WAYS:
            t = time.perf_counter()
            js = _json(way, build_scene(snap, world=world))
            server[way].append(time.perf_counter() - t)
            frames[way].append(js)
    browser: dict[str, list[float]] = {way: [] for way in WAYS}
    with tempfile.TemporaryDirectory() as tmp, _serve(Path(tmp)) as url, sync_playwright() as p:
        # over HTTP (ES modules do not load from file:), the dashboard's assets beside the page
        shutil.copytree(ASSETS, Path(tmp) / "assets")
        (Path(tmp) / "p.html").write_text(
            "<html><head>"
            + head_3d(lambda f: "/assets/" + f)
            + "<script>"
            + plotly.offline.get_plotlyjs()
            + "</script>"
            "<script>" + SYNC_JS + "</script></head>"
            "<body style='margin:0'><div id='g' style='width:900px;height:640px'></div></body></html>",
            encoding="utf-8",
        )
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        pages = {}
        for way in WAYS:
            page = b.new_page(viewport={"width": 1000, "height": 700})
            page.goto(url + "/p.html", timeout=180_000)
            page.evaluate(FIRST_JS[way], [frames[way][0], CONFIG])
            if way == "three":  # its module loaded
                page.wait_for_function("() => !window.vmcbraid3d.pending", timeout=180_000)
            pages[way] = page
        for _ in range(rounds):
            for way in WAYS:
                pages[way].bring_to_front()
                browser[way] += pages[way].evaluate(FRAMES_JS[way], [frames[way][1:], CONFIG])
        b.close()
    out = {}
    for way in WAYS:
        s_ms = 1000 * statistics.median(server[way][1:])
        b_ms = statistics.median(browser[way])
        out[way] = {"server": s_ms, "browser": b_ms, "total": s_ms + b_ms, "kB": len(frames[way][1]) / 1e3}
    return out


ASSETS = Path(__file__).resolve().parents[1] / "src" / "vmcbraid" / "views" / "assets"


@contextlib.contextmanager
def _serve(folder: Path):
    """``folder`` served on the loopback (a thread); yields its URL."""
    import functools
    import http.server
    import threading

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args: object) -> None:  # no line per request
            pass

    handler = functools.partial(Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        thread.join()


def _replay(n: int, env: Environment | None, moments: int):
    """A replay of ``moments`` seconds of an ``n``-module plant, and its world log."""
    from vmcbraid.twin.worldlog import WorldLog
    from vmcbraid.views.logs import LogEntry
    from vmcbraid.views.replay import RecordedStation

    w, ids, parents, _ = tree(n, 2, env)
    entries = []
    for k in range(1, moments + 1):
        snap = snapshot(w, ids, parents, np.random.default_rng(300 + k), k)
        entries += [LogEntry(float(k), rec, snap.parents.get(m)) for m, rec in snap.records.items()]
    station = RecordedStation(entries)
    station.seek(float(moments))
    log = WorldLog()
    log.observe(w, 0.0)
    return station, log


MEASURE_JS = {
    "plotly": """() => { const gd = document.querySelector('#plant3d .js-plotly-plot');
  window.__update = new Promise(resolve => { let t0 = null;
    document.addEventListener('pointerdown', () => { t0 = performance.now(); }, {capture: true, once: true});
    const done = async () => { gd.removeListener('plotly_afterplot', done); await window.__painted(gd);
                               resolve(performance.now() - t0); };
    gd.on('plotly_afterplot', done); }); }""",
    "three": """() => { const gd = document.getElementById('plant3d');
  window.__update = new Promise(resolve => { let t0 = null;
    document.addEventListener('pointerdown', () => { t0 = performance.now(); }, {capture: true, once: true});
    const done = async () => { gd.removeEventListener('plant3d-drawn', done); await window.__painted(gd);
                               resolve(performance.now() - t0); };
    gd.addEventListener('plant3d-drawn', done); }); }""",
}
READY_JS = {
    "plotly": "() => { const g = document.querySelector('#plant3d .js-plotly-plot');"
    " return g && g._fullData && g._fullData.length > 3; }",
    # and the store of the slider's marks filled (as a few seconds after the tab was opened)
    "three": "() => { const g = document.getElementById('plant3d'); const v = g && g.__plant3d;"
    " const marks = document.querySelectorAll('#plant3d-time .dash-slider-mark').length;"
    " return v && v.frame && v.store && marks && Object.keys(v.store.frames).length === marks; }",
}


def dashboard(n: int, env: Environment | None, clicks: int = 12, rounds: int = 2) -> dict[str, tuple[float, float]]:
    """4b: the dashboard, slider click to the new picture painted (median and 90th percentile
    ms), the two ways taking turns."""
    from playwright.sync_api import sync_playwright

    from vmcbraid.views import dashboard3d
    from vmcbraid.views.dashboard import start_server

    times: dict[str, list[float]] = {way: [] for way in WAYS}
    # the slider snaps to its five marks; every click moves it to another one (two to warm up)
    fractions = [0.25, 0.75] + [0.5, 0.0, 0.75, 0.25, 1.0, 0.5, 0.25, 0.75, 0.0, 1.0, 0.25, 0.5][:clicks]

    def run(browser, way: str) -> None:
        station, log = _replay(n, env, 40)
        dashboard3d.RENDERER = way
        server = start_server(station, host="127.0.0.1", port=0, interval_ms=1000, world_log=log)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        try:
            page.goto(server.url, timeout=180_000)
            page.add_script_tag(content=SYNC_JS)
            page.locator("#plant-view .tab", has_text="3D").click()
            page.wait_for_function(READY_JS[way], timeout=180_000)
            box = page.locator("#plant3d-time").bounding_box()
            assert box is not None
            for k, f in enumerate(fractions):
                page.evaluate(MEASURE_JS[way])
                page.mouse.click(box["x"] + 8 + f * (box["width"] - 16), box["y"] + box["height"] / 2)
                ms = page.evaluate("() => window.__update")
                if k >= 2:
                    times[way].append(ms)
                page.wait_for_timeout(100)
        finally:
            page.close()
            server.stop()

    default = dashboard3d.RENDERER
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        try:
            for _ in range(rounds):
                for way in WAYS:
                    run(b, way)
        finally:
            dashboard3d.RENDERER = default
            b.close()
    return {way: (statistics.median(v), float(np.percentile(v, 90))) for way, v in times.items()}


if __name__ == "__main__":
    sys.exit(main())
