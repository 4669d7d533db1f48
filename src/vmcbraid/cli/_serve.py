"""Starting the dashboard from a command: the default port or a free one, or the port asked for.

``vmcbraid demo``, ``vmcbraid station dashboard``, ``vmcbraid station listen --dashboard`` and
``vmcbraid twin run --dashboard`` serve the dashboard on port 8050 unless given a port. When
8050 is busy they take a free port and print the address; when the port was given on the
command line and is busy, that is one ``vmcbraid: error:`` line and exit code 2.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

from ..extras import require
from ..model import ConfigError

DASHBOARD = ("dash", "dash_cytoscape", "plotly", "waitress")
"""What the dashboard imports (the ``station`` extra)."""


def open_dashboard(view: Any, host: str, port: int | None, *, prog: str, key: str = "--port", **app_kwargs: Any) -> Any:
    """Serve the dashboard of ``view`` from a background thread (``.url``, ``.stop()``).

    Args:
        port: the port given on the command line, or None for the default (a free one if busy).
        prog: the command's name for the message about a busy default port.
        key: the option that gives the port (named in errors).

    Raises:
        ConfigError: the dashboard's packages are missing; the given port is busy or cannot be used.
    """
    require(DASHBOARD, "the dashboard", prefer="station")
    from ..views.dashboard import DEFAULT_PORT, PortInUse, start_server

    app_kwargs.setdefault("interval_ms", 1000)
    want = DEFAULT_PORT if port is None else port
    try:
        return start_server(view, host, want, **app_kwargs)
    except PortInUse as exc:
        if port is not None:
            raise ConfigError(
                f"{exc.message}: the port is in use by another program; pick another {key} (or leave it out: a free one is taken when 8050 is busy)",
                key=key,
            ) from None
        server = start_server(view, host, 0, **app_kwargs)
        print(f"{prog}: port {want} is busy; the dashboard is on {server.url} instead", file=sys.stderr, flush=True)
        return server
    except ConfigError as exc:
        raise ConfigError(exc.message, key=key) from None


def wait_until_stopped(stop: threading.Event, seconds: float | None = None) -> None:
    """Wait for ``stop`` (set by Ctrl-C or SIGTERM) or ``seconds``."""
    if seconds is None:
        while not stop.is_set():
            stop.wait(0.5)
    else:
        stop.wait(max(0.0, seconds))
