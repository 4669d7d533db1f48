"""``vmcbraid demo``: the interactive-growth experiment in the twin, with the live dashboard."""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ..model.limits import MAX_SPEED, MIN_SPEED
from ._args import port, positive_speed, seconds


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="watch the paper's interactive growth in the twin, live in the browser",
        description=(
            "Run the interactive-growth scenario (lamp on the left; L0, then L1 and L2 modules at the suggested "
            "leaves, one branch bent over, another L2 at the new suggestion) in the digital twin at a speed a "
            "person can watch, with the station's live dashboard on this PC. Each suggestion is printed as it "
            "appears; at the end one line sums up the decisions. Ctrl-C stops it. The run is kept in a fresh "
            "folder runs/demo-YYYYmmdd-HHMMSS/ (module CSVs, station.csv, world.jsonl, summary.json, "
            "structure.toml, connectivity.toml), which plot, export and station dashboard --replay open as it is."
        ),
    )
    p.add_argument(
        "--scenario",
        metavar="FILE|NAME",
        help="another scenario file or built-in scenario name (default: the built-in interactive growth; see 'vmcbraid twin list')",
    )
    p.add_argument(
        "--speed",
        type=positive_speed(),
        default=None,
        metavar="X",
        help="virtual seconds per real second, in "
        "[0.001, 1e6] (default 25: the 50 min experiment in 2 min; with --duration: the speed that fits the whole "
        "scenario into it)",
    )
    p.add_argument(
        "--duration",
        type=seconds(),
        default=None,
        metavar="SECONDS",
        help="stop after this many real seconds, "
        "in (0, 1e9] (default: run until Ctrl-C); without --speed the whole scenario is played within it",
    )
    p.add_argument("--host", default="127.0.0.1", help="dashboard address (default 127.0.0.1: this PC only)")
    p.add_argument(
        "--port",
        type=port(),
        default=None,
        help="dashboard port 1..65535 (default 8050, or a free one when it is busy; a port given here that is busy is an error)",
    )
    keep = p.add_mutually_exclusive_group()
    keep.add_argument(
        "--out",
        metavar="DIR",
        help="the folder the run is written to (default: a fresh runs/demo-YYYYmmdd-HHMMSS/ under the current folder)",
    )
    keep.add_argument("--no-out", action="store_true", help="keep nothing: the run's files go to a temporary folder")
    p.add_argument("--no-dashboard", action="store_true", help="only print (no web server)")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="feed the dashboard straight from the twin instead of a station on loopback",
    )
    p.set_defaults(handler=run, until_stopped=True)


DEFAULT_SPEED = 25.0
RUNS_FOLDER = "runs"
"""Where ``vmcbraid demo`` keeps its runs by default (under the current folder)."""


def fresh_run_folder(prefix: str = "demo", parent: str | Path = RUNS_FOLDER, now: float | None = None) -> Path:
    """A folder name that does not exist yet: ``runs/demo-YYYYmmdd-HHMMSS`` (local time), with
    ``-2``, ``-3``, ... when two runs start within one second. Nothing is created."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    base = Path(parent) / f"{prefix}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def open_commands(folder: Path) -> list[str]:
    """The commands that open a kept run's folder as it is (printed by the demo at its end)."""
    f = str(folder)
    return [
        f"vmcbraid station dashboard --replay {f}",
        f"vmcbraid plot growth {f} -o {Path(f) / 'growth.png'}",
        f"vmcbraid export {f} -o {Path(f) / 'plant.glb'}",
    ]


def fitting_speed(scenario_seconds: float, duration: float | None, speed: float | None) -> float:
    """The speed of the demo: the one asked for; else, with ``--duration``, the one that
    fits the whole scenario into it (a few seconds kept for starting and stopping); else 25."""
    if speed is not None:
        return speed
    if duration is None:
        return DEFAULT_SPEED
    usable = max(duration - 3.0, 0.8 * duration)
    return min(MAX_SPEED, max(MIN_SPEED, scenario_seconds / usable))


def run(args: argparse.Namespace) -> int:
    from ..extras import missing
    from ..files import check_output, make_output_folder
    from ..twin.builtin import builtin_scenario_text, require_scenario_extras, resolve_scenario
    from ..twin.engine import Twin
    from ..twin.run import RunResult, run_to_end
    from ..twin.runfiles import connectivity_toml
    from ..twin.scenario import parse_scenario
    from ..views.timefmt import clock_text
    from ._serve import DASHBOARD, open_dashboard
    from ._story import decisions_line, describe_event, stop_on_signals
    from ._twinstation import LateWorldLog, open_twin_station, sync_view

    if args.out is not None:  # checked now; made once everything else is (nothing written before an error)
        check_output(args.out, key="--out", folder=True)
    if args.scenario:
        sc = resolve_scenario(args.scenario)
    else:
        sc = parse_scenario(
            builtin_scenario_text("interactive-growth"), "vmcbraid/data/scenarios/interactive-growth.toml"
        )
    require_scenario_extras(sc)
    for warning in sc.warnings:
        print(f"vmcbraid: warning: {warning}", file=sys.stderr, flush=True)
    speed = fitting_speed(sc.duration, args.duration, args.speed)

    # the station's connectivity file in a temporary folder, copied into the run's folder at the end:
    # nothing is created in the run's folder before the dashboard's port is known to work
    tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-demo-")
    kept = not args.no_out
    out = (Path(args.out) if args.out else fresh_run_folder()) if kept else Path(tmp.name) / "run"
    station = server = None
    try:
        conn = Path(tmp.name) / "connectivity.toml"
        initial = connectivity_toml({m.id: list(m.parents) for m in sc.modules})
        station = open_twin_station(
            3 * sc.constants.wait_max + 1.0, str(out), conn, initial, prefer_station=not args.in_process
        )
        view = station.view
        world_log = LateWorldLog()
        if not args.no_dashboard:
            gone = missing(DASHBOARD)
            if gone and args.port is None:  # a port asked for is a dashboard asked for: then it is an error
                print(
                    f"vmcbraid demo: the live dashboard needs {', '.join(gone)} (pip install 'vmc-braid[station]'); "
                    "running without the dashboard",
                    file=sys.stderr,
                )
            else:
                server = open_dashboard(
                    view, args.host, args.port, prog="vmcbraid demo", genome=sc.genome, world_log=world_log
                )

        def on_suggestion(t: float, ranking: list[Any]) -> None:
            top = ranking[0]
            others = ", ".join(f"{r.port} {r.share * 100:.0f}%" for r in ranking[1:4])
            print(
                f"[{clock_text(t)}] suggestion: grow at {top.port} ({top.share * 100:.0f}% of the resource; then {others or 'nothing'})",
                flush=True,
            )

        def on_event(ev: Any, result: dict[str, Any]) -> None:
            what = "start" if ev.action == "mark" else describe_event(ev.action, ev.params, result)
            print(f"[{clock_text(ev.at)}] event {ev.label + ': ' if ev.label else ''}{what}", flush=True)
            station.expect_change()  # the twin's own change: no connectivity alarm while values settle

        stop = threading.Event()
        deadline = None if args.duration is None else time.monotonic() + args.duration
        shown: list[Twin] = []

        def on_start(twin: Twin) -> None:
            shown.append(twin)
            station.run_clock = twin.clock
            world_log.target = twin.world_log  # the 3D tab's world
            print(
                f"vmcbraid demo: scenario {sc.name} ({clock_text(sc.duration)} of virtual time at {speed:.3g}x: "
                f"about {sc.duration / speed:.0f} s)",
                flush=True,
            )
            if station.kind == "station":
                print(f"vmcbraid demo: the modules publish over ZeroMQ to a station on {station.endpoint}", flush=True)
            else:
                print("vmcbraid demo: the dashboard reads the twin's records in-process (no station)", flush=True)
            if kept:
                print(
                    f"vmcbraid demo: writing the run to {out}/ (--out DIR for another folder, --no-out to keep nothing)",
                    flush=True,
                )
            else:
                print("vmcbraid demo: keeping nothing (--no-out)", flush=True)
            if server is not None:
                print(
                    f"vmcbraid demo: live dashboard on {server.url}  (open it in a browser; Ctrl-C stops)", flush=True
                )

        grown = [0]

        def progress(t: float) -> None:
            twin = shown[0]
            if len(twin.grown) != grown[0]:
                grown[0] = len(twin.grown)
                station.expect_change()
            if station.kind != "station":
                sync_view(view, twin)
            if deadline is not None and time.monotonic() >= deadline:
                stop.set()

        def after(result: RunResult) -> None:
            if station.kind != "station":
                sync_view(view, result.twin)
            if result.complete and not got:
                print(
                    f"vmcbraid demo: the scenario is over at {clock_text(result.summary['time'])}"
                    + ("; the dashboard stays up until Ctrl-C" if server is not None and deadline is None else ""),
                    flush=True,
                )
                while not stop.is_set() and server is not None:
                    if deadline is not None and time.monotonic() >= deadline:
                        break
                    stop.wait(0.2)

        if args.out is not None:
            make_output_folder(args.out, key="--out")
        with stop_on_signals(stop) as got:
            result = run_to_end(
                sc,
                out,
                connectivity_path=conn,
                speed=speed,
                stop=stop,
                progress=progress,
                progress_every=0.1,
                publisher_factory=station.publisher_factory,
                on_record=station.on_record,
                on_suggestion=on_suggestion,
                on_event=on_event,
                on_start=on_start,
                after=after,
            )
        summary = result.summary
        ended = (
            "the whole scenario"
            if result.complete
            else f"stopped at {clock_text(summary['time'])} of {clock_text(sc.duration)}"
        )
        print(f"vmcbraid demo: {ended}: {decisions_line(summary, sc)}", flush=True)
        if kept:
            print(f"vmcbraid demo: the run is kept in {out}/; open it with", flush=True)
            for command in open_commands(out):
                print(f"  {command}", flush=True)
        return 0  # Ctrl-C is how a demo is stopped
    finally:
        if server is not None:
            server.stop()
        if station is not None:
            station.close()  # after the twin closed the modules' publishers (run_to_end)
        tmp.cleanup()
