"""Refreshes that never overtake their own answers, for the dashboard's slower callbacks.

Dash's page keeps only the newest call of a callback: when the refresh tick fires again
before the server answered the last call, that answer is thrown away on arrival. A callback
that takes longer than the tick's period (a time-series figure on a busy machine, the 3D
figure of a large plant) would then never show anything. A paced callback is fed by its own
tick instead: a store that a browser-side callback advances on the page's tick only once the
last answer has been applied (or after :data:`PATIENCE` ticks without one, in case an answer
was lost). A person's input (a click, the slider) still calls it at once.

Use :func:`pace_stores` in the layout and :func:`register_pace` once; the callback takes
``Input(f"{name}-ask", "data")`` where it took the tick, and returns the ask's ``k`` as
``Output(f"{name}-done", "data")`` (:func:`answered`).
"""

from __future__ import annotations

from typing import Any

import dash
from dash import Input, Output, State, dcc

PATIENCE = 30
"""Ticks after which a paced callback is asked again although its last answer has not come."""


def pace_stores(name: str) -> list[dcc.Store]:
    """The two stores of a paced callback ``name``: what was asked and what was answered."""
    return [dcc.Store(id=f"{name}-ask"), dcc.Store(id=f"{name}-done")]


def register_pace(app: dash.Dash, name: str, tick: str = "tick") -> None:
    """Advance ``{name}-ask`` on each tick of the interval ``tick`` once ``{name}-done`` caught up."""
    app.clientside_callback(
        "function(n, ask, done) {"
        " if (ask && done !== ask.k && n - ask.n < " + str(PATIENCE) + ") {"
        " return window.dash_clientside.no_update; }"
        " return {k: (ask ? ask.k : 0) + 1, n: n || 0}; }",
        Output(f"{name}-ask", "data"),
        Input(tick, "n_intervals"),
        State(f"{name}-ask", "data"),
        State(f"{name}-done", "data"),
    )


def answered(ask: Any) -> Any:
    """What a paced callback returns as ``{name}-done``: the ask it answered."""
    return ask.get("k") if isinstance(ask, dict) else dash.no_update
