"""The plant in space: pose estimation, export and the 3D view's frame rate in Chromium.

    .venv/bin/python benchmarks/plant3d.py

1. estimate_poses for random trees of 100 and 1000 modules (noise-free twin readings);
2. the accuracy of the estimate on 300 random 8-module trees (leans up to 120° in any
   direction, no twist), with the twin's accelerometer noise (0.01 g per axis) on single
   readings and averaged over 8 (the 3D view's default), as tip error per metre of path;
3. vmcbraid export of 500 modules to GLB, OBJ, PLY;
4. the 3D view of a 50-module plant in headless Chromium (SwiftShader): the figure built by
   the server, then drawn with Plotly.react, frames per second over 20 different moments.
"""

from __future__ import annotations

import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_poses import path_length, random_world, true_tips  # noqa: E402

from vmcbraid.telemetry.schema import IterationRecord  # noqa: E402
from vmcbraid.twin.world import Environment, Placement, World  # noqa: E402
from vmcbraid.views.export import export_scene  # noqa: E402
from vmcbraid.views.plant3d import figure_3d  # noqa: E402
from vmcbraid.views.poses import estimate_poses  # noqa: E402
from vmcbraid.views.scene import build_scene  # noqa: E402
from vmcbraid.views.view import StationSnapshot  # noqa: E402


def tree(n: int, seed: int = 0) -> tuple[World, list[str], dict, dict]:
    rng = np.random.default_rng(seed)
    w = World(Environment())
    w.place(Placement("RPN1", "L0"))
    ids, parents, levels = ["RPN1"], {"RPN1": []}, {"RPN1": "L0"}
    free = [("RPN1", 1), ("RPN1", 2)]
    for k in range(2, n + 1):
        pm, leaf = free.pop(int(rng.integers(len(free))))
        m = f"RPN{k}"
        lv = "L1" if levels[pm] == "L0" else "L2"
        w.place(Placement(m, lv, (pm, leaf), lean=float(rng.uniform(0, 60)) if rng.random() < 0.3 else 0.0,
                          lean_azimuth=float(rng.uniform(-180, 180))))
        ids.append(m); parents[m] = [f"{pm}-{leaf}"]; levels[m] = lv
        free += [(m, 1), (m, 2)]
    return w, ids, parents, levels


def snapshot(w: World, ids: list[str], parents: dict, rng: np.random.Generator) -> StationSnapshot:
    snap = StationSnapshot(time=0.0)
    for m in ids:
        R = float(rng.uniform(0, 1))
        snap.records[m] = IterationRecord(m, "b", 1, 0.0, "x", [None] * 3, R, False, [0.1, 0.1],
                                          [float(x) for x in 10 ** rng.uniform(-3, 0, 2)], [R / 2, R / 2], 0.1, [None] * 3,
                                          [bool(parents[m])] + [False] * 2, [False, False], accel=w.up(m).tolist())
        if parents[m]:
            snap.parents[m] = parents[m]
    for m in ids:
        for p in parents[m]:
            pm, _, leaf = p.rpartition("-")
            snap.records[pm].child_connected[int(leaf) - 1] = True
    return snap


def main() -> int:
    print(f"machine: {platform.machine()}, {platform.processor() or platform.platform()}, Python {platform.python_version()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}\n")
    print("1. pose estimation (estimate_poses, median of 20)")
    for n in (100, 1000):
        w, ids, parents, levels = tree(n)
        acc = {m: w.up(m).tolist() for m in ids}
        times = []
        for _ in range(20):
            t = time.perf_counter()
            est = estimate_poses(parents, acc, levels, modules=ids)
            times.append(time.perf_counter() - t)
        err = float(np.abs(est.tips() - true_tips(w, ids)).max())
        print(f"   {n:5d} modules: {1000 * np.median(times):6.1f} ms   (max tip error noise-free {err:.1e} m)")

    print("\n2. accuracy: tip error per metre of tube path, 300 random 8-module trees, leans <= 120°, no twist")
    rng = np.random.default_rng(7)
    trees = [random_world(rng, 8) for _ in range(300)]
    for noise, label in ((0.01, "single readings, 0.01 g"), (0.01 / np.sqrt(8), "mean of 8 readings")):
        nr = np.random.default_rng(3)
        ratios = []
        for w, ids, parents, levels in trees:
            est = estimate_poses(parents, {m: (w.up(m) + nr.normal(0, noise, (2, 3))).tolist() for m in ids}, levels, modules=ids)
            err = np.linalg.norm(est.tips() - true_tips(w, ids), axis=2)
            for i, m in enumerate(ids):
                ratios.extend(err[i] / path_length(m, parents, levels))
        r = np.array(ratios) * 100
        print(f"   {label:26s} median {np.median(r):.2f}  p95 {np.percentile(r, 95):.2f}  p99 {np.percentile(r, 99):.2f}  "
              f"max {r.max():.1f} cm/m")

    print("\n3. export (build the meshes and write the file, median of 3)")
    w, ids, parents, levels = tree(500, 1)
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
            print(f"   500 modules {suffix}: {np.median(times):5.2f} s  ({info['vertices']} vertices, {size / 1e6:.1f} MB)")

    print("\n4. the 3D view of 50 modules in Chromium (SwiftShader): server figure + Plotly.react per frame")
    w, ids, parents, levels = tree(50, 2)
    frames = []
    build = []
    for k in range(20):
        snap = snapshot(w, ids, parents, np.random.default_rng(100 + k))
        t = time.perf_counter()
        fig = figure_3d(build_scene(snap, world=WorldState.of(w, 0.0)))
        js = fig.to_json()
        build.append(time.perf_counter() - t)
        frames.append(js)
    print(f"   server: build scene + figure + JSON {1000 * np.median(build):.0f} ms per frame ({len(frames[0]) / 1e3:.0f} kB)")
    from playwright.sync_api import sync_playwright
    import plotly.offline

    args = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"]
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        page_file = Path(tmp) / "p.html"
        page_file.write_text("<html><head><script>" + plotly.offline.get_plotlyjs() + "</script></head>"
                             "<body><div id='g' style='width:900px;height:640px'></div></body></html>", encoding="utf-8")
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=args)
        page = b.new_page(viewport={"width": 1000, "height": 700})
        page.goto(page_file.as_uri())
        page.evaluate("(f) => { const d = JSON.parse(f); return Plotly.newPlot('g', d.data, d.layout); }", frames[0])
        ms = page.evaluate("""async (frames) => { const t0 = performance.now();
            for (const f of frames) { const d = JSON.parse(f); await Plotly.react('g', d.data, d.layout);
              await new Promise(r => requestAnimationFrame(() => r())); }
            return (performance.now() - t0) / frames.length; }""", frames)
        b.close()
    total = ms + 1000 * float(np.median(build))
    print(f"   browser: Plotly.react + paint {ms:.0f} ms per frame; with the server's part {total:.0f} ms: {1000 / total:.1f} frames/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
