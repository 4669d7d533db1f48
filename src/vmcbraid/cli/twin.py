"""``vmcbraid twin run SCENARIO``: run a scenario (a file or a built-in name) in the digital twin; ``twin list``."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ..model.words import count
from ._args import address, port, positive_speed, seconds


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "twin",
        help="the digital twin: run scenarios with the module code in a simulated world",
        description="The digital twin runs the same module code as a Pi against simulated lamps, shades, tilt and wires.",
    )
    tsub = p.add_subparsers(dest="twin_command", metavar="COMMAND")
    r = tsub.add_parser(
        "run",
        help="run a scenario file",
        description=(
            "Run a scenario (format vmcbraid.scenario, see docs/twin.md) in the twin: a file, or a built-in scenario by "
            "name ('vmcbraid twin list' shows them). The scenario is checked "
            "completely before anything runs. A progress bar shows the virtual time on stderr; at the end a table "
            "(or with --json a JSON summary) gives, per event, the free-leaf shares and the suggestion. With --out, "
            "DIR/station.csv (the station's format, on the run's clock) is what 'vmcbraid plot growth' reads. "
            "Ctrl-C stops the run and keeps what ran (summary, structure, tables, CSVs)."
        ),
    )
    r.add_argument(
        "scenario",
        metavar="SCENARIO",
        help="scenario file, or the name of a built-in scenario (see 'vmcbraid twin list'), e.g. characterisation",
    )
    r.add_argument(
        "--genome",
        metavar="GENOME.toml",
        help="run with this genome file (format vmcbraid.genome, e.g. the best-genome.toml of `vmcbraid evolve`) "
        "instead of the scenario's",
    )
    r.add_argument(
        "--out",
        metavar="DIR",
        help="write each module's CSV and state file there, plus station.csv (for "
        "'vmcbraid plot growth'), summary.json, structure.toml and connectivity.toml",
    )
    r.add_argument(
        "--speed",
        type=positive_speed(),
        default=None,
        metavar="X",
        help="virtual seconds per real second, in [0.001, 1e6] (default: as fast as possible)",
    )
    r.add_argument(
        "--json", action="store_true", help="print the JSON summary (format vmcbraid.twin-summary) on stdout"
    )
    r.add_argument(
        "--until",
        type=seconds(low_open=False),
        default=None,
        metavar="SECONDS",
        help="stop at this virtual time, 0..1e9 s (default: the scenario's duration)",
    )
    r.add_argument("--dashboard", action="store_true", help="serve the live dashboard of the run (see --port)")
    r.add_argument("--host", default="127.0.0.1", help="dashboard address (default 127.0.0.1)")
    r.add_argument(
        "--port",
        type=port(),
        default=None,
        help="dashboard port 1..65535 (default 8050, or a free one when it is busy; a port given here that is busy is an error)",
    )
    r.add_argument(
        "--linger",
        type=seconds(low_open=False),
        default=None,
        metavar="SECONDS",
        help="with --dashboard: keep the page up this long after the run, 0..1e9 s (default: until Ctrl-C; 0: exit at once)",
    )
    r.add_argument(
        "--station",
        metavar="ENDPOINT",
        type=address(example="tcp://STATION:5556"),
        help="also publish every record over ZeroMQ to a running station, e.g. tcp://127.0.0.1:5556 "
        "(the twin keeps DIR/connectivity.toml for `station listen --connectivity`: start the twin first, it writes the file at once)",
    )
    r.add_argument(
        "--decoder",
        choices=("edge", "paper"),
        default="edge",
        help="faithful wiring: the links' PWM decoder (default edge; paper = SmoothedInputDevice, slow to settle)",
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(handler=run, until_stopped=lambda a: a.dashboard or a.station is not None)
    ls = tsub.add_parser(
        "list",
        help="list the built-in scenarios and genomes (run one with 'vmcbraid twin run NAME')",
        description=(
            "List the scenarios and genomes shipped inside the package: name, duration, wiring mode, modules at "
            "the start and description. 'vmcbraid twin run NAME' runs one; the files are in the folder printed last."
        ),
    )
    ls.add_argument("--json", action="store_true", help="print one JSON object (scenarios and genomes)")
    ls.set_defaults(handler=list_builtin)
    from . import _calibrate

    _calibrate.register(tsub)
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


def list_builtin(args: argparse.Namespace) -> int:
    from importlib import resources

    from ..extras import extra_for, missing
    from ..twin.builtin import (
        SCENARIO_FOLDER,
        builtin_genomes,
        builtin_scenario_names,
        load_builtin_scenario,
        scenario_needs,
    )

    scenarios: list[dict[str, Any]] = []
    for name in builtin_scenario_names():
        sc = load_builtin_scenario(name)
        gone = missing(scenario_needs(sc))
        scenarios.append(
            {
                "name": name,
                "duration": sc.duration,
                "wiring": sc.wiring,
                "modules": len(sc.modules),
                "events": len(sc.events),
                "description": sc.description,
                # what this installation lacks to run it, and the extra that brings it
                "missing": gone,
                "extra": extra_for(gone) if gone else None,
            }
        )
    genomes = [{"name": g.name, "file": g.resource} for g in builtin_genomes()]
    folder = str(resources.files("vmcbraid").joinpath(*SCENARIO_FOLDER))
    if args.json:
        json.dump({"scenarios": scenarios, "genomes": genomes, "folder": folder}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    width = max([len(s["name"]) for s in scenarios] + [4])
    print("built-in scenarios (run one with 'vmcbraid twin run NAME'):")
    for s in scenarios:
        mods = count(s["modules"], "module")
        lacks = f"  [needs {', '.join(s['missing'])}: pip install 'vmc-braid[{s['extra']}]']" if s["missing"] else ""
        print(
            f"  {s['name']:<{width}}  {s['duration']:>6.0f} s  {s['wiring']:<8}  {mods:<10}  {s['description']}{lacks}"
        )
    print(
        "built-in genomes (the paper's is genome = \"paper\" in a scenario; 'vmcbraid node init DIR' copies it to edit):"
    )
    for g in genomes:
        print(f"  {g['name']:<{width}}  {g['file']}")
    print(f"folder: {folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..twin.builtin import require_scenario_extras, resolve_scenario
    from ..twin.engine import Twin
    from ..twin.run import RunResult, run_to_end
    from ._runfor import interrupted_code
    from ._serve import open_dashboard, wait_until_stopped
    from ._story import print_table, stop_on_signals

    if args.station and args.dashboard:
        raise ConfigError(
            "use either --station (an external station) or --dashboard (a station in this process)", key="--station"
        )
    from ..files import check_output, make_output_folder

    if args.out is not None:  # checked now; made once everything else is (nothing written before an error)
        check_output(args.out, key="--out", folder=True)
    sc = resolve_scenario(args.scenario)
    require_scenario_extras(sc)
    if args.genome:
        import dataclasses

        from ..files import load_genome

        sc = dataclasses.replace(sc, genome=load_genome(args.genome))
        print(f"vmcbraid twin: genome from {args.genome} (checksum {sc.genome.checksum()})", file=sys.stderr)
    for warning in sc.warnings:
        print(f"vmcbraid: warning: {warning}", file=sys.stderr, flush=True)
    if sc.wiring == "faithful" and args.speed not in (None, 1.0):
        print("vmcbraid twin: faithful wiring runs in real time; --speed is ignored", file=sys.stderr)
    view = None
    server = None
    station = None
    tmp = None
    publisher_factory = None
    on_record = None
    conn = None
    context = None
    if args.station:
        try:
            # pyzmq (the station and pi extras) only when there is a station to talk to
            import zmq

            from ..telemetry.zmqpub import ZmqPublisher
        except ImportError as exc:
            raise ConfigError(f"publishing needs ZeroMQ and the telemetry publisher ({exc})", key="--station") from None
        context = zmq.Context()
        endpoint = args.station
        publisher_factory = lambda module: ZmqPublisher(endpoint, context=context)
    stop = threading.Event()
    try:
        if args.dashboard:
            import tempfile

            from ..twin.runfiles import connectivity_toml
            from ._twinstation import LateWorldLog, open_twin_station, sync_view

            tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-twin-")
            # the station's connectivity file in a temporary folder (copied into --out at the end):
            # a dashboard port that cannot be used is an error before anything is written
            conn = Path(tmp.name) / "connectivity.toml"
            initial = connectivity_toml({m.id: list(m.parents) for m in sc.modules})
            station = open_twin_station(3 * sc.constants.wait_max + 1.0, args.out, conn, initial)
            view = station.view
            publisher_factory, on_record = station.publisher_factory, station.on_record
            # the dashboard first: a port that cannot be used is an error before anything is written
            world_log = LateWorldLog()
            server = open_dashboard(
                view, args.host, args.port, prog="vmcbraid twin", genome=sc.genome, world_log=world_log
            )
        on_event = (lambda ev, result: station.expect_change()) if station is not None else None
        end = sc.duration if args.until is None else min(args.until, sc.duration)
        bar = None
        shown: list[Twin] = []

        def on_start(twin: Twin) -> None:
            nonlocal bar
            shown.append(twin)
            if station is not None:
                station.run_clock = twin.clock
            if server is not None:
                world_log.target = twin.world_log  # the 3D tab's world
                print(
                    f"vmcbraid twin: dashboard on {server.url} ({_served_by(station)})",
                    file=sys.stderr,
                    flush=True,
                )
            bar = _progress(
                end, disabled=args.no_progress, desc="real time" if sc.wiring == "faithful" else "virtual time"
            )

        grown = [0]

        def progress(t: float) -> None:
            twin = shown[0]
            if station is not None and len(twin.grown) != grown[0]:
                grown[0] = len(twin.grown)
                station.expect_change()  # the twin's own change: no connectivity alarm while values settle
            if station is not None and station.kind != "station":
                sync_view(view, twin)
            if bar is not None:
                bar.n = round(min(t, end), 1)
                bar.refresh()

        def after(result: RunResult) -> None:
            if bar is not None:
                bar.close()
            summary = result.summary
            if args.json:
                json.dump(summary, sys.stdout, indent=2)
                sys.stdout.write("\n")
            else:
                print_table(summary, sc, interrupted=result.interrupted)
            sys.stdout.flush()
            if result.interrupted:
                kept = (
                    f"; {args.out} has what ran: module CSVs, station.csv, summary.json, structure.toml"
                    if args.out
                    else ""
                )
                print(
                    f"vmcbraid twin: interrupted at {summary['time']:.0f} s of {end:.0f} s{kept}",
                    file=sys.stderr,
                    flush=True,
                )
                return
            if server is not None and args.linger != 0:
                if station is not None and station.kind != "station":
                    sync_view(view, result.twin)
                how = f"for {args.linger:g} s" if args.linger is not None else "until Ctrl-C"
                print(
                    f"vmcbraid twin: the run is over; the dashboard on {server.url} stays up {how}",
                    file=sys.stderr,
                    flush=True,
                )
                wait_until_stopped(stop, args.linger)

        if args.out is not None:
            make_output_folder(args.out, key="--out")
        try:
            with stop_on_signals(stop):
                result = run_to_end(
                    sc,
                    args.out,
                    connectivity_path=conn,
                    decoder=args.decoder,
                    until=end,
                    speed=args.speed,
                    stop=stop,
                    progress=progress,
                    progress_every=0.2,
                    publisher_factory=publisher_factory,
                    on_record=on_record,
                    on_event=on_event,
                    on_start=on_start,
                    after=after,
                )
        finally:
            if bar is not None:
                bar.close()
        return interrupted_code() if result.interrupted else 0
    finally:
        if server is not None:
            server.stop()
        if station is not None:
            station.close()  # after the twin closed the modules' publishers (run_to_end)
        if context is not None:
            context.term()
        if tmp is not None:
            tmp.cleanup()


def _progress(total: float, disabled: bool, desc: str = "virtual time") -> Any:
    if disabled:
        return None
    # tqdm only when a progress bar is shown
    from tqdm import tqdm

    return tqdm(
        total=round(total, 1),
        unit="s",
        unit_scale=False,
        desc=desc,
        file=sys.stderr,
        disable=None,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
    )


def start_dashboard(view: Any, host: str, port: int | None, **app_kwargs: Any) -> Any:
    """Start the dashboard for ``view`` (see :func:`vmcbraid.cli._serve.open_dashboard`):
    ``port=None`` is the default port, or a free one when it is busy."""
    from ._serve import open_dashboard

    return open_dashboard(view, host, port, prog="vmcbraid", **app_kwargs)


def print_summary(summary: dict[str, Any], scenario: Any = None) -> None:
    """The summary as a table (:func:`vmcbraid.cli._story.print_table`)."""
    from ._story import print_table

    print_table(summary, scenario)


def _served_by(station: Any) -> str:
    """What the dashboard of a twin run reads: a station on loopback or the in-process view."""
    if station is not None and station.kind == "station" and station.endpoint:
        return f"station on {station.endpoint}"
    return "in-process view"
