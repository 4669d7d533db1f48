"""`vmcbraid export`: meshes that trimesh reads back (modules, vertices, bounds, z up), the
structure graph in networkx, the twin's world log, clear errors; one export rendered to PNG."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import trimesh

from conftest import ARTIFACTS, ROOT, VMCBRAID
from vmcbraid.twin.worldlog import WORLD_FILE, WorldLog
from vmcbraid.views.export import Z_UP_TO_Y_UP
from vmcbraid.views.mesh import sphere_counts, tube_counts
from vmcbraid.views.run import load_run

# every test runs the twin or exports a run's meshes: left out of make test-fast
pytestmark = pytest.mark.slow


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*VMCBRAID, *map(str, args)], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """The interactive-growth scenario (RPN3 bent over by 120° at 1800 s) with --out."""
    out = tmp_path_factory.mktemp("ig")
    p = cli("twin", "run", ROOT / "examples" / "scenarios" / "interactive-growth.toml", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    return out


def test_the_twin_writes_its_world_log_and_it_reads_back(run_dir):
    log = WorldLog.load(run_dir / WORLD_FILE)
    states = log.states
    assert [len(s.placements) for s in states] == [1, 2, 3, 3, 4]  # start, +RPN2, +RPN3, the tilt, +RPN4
    bent = log.at(1900.0)
    assert {p.id: p.lean for p in bent.placements}["RPN3"] == 120.0
    assert {p.id: p.lean for p in log.at(1700.0).placements}["RPN3"] == 0.0
    assert [lp.id for lp in bent.lamps] == ["left"]


BOTH_WIRINGS = """
format = "vmcbraid.scenario"
version = 1
duration = 4.0
seed = 3
[constants]
l_max = 4
wait_min = 0.2
wait_max = 0.4
[environment]
ambient = 0.2
[environment.sun]
latitude = 48.21
longitude = 16.37
date = 2024-06-21
time = "06:00"
speed = 3600.0
[[module]]
id = "RPN1"
level = "L0"
[[event]]
at = 1.5
action = "add_module"
id = "RPN2"
level = "L1"
parent = "RPN1-1"
[[event]]
at = 2.5
action = "tilt"
module = "RPN2"
lean = 90.0
"""


@pytest.mark.parametrize(
    "wiring", ["fast", pytest.param("faithful", marks=[pytest.mark.slow, pytest.mark.timeout(120)])]
)
def test_both_wirings_write_the_world_log_on_their_own_clock(wiring, tmp_path):
    from vmcbraid.twin.engine import Twin
    from vmcbraid.twin.runfiles import open_run_files
    from vmcbraid.twin.scenario import parse_scenario

    sc = parse_scenario(BOTH_WIRINGS, "both.toml")
    took_effect = []  # the run's time right after each event (its world state written by then)
    twin = Twin(sc, open_run_files(sc, tmp_path), wiring=wiring, on_event=lambda ev, r: took_effect.append(twin.now()))
    try:
        # the world's clock is the back end's: the sun stands where it stands at the run's time
        assert twin.world.clock is not None
        t0, clock, t1 = twin.now(), twin.world.clock(), twin.now()
        assert t0 <= clock <= t1
        twin.run()
        sun = twin.scenario.environment.sun
        before = twin.world.clock() // sun.step() * sun.step()
        twin.world.light("RPN1")  # the faithful mode's clock is the wall's: it may cross a step meanwhile
        after = twin.world.clock() // sun.step() * sun.step()
        assert before - 1e-9 <= twin.world.sun_time() <= after + 1e-9
        assert twin.world.sun_time() >= 3.0  # the sun moved with the run (one step is 1/60 s here)
    finally:
        twin.close()
    log = WorldLog.load(tmp_path / WORLD_FILE)
    states = log.states
    assert [len(s.placements) for s in states] == [1, 2, 2]  # start, +RPN2, the tilt
    assert [{p.id: p.lean for p in s.placements}.get("RPN2") for s in states] == [None, 0.0, 90.0]
    assert states[0].time < 0.5 and states[0].sun is not None and states[0].sun.speed == 3600.0
    # times are the run's clock: virtual exactly at the events, real at or after them (as late as
    # the run took to get there: the world state is written before the event's on_event)
    assert [e.at for e in sc.events] == [1.5, 2.5] and len(took_effect) == 2
    assert all(e.at <= s.time <= t for e, s, t in zip(sc.events, states[1:], took_effect, strict=True))
    if wiring == "fast":
        assert [s.time for s in states] == [0.0, 1.5, 2.5]
    assert twin.world_log.states == states  # the file holds what the run kept in memory


def test_a_broken_world_log_is_one_error(run_dir, tmp_path):
    bad = tmp_path / "world.jsonl"
    bad.write_text(
        '{"format": "vmcbraid.world", "version": 1}\n{"time": 1.0, "modules": [{"id": "A"}]}\n', encoding="utf-8"
    )
    p = cli("export", run_dir, "--at", "0", "-o", tmp_path / "x.glb", "--world", bad)
    assert (
        p.returncode == 2 and p.stderr.count("\n") == 1 and "world.jsonl:2" in p.stderr and "Traceback" not in p.stderr
    )


@pytest.mark.parametrize("suffix", [".glb", ".obj", ".ply"])
def test_export_mesh_reads_back_with_its_modules_vertices_and_bounds(run_dir, tmp_path, suffix):
    out = tmp_path / f"plant{suffix}"
    p = cli("export", run_dir, "--at", "2999", "-o", out)
    assert p.returncode == 0, p.stderr
    assert "4 modules" in p.stdout
    run = load_run(run_dir)
    scene = run.scene(run.time_of(2999))
    seg = scene.segments()
    tv, _ = tube_counts(16)
    sv, _ = sphere_counts()
    per_module = 3 * tv + 3 * sv
    lo = np.min(np.concatenate([seg["a"], seg["b"]]), axis=0)
    hi = np.max(np.concatenate([seg["a"], seg["b"]]), axis=0)
    if suffix == ".glb":
        back = trimesh.load(out)
        assert sorted(back.geometry) == ["RPN1", "RPN2", "RPN3", "RPN4"]
        assert all(len(g.vertices) == per_module for g in back.geometry.values())
        # the file's root node turns z-up into glTF's y-up; undo it to compare
        pts = np.concatenate(
            [trimesh.transform_points(back.geometry[n].vertices, back.graph[n][0]) for n in back.geometry]
        )
        pts = trimesh.transform_points(pts, np.linalg.inv(Z_UP_TO_Y_UP))
        assert back.bounds[1][1] == pytest.approx(pts[:, 2].max())  # y up in the file
    else:
        back = trimesh.load(out, process=False)
        pts = np.asarray(back.vertices)
        assert len(pts) == 4 * per_module
        if suffix == ".obj":
            assert [line.split()[1] for line in out.read_text().splitlines() if line.startswith("o ")] == [
                "RPN1",
                "RPN2",
                "RPN3",
                "RPN4",
            ]
        assert back.visual.kind == "vertex"
    # metres, z up: the root's base on the floor, bounds = tube ends plus at most a node's radius
    assert pts[:, 2].min() == pytest.approx(lo[2], abs=1e-6) == pytest.approx(0.0)
    assert np.all(pts.min(axis=0) >= lo - 0.07) and np.all(pts.max(axis=0) <= hi + 0.07)
    assert np.all(pts.min(axis=0) <= lo + 0.07) and np.all(pts.max(axis=0) >= hi - 0.07)
    assert hi[2] > 1.5  # four modules stand higher than 1.5 m


def test_export_with_lamps_and_shades_and_render_it(run_dir, tmp_path):
    out = tmp_path / "plant.glb"
    p = cli("export", run_dir, "--at", "1900", "-o", out, "--environment")
    assert p.returncode == 0, p.stderr
    back = trimesh.load(out)
    assert sorted(back.geometry) == ["RPN1", "RPN2", "RPN3", "lamp left"]
    # RPN3 is bent over: its tips hang below its fork, in the file too (z = -glTF z... back to z up)
    g = back.geometry["RPN3"]
    pts = trimesh.transform_points(
        trimesh.transform_points(g.vertices, back.graph["RPN3"][0]), np.linalg.inv(Z_UP_TO_Y_UP)
    )
    assert pts[:, 2].min() < pts[0, 2] - 0.15
    _render(back, ARTIFACTS / "export-glb.png")


def _render(back: trimesh.Scene, png: Path) -> None:
    """Draw the file as trimesh read it (independent of the exporter's own arrays), with matplotlib."""
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot(projection="3d")
    allp = []
    for name, geom in back.geometry.items():
        pts = trimesh.transform_points(
            trimesh.transform_points(geom.vertices, back.graph[name][0]), np.linalg.inv(Z_UP_TO_Y_UP)
        )
        allp.append(pts)
        ax.add_collection3d(
            Poly3DCollection(
                pts[geom.faces], facecolors=geom.visual.vertex_colors[geom.faces[:, 0]] / 255.0, edgecolors="none"
            )
        )
    p = np.concatenate(allp)
    c, r = (p.min(0) + p.max(0)) / 2, (p.max(0) - p.min(0)).max() / 2
    ax.set(
        xlim=(c[0] - r, c[0] + r),
        ylim=(c[1] - r, c[1] + r),
        zlim=(0, 2 * r),
        xlabel="x (m)",
        ylabel="y (m)",
        zlabel="z (m)",
    )
    ax.view_init(elev=20, azim=-60)
    png.parent.mkdir(exist_ok=True)
    fig.savefig(png)
    assert png.stat().st_size > 10_000


def test_export_graph_for_networkx(run_dir, tmp_path):
    for suffix in (".graphml", ".json"):
        out = tmp_path / f"plant{suffix}"
        p = cli("export", run_dir, "--at", "end", "-o", out)
        assert p.returncode == 0, p.stderr
        g = nx.read_graphml(out) if suffix == ".graphml" else nx.node_link_graph(json.loads(out.read_text()))
        assert g.is_directed() and g.number_of_nodes() == 12 and g.number_of_edges() == 4 * 2 + 3
        plugs = sorted((u, v) for u, v, d in g.edges(data=True) if d["kind"] == "plug")
        assert sorted(v for _, v in plugs) == ["RPN2", "RPN3", "RPN4"]
        assert sum(1 for _, d in g.nodes(data=True) if d.get("suggested")) == 1
        assert nx.is_directed_acyclic_graph(g) and g.nodes["RPN1"]["level"] == "L0"


def test_export_from_a_station_csv_estimates_poses_from_the_accelerometers(tmp_path):
    out = tmp_path / "plant.ply"
    p = cli("export", ROOT / "examples" / "logs" / "growth-station.csv", "--at", "100", "-o", out)
    assert p.returncode == 0, p.stderr
    assert "poses from the accelerometers" in p.stdout
    back = trimesh.load(out, process=False)
    per = 3 * tube_counts(16)[0] + 3 * sphere_counts()[0]
    assert len(back.vertices) % per == 0 and len(back.vertices) // per == int(p.stdout.split(": ")[1].split()[0]) >= 4
    assert -0.06 < back.bounds[0][2] <= 0.0  # the root stands on the floor (a leaning tube's rim dips by its radius)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--at", "5000"], ["--at", "5000 s is outside the run", "since its first record"]),
        (["--at", "-3"], ["--at", "a time of 0 or more"]),
        (["--at", "soon"], ["--at", "expected seconds"]),
        (["--at", "99:99"], ["--at", "the seconds of '99:99' must be below 60"]),
    ],
)
def test_a_time_outside_the_run_is_one_clear_error(run_dir, tmp_path, args, words):
    p = cli("export", run_dir, *args, "-o", tmp_path / "x.glb")
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.startswith("vmcbraid: error: ") and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    for w in words:
        assert w in p.stderr
    assert not (tmp_path / "x.glb").exists()


def test_bad_output_and_missing_run_are_clear_errors(run_dir, tmp_path):
    p = cli("export", run_dir, "--at", "10", "-o", tmp_path / "x.stl")
    assert p.returncode == 2 and "-o: unknown output format '.stl'" in p.stderr
    p = cli("export", tmp_path / "nothing", "--at", "10", "-o", tmp_path / "x.glb")
    assert p.returncode == 2 and "no such file or folder" in p.stderr
    p = cli("export", tmp_path, "--at", "10", "-o", tmp_path / "x.glb")
    assert p.returncode == 2 and "no station.csv and no module CSV" in p.stderr
