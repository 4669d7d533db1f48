"""The station's live dashboard: the structure drawn as a plant, updated every second.

Built with Dash, dash-cytoscape (the graph) and Plotly (the time series); every script and
style sheet is served from the installed packages (``serve_locally``), so it works with no
internet. It reads the station only through :class:`~vmcbraid.views.view.StationView`.

* The plant: each module a Y (root square below, leaves ``RPN2-1``/``RPN2-2`` above), root
  module at the bottom, growth upward (positions from :func:`vmcbraid.views.plant.layout`).
  Arrows follow the resource; a vessel's width follows V; node colour follows R on the
  paper's scale (legend below the graph); the suggested leaf has a gold ring, a star and
  its share. Stale modules are faded with a dashed outline; a plug that the connectivity
  file lists but the modules do not report as connected is a dashed red line.
* A badge next to the suggestion when modules hang from several parents and the plant can
  settle in more than one steady state (``HistoryAdvisor``): which one its vessels lead to,
  and whether the suggested leaf is the same in all of them.
* Click a node: the module's time series of S, V, R, light and tilt, and its status
  (connected ports, gaps, restarts, last seen).
* The "3D" tab beside the graph: the plant in space (:mod:`vmcbraid.views.dashboard3d`).

Use :func:`create_app` to embed, :func:`start_server` to run it in a thread (tests, the
station's ``listen --dashboard``) or :func:`serve` to run it in the foreground. Both serve
with waitress: a fixed pool of threads, a cap on open connections, idle connections closed,
and a request the app cannot serve answered 4xx with one log line (:func:`guard_requests`).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import logging
import os
import threading
from dataclasses import dataclass
from typing import Any

import dash
import dash_cytoscape as cyto
import flask
import plotly.graph_objects as go
import waitress
import waitress.wasyncore
from dash import Input, Output, State, dcc, html
from plotly.subplots import make_subplots
from werkzeug.exceptions import HTTPException

from ..model import ConfigError, Genome
from ..model.genome import leaves_warning
from ..telemetry.schema import IterationRecord
from . import serving
from .dashboard3d import ASSETS_IGNORE, head_3d, layout_3d, register_3d
from .logs import with_breaks
from .pacing import answered, pace_stores, register_pace
from .plant import MAX_WIDTH, RESOURCE_SCALE, HistoryAdvisor, Plant, PlantNode, build_plant, history_text
from .timefmt import axis_origin, clock_axis_label, clock_text, clock_ticks, header_text, is_run_time, seconds_text
from .view import StationSnapshot, StationView

#: The badge shown when the suggestion depends on the plant's history.
HISTORY_BADGE = {
    "background": "#fff1d6",
    "border": "1px solid #d08a00",
    "borderRadius": "4px",
    "padding": "2px 8px",
    "color": "#6b4500",
}

LEAVES_WARNING = {
    **HISTORY_BADGE,
    "background": "#ffe3e0",
    "border": "1px solid #c0392b",
    "color": "#7b1c12",
    "cursor": "help",
}
"""More growing tips than 1/σ (the whole warning is its tooltip)."""

#: Pixels per layout unit of :mod:`vmcbraid.views.plant`.
SCALE_X = 110.0
SCALE_Z = 95.0

STYLESHEET: list[dict[str, Any]] = [
    {
        "selector": "node",
        "style": {
            "label": "data(label)",
            "background-color": "data(colour)",
            "border-width": 1,
            "border-color": "#333",
            "font-size": "data(fs)",
            "color": "#222",
            "text-outline-color": "#fff",
            "text-outline-width": 2,
            "width": "data(size)",
            "height": "data(size)",
        },
    },
    {
        "selector": "node.root",
        "style": {
            "shape": "round-rectangle",
            "text-valign": "center",
            "text-halign": "right",
            "text-margin-x": 6,
            "font-weight": "bold",
        },
    },
    {"selector": "node.leaf", "style": {"text-valign": "top", "text-margin-y": -4}},
    {"selector": "node.root.compact", "style": {"text-halign": "center", "text-valign": "center", "text-margin-x": 0}},
    {
        "selector": "node.suggested",
        "style": {"border-width": 7, "border-color": "#ffbf00", "font-weight": "bold", "color": "#7a5a00"},
    },
    {
        "selector": "edge",
        "style": {"curve-style": "straight", "target-arrow-shape": "triangle", "arrow-scale": 0.9},
    },
    {
        "selector": "edge.vessel",
        "style": {"width": "data(width)", "line-color": "#5b4a2f", "target-arrow-color": "#5b4a2f"},
    },
    {
        "selector": "edge.plug",
        "style": {"width": 2, "line-color": "#999", "line-style": "dotted", "target-arrow-shape": "none"},
    },
    {"selector": "edge.unplugged", "style": {"line-color": "#d00000", "line-style": "dashed", "width": 3}},
    {
        "selector": ".stale",
        "style": {"opacity": 0.35, "border-style": "dashed", "border-width": 3, "border-color": "#555"},
    },
    {"selector": "edge.stale", "style": {"line-style": "dashed"}},
    {"selector": "node.missing", "style": {"background-color": "#cccccc", "border-style": "dashed"}},
    {"selector": "node:selected", "style": {"overlay-color": "#00a0ff", "overlay-opacity": 0.25, "overlay-padding": 6}},
]


LABEL_PX = 15.0
"""Size on screen (px) of the node labels, whatever the number of modules."""


def _extent(plant: Plant) -> tuple[float, float]:
    xs = [n.x * SCALE_X for n in plant.nodes] or [0.0]
    zs = [n.z * SCALE_Z for n in plant.nodes] or [0.0]
    return max(xs) - min(xs), max(zs) - min(zs)


def fit_zoom(plant: Plant, canvas: tuple[float, float] | None, padding: float = 40.0) -> float:
    """The zoom at which the drawing fills a canvas of ``canvas`` pixels (as cytoscape's fit)."""
    w, h = _extent(plant)
    cw, ch = canvas or (900.0, 600.0)
    return max(0.05, min(4.0, (cw - 2 * padding) / max(w + 160.0, 1.0), (ch - 2 * padding) / max(h + 60.0, 1.0)))


_CHAR_EM = 0.72
"""Width of a label's character in ems, on the wide side (digits and ★ in bold sans-serif)."""


def _leaf_labels(plant: Plant, zoom: float, fs: float, size: float, short: bool, tiny: bool) -> dict[str, str]:
    """The text above each leaf: its name where names fit between leaves, else the suggested
    leaf's star and share and free leaves' numbers; then, in order of importance (the suggested
    leaf first), a label whose box on screen would touch one already placed is left out."""
    leaf_gap_px = SCALE_X * zoom
    wanted: list[tuple[int, PlantNode, str]] = []
    for n in plant.nodes:
        if n.kind != "leaf":
            continue
        label = n.label
        if short:
            # an occupied leaf carries its child, which is named
            if n.suggested:
                label = f"★ {100 * (n.share or 0):.0f}%"
            else:
                label = "" if tiny or not n.free else str(n.leaf)
        elif n.suggested and leaf_gap_px < 0.62 * 1.15 * LABEL_PX * len(n.label) + 10:
            label = f"★ {100 * (n.share or 0):.0f}%"
        wanted.append((0 if n.suggested else (1 if n.free else 2), n, label))
    out: dict[str, str] = {}
    placed: list[tuple[float, float, float, float]] = []
    for _, n, label in sorted(wanted, key=lambda w: w[0]):
        if not label:
            out[n.id] = ""
            continue
        px = LABEL_PX * (1.15 if n.suggested else 1.0)
        node_px = size * zoom * (1.4 if n.suggested else 1.0) + (7 if n.suggested else 1) * zoom  # with its border
        w = _CHAR_EM * px * len(label) + 6  # the text's white outline on both sides
        x, y = n.x * SCALE_X * zoom, -n.z * SCALE_Z * zoom
        bottom = y - node_px / 2 - 4 * zoom + 2
        box = (x - w / 2, bottom - 1.3 * px, x + w / 2, bottom)
        if not n.suggested and any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in placed):
            out[n.id] = ""
            continue
        placed.append(box)
        out[n.id] = label
    return out


def plant_elements(plant: Plant, canvas: tuple[float, float] | None = None) -> list[dict[str, Any]]:
    """Cytoscape elements (preset positions, y downward) for a plant drawing.

    Node and label sizes follow the zoom at which the drawing fills ``canvas`` (width, height
    in pixels, as the page reports it), so labels read the same on screen at 3 or 30 modules;
    where leaves stand too close for their names, a leaf shows only its number (the suggested
    leaf always its name and share).
    """
    zoom = fit_zoom(plant, canvas)
    fs = LABEL_PX / zoom
    size = min(26.0 / zoom, 0.42 * SCALE_X)
    leaf_gap_px = SCALE_X * zoom  # leaves stand at least one slot apart
    short = leaf_gap_px < 7.5 * LABEL_PX * 0.62  # "RPN12-1" does not fit between two leaves
    tiny = leaf_gap_px < 1.6 * LABEL_PX
    # roots stand at least two slots apart; a name beside the node must fit in between
    roots = [n.label for n in plant.nodes if n.kind == "root"]
    longest = max((len(r) for r in roots), default=4)
    compact = 2 * leaf_gap_px < 0.68 * 1.25 * LABEL_PX * longest + size * zoom * 1.25 + 14
    prefix = os.path.commonprefix(roots) if len(roots) > 1 else ""  # noqa: RUF071  # module ids, not paths: char by char
    prefix = prefix.rstrip("0123456789")
    els: list[dict[str, Any]] = []
    labels = _leaf_labels(plant, zoom, fs, size, short, tiny)
    for n in plant.nodes:
        classes = [n.kind]
        if n.suggested:
            classes.append("suggested")
        if n.free:
            classes.append("free")
        if n.stale:
            classes.append("stale")
        if n.missing:
            classes.append("missing")
        label = labels.get(n.id, n.label)
        if n.kind == "root" and compact:
            classes.append("compact")  # the module's number on its node (the ids' common prefix left out)
            label = n.label[len(prefix) :] or n.label
        big = 1.25 if n.kind == "root" else (1.4 if n.suggested else 1.0)
        els.append(
            {
                "data": {
                    "id": n.id,
                    "module": n.module,
                    "label": label,
                    "colour": n.colour,
                    "R": n.R,
                    "leaf": n.leaf,
                    "share": n.share,
                    "fs": round(fs * (1.15 if n.suggested else 1.0), 2),
                    "size": round(size * big, 2),
                    "name": n.label,
                },
                "position": {"x": n.x * SCALE_X, "y": -n.z * SCALE_Z},
                "classes": " ".join(classes),
                "grabbable": False,
            }
        )
    for e in plant.edges:
        classes = [e.kind]
        if not e.connected:
            classes.append("unplugged")
        if e.stale:
            classes.append("stale")
        els.append(
            {
                "data": {"id": e.id, "source": e.source, "target": e.target, "V": e.V, "width": round(e.width, 3)},
                "classes": " ".join(classes),
            }
        )
    return els


_TAB = {"padding": "6px", "lineHeight": "20px"}

DETAILS_IDLE = {"flex": "0 1 340px", "minWidth": "260px", "overflowY": "auto", "minHeight": "0"}
"""The details column before anything is selected: the hint and the last events (the plant
takes the rest of the width)."""
DETAILS_OPEN = {**DETAILS_IDLE, "flex": "0 0 40%", "minWidth": "380px"}
"""The details column once a module is selected: its time series and status."""
_TAB_ON = {**_TAB, "fontWeight": "bold", "borderTop": "3px solid #7a5a00"}


def _clock(t: float) -> str:
    return clock_text(t)


HELP_LIGHT = "λ (light): mean of the leaf's 4 photoresistors, 0 dark … 1 bright"
HELP_TILT = "φ (tilt): 1 − arm's angle from vertical / 180°; 0.83 upright, 0.5 level"


def _legend() -> html.Div:
    stops = ", ".join(f"{c} {100 * x:.0f}%" for x, c in RESOURCE_SCALE)
    return html.Div(
        id="legend",
        style={
            "display": "flex",
            "columnGap": "16px",
            "rowGap": "2px",
            "alignItems": "center",
            "flexWrap": "wrap",
            "fontSize": "12px",
            "flex": "0 0 auto",
            "paddingTop": "4px",
        },
        children=[
            html.Div(
                [
                    html.Div(
                        [html.B("R "), html.Span("0 least"), html.Span("0.5"), html.Span("1 most")],
                        style={"display": "flex", "justifyContent": "space-between", "width": "200px"},
                    ),
                    html.Div(
                        style={
                            "width": "200px",
                            "height": "10px",
                            "background": f"linear-gradient(to right, {stops})",
                            "border": "1px solid #444",
                        },
                        id="legend-bar",
                    ),
                ]
            ),
            html.Span(
                [
                    html.Span(
                        style={
                            "width": "40px",
                            "height": f"{MAX_WIDTH / 1.5:g}px",
                            "background": "#5b4a2f",
                            "display": "inline-block",
                            "verticalAlign": "middle",
                        }
                    ),
                    " arrow width: V (widest now = full)",
                ]
            ),
            html.Span("★ gold ring: suggested leaf, its share of the free-leaf R"),
            html.Span("faded, dashed: stale module"),
            html.Span("red dashed: plug not reported connected"),
            html.Span("a leaning module is drawn at its measured lean"),
        ],
    )


def _timeseries(module: str, records: list[IterationRecord], focus_leaf: int) -> go.Figure:
    fig = make_subplots(
        rows=5,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.035,
        subplot_titles=("S (success)", "V (vessel)", "R (resource)", HELP_LIGHT, HELP_TILT),
    )
    if records:
        t0 = axis_origin(records[0].time)
        t, rows = with_breaks([r.time - t0 for r in records], records)
        colours = ("#1f77b4", "#d62728")
        for i in range(2):
            port = f"{module}-{i + 1}"
            width = 3 if focus_leaf == i + 1 else 1.6
            series = (
                [None if r is None else r.S[i] for r in rows],
                [None if r is None else r.V[i] for r in rows],
                [None if r is None else r.R_out[i] for r in rows],
                [None if r is None else r.light[i] for r in rows],
                [None if r is None else r.tilt[i] for r in rows],
            )
            for row, ys in enumerate(series, 1):
                fig.add_trace(
                    go.Scatter(
                        x=t,
                        y=ys,
                        mode="lines",
                        name=port,
                        legendgroup=port,
                        showlegend=row == 1,
                        line={"color": colours[i], "width": width},
                    ),
                    row=row,
                    col=1,
                )
        fig.add_trace(
            go.Scatter(
                x=t,
                y=[None if r is None else r.R for r in rows],
                mode="lines",
                name=f"{module} R",
                line={"color": "#555", "dash": "dash", "width": 1.2},
            ),
            row=3,
            col=1,
        )
        # ticks read as the header's clock; hovering shows the seconds
        times = [x for x in t if x is not None]
        vals, texts = clock_ticks(min(times), max(times), t0)
        fig.update_xaxes(tickvals=vals, ticktext=texts)
        fig.update_xaxes(title_text=clock_axis_label(t0), row=5, col=1)
        for row in (3, 4, 5):
            fig.update_yaxes(range=[-0.03, 1.03], row=row, col=1)
    fig.update_layout(
        height=640,
        margin={"l": 50, "r": 10, "t": 70, "b": 40},
        uirevision=module,
        title={"text": f"{module}", "x": 0.01, "y": 0.985},
        legend={"orientation": "h", "y": 1.1, "x": 0.2},
    )
    fig.update_annotations(font_size=12)
    return fig


def _status_block(snap: StationSnapshot, module: str) -> list[Any]:
    rec = snap.records.get(module)
    st = snap.status.get(module)
    rows: list[tuple[str, str]] = []
    if st is not None:
        ago = snap.time - st.last_seen
        rows.append(("state", "STALE" if st.stale else "live"))
        rows.append(("last seen", f"{clock_text(st.last_seen)} ({ago:.1f} s ago)"))
        rows.append(("gaps", str(st.gaps)))
        rows.append(("restarts", str(st.restarts)))
        rows.append(("boot id", st.boot_id or (rec.boot_id if rec else "")))
    else:
        rows.append(("state", "no message yet"))
    plugged = snap.parents.get(module, [])
    if rec is not None:
        rows.append(("iteration", str(rec.iteration)))
        parents = []
        for p in range(len(rec.parent_connected)):
            if rec.parent_connected[p]:
                at = plugged[p] if p < len(plugged) else "?"
                R_in = rec.R_in[p]
                parents.append(f"parent port {p + 1} ← {at}" + ("" if R_in is None else f" (R {R_in:.3f})"))
        rows.append(("parent ports", ", ".join(parents) or "none connected (generates R0)"))
        kids = [c for c, ports in snap.parents.items() if any(x.startswith(f"{module}-") for x in ports)]
        leaves = []
        for i in range(len(rec.child_connected)):
            port = f"{module}-{i + 1}"
            child = next((c for c in kids if port in snap.parents[c]), None)
            if rec.child_connected[i]:
                leaves.append(f"{port}: child {child or '?'}")
            else:
                leaves.append(f"{port}: free (R {rec.R_out[i]:.3f})" + (f", but {child} is listed" if child else ""))
        rows.append(("leaf ports", "; ".join(leaves)))
        rows.append(
            ("R, S_m", f"R {rec.R:.4f} ({'generated' if rec.generated else 'from parents'}), S_m {rec.S_m:.4f}")
        )
        if rec.events:
            rows.append(("events (latest record)", ", ".join(rec.events)))
    elif plugged:
        rows.append(("plugged into", ", ".join(plugged)))
    return [
        html.Table(
            [html.Tr([html.Th(k, style={"textAlign": "left", "paddingRight": "12px"}), html.Td(v)]) for k, v in rows],
            id="status-table",
        )
    ]


RECENT_EVENTS = 8
"""Events of the whole structure shown under "last events"."""


def _collect_events(
    view: StationView,
    snap: StationSnapshot,
    recent: collections.deque[tuple[float, str, str]],
    seen: dict[str, tuple[str, int]],
) -> None:
    """Add the events of every module's records since the last refresh (newest last)."""
    new = []
    for m, rec in snap.records.items():
        last = seen.get(m)
        if last == (rec.boot_id, rec.iteration):
            continue
        # back to the record seen last (however many arrived since, up to the history kept)
        since = rec.iteration - last[1] if last is not None and last[0] == rec.boot_id else 600
        for r in view.history(m, min(600, max(20, since + 1))):
            if last is not None and r.boot_id == last[0] and r.iteration <= last[1]:
                continue
            new += [(r.time, m, e) for e in r.events]
        seen[m] = (rec.boot_id, rec.iteration)
    for item in sorted(new):
        recent.append(item)


def _recent_block(recent: collections.deque[tuple[float, str, str]]) -> Any:
    if not recent:
        return html.Div("last events of the structure: none yet", id="recent-none", style={"color": "#666"})
    items = [html.Li(f"{clock_text(t)}  {m}: {e}") for t, m, e in reversed(recent)]
    return html.Details(
        [
            html.Summary(f"last events of the structure ({len(recent)})"),
            html.Ul(items, id="recent-list", style={"margin": "2px 0", "paddingLeft": "18px"}),
        ],
        open=True,
    )


def create_app(
    view: StationView,
    *,
    interval_ms: int = 1000,
    history_limit: int = 600,
    title: str = "vmc-braid station",
    genome: Genome | None = None,
    world_log: Any = None,
) -> dash.Dash:
    """Build the dashboard app reading ``view``.

    Args:
        view: the station (live aggregator or :class:`~vmcbraid.views.replay.RecordedStation`).
        interval_ms: refresh period in milliseconds (at most 1000 for "once a second").
        history_limit: most records per module in the time series.
        title: page title.
        genome: the genome the modules run (default: the paper's), for the badge that says
            whether the suggestion depends on the plant's history (modules on several parents).
        world_log: the twin's :class:`~vmcbraid.twin.worldlog.WorldLog` (live or read back):
            the 3D tab's poses, lamps, shades and sun; None: poses from the accelerometers.

    Returns:
        The Dash app; its Flask server is ``app.server``.
    """
    advisor = HistoryAdvisor(genome)
    app = dash.Dash(__name__, title=title, serve_locally=True, update_title=None, **ASSETS_IGNORE)
    app.scripts.config.serve_locally = True
    app.css.config.serve_locally = True
    # a slider's tooltip ("2998.9 s") on one line
    css = 'html, body {margin: 0} [id$="-tooltip-1-content"] {white-space: nowrap}'
    app.index_string = app.index_string.replace(
        "{%css%}", "{%css%}<style>" + css + "</style>" + head_3d(app.get_asset_url)
    )
    # the page fills the window: the header on top, below it the plant (filling what is
    # left of the height, its legend under it) and the details column, which scrolls itself
    app.layout = html.Div(
        style={
            "fontFamily": "DejaVu Sans, Arial, sans-serif",
            "margin": "0",
            "padding": "8px 10px",
            "height": "100vh",
            "boxSizing": "border-box",
            "display": "flex",
            "flexDirection": "column",
        },
        children=[
            html.Div(
                style={
                    "display": "flex",
                    "gap": "24px",
                    "alignItems": "baseline",
                    "flexWrap": "wrap",
                    "flex": "0 0 auto",
                },
                children=[
                    html.H2(title, style={"margin": "0", "fontSize": "22px"}),
                    html.Span(id="clock"),
                    html.Span(id="suggestion", style={"fontWeight": "bold", "color": "#7a5a00"}),
                    html.Span(id="history", style={"display": "none"}),
                    html.Span(id="health"),
                    html.Span(id="leaves-warning", style={"display": "none"}),
                ],
            ),
            html.Div(
                style={"display": "flex", "gap": "12px", "flex": "1 1 auto", "minHeight": "0", "marginTop": "6px"},
                children=[
                    html.Div(
                        id="plant-column",
                        # all the width the details leave, whatever the tab shows (a basis of
                        # 0: the column's width never follows its content's)
                        style={
                            "flex": "1 1 0px",
                            "minWidth": "420px",
                            "display": "flex",
                            "flexDirection": "column",
                            "minHeight": "0",
                            "overflow": "hidden",
                        },
                        children=[
                            dcc.Tabs(
                                id="plant-view",
                                value="graph",
                                style={"height": "34px", "flex": "0 0 auto"},
                                parent_style={
                                    "flex": "1 1 auto",
                                    "display": "flex",
                                    "flexDirection": "column",
                                    "minHeight": "0",
                                },
                                content_style={
                                    "flex": "1 1 auto",
                                    "display": "flex",
                                    "flexDirection": "column",
                                    "minHeight": "0",
                                },
                                children=[
                                    dcc.Tab(
                                        label="plant graph",
                                        value="graph",
                                        style=_TAB,
                                        selected_style=_TAB_ON,
                                        children=[
                                            html.Div(
                                                style={
                                                    **{
                                                        "flex": "1 1 auto",
                                                        "display": "flex",
                                                        "flexDirection": "column",
                                                        "minHeight": "0",
                                                    },
                                                    "height": "100%",
                                                },
                                                children=[
                                                    cyto.Cytoscape(
                                                        id="plant",
                                                        elements=[],
                                                        layout={"name": "preset", "fit": True, "padding": 40},
                                                        stylesheet=STYLESHEET,
                                                        style={
                                                            "width": "100%",
                                                            "flex": "1 1 auto",
                                                            "minHeight": "300px",
                                                            "height": "100%",
                                                            "border": "1px solid #ddd",
                                                            "background": "#fbfaf5",
                                                        },
                                                        autoungrabify=True,
                                                        minZoom=0.05,
                                                        maxZoom=4,
                                                    ),
                                                    _legend(),
                                                ],
                                            )
                                        ],
                                    ),
                                    dcc.Tab(
                                        label="3D",
                                        value="3d",
                                        style=_TAB,
                                        selected_style=_TAB_ON,
                                        children=[layout_3d(world_log is not None)],
                                    ),
                                ],
                            )
                        ],
                    ),
                    html.Div(
                        id="details",
                        style=DETAILS_IDLE,
                        children=[
                            html.Div("Click a module or leaf to see its time series and status.", id="hint"),
                            html.Div(id="recent", style={"fontSize": "13px", "margin": "4px 0"}),
                            html.Div(id="status"),
                            dcc.Graph(
                                id="timeseries",
                                figure=go.Figure(),
                                config={"displaylogo": False},
                                responsive=True,
                                style={"display": "none"},
                            ),
                        ],
                    ),
                ],
            ),
            dcc.Store(id="selected"),
            *pace_stores("details"),
            dcc.Store(id="details-drawn"),
            dcc.Store(id="drawn"),
            dcc.Store(id="canvas"),
            dcc.Interval(id="tick", interval=interval_ms, n_intervals=0),
        ],
    )
    # the plant's size in the window, for node and label sizes that read the same at any size
    app.clientside_callback(
        "function(n){var e=document.getElementById('plant');"
        "return e ? [e.clientWidth, e.clientHeight] : window.dash_clientside.no_update;}",
        Output("canvas", "data"),
        Input("tick", "n_intervals"),
    )
    recent_events: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=RECENT_EVENTS)
    seen_events: dict[str, tuple[str, int]] = {}

    @app.callback(
        Output("plant", "elements"),
        Output("plant", "layout"),
        Output("drawn", "data"),
        Output("clock", "children"),
        Output("clock", "title"),
        Output("suggestion", "children"),
        Output("history", "children"),
        Output("history", "style"),
        Output("health", "children"),
        Output("recent", "children"),
        Output("leaves-warning", "children"),
        Output("leaves-warning", "title"),
        Output("leaves-warning", "style"),
        Input("tick", "n_intervals"),
        State("drawn", "data"),
        State("canvas", "data"),
    )
    def _refresh(_n: int, drawn: Any, canvas: Any) -> tuple[Any, ...]:
        snap = view.snapshot()
        plant = build_plant(snap)
        sug = plant.suggestion
        text = (
            f"suggestion: braid the next module onto {sug.port} ({100 * sug.share:.0f}% of the resource)"
            if sug
            else "no free leaf"
        )
        badge = history_text(advisor(snap))
        badge_style = HISTORY_BADGE if badge else {"display": "none"}
        stale = sorted(m for m, s in snap.status.items() if s.stale)
        n = len(plant.modules)
        health = f"{n} module{'s' if n != 1 else ''}" + (f" · stale: {', '.join(stale)}" if stale else " · all live")
        size = None
        if (
            isinstance(canvas, list)
            and len(canvas) == 2
            and all(isinstance(v, (int, float)) and v > 50 for v in canvas)
        ):
            size = (float(canvas[0]), float(canvas[1]))
        # refit the view only when the structure or the window changed, so a user's zoom and pan stay put
        shape = [[e.source, e.target] for e in plant.edges] + [[str(size)]]
        layout: object = dash.no_update
        if shape != drawn:
            layout = {"name": "preset", "fit": True, "padding": 40, "animate": False, "structure": len(shape)}
        _collect_events(view, snap, recent_events, seen_events)
        recent = _recent_block(recent_events)
        free = sum(1 for nd in plant.nodes if nd.free)
        warning = leaves_warning(free) if free else None
        warn = (f"⚠ {free} free leaves > 1/σ", warning, LEAVES_WARNING) if warning else ("", "", {"display": "none"})
        return (
            plant_elements(plant, size),
            layout,
            shape,
            header_text(snap.time),
            seconds_text(snap.time, 0.0) if is_run_time(snap.time) else None,
            text,
            badge,
            badge_style,
            health,
            recent,
            *warn,
        )

    register_3d(app, view, world_log)

    @app.callback(Output("selected", "data"), Input("plant", "tapNodeData"), prevent_initial_call=True)
    def _select(data: dict[str, Any] | None) -> Any:
        if not data:
            return dash.no_update
        return {"module": data.get("module"), "node": data.get("id"), "leaf": data.get("leaf", 0)}

    register_pace(app, "details")

    @app.callback(
        Output("timeseries", "figure"),
        Output("timeseries", "style"),
        Output("status", "children"),
        Output("details", "style"),
        Output("details-drawn", "data"),
        Output("details-done", "data"),
        Input("details-ask", "data"),
        Input("selected", "data"),
        State("details-drawn", "data"),
    )
    def _details(ask: Any, sel: dict[str, Any] | None, drawn: Any) -> tuple[Any, ...]:
        done = answered(ask)
        if not sel or not sel.get("module"):
            return dash.no_update, dash.no_update, dash.no_update, dash.no_update, dash.no_update, done
        module = sel["module"]
        snap = view.snapshot()
        rec = snap.records.get(module)
        # the figure again only when the selection or the module's newest record changed
        leaf = int(sel.get("leaf") or 0)
        key = [module, leaf, None if rec is None else [rec.boot_id, rec.iteration]]
        head = html.H3(f"{sel.get('node')} (module {module})", id="selected-title", style={"margin": "6px 0"})
        status = [head, *_status_block(snap, module)]
        if key == drawn:
            return dash.no_update, dash.no_update, status, dash.no_update, dash.no_update, done
        fig = _timeseries(module, view.history(module, history_limit), leaf)
        return fig, {"display": "block", "width": "100%", "height": "640px"}, status, DETAILS_OPEN, key, done

    return app


# --- serving -------------------------------------------------------------------------------------
# waitress with the bounds of views/serving.py: a fixed pool of threads, caps on connections per
# client address and in all (the longest-waiting one shed), header and body deadlines a trickle
# cannot reset, bounded requests, malformed HTTP answered 400 by its parser.
SERVER_THREADS = serving.SERVER_THREADS
SERVER_CONNECTIONS = serving.SERVER_CONNECTIONS
SERVER_IDLE_TIMEOUT = serving.IDLE_TIMEOUT

_http_log = logging.getLogger("vmcbraid.dashboard")

DEFAULT_PORT = 8050
"""The dashboard's port unless one is given; when it is busy the commands take a free one."""


class PortInUse(ConfigError):
    """The port is taken by another program (``EADDRINUSE``)."""


def guard_requests(server: flask.Flask) -> None:
    """Answer a request the app cannot serve with 4xx and one log line, never a 500 with a traceback.

    Every request the page makes is well formed; one that makes the app raise (a body that is
    not the JSON a callback expects, a resource path that does not exist, values of the wrong
    type) comes from something else: GET and HEAD get 404, other methods 400. HTTP errors the
    app raises itself (404, 405, 415, ...) pass unchanged.
    """
    counts: collections.Counter[str] = collections.Counter()

    def refuse(exc: Exception) -> Any:
        if isinstance(exc, HTTPException):
            return exc
        req = flask.request
        code = 404 if req.method in ("GET", "HEAD") else 400
        kind = type(exc).__name__
        counts[kind] += 1
        if counts[kind] <= 5:  # then quiet: a scanner must not flood the log
            what = " ".join(str(exc).split())[:200]  # one line, whatever the exception says
            _http_log.warning(
                "dashboard: answered %d to %s %r (%s: %s)%s",
                code,
                req.method,
                req.path[:200],
                kind,
                what,
                " (further ones of this kind are not logged)" if counts[kind] == 5 else "",
            )
        _http_log.debug("dashboard: the request raised", exc_info=exc)
        return flask.Response(
            f"{code} {'Not Found' if code == 404 else 'Bad Request'}\n", status=code, mimetype="text/plain"
        )

    server.register_error_handler(Exception, refuse)
    server.extensions["vmcbraid_refused"] = counts


def _make_server(
    app: dash.Dash,
    host: str,
    port: int,
    *,
    threads: int = SERVER_THREADS,
    connections: int = SERVER_CONNECTIONS,
    idle_timeout: int = SERVER_IDLE_TIMEOUT,
) -> Any:
    """The waitress server of ``app``.

    Raises:
        ConfigError: the address cannot be listened on (taken, not an address of this PC, a
            port outside 0..65535).
    """
    guard_requests(app.server)
    if type(port) is not int or not 0 <= port <= 65535:
        raise ConfigError(f"expected a TCP port 0..65535, found {port!r}", key="port")
    try:
        return serving.make_server(
            app.server, host, port, threads=threads, connections=connections, idle_timeout=idle_timeout
        )
    except (OSError, ValueError, OverflowError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        if isinstance(exc, OSError) and exc.errno == errno.EADDRINUSE:
            raise PortInUse(f"cannot listen on {host}:{port}: {why}", key="port") from None
        raise ConfigError(f"cannot listen on {host}:{port}: {why}", key="port") from None


@dataclass
class DashboardServer:
    """A dashboard served from a background thread (see :func:`start_server`).

    Attributes:
        app: the Dash app.
        host, port: where it listens (the port actually bound, when 0 was asked).
    """

    app: dash.Dash
    host: str
    port: int
    _server: Any
    _thread: threading.Thread

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def refused(self) -> dict[str, int]:
        """Requests answered 4xx because the app could not serve them, by exception type."""
        return dict(self.app.server.extensions.get("vmcbraid_refused", {}))

    def stop(self) -> None:
        """Stop serving: close every connection, wait for the thread and the workers."""
        srv = self._server
        # closing runs in the server's own loop (its sockets are not touched from here)
        with contextlib.suppress(OSError):  # already closed
            srv.trigger.pull_trigger(lambda: waitress.wasyncore.close_all(srv._map))
        self._thread.join(timeout=10)
        srv.task_dispatcher.shutdown(timeout=5)


def start_server(
    view: StationView,
    host: str = "127.0.0.1",
    port: int = 8050,
    *,
    threads: int = SERVER_THREADS,
    connections: int = SERVER_CONNECTIONS,
    idle_timeout: int = SERVER_IDLE_TIMEOUT,
    **app_kwargs: Any,
) -> DashboardServer:
    """Serve the dashboard from a daemon thread; ``port=0`` picks a free port.

    Args:
        threads, connections, idle_timeout: the server's bounds (:data:`SERVER_THREADS`, ...).
        **app_kwargs: passed to :func:`create_app`.
    """
    app = create_app(view, **app_kwargs)
    server = _make_server(app, host, port, threads=threads, connections=connections, idle_timeout=idle_timeout)
    thread = threading.Thread(target=server.run, name="vmcbraid-dashboard", daemon=True)
    thread.start()
    return DashboardServer(app, host, int(server.effective_port), server, thread)


def serve(view: StationView, host: str = "127.0.0.1", port: int = 8050, **app_kwargs: Any) -> None:
    """Serve the dashboard in the foreground until interrupted (Ctrl-C).

    Args:
        view: the station to show.
        host: address to listen on (127.0.0.1 by default: only this PC; 0.0.0.0 to open it).
        port: TCP port.
        **app_kwargs: passed to :func:`create_app`; ``threads``, ``connections`` and
            ``idle_timeout`` to the server.
    """
    server_kw = {k: app_kwargs.pop(k) for k in ("threads", "connections", "idle_timeout") if k in app_kwargs}
    app = create_app(view, **app_kwargs)
    server = _make_server(app, host, port, **server_kw)
    print(f"vmcbraid station dashboard on http://{host}:{server.effective_port}/ (Ctrl-C to stop)", flush=True)
    try:
        server.run()
    finally:
        server.close()
