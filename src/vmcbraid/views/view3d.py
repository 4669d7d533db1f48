"""The dashboard's 3D view drawn by three.js in the browser (``assets/plant3d.js``): one frame per moment.

:func:`scene_frame` turns the figure of a scene (:func:`vmcbraid.views.plant3d.figure_dict`,
the one description of what the view shows: tubes, markers and their hover texts, the
suggestion, the poses not measured, lamps, beams, shades, the sun, labels, legend, colour
bar) into the frame ``plant3d.js`` draws: the same arrays (base64 typed arrays where the
figure has them), the lines as thin tubes, the axes' ranges and ticks worked out here, the
legend and the colour bar as lists. The browser replaces only the buffers when a new frame
comes: the camera, the axes and the page stay; no Plotly pipeline runs per update (its
fixed cost per update was most of the 3D tab's time: docs/performance.md).
"""

from __future__ import annotations

import base64
import itertools
import math
from typing import Any

import numpy as np

from .mesh import tubes
from .plant3d import figure_dict, typed_array
from .scene import Scene

_SYMBOLS = {"square": 0, "circle": 1, "diamond": 2, "x": 3, "diamond-open": 4}
"""The marker symbols of the figure, as ``plant3d.js`` numbers them."""
_LINE_PX = 2000.0
"""A figure's line width is in pixels: its tube's diameter is that share of the scene's
diagonal per this many pixels (the view's usual width)."""
_DASHES = 9
"""Dashes of a dashed line (the sun's)."""


def _floats(a: Any) -> np.ndarray:
    """A figure's array (a list or a base64 typed array) as float64."""
    if isinstance(a, dict):
        dtype = {"f4": "<f4", "f8": "<f8", "u2": "<u2", "u4": "<u4"}[a["dtype"]]
        return np.frombuffer(base64.b64decode(a["bdata"]), dtype=dtype).astype(float)
    return np.asarray(a, dtype=float)


def _xyz(t: dict[str, Any]) -> np.ndarray:
    return np.stack([_floats(t["x"]), _floats(t["y"]), _floats(t["z"])], axis=1)


def nice_ticks(lo: float, hi: float, target: int = 7) -> list[float]:
    """About ``target`` round values (1, 2 or 5 × 10^k apart) inside ``[lo, hi]``."""
    span = hi - lo
    if not span > 0.0:
        return [round(lo, 6)]
    raw = span / target
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    return [round(first + k * step, 10) for k in range(int((hi - first) / step + 1e-9) + 1)]


def tick_text(v: float, values: list[float]) -> str:
    """A tick's label as Plotly writes it: at most the decimals the ticks' step needs, no
    trailing zeros, a real minus."""
    step = values[1] - values[0] if len(values) > 1 else 1.0
    decimals = next(d for d in range(7) if d == 6 or abs(step * 10**d - round(step * 10**d)) < 1e-6)
    text = f"{v:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return ("−" + text[1:]) if text.startswith("-") and float(text) != 0.0 else text.lstrip("-")


def scene_frame(scene: Scene, *, environment: bool = True, key: Any = None) -> dict[str, Any]:
    """The frame of ``scene`` for ``plant3d.js`` (see the module docstring); ``key`` comes back
    from the browser once it is drawn."""
    fig = figure_dict(scene, height=None, environment=environment)
    return frame_of_figure(fig, key=key)


def frame_of_figure(fig: dict[str, Any], key: Any = None) -> dict[str, Any]:
    """The frame ``plant3d.js`` draws for a figure of :func:`~vmcbraid.views.plant3d.figure_dict`."""
    layout = fig["layout"]
    points = [_xyz(t) for t in fig["data"]]
    allp = np.concatenate([p for p in points if len(p)]) if any(len(p) for p in points) else np.zeros((1, 3))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo)) or 1.0
    meshes: list[dict[str, Any]] = []
    markers: list[dict[str, Any]] = []
    labels: list[dict[str, Any]] = []
    legend: list[dict[str, Any]] = []
    colorbar: dict[str, Any] = {}
    for n, (t, xyz) in enumerate(zip(fig["data"], points)):
        name = t.get("name") or f"trace {n}"
        group = t.get("legendgroup") or name
        in_legend = t.get("showlegend", t["type"] != "mesh3d")
        if t["type"] == "mesh3d" and t.get("showscale"):
            cb = t["colorbar"]
            colorbar = {
                "title": cb["title"]["text"],
                "colorscale": t["colorscale"],
                "tickvals": cb["tickvals"],
                "len": cb["len"],
                "thickness": cb["thickness"],
            }
            continue
        colour = "#888888"
        if t["type"] == "mesh3d":
            faces = np.stack([_floats(t["i"]), _floats(t["j"]), _floats(t["k"])], axis=1)
            m = {
                "name": name,
                "group": group,
                "positions": typed_array(xyz.ravel()),
                "indices": typed_array(faces.ravel(), "<u4"),
                "opacity": float(t.get("opacity", 1.0)),
                "color": t.get("color", "#888888"),
                "lighting": t.get("lighting"),
            }
            if "intensity" in t:
                m.update(values=t["intensity"], colorscale=t["colorscale"], cmin=t["cmin"], cmax=t["cmax"])
            meshes.append(m)
            hover = t.get("hovertemplate", "")
            if hover and t.get("hoverinfo") != "skip":  # a shade: its hover text at its middle
                markers.append(
                    {
                        "name": f"{name}: hover {n}",
                        "group": group,
                        "positions": typed_array(xyz.mean(axis=0)),
                        "color": m["color"],
                        "size": 0,
                        "symbol": 1,
                        "line": None,
                        "customdata": None,
                        "text": hover.replace("<extra></extra>", ""),
                        "hover_only": True,
                    }
                )
            colour = m["color"]
        else:
            mode = t.get("mode", "markers")
            if "lines" in mode:
                width = float(t.get("line", {}).get("width", 2))
                dashed = t.get("line", {}).get("dash") not in (None, "solid")
                a, b = xyz[:-1], xyz[1:]
                if dashed:  # every line piece cut into dashes with gaps between them
                    f = np.linspace(0.0, 1.0, 2 * _DASHES)
                    a = np.concatenate([p + np.outer(f[0::2], q - p) for p, q in itertools.pairwise(xyz)])
                    b = np.concatenate([p + np.outer(f[1::2], q - p) for p, q in itertools.pairwise(xyz)])
                verts, faces = tubes(a, b, np.full(len(a), width / 2.0 * diagonal / _LINE_PX), sides=6, caps=False)
                meshes.append(
                    {
                        "name": name,
                        "group": group,
                        "positions": typed_array(verts.ravel()),
                        "indices": typed_array(faces.ravel(), "<u4"),
                        "opacity": 1.0,
                        "color": t["line"]["color"],
                        "lighting": None,
                    }
                )
                colour = t["line"]["color"]
            if "markers" in mode:
                mk = t["marker"]
                sizes = mk.get("size", 6)
                keep = np.ones(len(xyz), dtype=bool)
                if isinstance(sizes, list):  # a marker of (next to) no size is not drawn
                    keep = np.asarray(sizes, dtype=float) >= 1.0
                idx = np.flatnonzero(keep)

                def pick(v: Any, idx: np.ndarray = idx) -> Any:
                    return [v[i] for i in idx] if isinstance(v, list) else v

                text = t.get("text")
                hover = t.get("hovertemplate", "")
                if text is None and hover:
                    text = hover.replace("<extra></extra>", "")
                symbol = mk.get("symbol", "circle")
                markers.append(
                    {
                        "name": name,
                        "group": group,
                        "positions": typed_array(xyz[idx].ravel()),
                        "color": pick(mk.get("color", "#888888")),
                        "size": pick(sizes),
                        "symbol": [_SYMBOLS[s] for s in pick(symbol)] if isinstance(symbol, list) else _SYMBOLS[symbol],
                        "line": mk.get("line"),
                        "customdata": pick(t["customdata"]) if "customdata" in t else None,
                        "text": pick(text) if t.get("hoverinfo") != "skip" else None,
                    }
                )
                colour = mk["color"] if isinstance(mk.get("color"), str) else colour
            if "text" in mode:
                font = t.get("textfont", {})
                labels += [
                    {
                        "position": xyz[i].tolist(),
                        "text": s,
                        "colour": font.get("color", "#2a3f5f"),
                        "size": font.get("size", 12),
                        "group": group,
                    }
                    for i, s in enumerate(t.get("text", []))
                    if s
                ]
        if in_legend and not any(e["group"] == group for e in legend):
            legend.append({"name": name, "group": group, "color": colour, "symbol": t.get("marker", {}).get("symbol")})
    for a in layout["scene"].get("annotations", []):
        labels.append(
            {
                "position": [a["x"], a["y"], a["z"]],
                "text": a["text"],
                "colour": a["font"]["color"],
                "size": a["font"]["size"],
                "right": a.get("xanchor") == "left",
                "group": None,
            }
        )
    sc = layout["scene"]
    ticks = [nice_ticks(float(lo[k]), float(hi[k])) for k in range(3)]
    return {
        "key": key,
        "meshes": meshes,
        "markers": markers,
        "labels": labels,
        "legend": legend,
        "colorbar": colorbar,
        "axes": {
            "ranges": [[float(lo[k]), float(hi[k])] for k in range(3)],
            "ticks": ticks,
            "ticktext": [[tick_text(v, tk) for v in tk] for tk in ticks],
            "titles": [sc[f"{c}axis"]["title"]["text"] for c in "xyz"],
            "backgrounds": [sc[f"{c}axis"]["backgroundcolor"] for c in "xyz"],
        },
        "camera": {"eye": [sc["camera"]["eye"][c] for c in "xyz"]},
        "background": layout["paper_bgcolor"],
    }
