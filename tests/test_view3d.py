"""The three.js view's frame (vmcbraid.views.view3d) without a browser: every trace of the figure
it is made of is in it, with the same data, and the axes' ticks are round numbers in range.

The browser test (tests/test_plant3d_browser.py) checks the frame drawn by three.js in Chromium.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_plant3d import ROOM, _decode, _snapshot, _trace, _world
from vmcbraid.twin.worldlog import WorldState
from vmcbraid.views.plant3d import figure_dict
from vmcbraid.views.scene import build_scene
from vmcbraid.views.view3d import frame_of_figure, nice_ticks, scene_frame, tick_text


def _scene(**kw):
    w, ids, parents = _world(environment=ROOM)
    return build_scene(_snapshot(w, ids, parents, 1, **kw), world=WorldState.of(w, 0.0)), ids


def _xyz(t: dict) -> np.ndarray:
    return np.stack([_decode(t[c]) for c in "xyz"], axis=1)


def test_the_frame_holds_every_trace_of_the_figure_with_its_data():
    scene, ids = _scene(stale="RPN5", no_data="RPN7")
    fig = figure_dict(scene, height=None)
    frame = json.loads(json.dumps(frame_of_figure(fig, key=[1.0, "world"])))  # what the browser receives
    assert frame["key"] == [1.0, "world"]
    meshes = {m["name"]: m for m in frame["meshes"]}
    markers = {m["name"]: m for m in frame["markers"]}
    # the tubes: the same vertices, triangles and R per vertex on the same scale
    tubes, mt = meshes["modules"], _trace(fig, "modules")
    assert np.allclose(_decode(tubes["positions"]).reshape(-1, 3), _xyz(mt), atol=1e-6)
    faces = np.stack([_decode(mt[c]) for c in "ijk"], axis=1)
    assert np.array_equal(_decode(tubes["indices"]).reshape(-1, 3), faces)
    assert tubes["values"] == mt["intensity"] and tubes["colorscale"] == mt["colorscale"]
    assert meshes["stale modules"]["opacity"] == 0.3 and meshes["beam left"]["opacity"] < 1
    shade = next(n for n in meshes if n.startswith("shades"))
    hover = next(m for n, m in markers.items() if n.startswith(shade + ": hover"))  # hover text at its middle
    assert hover["hover_only"] and hover["text"].startswith("shade screen (opacity 0.8)")
    assert np.allclose(_decode(hover["positions"]), _decode(meshes[shade]["positions"]).reshape(-1, 3).mean(axis=0))
    # markers: the nodes with their ids, colours, sizes and hover texts; the suggestion, the lamp, the sun
    nodes, nt = markers["modules and leaves"], _trace(fig, "modules and leaves")
    assert nodes["customdata"] == nt["customdata"] == [x for m in ids for x in (m, f"{m}-1", f"{m}-2")]
    assert nodes["text"] == nt["text"] and nodes["color"] == nt["marker"]["color"]
    assert nodes["size"] == nt["marker"]["size"] and nodes["symbol"][:3] == [0, 1, 1]  # square, circle, circle
    assert np.allclose(_decode(nodes["positions"]).reshape(-1, 3), _xyz(nt), atol=1e-6)
    sug = scene.suggestion
    assert sug is not None and markers[f"suggested: {sug.port}"]["customdata"] == [sug.port]
    lamp = next(m for n, m in markers.items() if n.startswith("lamp left"))
    assert lamp["text"] == "lamp left" and lamp["symbol"] == 4  # an open diamond, its hover text
    sun = next(m for n, m in markers.items() if n.startswith("sun "))
    assert sun["size"] == [16]  # the line's far end only: the near one has no size
    # the lines (the lamp's beam axis, the sun's dashed line) as thin tubes in their colours
    line_meshes = [m for m in frame["meshes"] if m["lighting"] is None and m["opacity"] == 1.0]
    assert len(line_meshes) == 2
    # labels: the figure's annotations (suggestion, lamp) and the sun's ☀
    texts = [lb["text"] for lb in frame["labels"]]
    assert [a["text"] for a in fig["layout"]["scene"]["annotations"]] == [t for t in texts if t != "☀"]
    assert "☀" in texts
    # the legend: what Plotly's legend lists (the shades once); the colour bar of R
    legend = [e["name"] for e in frame["legend"]]
    assert legend[0] == f"suggested: {sug.port}" and sum(n.startswith("shades") for n in legend) == 1
    assert any(n.startswith("lamp left") for n in legend) and any(n.startswith("sun ") for n in legend)
    assert "modules" not in legend and "modules and leaves" not in legend
    assert frame["colorbar"]["title"] == "R" and frame["colorbar"]["tickvals"] == [0, 0.25, 0.5, 0.75, 1]


def test_the_axes_span_everything_drawn_with_round_ticks_inside():
    scene, _ = _scene()
    frame = scene_frame(scene)
    fig = figure_dict(scene, height=None)
    pts = np.concatenate([_xyz(t) for t in fig["data"]])
    ranges = np.array(frame["axes"]["ranges"])
    assert np.allclose(ranges[:, 0], pts.min(axis=0)) and np.allclose(ranges[:, 1], pts.max(axis=0))
    for (lo, hi), ticks, texts in zip(frame["axes"]["ranges"], frame["axes"]["ticks"], frame["axes"]["ticktext"]):
        assert 3 <= len(ticks) <= 12 and all(lo - 1e-9 <= t <= hi + 1e-9 for t in ticks)
        assert len(texts) == len(ticks)
    assert frame["axes"]["titles"] == ["x (m)", "y (m)", "z (m)"]


@pytest.mark.parametrize(
    ("lo", "hi", "want"),
    [
        (0.0, 1.0, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]),
        (-4.1, 2.3, [-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0]),
        (2.0, 2.0, [2.0]),
    ],
)
def test_nice_ticks_are_one_two_or_five_times_a_power_of_ten_apart(lo, hi, want):
    assert nice_ticks(lo, hi) == pytest.approx(want)


def test_tick_text_writes_as_few_decimals_as_the_step_needs_with_a_real_minus():
    ticks = [-1.0, -0.5, 0.0, 0.5]
    assert [tick_text(v, ticks) for v in ticks] == ["−1", "−0.5", "0", "0.5"]
    assert [tick_text(v, [0.0, 0.25]) for v in (0.25, -0.2)] == ["0.25", "−0.2"]
    assert [tick_text(v, [0.0, 2.0]) for v in (-2.0, 0.0, 2.0)] == ["−2", "0", "2"]
