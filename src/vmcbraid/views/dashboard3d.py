"""The dashboard's "3D" tab: the plant in space, a time slider, the poses' source, a download.

:func:`layout_3d` gives the tab's content and :func:`register_3d` its callbacks; the
dashboard (:mod:`vmcbraid.views.dashboard`) places the tab beside the plant graph. Every
refresh feeds a :class:`~vmcbraid.views.scene.Timeline` (the moments seen so far), whether
the tab is shown or not; the figure is only built while it is shown, and only when the
moment or the poses' source changed.

* The slider runs over the moments seen, in seconds on the run's time axis (since the run's
  start; for wall time since the first record, as the time series count); its marks and the
  caption's clock read as the header's (``28:05``), the seconds show in their tooltips.
  "follow" keeps it at the newest moment, moving the slider turns it off.
* The figure fills what the window leaves above the controls, which stay in view at any
  window size (the page does not scroll).
* "poses": the twin's world (twin runs) or the modules' accelerometers.
* The scene is drawn by three.js in the browser (``assets/plant3d.js``, fed frames of
  :mod:`vmcbraid.views.view3d`); the frames at the slider's marks are kept in the browser
  (a store the server fills a few at a time), so moving the slider to a mark draws that
  moment at once, without waiting for the server (which still answers: follow, the ends).
* Click a root or leaf marker: the same time series and status as a click in the graph.
* "download": the structure at the slider's moment as GLB, OBJ, PLY, GraphML or JSON
  (:mod:`vmcbraid.views.export`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import dash
from dash import Input, Output, State, dcc, html

from ..twin.worldlog import WorldLog
from .pacing import answered, pace_stores, register_pace
from .plant3d import GL_PIXEL_RATIO_JS, figure_dict, legend_text
from .scene import Timeline
from .timefmt import axis_origin, clock_ticks, header_text, mark_text, seconds_text
from .view import StationView
from .view3d import frame_of_figure

CONFIG: dcc.Graph.Config = {"displaylogo": False, "scrollZoom": True, "plotGlPixelRatio": 1}
"""The graph's Plotly config; the browser replaces ``plotGlPixelRatio`` by its screen's pixel
ratio when the page opens (:data:`~vmcbraid.views.plant3d.GL_PIXEL_RATIO_JS`)."""

ASSETS_IGNORE: dict[str, Any] = {"assets_ignore": r"^plant3d\.js$", "assets_path_ignore": ["^vendor$"]}
"""The dashboard's assets Dash must not include as classic scripts (its arguments): three.js
(vendored, see ``assets/vendor/three/README.md``) and the view are ES modules, loaded by
the stand-in of :func:`head_3d`."""

_STUB = """window.vmcbraid3d = window.vmcbraid3d || {pending: [],
  load() { if (!this.loading) this.loading = import(%s); },
  show(id, f) { if (!f) return null; this.pending.push(['show', id, f]); this.load(); return f.key; },
  keep(id, s) { if (!s) return 0; this.pending.push(['keep', id, s]); this.load(); return 0; },
  scrub() { return null; }};"""
"""The view's stand-in until its module has loaded: the module (and three.js with it) is
loaded when the tab first has something to draw, and replays the calls queued meanwhile."""


def head_3d(asset_url: Callable[[str], str]) -> str:
    """What the page's head needs for the 3D view: an import map for three.js (served from
    the package, no network) and the view's stand-in, which loads the view's module when the
    tab first draws. ``asset_url`` gives the URL of a file of ``assets/`` (the dashboard's
    ``app.get_asset_url``)."""
    imports = {
        "three": asset_url("vendor/three/three.module.js"),
        "three/addons/": asset_url("vendor/three/addons/"),
    }
    return (
        f'<script type="importmap">{json.dumps({"imports": imports})}</script>'
        f"<script>{_STUB % json.dumps(asset_url('plant3d.js'))}</script>"
    )


STORE_PER_ANSWER = 2
"""Frames at most added to the browser's store of the slider's marks per answer (a large
plant's frames take a while to build; the store fills over a few refreshes)."""
RENDERER = "three"
"""Who draws the tab's scene: ``"three"``, the three.js view (:mod:`vmcbraid.views.view3d`
and ``assets/plant3d.js``: a new moment replaces only its buffers), or ``"plotly"``, the Plotly figure in a ``dcc.Graph`` (what the tab drew before;
``benchmarks/plant3d.py`` measures the two side by side). Read when the app is built."""

_ROW = {"display": "flex", "columnGap": "12px", "rowGap": "2px", "alignItems": "center", "flexWrap": "wrap"}


def layout_3d(has_world: bool) -> html.Div:
    """The tab's content (ids start with ``plant3d``): the figure fills what the window leaves
    above two rows of controls, which always stay in view (the page never scrolls)."""
    options = [
        {"label": "the twin's world", "value": "world", "disabled": not has_world},
        {"label": "accelerometers", "value": "sensors"},
    ]
    return html.Div(
        id="plant3d-tab",
        style={"flex": "1 1 auto", "display": "flex", "flexDirection": "column", "minHeight": "0", "height": "100%"},
        children=[
            _graph(),
            html.Div(
                id="plant3d-controls",
                style={"flex": "0 0 auto", "fontSize": "13px", "paddingTop": "4px"},
                children=[
                    html.Div(
                        style=_ROW,
                        children=[
                            html.Span("time", id="plant3d-time-label"),
                            html.Div(
                                dcc.Slider(
                                    id="plant3d-time",
                                    min=0,
                                    max=1,
                                    value=1,
                                    step=None,
                                    marks={},
                                    updatemode="mouseup",
                                    allow_direct_input=False,
                                    tooltip={"placement": "top", "template": "{value} s"},
                                ),
                                id="plant3d-slider-box",
                                style={"flex": "1 1 300px", "minWidth": "240px"},
                            ),
                            dcc.Checklist(
                                id="plant3d-follow",
                                options=[{"label": " follow", "value": "follow"}],
                                value=["follow"],
                                inline=True,
                            ),
                            html.Span(
                                [
                                    html.Span("poses:"),
                                    dcc.RadioItems(
                                        id="plant3d-poses",
                                        options=options,
                                        value="world" if has_world else "sensors",
                                        inline=True,
                                        inputStyle={"marginLeft": "6px"},
                                        style={"display": "inline-block"},
                                    ),
                                ],
                                style={"whiteSpace": "nowrap"},
                            ),
                        ],
                    ),
                    html.Div(
                        style={**_ROW, "marginTop": "2px"},
                        children=[
                            html.Span(
                                id="plant3d-export",
                                style={"display": "flex", "gap": "8px", "alignItems": "center", "flex": "0 0 auto"},
                                children=[
                                    dcc.Dropdown(
                                        id="plant3d-format",
                                        clearable=False,
                                        searchable=False,
                                        value="glb",
                                        style={"width": "100px"},
                                        options=[
                                            {"label": x, "value": x} for x in ("glb", "obj", "ply", "graphml", "json")
                                        ],
                                    ),
                                    dcc.Checklist(
                                        id="plant3d-env",
                                        options=[{"label": " lamps and shades", "value": "env"}],
                                        value=[],
                                        inline=True,
                                    ),
                                    html.Button("download", id="plant3d-download-button"),
                                ],
                            ),
                            html.Span(id="plant3d-caption", style={"flex": "1 1 300px", "fontSize": "12px"}),
                            dcc.Download(id="plant3d-download"),
                            dcc.Store(id="plant3d-drawn"),
                            dcc.Store(id="plant3d-frame"),
                            dcc.Store(id="plant3d-shown"),
                            dcc.Store(id="plant3d-click"),
                            dcc.Store(id="plant3d-frames"),
                            dcc.Store(id="plant3d-sent"),
                            dcc.Store(id="plant3d-kept"),
                            dcc.Store(id="plant3d-scrubbed"),
                            dcc.Store(id="plant3d-ui"),
                            *pace_stores("plant3d"),
                        ],
                    ),
                ],
            ),
        ],
    )


def _graph() -> Any:
    """The scene's element: the three.js view's box (``plant3d.js`` fills it) or the Plotly graph."""
    style = {"flex": "1 1 auto", "minHeight": "200px", "height": "100%", "overflow": "hidden"}
    if RENDERER == "three":
        return html.Div(id="plant3d", style={**style, "position": "relative", "userSelect": "none"})
    return dcc.Graph(
        id="plant3d", figure={"data": [], "layout": {"autosize": True}}, config=CONFIG, responsive=True, style=style
    )


def _following(value: float | None, follow: bool, old_max: float, ui: Any) -> bool:
    """Whether the tab follows the newest moment, from what the person did since the
    browser applied the last answer (``ui``: the follow and slider value it set).

    Not from which input triggered the call: a refresh tick sent before the answer to a
    slider move or a follow click carries the person's change too, and the browser keeps
    only the newest answer of a callback, so every call has to see the change. Ticking
    "follow" follows; moving the slider off the end (follow ticked or not) stops following.
    """
    if not isinstance(ui, dict):
        return follow
    if follow != bool(ui.get("follow")):
        return follow  # the person ticked or cleared "follow"
    last = ui.get("value")
    if value is not None and (last is None or abs(float(value) - float(last)) > 1e-6) and value < old_max - 1e-6:
        return False  # the person moved the slider away from the newest moment
    return follow


def _marks(lo: float, hi: float, origin: float) -> dict[float, str]:
    """The slider's marks: whole minutes (or seconds, hours) of the run's clock as the header shows it."""
    vals, texts = clock_ticks(lo, hi, origin)
    return dict(zip(vals, texts)) or {round(lo, 1): mark_text(origin + lo)}


def _caption(t: float, origin: float, scene_text: str) -> list[Any]:
    """The moment shown as the header shows time (its seconds in a tooltip), then the legend."""
    return [
        html.Span(header_text(t), id="plant3d-clock", title=seconds_text(t, origin), style={"fontWeight": "bold"}),
        " · " + scene_text,
    ]


def register_3d(app: dash.Dash, view: StationView, world_log: WorldLog | None = None) -> Timeline:
    """Add the 3D tab's callbacks to ``app``; returns the timeline it keeps."""
    timeline = Timeline(view, world_log)
    register_pace(app, "plant3d")  # a large plant's figure may take longer than a tick

    three = RENDERER == "three"
    if three:
        # the frame drawn by assets/plant3d.js in the browser (only its buffers change)
        app.clientside_callback(
            "function(frame) { return window.vmcbraid3d.show('plant3d', frame); }",
            Output("plant3d-shown", "data"),
            Input("plant3d-frame", "data"),
        )
        app.clientside_callback(
            "function(store) { return window.vmcbraid3d.keep('plant3d', store); }",
            Output("plant3d-kept", "data"),
            Input("plant3d-frames", "data"),
        )
        # scrubbing: a moment the store holds is drawn at once, with its caption, without
        # waiting for the server (which still answers: follow, the slider's end). It follows
        # the slider's drag_value (as it is dragged, and where a click puts it): the page holds
        # a callback back while a pending server call may set one of its inputs (the server
        # sets the slider's value), and for the same reason the caption is set directly
        # (set_props), not as an output
        app.clientside_callback(
            """function(value, poses) {
              const f = window.vmcbraid3d.scrub('plant3d', value, poses);
              if (!f) return window.dash_clientside.no_update;
              const c = f.caption;
              window.dash_clientside.set_props('plant3d-caption', {children: [
                {namespace: 'dash_html_components', type: 'Span',
                 props: {id: 'plant3d-clock', children: c.clock, title: c.seconds, style: {fontWeight: 'bold'}}},
                c.text]});
              return f.key;
            }""",
            Output("plant3d-scrubbed", "data"),
            Input("plant3d-time", "drag_value"),
            State("plant3d-poses", "value"),
            prevent_initial_call=True,
        )
    else:
        # the WebGL canvas at the screen's pixel ratio (Plotly's default, 2, draws four times the
        # pixels of an ordinary screen: the slowest part of a redraw in software WebGL)
        app.clientside_callback(
            "function(_id) { return Object.assign({}, "
            + json.dumps(CONFIG)
            + ", {plotGlPixelRatio: "
            + GL_PIXEL_RATIO_JS
            + "}); }",
            Output("plant3d", "config"),
            Input("plant3d-tab", "id"),
        )

    outputs = [
        Output("plant3d-frame", "data") if three else Output("plant3d", "figure"),
        Output("plant3d-time", "min"),
        Output("plant3d-time", "max"),
        Output("plant3d-time", "marks"),
        Output("plant3d-time", "value"),
        Output("plant3d-follow", "value"),
        Output("plant3d-caption", "children"),
        Output("plant3d-drawn", "data"),
        Output("plant3d-ui", "data"),
        Output("plant3d-done", "data"),
    ]
    inputs = [
        Input("plant3d-ask", "data"),
        Input("plant-view", "value"),
        Input("plant3d-time", "value"),
        Input("plant3d-follow", "value"),
        Input("plant3d-poses", "value"),
        State("plant3d-time", "max"),
        State("plant3d-drawn", "data"),
        State("plant3d-ui", "data"),
    ]
    if three:  # the frames at the slider's marks, kept in the browser (see _store)
        outputs += [Output("plant3d-frames", "data"), Output("plant3d-sent", "data")]
        inputs += [State("plant3d-sent", "data")]

    def _frame(t: float, poses: str, origin: float) -> tuple[Any, Any, Any] | None:
        """The figure (or the three.js view's frame) of the moment at ``t``, its key and caption."""
        frame = timeline.at(t)
        scene = timeline.scene(frame.time, poses) if frame is not None else None
        if frame is None or scene is None:
            return None
        key = [frame.time, poses]
        fig = figure_dict(scene, height=None)
        caption = _caption(scene.time, origin, legend_text(scene))
        if three:
            fig = frame_of_figure(fig, key=key)
            fig["caption"] = {
                "clock": header_text(scene.time),
                "seconds": seconds_text(scene.time, origin),
                "text": " · " + legend_text(scene),
            }
        return fig, key, caption

    def _store(lo: float, hi: float, origin: float, poses: str, sent: Any) -> tuple[Any, Any]:
        """The browser's store of frames at the slider's marks (the moments the slider can be
        moved to): frames at marks it lacks (at most :data:`STORE_PER_ANSWER` per answer),
        those of marks gone dropped; a new store when the poses' source changed. Returns the
        store's update and what it then holds (``{"poses", "keys"}``, keys in tenths of a
        second on the slider)."""
        want = {str(round(v * 10)): v for v in _marks(lo, hi, origin)}
        fresh = not isinstance(sent, dict) or sent.get("poses") != poses
        have = [] if fresh else [k for k in sent.get("keys", []) if k in want]
        new: dict[str, Any] = {}
        for k, v in want.items():
            if k in have or len(new) >= STORE_PER_ANSWER:
                continue
            made = _frame(origin + v, poses, origin)
            if made is not None:
                new[k] = made[0]
        held = {"poses": poses, "keys": have + list(new)}
        if fresh:
            return {"poses": poses, "frames": new}, held
        if not new and held["keys"] == sent.get("keys"):
            return dash.no_update, dash.no_update
        patch = dash.Patch()
        for k in sent.get("keys", []):
            if k not in want:
                del patch["frames"][k]
        for k, f in new.items():
            patch["frames"][k] = f
        return patch, held

    @app.callback(*outputs, *inputs)
    def _update(
        ask: Any,
        tab: str,
        value: float | None,
        follow: list[str] | None,
        poses: str,
        old_max: float | None,
        drawn: Any,
        ui: Any,
        *stored: Any,
    ) -> tuple[Any, ...]:
        extra = (dash.no_update,) * (2 if three else 0)
        timeline.update()
        if tab != "3d":  # redraw when the tab comes back
            return (dash.no_update,) * 7 + (None, dash.no_update, answered(ask)) + extra
        span = timeline.span()
        if span is None:
            return (
                dash.no_update,
                0,
                1,
                {},
                1,
                dash.no_update,
                "no module has reported yet",
                None,
                None,
                answered(ask),
            ) + extra
        # the slider counts seconds on the run's time axis (from its start, or for wall time
        # from the first record), as the time series do; its marks read as the header's clock
        origin = axis_origin(span[0])
        # to a tenth of a second (the slider's tooltip), the first and last moment kept inside
        lo, hi = math.floor((span[0] - origin) * 10) / 10, math.ceil((span[1] - origin) * 10) / 10
        following = _following(value, bool(follow), old_max if old_max is not None else hi, ui)
        t = span[1] if following or value is None else origin + min(max(float(value), lo), hi)
        frame = timeline.at(t)
        assert frame is not None
        key = [frame.time, poses]
        out_value = hi if following and (value is None or abs(float(value) - hi) > 1e-9) else dash.no_update
        out_follow = (["follow"] if following else []) if following != bool(follow) else dash.no_update
        shown = {"follow": following, "value": hi if following else value}
        out_ui = shown if shown != ui else dash.no_update
        # the slider's end and marks on the first answer and when the run grew (each new value
        # re-renders the slider)
        same = old_max == hi and drawn is not None
        out_ends = (dash.no_update,) * 3 if same else (lo, hi, _marks(lo, hi, origin))
        if three:
            extra = _store(lo, hi, origin, poses, stored[0])
            sent = stored[0] if extra[1] is dash.no_update else extra[1]
            # a moment of the store, drawn by the browser from it as the slider moved there
            if (
                not following
                and value is not None
                and isinstance(sent, dict)
                and sent.get("poses") == poses
                and str(round(float(value) * 10)) in sent.get("keys", [])
                and drawn != key
            ):
                return (
                    dash.no_update,
                    *out_ends,
                    out_value,
                    out_follow,
                    dash.no_update,
                    key,
                    out_ui,
                    answered(ask),
                ) + extra
        if drawn == key:  # this browser shows that moment already
            return (
                dash.no_update,
                *out_ends,
                out_value,
                out_follow,
                dash.no_update,
                dash.no_update,
                out_ui,
                answered(ask),
            ) + extra
        made = _frame(frame.time, poses, origin)
        assert made is not None
        fig, key, caption = made
        return (fig, *out_ends, out_value, out_follow, caption, key, out_ui, answered(ask)) + extra

    @app.callback(
        Output("selected", "data", allow_duplicate=True),
        Input("plant3d-click", "data") if three else Input("plant3d", "clickData"),
        prevent_initial_call=True,
    )
    def _click(data: dict[str, Any] | None) -> Any:
        if not data or not data.get("points"):
            return dash.no_update
        node = data["points"][0].get("customdata")
        if not isinstance(node, str):
            return dash.no_update
        module, _, leaf = node.rpartition("-")
        if leaf in ("1", "2") and module:
            return {"module": module, "node": node, "leaf": int(leaf)}
        return {"module": node, "node": node, "leaf": 0}

    @app.callback(
        Output("plant3d-download", "data"),
        Input("plant3d-download-button", "n_clicks"),
        State("plant3d-format", "value"),
        State("plant3d-time", "value"),
        State("plant3d-follow", "value"),
        State("plant3d-poses", "value"),
        State("plant3d-env", "value"),
        prevent_initial_call=True,
    )
    def _download(
        _clicks: int, fmt: str, value: float | None, follow: list[str] | None, poses: str, env: list[str] | None
    ) -> Any:
        from .export import export_bytes

        span = timeline.span()
        if span is None:
            return dash.no_update
        origin = axis_origin(span[0])
        t = span[1] if follow or value is None else origin + float(value)
        scene = timeline.scene(t, poses)
        if scene is None:
            return dash.no_update
        data, _ = export_bytes(scene, f".{fmt}", environment=bool(env))
        return dcc.send_bytes(data, f"plant-{scene.time - origin:.0f}s.{fmt}")

    return timeline
