"""The plant in space as a Plotly 3D figure: what the dashboard's "3D" tab shows (drawn there by
three.js from this figure: :mod:`vmcbraid.views.view3d`), for scripts and the golden figures.

One :class:`~vmcbraid.views.scene.Scene` becomes one figure:

* every module's braided Y as tubes (``Mesh3d``, all modules in one trace, a second
  faded one for stale modules): stem base→fork and the two arms at their real lengths and
  splay, the radius showing V on one fixed logarithmic scale, the colour R on the paper's
  scale (:data:`vmcbraid.views.plant.RESOURCE_SCALE`, 0..1 fixed; grey without data);
* clickable markers at every root (square) and leaf tip (circle), coloured like their
  tube, ``customdata`` = node id (``RPN2``, ``RPN2-1``) as the 2D graph's nodes;
* the suggested leaf: a gold diamond and its label with the share;
* a module whose pose is a fallback (design pose, no usable accelerometer) or doubtful
  (its two accelerometers disagree): a red ``x`` at its fork and a "⚠" label;
* lamps (a marker, a line along the beam, a translucent cone of the beam's half width),
  shades (translucent grey rectangles) and the sun (a marker in its direction, a line
  towards the plant; its elevation in the legend).

Orbit and zoom are Plotly's; ``uirevision`` keeps the camera when the figure is updated.

**Built for the frame rate** (docs/performance.md, "The plant in space"): in software WebGL
(SwiftShader, the browser test's Chromium) the redraw is the slow part: its cost grows with
the triangles drawn, the WebGL pixels, every text Plotly turns into triangles and every change
of the axes. So

* :func:`figure_dict` builds the figure as plain JSON-ready data (no ``graph_objects``
  validation on every update) with the arrays as base64 typed arrays (float32 positions,
  16-bit indices), what ``dcc.Graph`` takes as it is; :func:`figure_3d` wraps it in a
  validated ``go.Figure`` for scripts;
* a tube is a :data:`SIDES`-sided cylinder with a cap at its far end only (the near end sits
  in its parent's tube or on the floor): 18 triangles where a 12-sided tube capped at both
  ends has 48; at the view's size it looks the same (zoomed in close, its six faces show);
* the tubes carry R as numbers on a colour scale (``intensity``), not a colour string per
  vertex for the browser to parse;
* the labels that change from moment to moment (the suggestion's share, the "⚠" of a pose
  that was not measured) are scene annotations, drawn as SVG over the WebGL canvas, not
  text meshes rebuilt on every update;
* what is always there is opaque: one see-through trace makes Plotly draw every object twice
  (its transparency pass), so the markers are opaque (Plotly makes markers of several sizes
  70 % opaque by default) and the colour bar hangs on an opaque degenerate triangle (no
  pixels); only stale modules, the lamps' beams and the shades are see-through;
* that triangle spans the structure's corners padded by the thickest tube: the data's bounds
  stay put while V changes the tubes, and so do Plotly's scale and axes (it rebuilds their
  ticks, text and lines when the bounds move); the sun, which stands beyond the structure,
  is drawn at the whole degrees of elevation and azimuth its label shows, so it moves the
  bounds only when those change;
* the axes are declared linear (Plotly does not scan every vertex to guess their type);
* drawn by Plotly (scripts; the dashboard's ``RENDERER = "plotly"``), the WebGL canvas is at
  the screen's pixel ratio (``plotGlPixelRatio``; Plotly's own default is 2, four times the
  pixels on an ordinary screen).
"""

from __future__ import annotations

import base64
import datetime as _dt
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.io.json import to_json_plotly

from ..model.geometry import LEVEL_GEOMETRY
from ..twin.sun import direction_from
from .mesh import cone, discs, rectangle, tubes
from .plant import RESOURCE_SCALE, resource_colour
from .scene import V_SCALE_MIN, Scene

NO_DATA = "#b8b8b8"
SUGGESTED = "#ffbf00"
FLAG = "#d00000"
SIDES = 6
"""Sides of a tube in the view (the export draws 16): at the view's size a hexagon reads as a
round tube; the software renderer's cost grows with the triangles."""
GL_PIXEL_RATIO_JS = "Math.max(1, Math.min(2, window.devicePixelRatio || 1))"
"""The WebGL canvas's pixel ratio the dashboard asks for (Plotly's and three.js's): the screen's own."""

_COLORSCALE = [[x, c] for x, c in RESOURCE_SCALE]
_NO_DATA_AT = -0.25
"""The tubes' colour value of "no data": the tubes carry R as numbers on a scale that runs
from -0.25 (grey) to 1; R = 0 … 1 is the paper's scale, grey sits below it with a gap (the
scale is sampled into a texture, and a gap keeps R = 0 clear of the grey)."""
_MESH_COLORSCALE = [[0.0, NO_DATA], [0.1, NO_DATA]] + [[0.2 + 0.8 * x, c] for x, c in RESOURCE_SCALE]
_LIGHTING = {"ambient": 0.55, "diffuse": 0.7, "specular": 0.15, "roughness": 0.6}
_LIGHT_POSITION = {"x": 100, "y": -200, "z": 300}
_AXIS_LOOK = {
    "showbackground": True,
    "gridcolor": "white",
    "gridwidth": 2,
    "linecolor": "white",
    "ticks": "",
    "zerolinecolor": "white",
}
"""What the axes took from Plotly's default template (``go.Figure`` applies it; a plain dict
figure does not): panels with white grid lines."""
_TYPED = {np.dtype("<f4"): "f4", np.dtype("<u2"): "u2", np.dtype("<u4"): "u4"}


def typed_array(values: Any, dtype: str = "<f4") -> dict[str, str]:
    """``values`` as a Plotly typed array (``{"dtype": "f4", "bdata": base64}``): what
    plotly.js decodes without parsing a JSON list of numbers."""
    a = np.ascontiguousarray(np.asarray(values), dtype=np.dtype(dtype))
    return {"dtype": _TYPED[a.dtype], "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


def _indices(faces: np.ndarray) -> tuple[dict[str, str], dict[str, str], dict[str, str]]:
    dtype = "<u2" if faces.size == 0 or int(faces.max()) < 65535 else "<u4"
    return typed_array(faces[:, 0], dtype), typed_array(faces[:, 1], dtype), typed_array(faces[:, 2], dtype)


def plant_mesh(
    seg: dict[str, np.ndarray], sel: np.ndarray, sides: int = SIDES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The view's triangles of the tubes ``sel`` of :meth:`Scene.segments`: each an open
    tube with a flat cap at its far end (a stem's where its arms leave, an arm's at its leaf
    tip); the near end sits in the parent's tube or on the floor.

    Returns:
        ``(vertices (v, 3), faces (f, 3), tube (v,))``: ``tube`` is the index into ``seg``
        each vertex belongs to (for its colour).
    """
    idx = np.flatnonzero(sel)
    a, b, r = seg["a"][idx], seg["b"][idx], seg["radius"][idx]
    tv, tf = tubes(a, b, r, sides=sides, caps=False)
    cv, cf = discs(b, b - a, r, sides=sides)
    verts = np.concatenate([tv, cv])
    faces = np.concatenate([tf, cf + len(tv)])
    owner = np.concatenate([np.repeat(idx, 2 * sides), np.repeat(idx, sides + 1)])
    return verts, faces, owner


def _mesh_trace(seg: dict[str, np.ndarray], sel: np.ndarray, name: str, opacity: float) -> dict[str, Any]:
    verts, faces, owner = plant_mesh(seg, sel)
    i, j, k = _indices(faces)
    value = seg["R"][owner]
    return {
        "type": "mesh3d",
        "x": typed_array(verts[:, 0]),
        "y": typed_array(verts[:, 1]),
        "z": typed_array(verts[:, 2]),
        "i": i,
        "j": j,
        "k": k,
        "intensity": typed_array(np.where(np.isfinite(value), np.clip(value, 0.0, 1.0), _NO_DATA_AT)),
        "intensitymode": "vertex",
        "colorscale": _MESH_COLORSCALE,
        "cmin": _NO_DATA_AT,
        "cmax": 1.0,
        "showscale": False,
        "opacity": opacity,
        "flatshading": False,
        "name": name,
        "hoverinfo": "skip",
        "showlegend": False,
        "lighting": _LIGHTING,
        "lightposition": _LIGHT_POSITION,
    }


def _annotation(
    x: float, y: float, z: float, text: str, colour: str, size: int, *, right: bool = False
) -> dict[str, Any]:
    """A label at a point of the scene, drawn as SVG over the canvas (above it, or to its right)."""
    a: dict[str, Any] = {
        "x": float(x),
        "y": float(y),
        "z": float(z),
        "text": text,
        "showarrow": False,
        "font": {"color": colour, "size": size},
    }
    if right:
        a.update(xanchor="left", xshift=9)
    else:
        a.update(yanchor="bottom", yshift=9)
    return a


def figure_dict(
    scene: Scene, *, height: int | None = 640, environment: bool = True, title: str | None = None
) -> dict[str, Any]:
    """The figure of a scene (see the module docstring) as a plain dict: ``{"data", "layout"}``.

    ``height=None`` leaves the height to the page (the dashboard's graph fills what the window
    leaves it, ``autosize``)."""
    data: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    seg = scene.segments()
    n = len(scene.modules)
    stale = np.array([scene.modules[i].stale for i in seg["module"]], dtype=bool) if n else np.zeros(0, dtype=bool)
    if n:
        data.append(_mesh_trace(seg, ~stale, "modules", 1.0))
        if np.any(stale):
            data.append(_mesh_trace(seg, stale, "stale modules", 0.3))
    # clickable nodes: roots and leaf tips, in the order module, its leaf 1, its leaf 2
    tips = scene.tips() if n else np.zeros((0, 2, 3))
    sug = scene.suggestion
    shares = {r.port: r.share for r in scene.ranking}
    pos = np.zeros((3 * n, 3))
    if n:
        pos[0::3], pos[1::3], pos[2::3] = scene.origin, tips[:, 0], tips[:, 1]
    ids, cols, text = [], [], []
    for m in scene.modules:
        ids.append(m.id)
        cols.append(NO_DATA if m.R is None else resource_colour(m.R))
        t = f"{m.id} ({m.level}) · R {m.R:.3f}" if m.R is not None else f"{m.id} ({m.level}) · no data yet"
        text.append(t + f" · pose: {m.pose_text}" + (" · STALE" if m.stale else ""))
        for leaf in (1, 2):
            port = f"{m.id}-{leaf}"
            R = m.R_out[leaf - 1]
            V = m.V[leaf - 1]
            ids.append(port)
            cols.append(NO_DATA if R is None else resource_colour(R))
            t = port + ("" if R is None else f" · R_out {R:.3f}") + ("" if V is None else f" · V {V:.4g}")
            if port in shares:
                t += f" · free leaf, {100 * shares[port]:.0f}% of the free-leaf R"
            text.append(t)
    data.append(
        {
            "type": "scatter3d",
            "x": typed_array(pos[:, 0]),
            "y": typed_array(pos[:, 1]),
            "z": typed_array(pos[:, 2]),
            "mode": "markers",
            "customdata": ids,
            "text": text,
            "hovertemplate": "%{text}<extra></extra>",
            "marker": {
                "color": cols,
                "size": [6, 5, 5] * n,
                "symbol": ["square", "circle", "circle"] * n,
                "opacity": 1.0,
                "line": {"color": "#333", "width": 1},
            },
            "name": "modules and leaves",
            "showlegend": False,
        }
    )
    if sug is not None and sug.port in ids:
        p = pos[ids.index(sug.port)]
        label = f"★ {sug.port} {100 * sug.share:.0f}%"
        data.append(
            {
                "type": "scatter3d",
                "x": [float(p[0])],
                "y": [float(p[1])],
                "z": [float(p[2])],
                "mode": "markers",
                "customdata": [sug.port],
                "text": [label],
                "hovertemplate": "%{text}<extra></extra>",
                "marker": {
                    "color": SUGGESTED,
                    "size": 11,
                    "symbol": "diamond",
                    "opacity": 1.0,
                    "line": {"color": "#7a5a00", "width": 2},
                },
                "name": f"suggested: {sug.port}",
            }
        )
        annotations.append(_annotation(p[0], p[1], p[2], label, "#7a5a00", 14))
    flagged = [i for i, m in enumerate(scene.modules) if m.flagged]
    if flagged:
        forks = scene.forks()[flagged]
        labels = [f"⚠ {scene.modules[i].id}: {scene.modules[i].pose_text}" for i in flagged]
        data.append(
            {
                "type": "scatter3d",
                "x": forks[:, 0].tolist(),
                "y": forks[:, 1].tolist(),
                "z": forks[:, 2].tolist(),
                "mode": "markers",
                "customdata": [scene.modules[i].id for i in flagged],
                "text": labels,
                "marker": {"color": FLAG, "size": 8, "symbol": "x"},
                "name": "pose not measured",
                "hovertemplate": "%{text}<extra></extra>",
            }
        )
        annotations += [_annotation(f[0], f[1], f[2], label, FLAG, 12, right=True) for f, label in zip(forks, labels)]
    lo, hi = scene.bounds()
    centre = (lo + hi) / 2.0
    if environment:
        env, lamp_labels = _environment(scene, centre)
        data += env
        annotations += lamp_labels
    # the colour scale of R, as the legend, hangs on a degenerate triangle (no pixels; opaque:
    # a transparent trace would send every object through Plotly's transparency pass) from
    # the lowest to the highest corner of the structure padded by the thickest tube there can
    # be: the data's bounds, whatever V does, so that Plotly keeps its scale and its axes
    # (their ticks, text and lines are rebuilt whenever the bounds move)
    pad = max(g.radius for g in LEVEL_GEOMETRY.values())
    a, b = lo - pad, hi + pad
    data.append(
        {
            "type": "mesh3d",
            "x": [float(a[0]), float(b[0]), float(a[0])],
            "y": [float(a[1]), float(b[1]), float(a[1])],
            "z": [float(a[2]), float(b[2]), float(a[2])],
            "i": [0],
            "j": [1],
            "k": [2],
            "intensity": [0.5, 0.5, 0.5],
            "colorscale": _COLORSCALE,
            "cmin": 0.0,
            "cmax": 1.0,
            "showscale": True,
            "hoverinfo": "skip",
            "showlegend": False,
            "name": "R scale",
            "colorbar": {
                "title": {"text": "R"},
                "len": 0.6,
                "thickness": 14,
                "tickvals": [0, 0.25, 0.5, 0.75, 1],
                "outlinewidth": 0,
                "ticks": "",
            },
        }
    )
    axis = {"type": "linear", **_AXIS_LOOK}
    layout: dict[str, Any] = {
        "margin": {"l": 0, "r": 0, "t": 30 if title else 6, "b": 0},
        "uirevision": "plant3d",
        "legend": {"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        "scene": {
            "aspectmode": "data",
            "xaxis": {**axis, "title": {"text": "x (m)"}, "backgroundcolor": "#f4f2ea"},
            "yaxis": {**axis, "title": {"text": "y (m)"}, "backgroundcolor": "#f4f2ea"},
            "zaxis": {**axis, "title": {"text": "z (m)"}, "backgroundcolor": "#ebe7da"},
            "camera": {"eye": {"x": 1.35, "y": -2.1, "z": 0.85}, "up": {"x": 0, "y": 0, "z": 1}},
            "annotations": annotations,
        },
        "paper_bgcolor": "#fbfaf5",
        "font": {"color": "#2a3f5f"},
        "hoverlabel": {"align": "left"},
    }
    if height is None:
        layout["autosize"] = True
    else:
        layout["height"] = height
    if title:
        layout["title"] = {"text": title, "x": 0.01}
    return {"data": data, "layout": layout}


def figure_3d(
    scene: Scene, *, height: int | None = 640, environment: bool = True, title: str | None = None
) -> go.Figure:
    """The figure of a scene as a validated ``go.Figure`` (for scripts: ``write_html``,
    ``update_layout``); the dashboard uses :func:`figure_dict` as it is."""
    return go.Figure(figure_dict(scene, height=height, environment=environment, title=title))


def _environment(scene: Scene, centre: np.ndarray) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The lamps, shades and sun as traces, and the lamps' labels as annotations (SVG over the
    canvas: a label drawn in the scene is cut where it passes behind the axes' walls)."""
    out: list[dict[str, Any]] = []
    labels: list[dict[str, Any]] = []
    for lp in scene.lamps:
        p = np.asarray(lp.position, dtype=float)
        d = np.asarray(lp.direction, dtype=float)
        d = d / (np.linalg.norm(d) or 1.0)
        colour = "#f2b400" if lp.on else "#888888"
        label = f"lamp {lp.id}" + ("" if lp.on else " (off)")
        out.append(
            {
                "type": "scatter3d",
                "x": [p[0]],
                "y": [p[1]],
                "z": [p[2]],
                "mode": "markers",
                "marker": {"color": colour, "size": 9, "symbol": "diamond-open", "line": {"width": 3, "color": colour}},
                "name": f"{label}: intensity {lp.intensity:g}, beam {lp.beam_width:g}°",
                "hovertemplate": f"{label}<extra></extra>",
            }
        )
        labels.append(_annotation(p[0], p[1], p[2], label, "#7a5a00" if lp.on else "#555555", 12))
        if lp.beam_width < 360.0:
            end = p + 0.6 * d
            out.append(
                {
                    "type": "scatter3d",
                    "x": [p[0], end[0]],
                    "y": [p[1], end[1]],
                    "z": [p[2], end[2]],
                    "mode": "lines",
                    "line": {"color": colour, "width": 6},
                    "hoverinfo": "skip",
                    "showlegend": False,
                }
            )
            if lp.on:
                verts, faces = cone(p, d, lp.beam_width / 2.0, 0.5)
                out.append(
                    {
                        "type": "mesh3d",
                        "x": verts[:, 0].tolist(),
                        "y": verts[:, 1].tolist(),
                        "z": verts[:, 2].tolist(),
                        "i": faces[:, 0].tolist(),
                        "j": faces[:, 1].tolist(),
                        "k": faces[:, 2].tolist(),
                        "color": "#ffd84a",
                        "opacity": 0.18,
                        "hoverinfo": "skip",
                        "showlegend": False,
                        "name": f"beam {lp.id}",
                    }
                )
    reach = 2.5
    for k, sh in enumerate(scene.shades):
        verts, faces = rectangle(sh.center, sh.normal, sh.size)
        reach = max(reach, float(np.max(np.linalg.norm(verts - centre, axis=1))) * 1.15)
        out.append(
            {
                "type": "mesh3d",
                "x": verts[:, 0].tolist(),
                "y": verts[:, 1].tolist(),
                "z": verts[:, 2].tolist(),
                "i": faces[:, 0].tolist(),
                "j": faces[:, 1].tolist(),
                "k": faces[:, 2].tolist(),
                "color": "#6b6b6b",
                "opacity": 0.05 + 0.2 * sh.opacity,
                "legendgroup": "shades",
                "showlegend": k == 0,
                "name": f"shades ({len(scene.shades)})",
                "hovertemplate": f"shade {sh.id} (opacity {sh.opacity:g})<extra></extra>",
            }
        )
    if scene.sun is not None:
        elev, az = scene.sun.position(scene.time)
        # drawn at the whole degrees its label shows: the sun moves the data's bounds (and
        # with them Plotly's scale and axes) only when those change
        d = direction_from(round(elev), round(az), scene.sun.north)
        when = scene.sun.moment(scene.time)
        local = when.timestamp() + scene.sun.utc_offset * 3600.0
        clock = _dt.datetime.fromtimestamp(local, tz=_dt.UTC).strftime("%H:%M")
        label = f"sun {clock}: elevation {elev:.0f}°, azimuth {az:.0f}°"
        if elev <= 0.0:
            label = f"sun {clock}: below the horizon ({elev:.0f}°)"
        far = centre + reach * d
        near = centre + 0.4 * reach * d
        colour = "#ff9f1c" if elev > 0 else "#9aa0a6"
        out.append(
            {
                "type": "scatter3d",
                "x": [far[0], near[0]],
                "y": [far[1], near[1]],
                "z": [far[2], near[2]],
                "mode": "lines+markers+text",
                "line": {"color": colour, "width": 5, "dash": "dash"},
                "marker": {"size": [16, 0.1], "color": colour, "symbol": "circle", "opacity": 1.0},
                "text": ["☀", ""],
                "textposition": "top center",
                "textfont": {"size": 18, "color": colour},
                "name": label,
                "hovertemplate": f"{label}<extra></extra>",
            }
        )
    for t in out:  # plain floats for the JSON
        for key in ("x", "y", "z"):
            if isinstance(t.get(key), list):
                t[key] = [float(v) for v in t[key]]
    return out, labels


def legend_text(scene: Scene) -> str:
    """One line under the figure: what tube radius and colour mean, and where the poses come
    from (:meth:`~vmcbraid.views.scene.Scene.poses_text`, as the export says it)."""
    return (
        f"tube radius: V on a fixed log scale ({V_SCALE_MIN:g} … 1), colour: R (0 least … 1 most) · "
        + scene.poses_text()
    )


def figure_json_size(fig: go.Figure | dict[str, Any]) -> int:
    """Bytes of the figure as JSON (what the Plotly tab sent per update)."""
    return len(fig.to_json() if isinstance(fig, go.Figure) else to_json_plotly(fig))


def describe(fig: go.Figure | dict[str, Any]) -> dict[str, Any]:
    """Trace names and counts (for tests and benchmarks)."""
    data = fig.data if isinstance(fig, go.Figure) else fig["data"]
    names = [t.name if isinstance(fig, go.Figure) else t.get("name") for t in data]
    return {"traces": names, "n": len(names)}
