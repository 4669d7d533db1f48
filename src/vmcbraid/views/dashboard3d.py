"""The dashboard's "3D" tab: the plant in space, a time slider, the poses' source, a download.

:func:`layout_3d` gives the tab's content and :func:`register_3d` its callbacks; the
dashboard (:mod:`vmcbraid.views.dashboard`) places the tab beside the plant graph. Every
refresh feeds a :class:`~vmcbraid.views.scene.Timeline` (the moments seen so far), whether
the tab is shown or not; the figure is only built while it is shown, and only when the
moment or the poses' source changed.

* The slider runs over the moments seen (seconds since the first); "follow" keeps it at
  the newest moment, moving the slider turns it off.
* "poses": the twin's world (twin runs) or the modules' accelerometers.
* Click a root or leaf marker: the same time series and status as a click in the graph.
* "download": the structure at the slider's moment as GLB, OBJ, PLY, GraphML or JSON
  (:mod:`vmcbraid.views.export`).
"""

from __future__ import annotations

import json
from typing import Any

import dash
from dash import Input, Output, State, dcc, html

from ..twin.worldlog import WorldLog
from .plant3d import GL_PIXEL_RATIO_JS, figure_dict, legend_text
from .scene import Timeline
from .view import StationView

HEIGHT = 640
CONFIG: dcc.Graph.Config = {"displaylogo": False, "scrollZoom": True, "plotGlPixelRatio": 1}
"""The graph's Plotly config; the browser replaces ``plotGlPixelRatio`` by its screen's pixel
ratio when the page opens (:data:`~vmcbraid.views.plant3d.GL_PIXEL_RATIO_JS`)."""


def layout_3d(has_world: bool) -> html.Div:
    """The tab's content (ids start with ``plant3d``)."""
    options = [
        {"label": "the twin's world", "value": "world", "disabled": not has_world},
        {"label": "accelerometers", "value": "sensors"},
    ]
    return html.Div(
        id="plant3d-tab",
        children=[
            dcc.Graph(
                id="plant3d",
                figure={"data": [], "layout": {"height": HEIGHT}},
                config=CONFIG,
                style={"height": f"{HEIGHT}px"},
            ),
            html.Div(
                style={
                    "display": "flex",
                    "gap": "14px",
                    "alignItems": "center",
                    "flexWrap": "wrap",
                    "fontSize": "13px",
                },
                children=[
                    html.Div(
                        dcc.Slider(
                            id="plant3d-time",
                            min=0,
                            max=1,
                            value=1,
                            step=None,
                            marks={},
                            updatemode="mouseup",
                            tooltip={"placement": "bottom"},
                        ),
                        style={"flex": "1 1 320px", "minWidth": "260px"},
                    ),
                    dcc.Checklist(
                        id="plant3d-follow",
                        options=[{"label": " follow", "value": "follow"}],
                        value=["follow"],
                        inline=True,
                    ),
                    html.Span("poses:"),
                    dcc.RadioItems(
                        id="plant3d-poses",
                        options=options,
                        value="world" if has_world else "sensors",
                        inline=True,
                        inputStyle={"marginLeft": "6px"},
                    ),
                ],
            ),
            html.Div(
                style={
                    "display": "flex",
                    "gap": "10px",
                    "alignItems": "center",
                    "flexWrap": "wrap",
                    "fontSize": "13px",
                    "marginTop": "4px",
                },
                children=[
                    html.Span(id="plant3d-caption"),
                    dcc.Dropdown(
                        id="plant3d-format",
                        clearable=False,
                        value="glb",
                        style={"width": "120px"},
                        options=[{"label": x, "value": x} for x in ("glb", "obj", "ply", "graphml", "json")],
                    ),
                    dcc.Checklist(
                        id="plant3d-env",
                        options=[{"label": " lamps and shades", "value": "env"}],
                        value=[],
                        inline=True,
                    ),
                    html.Button("download", id="plant3d-download-button"),
                    dcc.Download(id="plant3d-download"),
                    dcc.Store(id="plant3d-drawn"),
                    dcc.Store(id="plant3d-ui"),
                ],
            ),
        ],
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


def _marks(span: float) -> dict[float, str]:
    if span <= 0:
        return {0: "0 s"}
    return {round(span * k / 4, 1): f"{span * k / 4:.0f} s" for k in range(5)}


def register_3d(app: dash.Dash, view: StationView, world_log: WorldLog | None = None) -> Timeline:
    """Add the 3D tab's callbacks to ``app``; returns the timeline it keeps."""
    timeline = Timeline(view, world_log)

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

    @app.callback(
        Output("plant3d", "figure"),
        Output("plant3d-time", "max"),
        Output("plant3d-time", "marks"),
        Output("plant3d-time", "value"),
        Output("plant3d-follow", "value"),
        Output("plant3d-caption", "children"),
        Output("plant3d-drawn", "data"),
        Output("plant3d-ui", "data"),
        Input("tick", "n_intervals"),
        Input("plant-view", "value"),
        Input("plant3d-time", "value"),
        Input("plant3d-follow", "value"),
        Input("plant3d-poses", "value"),
        State("plant3d-time", "max"),
        State("plant3d-drawn", "data"),
        State("plant3d-ui", "data"),
    )
    def _update(
        _n: int,
        tab: str,
        value: float | None,
        follow: list[str] | None,
        poses: str,
        old_max: float | None,
        drawn: Any,
        ui: Any,
    ) -> tuple[Any, ...]:
        timeline.update()
        if tab != "3d":
            return (dash.no_update,) * 6 + (None, dash.no_update)  # redraw when the tab comes back
        span = timeline.span()
        if span is None:
            return dash.no_update, 1, {}, 1, dash.no_update, "no module has reported yet", None, None
        length = span[1] - span[0]
        following = _following(value, bool(follow), old_max if old_max is not None else length, ui)
        t = span[1] if following or value is None else span[0] + min(max(float(value), 0.0), length)
        frame = timeline.at(t)
        assert frame is not None
        key = [frame.time, poses]
        out_value = length if following and (value is None or abs(float(value) - length) > 1e-9) else dash.no_update
        out_follow = (["follow"] if following else []) if following != bool(follow) else dash.no_update
        shown = {"follow": following, "value": length if following else value}
        out_ui = shown if shown != ui else dash.no_update
        # the slider's end and marks on the first answer and when the run grew (each new value
        # re-renders the slider)
        same = old_max == length and drawn is not None
        out_max, out_marks = (dash.no_update, dash.no_update) if same else (length, _marks(length))
        if drawn == key:  # this browser shows that moment already
            return dash.no_update, out_max, out_marks, out_value, out_follow, dash.no_update, dash.no_update, out_ui
        scene = timeline.scene(frame.time, poses)
        assert scene is not None
        fig = figure_dict(scene, height=HEIGHT)
        caption = f"{scene.time - scene.start:.1f} s since the first record · " + legend_text(scene)
        return fig, out_max, out_marks, out_value, out_follow, caption, key, out_ui

    @app.callback(
        Output("selected", "data", allow_duplicate=True), Input("plant3d", "clickData"), prevent_initial_call=True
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
        t = span[1] if follow or value is None else span[0] + float(value)
        scene = timeline.scene(t, poses)
        if scene is None:
            return dash.no_update
        data, _ = export_bytes(scene, f".{fmt}", environment=bool(env))
        return dcc.send_bytes(data, f"plant-{scene.time - scene.start:.0f}s.{fmt}")

    return timeline
