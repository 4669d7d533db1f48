"""``vmcbraid twin run SCENARIO``: run a scenario (a file or a built-in name) in the digital twin; ``twin list``."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ._args import port, positive_speed, seconds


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
            "(or with --json a JSON summary) gives, per event, the free-leaf shares and the suggestion."
        ),
    )
    r.add_argument("scenario", metavar="SCENARIO", help="scenario file, or the name of a built-in scenario (see 'vmcbraid twin list'), e.g. characterisation")
    r.add_argument("--genome", metavar="GENOME.toml",
                   help="run with this genome file (format vmcbraid.genome, e.g. the best-genome.toml of `vmcbraid evolve`) "
                   "instead of the scenario's")
    r.add_argument("--out", metavar="DIR", help="write each module's CSV and state file there, plus summary.json and structure.toml")
    r.add_argument("--speed", type=positive_speed(), default=None, metavar="X", help="virtual seconds per real second, in (0, 1e6] (default: as fast as possible)")
    r.add_argument("--json", action="store_true", help="print the JSON summary (format vmcbraid.twin-summary) on stdout")
    r.add_argument("--until", type=seconds(low_open=False), default=None, metavar="SECONDS", help="stop at this virtual time, 0..1e9 s (default: the scenario's duration)")
    r.add_argument("--dashboard", action="store_true", help="serve the live dashboard of the run (see --port)")
    r.add_argument("--host", default="127.0.0.1", help="dashboard address (default 127.0.0.1)")
    r.add_argument("--port", type=port(), default=8050, help="dashboard port 0..65535 (default 8050; 0 picks a free one)")
    r.add_argument("--station", metavar="ENDPOINT", help="also publish every record over ZeroMQ to a running station, e.g. tcp://127.0.0.1:5556 "
                   "(the twin keeps DIR/connectivity.toml for `station listen --connectivity`: start the twin first, it writes the file at once)")
    r.add_argument("--decoder", choices=("edge", "paper"), default="edge",
                   help="faithful wiring: the links' PWM decoder (default edge; paper = SmoothedInputDevice, slow to settle)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(handler=run)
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
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


def list_builtin(args: argparse.Namespace) -> int:
    from importlib import resources

    from ..twin.builtin import SCENARIO_FOLDER, builtin_genomes, builtin_scenario_names, load_builtin_scenario

    scenarios = []
    for name in builtin_scenario_names():
        sc = load_builtin_scenario(name)
        scenarios.append({"name": name, "duration": sc.duration, "wiring": sc.wiring, "modules": len(sc.modules),
                          "events": len(sc.events), "description": sc.description})
    genomes = [{"name": g.name, "file": g.resource} for g in builtin_genomes()]
    folder = str(resources.files("vmcbraid").joinpath(*SCENARIO_FOLDER))
    if args.json:
        json.dump({"scenarios": scenarios, "genomes": genomes, "folder": folder}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    width = max([len(s["name"]) for s in scenarios] + [4])
    print("built-in scenarios (run one with 'vmcbraid twin run NAME'):")
    for s in scenarios:
        mods = f"{s['modules']} module{'s' if s['modules'] != 1 else ''}"
        print(f"  {s['name']:<{width}}  {s['duration']:>6.0f} s  {s['wiring']:<8}  {mods:<10}  {s['description']}")
    print("built-in genomes (the paper's is genome = \"paper\" in a scenario; 'vmcbraid node init DIR' copies it to edit):")
    for g in genomes:
        print(f"  {g['name']:<{width}}  {g['file']}")
    print(f"folder: {folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..twin.builtin import resolve_scenario
    from ..twin.engine import Twin

    sc = resolve_scenario(args.scenario)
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
    if args.dashboard:
        import tempfile

        from ..twin.engine import connectivity_toml
        from ._twinstation import open_twin_station

        tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-twin-")
        conn = Path(args.out or tmp.name) / "connectivity.toml"
        initial = connectivity_toml({m.id: list(m.parents) for m in sc.modules})
        station = open_twin_station(3 * sc.constants.wait_max + 1.0, args.out, conn, initial)
        view = station.view
        publisher_factory, on_record = station.publisher_factory, station.on_record
    context = None
    if args.station:
        if args.dashboard:
            raise ConfigError("use either --station (an external station) or --dashboard (a station in this process)", key="--station")
        try:
            import zmq

            from ..telemetry.zmqpub import ZmqPublisher
        except ImportError as exc:
            raise ConfigError(f"publishing needs ZeroMQ and the telemetry publisher ({exc})", key="--station") from None
        context = zmq.Context()
        endpoint = args.station
        publisher_factory = lambda module: ZmqPublisher(endpoint, context=context)  # noqa: E731
    if conn is None and args.out:
        conn = Path(args.out) / "connectivity.toml"
    twin = Twin(sc, out_dir=args.out, publisher_factory=publisher_factory, on_record=on_record, connectivity_path=conn,
                decoder=args.decoder)
    if view is not None:
        server = start_dashboard(view, args.host, args.port, genome=sc.genome, world_log=twin.world_log)
        print(f"vmcbraid twin: dashboard on {server.url} ({'station on ' + station.endpoint if station.kind == 'station' else 'in-process view'})",
              file=sys.stderr, flush=True)
    end = sc.duration if args.until is None else min(args.until, sc.duration)
    bar = _progress(end, disabled=args.no_progress, desc="real time" if sc.wiring == "faithful" else "virtual time")
    stop = threading.Event()
    wall = time.perf_counter()

    def progress(t: float) -> None:
        if station is not None and station.kind != "station":
            _sync_view(view, twin)
        if bar is not None:
            bar.n = round(min(t, end), 1)
            bar.refresh()

    def shut_down() -> None:
        if server is not None:
            server.stop()
        twin.close()  # closes the modules' publishers before the station's ZeroMQ context
        if station is not None:
            station.close()
        if context is not None:
            context.term()
        if tmp is not None:
            tmp.cleanup()

    try:
        twin.run(until=end, speed=args.speed, stop=stop, progress=progress, progress_every=0.2)
    except KeyboardInterrupt:
        stop.set()
        print("vmcbraid twin: interrupted", file=sys.stderr)
        shut_down()
        return 130
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall
    if not twin.finished:
        twin.finish()
    summary = twin.summary(wall_seconds=wall)
    if args.out:
        out = Path(args.out)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        (out / "structure.toml").write_text(twin.structure_toml(), encoding="utf-8")
    shut_down()
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_summary(summary)
    return 0


def _progress(total: float, disabled: bool, desc: str = "virtual time") -> Any:
    if disabled:
        return None
    from tqdm import tqdm

    return tqdm(total=round(total, 1), unit="s", unit_scale=False, desc=desc, file=sys.stderr, disable=None,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")


def _sync_view(view: Any, twin: Any) -> None:
    parents = {m.id: [str(p) for p in m.parents] for m in twin.structure if m.parents}
    view.update(twin.clock.now(), parents, set(twin.modules))


def start_dashboard(view: Any, host: str, port: int, genome: Any = None, **app_kwargs: Any) -> Any:
    """Start the dashboard for ``view``; a busy default port falls back to a free one.
    ``genome``: the scenario's (for the badge on history-dependent suggestions); ``app_kwargs``
    go to :func:`vmcbraid.views.dashboard.create_app` (e.g. ``world_log``)."""
    try:
        from ..views.dashboard import start_server
    except ImportError as exc:
        raise ConfigError(f"the dashboard needs the station extra ({exc}); pip install 'vmc-braid[station]'") from None
    try:
        return start_server(view, host, port, interval_ms=1000, genome=genome, **app_kwargs)
    except OSError as exc:
        if port == 8050:
            print(f"vmcbraid: port 8050 is busy ({exc.strerror}); using a free port", file=sys.stderr)
            return start_server(view, host, 0, interval_ms=1000, genome=genome, **app_kwargs)
        raise ConfigError(f"cannot listen on {host}:{port} ({exc.strerror or exc}); pick another --port", key="--port") from None


def print_summary(summary: dict[str, Any]) -> None:
    """The summary as a table: per event, the shares (largest first) and the suggestion."""
    print(f"scenario {summary['scenario']} · seed {summary['seed']} · {summary['wiring']} wiring · "
          f"{summary['time']:.0f} s {'real time' if summary['wiring'] == 'faithful' else 'virtual'} · {summary['iterations']} iterations"
          + (f" · {summary['wall_seconds']:.1f} s wall" if summary.get("wall_seconds") else ""))
    for ev in summary["events"]:
        what = ev["action"]
        res = ev.get("result") or {}
        if "port" in res and "module" in res:
            what += f" {res['module']} at {res['port']}"
        shares = "  ".join(f"{p} {s * 100:4.1f}%" for p, s in list(ev["shares"].items())[:6])
        label = f"[{ev['label']}] " if ev.get("label") else ""
        print(f"{ev['at']:8.0f} s  {label}{what:<28} → {ev['suggestion'] or '-':<8}  {shares}")
    for g in summary.get("grown", []):
        print(f"auto-grow: {g['module']} at {g['port']} ({g['time']:.0f} s)")
