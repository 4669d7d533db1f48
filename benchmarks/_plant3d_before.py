"""The 3D view's figure as it was before the frame-rate work (commit cdcb949), kept unchanged
so that benchmarks/plant3d.py can measure it side by side with the current one.

The plant in space as a Plotly 3D figure (the dashboard's "3D" tab).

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
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import plotly.graph_objects as go

from vmcbraid.views.mesh import cone, rectangle, tubes
from vmcbraid.views.plant import RESOURCE_SCALE, resource_colour
from vmcbraid.views.scene import V_SCALE_MIN, Scene

NO_DATA = "#b8b8b8"
SUGGESTED = "#ffbf00"
FLAG = "#d00000"
SIDES = 12

_COLORSCALE = [[x, c] for x, c in RESOURCE_SCALE]


def _rgb(hexes: list[str]) -> np.ndarray:
    return np.array([[int(h[1:3], 16), int(h[3:5], 16), int(h[5:7], 16)] for h in hexes], dtype=float)


def tube_colours(values: np.ndarray) -> list[str]:
    """``#rrggbb`` of each R value (grey for NaN)."""
    return [NO_DATA if not math.isfinite(v) else resource_colour(v) for v in values]


def _mesh_trace(
    seg: dict[str, np.ndarray], sel: np.ndarray, colours: list[str], name: str, opacity: float
) -> go.Mesh3d:
    idx = np.flatnonzero(sel)
    verts, faces = tubes(seg["a"][idx], seg["b"][idx], seg["radius"][idx], sides=SIDES)
    per = len(verts) // max(len(idx), 1)
    vcol = np.repeat(np.array([colours[i] for i in idx], dtype=object), per) if len(idx) else []
    return go.Mesh3d(
        x=verts[:, 0],
        y=verts[:, 1],
        z=verts[:, 2],
        i=faces[:, 0],
        j=faces[:, 1],
        k=faces[:, 2],
        vertexcolor=list(vcol),
        opacity=opacity,
        flatshading=False,
        name=name,
        hoverinfo="skip",
        showlegend=False,
        lighting={"ambient": 0.55, "diffuse": 0.7, "specular": 0.15, "roughness": 0.6},
        lightposition={"x": 100, "y": -200, "z": 300},
    )


def figure_3d(scene: Scene, *, height: int = 640, environment: bool = True, title: str | None = None) -> go.Figure:
    """The figure of a scene (see the module docstring)."""
    fig = go.Figure()
    seg = scene.segments()
    n = len(scene.modules)
    colours = tube_colours(seg["R"])
    stale = np.array([scene.modules[i].stale for i in seg["module"]], dtype=bool) if n else np.zeros(0, dtype=bool)
    if n:
        fig.add_trace(_mesh_trace(seg, ~stale, colours, "modules", 1.0))
        if np.any(stale):
            fig.add_trace(_mesh_trace(seg, stale, colours, "stale modules", 0.3))
    # clickable nodes: roots and leaf tips
    tips = scene.tips() if n else np.zeros((0, 2, 3))
    sug = scene.suggestion
    shares = {r.port: r.share for r in scene.ranking}
    xs, ys, zs, ids, cols, text, symbols, sizes = [], [], [], [], [], [], [], []
    for i, m in enumerate(scene.modules):
        xs.append(scene.origin[i, 0])
        ys.append(scene.origin[i, 1])
        zs.append(scene.origin[i, 2])
        ids.append(m.id)
        cols.append(NO_DATA if m.R is None else resource_colour(m.R))
        text.append(f"{m.id} ({m.level}) · R {m.R:.3f}" if m.R is not None else f"{m.id} ({m.level}) · no data yet")
        text[-1] += f" · pose: {m.pose_text}" + (" · STALE" if m.stale else "")
        symbols.append("square")
        sizes.append(6)
        for leaf in (1, 2):
            port = f"{m.id}-{leaf}"
            R = m.R_out[leaf - 1]
            V = m.V[leaf - 1]
            xs.append(tips[i, leaf - 1, 0])
            ys.append(tips[i, leaf - 1, 1])
            zs.append(tips[i, leaf - 1, 2])
            ids.append(port)
            cols.append(NO_DATA if R is None else resource_colour(R))
            t = port + ("" if R is None else f" · R_out {R:.3f}") + ("" if V is None else f" · V {V:.4g}")
            if port in shares:
                t += f" · free leaf, {100 * shares[port]:.0f}% of the free-leaf R"
            text.append(t)
            symbols.append("circle")
            sizes.append(5)
    fig.add_trace(
        go.Scatter3d(
            x=xs,
            y=ys,
            z=zs,
            mode="markers",
            customdata=ids,
            text=text,
            hovertemplate="%{text}<extra></extra>",
            marker={"color": cols, "size": sizes, "symbol": symbols, "line": {"color": "#333", "width": 1}},
            name="modules and leaves",
            showlegend=False,
        )
    )
    if sug is not None and sug.port in ids:
        k = ids.index(sug.port)
        fig.add_trace(
            go.Scatter3d(
                x=[xs[k]],
                y=[ys[k]],
                z=[zs[k]],
                mode="markers+text",
                customdata=[sug.port],
                marker={"color": SUGGESTED, "size": 11, "symbol": "diamond", "line": {"color": "#7a5a00", "width": 2}},
                text=[f"★ {sug.port} {100 * sug.share:.0f}%"],
                textposition="top center",
                textfont={"color": "#7a5a00", "size": 14},
                name=f"suggested: {sug.port}",
                hovertemplate="%{text}<extra></extra>",
            )
        )
    flagged = [i for i, m in enumerate(scene.modules) if m.flagged]
    if flagged:
        forks = scene.forks()
        fig.add_trace(
            go.Scatter3d(
                x=forks[flagged, 0],
                y=forks[flagged, 1],
                z=forks[flagged, 2],
                mode="markers+text",
                customdata=[scene.modules[i].id for i in flagged],
                marker={"color": FLAG, "size": 8, "symbol": "x"},
                textfont={"color": FLAG, "size": 12},
                textposition="middle right",
                text=[f"⚠ {scene.modules[i].id}: {scene.modules[i].pose_text}" for i in flagged],
                name="pose not measured",
                hovertemplate="%{text}<extra></extra>",
            )
        )
    lo, hi = scene.bounds()
    centre = (lo + hi) / 2.0
    if environment:
        _environment(fig, scene, centre)
    # the colour scale of R, as the legend
    fig.add_trace(
        go.Scatter3d(
            x=[centre[0]],
            y=[centre[1]],
            z=[lo[2]],
            mode="markers",
            hoverinfo="skip",
            showlegend=False,
            marker={
                "size": 0.1,
                "color": [0.5],
                "colorscale": _COLORSCALE,
                "cmin": 0.0,
                "cmax": 1.0,
                "opacity": 0.0,
                "colorbar": {"title": {"text": "R"}, "len": 0.6, "thickness": 14, "tickvals": [0, 0.25, 0.5, 0.75, 1]},
            },
        )
    )
    fig.update_layout(
        height=height,
        margin={"l": 0, "r": 0, "t": 30 if title else 6, "b": 0},
        uirevision="plant3d",
        title={"text": title, "x": 0.01} if title else None,
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        scene={
            "aspectmode": "data",
            "xaxis": {"title": {"text": "x (m)"}, "backgroundcolor": "#f4f2ea"},
            "yaxis": {"title": {"text": "y (m)"}, "backgroundcolor": "#f4f2ea"},
            "zaxis": {"title": {"text": "z (m)"}, "backgroundcolor": "#ebe7da"},
            "camera": {"eye": {"x": 1.1, "y": -1.7, "z": 0.7}, "up": {"x": 0, "y": 0, "z": 1}},
        },
        paper_bgcolor="#fbfaf5",
    )
    return fig


def _environment(fig: go.Figure, scene: Scene, centre: np.ndarray) -> None:
    for lp in scene.lamps:
        p = np.asarray(lp.position, dtype=float)
        d = np.asarray(lp.direction, dtype=float)
        d = d / (np.linalg.norm(d) or 1.0)
        colour = "#f2b400" if lp.on else "#888888"
        label = f"lamp {lp.id}" + ("" if lp.on else " (off)")
        fig.add_trace(
            go.Scatter3d(
                x=[p[0]],
                y=[p[1]],
                z=[p[2]],
                mode="markers+text",
                text=[label],
                textposition="top center",
                marker={"color": colour, "size": 9, "symbol": "diamond-open", "line": {"width": 3, "color": colour}},
                name=f"{label}: intensity {lp.intensity:g}, beam {lp.beam_width:g}°",
                hovertemplate=f"{label}<extra></extra>",
            )
        )
        if lp.beam_width < 360.0:
            end = p + 0.6 * d
            fig.add_trace(
                go.Scatter3d(
                    x=[p[0], end[0]],
                    y=[p[1], end[1]],
                    z=[p[2], end[2]],
                    mode="lines",
                    line={"color": colour, "width": 6},
                    hoverinfo="skip",
                    showlegend=False,
                )
            )
            if lp.on:
                verts, faces = cone(p, d, lp.beam_width / 2.0, 0.5)
                fig.add_trace(
                    go.Mesh3d(
                        x=verts[:, 0],
                        y=verts[:, 1],
                        z=verts[:, 2],
                        i=faces[:, 0],
                        j=faces[:, 1],
                        k=faces[:, 2],
                        color="#ffd84a",
                        opacity=0.18,
                        hoverinfo="skip",
                        showlegend=False,
                        name=f"beam {lp.id}",
                    )
                )
    reach = 2.5
    for k, sh in enumerate(scene.shades):
        verts, faces = rectangle(sh.center, sh.normal, sh.size)
        reach = max(reach, float(np.max(np.linalg.norm(verts - centre, axis=1))) * 1.15)
        fig.add_trace(
            go.Mesh3d(
                x=verts[:, 0],
                y=verts[:, 1],
                z=verts[:, 2],
                i=faces[:, 0],
                j=faces[:, 1],
                k=faces[:, 2],
                color="#6b6b6b",
                opacity=0.05 + 0.2 * sh.opacity,
                legendgroup="shades",
                showlegend=k == 0,
                name=f"shades ({len(scene.shades)})",
                hovertemplate=f"shade {sh.id} (opacity {sh.opacity:g})<extra></extra>",
            )
        )
    if scene.sun is not None:
        elev, az = scene.sun.position(scene.time)
        d = scene.sun.direction(scene.time)
        when = scene.sun.moment(scene.time)
        local = when.timestamp() + scene.sun.utc_offset * 3600.0
        import datetime as _dt

        clock = _dt.datetime.fromtimestamp(local, tz=_dt.UTC).strftime("%H:%M")
        label = f"sun {clock}: elevation {elev:.0f}°, azimuth {az:.0f}°"
        if elev <= 0.0:
            label = f"sun {clock}: below the horizon ({elev:.0f}°)"
        far = centre + reach * d
        near = centre + 0.4 * reach * d
        colour = "#ff9f1c" if elev > 0 else "#9aa0a6"
        fig.add_trace(
            go.Scatter3d(
                x=[far[0], near[0]],
                y=[far[1], near[1]],
                z=[far[2], near[2]],
                mode="lines+markers+text",
                line={"color": colour, "width": 5, "dash": "dash"},
                marker={"size": [16, 0.1], "color": colour, "symbol": "circle"},
                text=["☀", ""],
                textposition="top center",
                textfont={"size": 18, "color": colour},
                name=label,
                hovertemplate=f"{label}<extra></extra>",
            )
        )


def legend_text(scene: Scene) -> str:
    """One line under the figure: what tube radius and colour mean, and the poses' source."""
    src = "the twin's world" if scene.poses_from == "world" else "the modules' accelerometers (heading from the design)"
    flagged = scene.flagged
    return (
        f"tube radius: V on a fixed log scale ({V_SCALE_MIN:g} … 1), colour: R (0 least … 1 most) · poses from {src}"
        + (f" · ⚠ not measured: {', '.join(flagged)}" if flagged else "")
    )


def figure_json_size(fig: go.Figure) -> int:
    """Bytes of the figure as JSON (what the dashboard sends per update)."""
    return len(fig.to_json())


def describe(fig: go.Figure) -> dict[str, Any]:
    """Trace names and counts (for tests and benchmarks)."""
    return {"traces": [t.name for t in fig.data], "n": len(fig.data)}
