"""``vmcbraid station dashboard``: the station's live dashboard fed by a recorded log.

Registered under ``vmcbraid station`` by :mod:`vmcbraid.cli.station`; the live station serves
the same dashboard from ``vmcbraid station listen --dashboard``.
"""

from __future__ import annotations

import argparse
import errno

from ..model import ConfigError
from ._args import number, port, positive_speed, seconds, warn_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dashboard",
        help="the station's dashboard in the browser, replaying recorded telemetry",
        description=(
            "Serve the station's dashboard (the structure drawn as a plant, time series per module) "
            "replaying recorded messages: a station CSV, module CSVs or a recording (JSON lines). "
            "Open the printed address in a browser; everything is served locally (no internet needed)."
        ),
    )
    p.add_argument(
        "--replay",
        required=True,
        nargs="+",
        metavar="FILE|DIR",
        help="station CSV, module CSV(s), recording (.jsonl) or a run's folder (twin run --out, demo)",
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this PC only; 0.0.0.0 opens it)"
    )
    p.add_argument(
        "--port",
        type=port(),
        default=None,
        help="TCP port 1..65535 (default 8050, or a free one when it is busy; a port given here that is busy is an error)",
    )
    p.add_argument(
        "--speed",
        type=positive_speed(),
        default=1.0,
        help="recorded seconds per real second, in [0.001, 1e6] (default 1)",
    )
    p.add_argument("--loop", action="store_true", help="start over at the end (default: hold the last state)")
    p.add_argument(
        "--start",
        type=seconds(low_open=False),
        default=0.0,
        metavar="SECONDS",
        help="start this many seconds into the log, 0..1e9 (default 0)",
    )
    p.add_argument(
        "--interval",
        type=number(0.05, 1.0, unit=" s"),
        default=1.0,
        metavar="SECONDS",
        help="refresh period of the page, 0.05..1 s (default 1)",
    )
    p.add_argument(
        "--world",
        metavar="FILE",
        help="the twin's world log for the 3D tab (default: world.jsonl beside the first "
        "replayed file, when there is one; without it the 3D poses come from the accelerometers)",
    )
    p.add_argument(
        "--genome",
        metavar="G.toml",
        help="the modules' genome, for the badge on history-dependent suggestions (default: the paper's)",
    )
    p.add_argument(
        "--duration",
        type=seconds(),
        default=None,
        metavar="SECONDS",
        help="stop after this many seconds, in (0, 1e9] (default: until Ctrl-C)",
    )
    p.set_defaults(handler=run, until_stopped=lambda a: a.duration is None)


def run(args: argparse.Namespace) -> int:
    import threading

    from ..views.replay import RecordedStation
    from ._serve import open_dashboard, wait_until_stopped
    from ._story import stop_on_signals

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"expected a duration > 0 seconds, found {args.duration:g}", key="--duration")
    from ..views.run import run_files

    files = [f for item in args.replay for f in run_files(item)]
    station = RecordedStation.from_files(files, speed=args.speed, loop=args.loop)
    warn_all(station.warnings)
    if args.start:
        station.seek(station.start_time + args.start, pause=False)
    from pathlib import Path

    from ..files import load_genome
    from ..twin.worldlog import WORLD_FILE, WorldLog

    genome = load_genome(args.genome) if args.genome else None
    first = Path(args.replay[0])
    found = (first if first.is_dir() else first.parent) / WORLD_FILE
    world = WorldLog.load(args.world) if args.world else WorldLog.load(found) if found.is_file() else None
    server = open_dashboard(
        station,
        args.host,
        args.port,
        prog="vmcbraid station dashboard",
        interval_ms=round(args.interval * 1000),
        genome=genome,
        world_log=world,
    )
    span = station.end_time - station.start_time
    print(
        f"vmcbraid station dashboard on {server.url} (Ctrl-C to stop): replaying {len(files)} "
        f"{'file' if len(files) == 1 else 'files'}, {span:.0f} s recorded at {args.speed:g}x"
        + (f", 3D poses from {found if not args.world else args.world}" if world is not None else ""),
        flush=True,
    )
    stop = threading.Event()
    try:
        with stop_on_signals(stop):
            wait_until_stopped(stop, args.duration)
    finally:
        server.stop()
    at = station.now() - station.start_time
    print(
        f"vmcbraid station dashboard: stopped at {at:.0f} s of {span:.0f} s recorded"
        + (" (the replay had reached its end)" if at >= span and not args.loop else ""),
        flush=True,
    )
    return 0


_LISTEN_ERRORS = {errno.EADDRINUSE, errno.EACCES, errno.EADDRNOTAVAIL, errno.EPERM}
