"""The 3D view's figure (vmcbraid.views.plant3d) without a browser: what it draws, in the form
that keeps the redraw cheap (docs/performance.md, "The plant in space").

The browser test (tests/test_plant3d_browser.py) checks the same figure drawn by Plotly in
Chromium; here the figure's data is checked against the scene it shows.
"""

from __future__ import annotations

import base64
import json
from datetime import date

import numpy as np
import plotly.graph_objects as go
import pytest
from plotly.io.json import to_json_plotly

from vmcbraid.model.geometry import Placement
from vmcbraid.telemetry.health import ModuleStatus
from vmcbraid.telemetry.schema import IterationRecord
from vmcbraid.twin.sun import Sun
from vmcbraid.twin.world import Environment, Lamp, Shade, World
from vmcbraid.twin.worldlog import WorldState
from vmcbraid.views import plant3d
from vmcbraid.views.plant import resource_colour
from vmcbraid.views.plant3d import NO_DATA, SIDES, figure_3d, figure_dict, plant_mesh
from vmcbraid.views.scene import build_scene
from vmcbraid.views.view import StationSnapshot

ROOM = Environment(
    ambient=0.1,
    lamps={"left": Lamp("left", (-1.5, 0.0, 2.0), 0.8, (1.0, 0.0, -0.5), 70.0)},
    shades={"screen": Shade("screen", (1.5, 0.0, 1.0), (1.0, 0.0, 0.0), (1.0, 1.0), 0.8)},
    sun=Sun(48.2, 16.4, date(2025, 6, 21), time=10.0, utc_offset=2.0),
)


def _world(
    n: int = 7, seed: int = 3, environment: Environment | None = None
) -> tuple[World, list[str], dict[str, list[str]]]:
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
            Placement(m, lv, (pm, leaf), lean=float(rng.uniform(0, 90)), lean_azimuth=float(rng.uniform(-180, 180)))
        )
        ids.append(m)
        parents[m] = [f"{pm}-{leaf}"]
        levels[m] = lv
        free += [(m, 1), (m, 2)]
    return w, ids, parents


def _snapshot(
    w: World,
    ids: list[str],
    parents: dict[str, list[str]],
    seed: int,
    *,
    no_data: str | None = None,
    stale: str | None = None,
) -> StationSnapshot:
    """Every module's record with random R and V (``no_data``: that module has no record yet)."""
    rng = np.random.default_rng(seed)
    snap = StationSnapshot(time=float(seed))
    for m in ids:
        if m == no_data:
            continue
        R = float(rng.uniform(0, 1))
        snap.records[m] = IterationRecord(
            m,
            "b",
            seed,
            float(seed),
            "x",
            [None],
            R,
            not parents[m],
            [0.1, 0.1],
            [float(x) for x in 10 ** rng.uniform(-3, 0, 2)],
            [R / 2, R / 3],
            0.1,
            [None],
            [bool(parents[m])],
            [False, False],
            accel=w.up(m).tolist(),
        )
        snap.status[m] = ModuleStatus(m, 0.0, stale=m == stale)
    for m in ids:
        if parents[m]:
            snap.parents[m] = parents[m]
            pm, _, leaf = parents[m][0].rpartition("-")
            if pm in snap.records:
                snap.records[pm].child_connected[int(leaf) - 1] = True
    return snap


def _decode(a) -> np.ndarray:
    """A trace's array as numpy (a Plotly typed array or a list)."""
    if isinstance(a, dict):
        return np.frombuffer(base64.b64decode(a["bdata"]), dtype="<" + a["dtype"])
    return np.asarray(a, dtype=float)


def _trace(fig: dict, name: str) -> dict:
    return next(t for t in fig["data"] if t.get("name") == name)


def test_the_figure_is_a_valid_plotly_figure_with_everything_the_view_shows():
    w, ids, parents = _world(environment=ROOM)
    scene = build_scene(_snapshot(w, ids, parents, 1, stale="RPN5", no_data="RPN7"), world=WorldState.of(w, 0.0))
    fig = figure_dict(scene, title="t")
    go.Figure(fig)  # plotly's validators reject any property or value it does not know
    names = [t.get("name") or "" for t in fig["data"]]
    sug = scene.suggestion
    assert sug is not None
    assert {"modules", "stale modules", "modules and leaves", f"suggested: {sug.port}", "R scale"} <= set(names)
    assert any(n.startswith("lamp left: intensity 0.8, beam 70°") for n in names)
    assert any(n.startswith("shades (1)") for n in names) and any(n.startswith("sun ") for n in names)
    assert any(n == "beam left" for n in names)
    nodes = _trace(fig, "modules and leaves")
    assert nodes["customdata"] == [x for m in ids for x in (m, f"{m}-1", f"{m}-2")]
    k = ids.index("RPN7")
    assert nodes["marker"]["color"][3 * k] == NO_DATA and "no data yet" in nodes["text"][3 * k]
    # the suggestion's label is an annotation above its leaf's marker
    label = f"★ {sug.port} {100 * sug.share:.0f}%"
    ann = fig["layout"]["scene"]["annotations"]
    assert [a["text"] for a in ann] == [label, "lamp left"]  # and the lamp's name over its marker
    p = nodes["customdata"].index(sug.port)
    xyz = [_decode(nodes[c])[p] for c in "xyz"]
    assert [ann[0][c] for c in "xyz"] == pytest.approx(xyz, abs=1e-6)
    # the whole figure goes to the browser as JSON (what dcc.Graph receives)
    assert json.loads(to_json_plotly(fig))["data"][0]["name"] == "modules"


def test_a_pose_that_was_not_measured_is_marked_and_labelled():
    w, ids, parents = _world()
    snap = _snapshot(w, ids, parents, 2)
    scene = build_scene(snap, poses="sensors", failed={"RPN4": [True, True]})
    fig = figure_dict(scene)
    go.Figure(fig)
    flag = _trace(fig, "pose not measured")
    assert flag["customdata"] == ["RPN4"]
    texts = [a["text"] for a in fig["layout"]["scene"]["annotations"]]
    assert "⚠ RPN4: design pose: no usable accelerometer" in texts
    fork = scene.forks()[ids.index("RPN4")]
    a = next(a for a in fig["layout"]["scene"]["annotations"] if a["text"].startswith("⚠"))
    assert [a[c] for c in "xyz"] == pytest.approx(list(fork))


def test_the_tubes_colour_scale_is_the_papers_with_grey_for_no_data():
    """The mesh carries R as numbers; Plotly maps them through the figure's colour scale."""
    scale = plant3d._MESH_COLORSCALE
    lo = plant3d._NO_DATA_AT
    pos = np.array([x for x, _ in scale])
    rgb = np.array([[int(c[i : i + 2], 16) for i in (1, 3, 5)] for _, c in scale], dtype=float)

    def shown(value: float) -> np.ndarray:
        f = (value - lo) / (1.0 - lo)
        return np.array([np.interp(f, pos, rgb[:, k]) for k in range(3)])

    for R in np.linspace(0.0, 1.0, 41):
        want = [int(resource_colour(R)[i : i + 2], 16) for i in (1, 3, 5)]
        assert shown(R) == pytest.approx(want, abs=1.0), R
    assert shown(lo) == pytest.approx([int(NO_DATA[i : i + 2], 16) for i in (1, 3, 5)])
    # the grey stays a full scale step away from R = 0 (the scale is sampled into a texture)
    assert (0.0 - lo) / (1.0 - lo) - pos[1] > 0.05


def test_the_mesh_draws_every_tube_at_its_radius_with_its_R():
    w, ids, parents = _world()
    scene = build_scene(_snapshot(w, ids, parents, 3, no_data="RPN6"), world=WorldState.of(w, 0.0))
    seg = scene.segments()
    verts, faces, owner = plant_mesh(seg, np.ones(len(seg["a"]), dtype=bool))
    n = len(seg["a"])
    assert len(verts) == n * (3 * SIDES + 1) and len(faces) == n * 3 * SIDES
    assert faces.min() == 0 and faces.max() == len(verts) - 1
    for t in range(n):
        v = verts[owner == t]
        a, b, r = seg["a"][t], seg["b"][t], seg["radius"][t]
        axis = (b - a) / np.linalg.norm(b - a)
        rel = v - a
        along = rel @ axis
        across = np.linalg.norm(rel - np.outer(along, axis), axis=1)
        assert along.min() == pytest.approx(0.0, abs=1e-9) and along.max() == pytest.approx(np.linalg.norm(b - a))
        rim = across > 1e-9
        assert across[rim] == pytest.approx(r)  # every vertex off the axis is on the tube's surface
        assert (~rim).sum() == 1 and along[~rim][0] == pytest.approx(np.linalg.norm(b - a))  # the cap's centre at b
    fig = figure_dict(scene)
    mesh = _trace(fig, "modules")
    x, y, z = (_decode(mesh[c]) for c in "xyz")
    np.testing.assert_allclose(np.stack([x, y, z], 1), verts, atol=1e-6)  # float32 on the wire
    value = _decode(mesh["intensity"])
    want = np.where(np.isfinite(seg["R"][owner]), seg["R"][owner], plant3d._NO_DATA_AT)
    np.testing.assert_allclose(value, want, atol=1e-6)
    assert np.isnan(seg["R"][seg["module"] == ids.index("RPN6")]).all()  # RPN6 has no record: grey
    i, j, k = (_decode(mesh[c]) for c in "ijk")
    np.testing.assert_array_equal(np.stack([i, j, k], 1), faces)


def test_the_datas_bounds_stay_put_while_V_changes_the_tubes():
    """Plotly rescales the scene and rebuilds its axes whenever the data's bounds move."""
    w, ids, parents = _world()
    state = WorldState.of(w, 0.0)
    bounds = []
    for seed in (4, 5, 6):
        fig = figure_dict(build_scene(_snapshot(w, ids, parents, seed), world=state), environment=False)
        pts = np.concatenate([np.stack([_decode(t[c]) for c in "xyz"], 1) for t in fig["data"]])
        bounds.append((pts.min(axis=0), pts.max(axis=0)))
        carrier = _trace(fig, "R scale")
        c = np.stack([_decode(carrier[k]) for k in "xyz"], 1)
        np.testing.assert_allclose(c.min(axis=0), pts.min(axis=0))  # the carrier spans the bounds
        np.testing.assert_allclose(c.max(axis=0), pts.max(axis=0))
        assert np.linalg.norm(np.cross(c[1] - c[0], c[2] - c[0])) == 0.0  # a triangle without area
    for lo, hi in bounds[1:]:
        np.testing.assert_array_equal(lo, bounds[0][0])
        np.testing.assert_array_equal(hi, bounds[0][1])


def test_the_sun_moves_the_bounds_only_by_whole_degrees():
    w, ids, parents = _world(environment=ROOM)
    state = WorldState.of(w, 0.0)
    bounds, sun = [], ROOM.sun
    assert sun is not None
    for t in (1.0, 2.0, 3.0):  # the sun moves by a few thousandths of a degree
        fig = figure_dict(build_scene(_snapshot(w, ids, parents, int(t) + 10), world=state, time=t))
        pts = np.concatenate([np.stack([_decode(tr[c]) for c in "xyz"], 1) for tr in fig["data"]])
        bounds.append((pts.min(axis=0).tolist(), pts.max(axis=0).tolist()))
        drawn = _trace(fig, next(n for n in (tr.get("name") or "" for tr in fig["data"]) if n.startswith("sun ")))
        far, near = (np.array([drawn[c][k] for c in "xyz"]) for k in (0, 1))
        d = (far - near) / np.linalg.norm(far - near)
        true = sun.direction(t)
        assert np.degrees(np.arccos(np.clip(d @ true, -1, 1))) < 1.0  # within a degree of the true direction
    assert bounds[0] == bounds[1] == bounds[2]


def test_what_is_drawn_on_every_update_is_opaque_and_without_webgl_text():
    """A transparent trace sends every object through Plotly's transparency pass; WebGL text
    is turned into triangles on the CPU whenever it changes."""
    w, ids, parents = _world(environment=ROOM)
    fig = figure_dict(build_scene(_snapshot(w, ids, parents, 7), world=WorldState.of(w, 0.0)))
    for name in ("modules", "R scale"):
        assert _trace(fig, name).get("opacity", 1.0) == 1.0
    for t in fig["data"]:
        if t.get("name") == "modules and leaves" or (t.get("name") or "").startswith("suggested: "):
            # Plotly's default for markers of several sizes is 70 % opaque
            assert t.get("opacity", 1.0) == 1.0 and t["marker"]["opacity"] == 1.0
    texts = [t for t in fig["data"] if "text" in t.get("mode", "")]
    # only the sun's symbol, which stays the same from moment to moment; the lamps' names are
    # drawn over the scene (a label in the scene is cut where it passes behind the axes' walls)
    assert [t["text"][0] for t in texts] == ["☀"]
    assert "lamp left" in [a["text"] for a in fig["layout"]["scene"]["annotations"]]


def test_figure_3d_is_the_same_figure_validated():
    w, ids, parents = _world()
    scene = build_scene(_snapshot(w, ids, parents, 8), world=WorldState.of(w, 0.0))
    d, f = figure_dict(scene), figure_3d(scene)
    assert [t.get("name") for t in d["data"]] == [t.name for t in f.data]
    np.testing.assert_allclose(_decode(f.data[0].x), _decode(d["data"][0]["x"]))
    assert f.layout.scene.annotations[0].text == d["layout"]["scene"]["annotations"][0]["text"]


def test_poses_only_are_the_poses_without_the_light():
    w, ids, _parents = _world(n=9, seed=5, environment=ROOM)
    fresh = _world(n=9, seed=5, environment=ROOM)[0]
    only = w.poses_only()
    full = fresh.poses()
    assert set(only) == set(full)
    for m in ids:
        np.testing.assert_allclose(only[m].origin, full[m].origin, atol=1e-12)
        np.testing.assert_allclose(only[m].R, full[m].R, atol=1e-12)
    # the world still computes its light as before
    for m in ids:
        np.testing.assert_allclose(w.light(m), fresh.light(m))
        np.testing.assert_allclose(w.up(m), fresh.up(m))
    state = WorldState.of(w, 0.0).poses()
    for m in ids:
        np.testing.assert_allclose(state[m].origin, full[m].origin, atol=1e-12)
