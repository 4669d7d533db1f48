"""``vmcbraid demo``: the interactive-growth experiment in the twin, with the live dashboard."""

from __future__ import annotations

import argparse
import signal
import tempfile
from pathlib import Path
import sys
import threading
import time
from typing import Any

from ..model import ConfigError
from ._args import port, positive_speed, seconds


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="watch the paper's interactive growth in the twin, live in the browser",
        description=(
            "Run the interactive-growth scenario (lamp on the left; L0, then L1 and L2 modules at the suggested "
            "leaves, one branch bent over, another L2 at the new suggestion) in the digital twin at a speed a "
            "person can watch, with the station's live dashboard on this PC. Each suggestion is printed as it "
            "appears. Ctrl-C stops it."
        ),
    )
    p.add_argument("--scenario", metavar="FILE|NAME", help="another scenario file or built-in scenario name (default: the built-in interactive growth; see 'vmcbraid twin list')")
    p.add_argument("--speed", type=positive_speed(), default=25.0, metavar="X", help="virtual seconds per real second, in (0, 1e6] (default 25: the 50 min experiment in 2 min)")
    p.add_argument("--duration", type=seconds(), default=None, metavar="SECONDS", help="stop after this many real seconds, in (0, 1e9] (default: run until Ctrl-C)")
    p.add_argument("--host", default="127.0.0.1", help="dashboard address (default 127.0.0.1: this PC only)")
    p.add_argument("--port", type=port(), default=8050, help="dashboard port 0..65535 (default 8050, a free one if busy; 0 picks a free one)")
    p.add_argument("--out", metavar="DIR", help="also write the module CSVs and state files there")
    p.add_argument("--no-dashboard", action="store_true", help="only print (no web server)")
    p.add_argument("--in-process", action="store_true", help="feed the dashboard straight from the twin instead of a station on loopback")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from ..twin.engine import Twin, connectivity_toml
    from ._twinstation import open_twin_station
    from ..twin.builtin import resolve_scenario
    from ..twin.scenario import builtin_scenario_text, parse_scenario
    from .twin import _sync_view, start_dashboard

    if args.scenario:
        sc = resolve_scenario(args.scenario)
    else:
        sc = parse_scenario(builtin_scenario_text("interactive-growth"), "vmcbraid/data/scenarios/interactive-growth.toml")
    for warning in sc.warnings:
        print(f"vmcbraid: warning: {warning}", file=sys.stderr, flush=True)

    tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-demo-")
    conn = Path(args.out or tmp.name) / "connectivity.toml"
    initial = connectivity_toml({m.id: list(m.parents) for m in sc.modules})
    station = open_twin_station(3 * sc.constants.wait_max + 1.0, args.out, conn, initial, prefer_station=not args.in_process)
    view = station.view

    def on_suggestion(t: float, ranking: list[Any]) -> None:
        top = ranking[0]
        others = ", ".join(f"{r.port} {r.share * 100:.0f}%" for r in ranking[1:4])
        print(f"[{_mmss(t)}] suggestion: grow at {top.port} ({top.share * 100:.0f}% of the resource; then {others or 'nothing'})", flush=True)

    def on_event(ev: Any, result: dict[str, Any]) -> None:
        print(f"[{_mmss(ev.at)}] event {ev.label + ': ' if ev.label else ''}{_describe(ev, result)}", flush=True)

    twin = Twin(sc, out_dir=args.out, publisher_factory=station.publisher_factory, on_record=station.on_record,
                on_suggestion=on_suggestion, on_event=on_event, connectivity_path=conn)
    server = None
    if not args.no_dashboard:
        try:
            server = start_dashboard(view, args.host, args.port, genome=sc.genome, world_log=twin.world_log)
        except ConfigError as exc:
            if args.port == 8050 and "station extra" in str(exc):
                print(f"vmcbraid demo: {exc}; running without the dashboard", file=sys.stderr)
            else:
                raise
    print(f"vmcbraid demo: scenario {sc.name} ({sc.duration / 60:.0f} min of virtual time at {args.speed:g}x: "
          f"about {sc.duration / args.speed:.0f} s)", flush=True)
    if station.kind == "station":
        print(f"vmcbraid demo: the modules publish over ZeroMQ to a station on {station.endpoint}", flush=True)
    else:
        print("vmcbraid demo: the dashboard reads the twin's records in-process (no station)", flush=True)
    if server is not None:
        print(f"vmcbraid demo: live dashboard on {server.url}  (open it in a browser; Ctrl-C stops)", flush=True)

    stop = threading.Event()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    prev_handler = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def progress(t: float) -> None:
        if station.kind != "station":
            _sync_view(view, twin)
        if deadline is not None and time.monotonic() >= deadline:
            stop.set()

    code = 0
    try:
        twin.run(speed=args.speed, stop=stop, progress=progress, progress_every=0.1)
        if station.kind != "station":
            _sync_view(view, twin)
        if not stop.is_set():
            print(f"vmcbraid demo: the scenario is over (final suggestion {twin.suggestion()})"
                  + ("; the dashboard stays up until Ctrl-C" if server is not None and deadline is None else ""), flush=True)
            while not stop.is_set() and server is not None:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                stop.wait(0.2)
    except KeyboardInterrupt:
        print("\nvmcbraid demo: stopped", flush=True)
    finally:
        signal.signal(signal.SIGTERM, prev_handler)
        if server is not None:
            server.stop()
        twin.close()
        station.close()
        tmp.cleanup()
    return code


def _describe(ev: Any, result: dict[str, Any]) -> str:
    p = ev.params
    if ev.action == "add_module":
        how = " (the suggested leaf)" if p["parent"] == ["suggested"] else ""
        return f"add {p['level']} module {p['id']} at {result.get('port')}{how}"
    if ev.action == "tilt":
        return f"tilt {p['module']} by {p.get('lean', 0):g}°"
    if ev.action == "mark":
        return "start"
    return ev.action.replace("_", " ") + " " + " ".join(f"{k}={v}" for k, v in p.items())


def _mmss(t: float) -> str:
    return f"{int(t // 60):02d}:{int(t % 60):02d}"
