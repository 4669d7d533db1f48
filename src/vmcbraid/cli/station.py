"""``vmcbraid station listen`` and ``vmcbraid station next``: the station PC's commands."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ..files import load_genome, read_text
from ..model import ConfigError, Genome
from ..model.genome import leaves_warning
from ..station import bounds
from . import dashboard as _dashboard
from . import service as _service
from ._args import address, integer, number, period, port, seconds

DEFAULT_ENDPOINT = "tcp://*:5556"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "station",
        help="the station PC: collect module telemetry (listen), advise where to grow (next), show it (dashboard)",
        description="The station PC: collect the modules' telemetry, log it, and advise where to grow next.",
    )
    ssub = p.add_subparsers(dest="station_command", metavar="SUBCOMMAND")

    lp = ssub.add_parser(
        "listen",
        help="receive every module's state, write the station CSV, report health and connectivity",
        description=(
            "Bind a ZeroMQ SUB socket that the modules' publishers connect to. Keeps the latest state "
            "of every module, writes one CSV row per module per interval (flushed), reports gaps, "
            "restarts and stale modules, watches the connectivity file and compares it with the "
            "connectivity inferred from the values the modules exchange. Stops on Ctrl-C or SIGTERM."
        ),
    )
    lp.add_argument(
        "--endpoint",
        type=address(bind=True, example="tcp://*:5556"),
        default=DEFAULT_ENDPOINT,
        help=f"where to listen, tcp://HOST:PORT with HOST '*' (every interface) or an address of this PC, port 1..65535 (default {DEFAULT_ENDPOINT})",
    )
    lp.add_argument(
        "--csv", default="station.csv", metavar="FILE", help="station CSV (default station.csv; appended to)"
    )
    lp.add_argument("--no-csv", action="store_true", help="write no CSV")
    lp.add_argument(
        "--state",
        metavar="FILE",
        help="station state file used to report gaps across restarts (default: CSV name .state.json)",
    )
    lp.add_argument(
        "--interval", type=period(3600.0), default=1.0, help="seconds between CSV rows, in [0.01, 3600] (default 1)"
    )
    lp.add_argument(
        "--stale-after",
        type=period(86400.0),
        default=5.0,
        help="seconds of silence before a module is stale, in [0.01, 86400] (default 5)",
    )
    lp.add_argument(
        "--history",
        type=integer(1, 1_000_000),
        default=bounds.HISTORY,
        help="records kept per module for the dashboard, 1..1e6 (default %(default)s)",
    )
    lp.add_argument("--connectivity", metavar="FILE", help="hand-kept connectivity file (re-read when it changes)")
    lp.add_argument(
        "--infer-every",
        type=period(86400.0),
        default=10.0,
        help="seconds between connectivity inferences, in [0.01, 86400] (default 10)",
    )
    lp.add_argument("--no-infer", action="store_true", help="do not infer the connectivity")
    lp.add_argument("--curve-secret", metavar="FILE", help="the station's NAME.key_secret: turns CURVE on")
    lp.add_argument("--curve-admit", metavar="DIR", help="folder of admitted module public keys (*.key)")
    limits = lp.add_argument_group(
        "bounds", 'what the station keeps at most, whatever it is sent (docs/security.md, "Bounds")'
    )
    limits.add_argument(
        "--max-modules",
        type=integer(1, 1_000_000),
        default=bounds.MAX_MODULES,
        metavar="N",
        help="modules tracked at most, 1..1e6; messages of new ids beyond are dropped unless a retired module "
        "can be forgotten (default %(default)s)",
    )
    limits.add_argument(
        "--stale-rows-for",
        type=number(0.0, 1e9, unit=" s"),
        default=bounds.STALE_ROWS_FOR,
        metavar="S",
        help="seconds a stale module still gets CSV rows, in [0, 1e9]; then it is retired with one summary line "
        "until it sends again (default %(default)g)",
    )
    limits.add_argument(
        "--max-rate",
        type=number(0.0, 1e6),
        default=bounds.MAX_RATE,
        metavar="HZ",
        help="messages per second per module id above a burst, in [0, 1e6]; more are dropped and counted "
        "(default %(default)g; 0: no limit)",
    )
    limits.add_argument(
        "--max-burst",
        type=number(1.0, 1e9),
        default=bounds.MAX_BURST,
        metavar="N",
        help="messages per module id accepted at once above the rate, in [1, 1e9], e.g. a module's queue after a "
        "station outage (default %(default)g)",
    )
    limits.add_argument(
        "--clock-step",
        type=number(0.001, 86400.0, unit=" s"),
        default=bounds.CLOCK_STEP,
        metavar="S",
        help="report a step of the wall clock larger than this, in [0.001, 86400] s (default %(default)g s)",
    )
    lp.add_argument(
        "--duration", type=seconds(), help="stop after this many seconds, in (0, 1e9] (default: run until stopped)"
    )
    lp.add_argument("--dashboard", action="store_true", help="also serve the live dashboard in this process")
    lp.add_argument("--dashboard-host", default="127.0.0.1", help="dashboard address (default 127.0.0.1)")
    lp.add_argument(
        "--dashboard-port",
        type=port(),
        default=None,
        help="dashboard port 1..65535 (default 8050, or a free "
        "one when it is busy; a port given here that is busy is an error)",
    )
    lp.add_argument(
        "--genome",
        metavar="G.toml",
        help="the modules' genome, for the dashboard's history badge (default: the paper's)",
    )
    lp.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    lp.set_defaults(handler=run_listen, until_stopped=lambda a: a.duration is None)

    np_ = ssub.add_parser(
        "next",
        help="rank the free leaves by resource R and say where to add the next module",
        description=(
            "Rank the free leaves (no child connected) of the live modules by the resource R they "
            "receive, from a station CSV (its last row per module) or by listening on an endpoint "
            "for a few seconds (when no 'station listen' is running on it). When modules hang from "
            "several parents the plant can settle in more than one steady state: then it also says "
            "which one the modules' current vessels lead to and whether the suggestion depends on "
            "the plant's history (the connectivity comes from the station CSV, or --connectivity)."
        ),
    )
    src = np_.add_mutually_exclusive_group(required=True)
    src.add_argument("--csv", metavar="FILE", help="read the last interval of this station CSV")
    src.add_argument(
        "--endpoint",
        type=address(bind=True, example="tcp://*:5556"),
        help="listen here for --wait seconds, e.g. tcp://*:5556 (port 1..65535)",
    )
    np_.add_argument(
        "--wait",
        type=seconds(high=3600.0),
        default=3.0,
        help="seconds to listen with --endpoint, in (0, 3600] (default 3)",
    )
    np_.add_argument("--include-stale", action="store_true", help="also rank leaves of stale modules")
    np_.add_argument("--json", action="store_true", help="print one JSON object")
    np_.add_argument(
        "--connectivity", metavar="FILE", help="connectivity file (default: the station CSV's parents column)"
    )
    np_.add_argument("--genome", metavar="G.toml", help="the modules' genome (default: the paper's)")
    np_.set_defaults(handler=run_next)

    _dashboard.register(ssub)

    cp = ssub.add_parser(
        "connectivity",
        help="the hand-kept connectivity file: write a template to start from (init)",
        description="The connectivity file says which leaf port each module's root is plugged into (docs/telemetry.md).",
    )
    csub = cp.add_subparsers(dest="connectivity_command", metavar="SUBCOMMAND")
    ci = csub.add_parser(
        "init",
        help="write a connectivity file with the base module, to edit while braiding",
        description=(
            "Write FILE (format vmcbraid.connectivity) with the base module and a commented example of a module "
            "plugged into a leaf, for 'vmcbraid station listen --connectivity FILE'. An existing file is kept."
        ),
    )
    ci.add_argument("file", metavar="FILE", help="the file to write, e.g. connectivity.toml")
    ci.add_argument("--base", default="RPN1", metavar="ID", help="the base module's id (default RPN1)")
    ci.set_defaults(handler=run_connectivity_init)
    cp.set_defaults(handler=lambda args: (cp.print_help(), 2)[1])

    _service.register_station(ssub)

    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


CONNECTIVITY_TEMPLATE = """\
# Which leaf port each module's root is plugged into: keep it up to date while braiding.
# The station re-reads this file when it changes (docs/telemetry.md, "The connectivity file").
format = "vmcbraid.connectivity"
version = 1

[[module]]
id = "{base}"                  # the base: no parent

# [[module]]
# id = "RPN2"
# parent = ["{base}-1"]        # leaf ports its root is plugged into (up to 3)
# note = "braided today"       # optional
"""


def run_connectivity_init(args: argparse.Namespace) -> int:
    from ..files import check_output, write_output
    from ..model import check_module_id

    check_module_id(args.base, key="--base")
    path = check_output(args.file, key="FILE")
    if path.exists():
        print(f"kept {path} (exists)")
        return 0
    if not path.parent.is_dir():
        raise ConfigError("the folder does not exist", source=str(path.parent))
    write_output(path, CONNECTIVITY_TEMPLATE.format(base=args.base), key="FILE")
    print(f"wrote {path}: the base module {args.base}; add a [[module]] for each module braided on")
    return 0


def _refuse_non_regular(*paths: str | None) -> None:
    """A path that exists must be a regular file (a FIFO or device would block or never end)."""
    from ..files import check_input_file

    for p in paths:
        if p is not None and Path(p).exists():
            check_input_file(p)


def _positive(value: float, name: str) -> float:
    if not value > 0:
        raise ConfigError(f"expected a number of seconds > 0, found {value}", key=name)
    return value


def _bound(value: float, name: str, *, low: float, integer: bool = False) -> Any:
    import math

    if not (math.isfinite(value) and value >= low):
        what = "an integer" if integer else "a number"
        raise ConfigError(f"expected {what} >= {low:g}, found {value}", key=name)
    return value


def _config(args: argparse.Namespace) -> Any:
    from ..station.aggregator import StationConfig

    return StationConfig(
        endpoint=args.endpoint,
        csv_path=None if args.no_csv else Path(args.csv),
        state_path=Path(args.state) if args.state else None,
        interval=_positive(args.interval, "--interval"),
        stale_after=_positive(args.stale_after, "--stale-after"),
        history=max(1, args.history),
        connectivity_path=Path(args.connectivity) if args.connectivity else None,
        infer_every=0.0 if args.no_infer else _positive(args.infer_every, "--infer-every"),
        curve_secret=Path(args.curve_secret) if args.curve_secret else None,
        curve_admit=Path(args.curve_admit) if args.curve_admit else None,
        max_modules=_bound(args.max_modules, "--max-modules", low=1, integer=True),
        stale_rows_for=_bound(args.stale_rows_for, "--stale-rows-for", low=0),
        max_rate=_bound(args.max_rate, "--max-rate", low=0),
        max_burst=_bound(args.max_burst, "--max-burst", low=1),
        clock_step=_bound(args.clock_step, "--clock-step", low=0.001),
    )


def run_listen(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    from ..station.aggregator import Station

    _refuse_non_regular(args.connectivity, args.curve_secret)
    from ..files import check_output

    if not args.no_csv:
        check_output(args.csv, key="--csv")
    if args.state is not None:
        check_output(args.state, key="--state")
    config = _config(args)
    station = Station(config)
    stop = threading.Event()

    def _stop(signum: int, _frame: Any) -> None:
        logging.getLogger("vmcbraid.station").info("stopping (signal %d)", signum)
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    log = logging.getLogger("vmcbraid.station")
    log.info(
        "listening on %s (CSV %s, interval %.3g s)", args.endpoint, "none" if args.no_csv else args.csv, args.interval
    )
    log.info(
        "bounds: %d modules, rows for %g s after stale (%g s), %s per module; history %d messages",
        config.max_modules,
        config.stale_rows_for,
        config.stale_after,
        f"{config.max_rate:g} messages/s (burst {config.max_burst:g})" if config.max_rate > 0 else "no rate limit",
        config.history,
    )
    try:
        dash = _start_dashboard(args, station, stop) if args.dashboard else None
    except BaseException:
        station.close()
        raise
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        station.run(stop)
    finally:
        if dash is not None:
            dash.stop()
    c = station.counters
    rej = station.rejected()
    why = ", ".join(f"{k} {v}" for k, v in rej["reasons"].items())
    fields = ", ".join(f"{k} {v}" for k, v in list(rej["fields"].items())[:10])
    log.info(
        "stopped: %d messages received, %d accepted, %d rejected%s, %d lost on the way (gaps in the modules' "
        "message numbers), %d modules%s",
        c["received"],
        c["accepted"],
        rej["total"],
        f" ({why})" if why else "",
        station.lost(),
        len(station.snapshot().status),
        f"; refused fields: {fields}" if fields else "",
    )
    return 0


def _start_dashboard(args: argparse.Namespace, station: Any, stop: threading.Event) -> Any:
    """Serve the live dashboard from this process (``vmcbraid.views.dashboard``), if installed.

    Returns:
        Something with ``stop()`` (the dashboard server), or None when there is no dashboard.
    """
    log = logging.getLogger("vmcbraid.station")
    try:
        importlib.import_module("vmcbraid.views.dashboard")
    except ImportError as exc:
        log.error("dashboard not available (%s); listening without it", exc)
        return None
    from ._serve import open_dashboard

    genome = load_genome(args.genome) if getattr(args, "genome", None) else None
    # a busy default port: a free one (logged); a busy port given with --dashboard-port: an error
    server = open_dashboard(
        station,
        args.dashboard_host,
        args.dashboard_port,
        prog="vmcbraid station listen",
        key="--dashboard-port",
        genome=genome,
    )
    log.info("dashboard on %s", server.url)
    return server


def run_next(args: argparse.Namespace) -> int:
    from ..station.advice import advice_lines, rank_from_records
    from ..views.plant import HistoryAdvisor, history_lines
    from ..views.view import StationSnapshot

    parents: dict[str, list[str]] = {}
    if args.csv:
        from ..files import check_input_file
        from ..telemetry.stationcsv import read_latest

        check_input_file(args.csv, "station CSV")

        t, records, extra = read_latest(args.csv)
        stale = {m for m, e in extra.items() if e.get("stale") == "1"}
        source = f"{args.csv}, interval at {_fmt_time(t)}"
        for m, e in extra.items():
            ports = [p for p in (e.get("parents") or "").split(";") if p]
            if ports:
                parents[m] = ports
    else:
        from ..station.aggregator import Station, StationConfig

        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s", stream=sys.stderr)
        station = Station(StationConfig(endpoint=args.endpoint, interval=max(args.wait, 0.1), infer_every=0))
        end = time.monotonic() + max(0.0, args.wait)
        try:
            while time.monotonic() < end:
                station.poll(min(0.1, max(0.0, end - time.monotonic())))
            snap = station.snapshot()
        finally:
            station.close()
        records = snap.records
        stale = set()
        source = f"{args.wait:g} s listening on {args.endpoint}"
    if args.connectivity:
        from ..station.connectivity import parse_connectivity

        conn = parse_connectivity(read_text(args.connectivity), source=args.connectivity)
        parents = {m: ps for m, ps in conn.parents().items() if ps}
    if not args.include_stale:
        left_out = stale & set(records)
    else:
        left_out = set()
    ranking = rank_from_records(records, exclude=left_out)
    warning = leaves_warning(len(ranking))
    if warning:
        print(f"vmcbraid: warning: {warning}", file=sys.stderr)
    genome = load_genome(args.genome) if args.genome else Genome.PAPER
    live = {m: r for m, r in records.items() if m not in left_out}
    several = sorted(m for m, r in live.items() if sum(bool(c) for c in r.parent_connected) > 1)
    history = None
    if parents or not several:
        history = HistoryAdvisor(genome)(StationSnapshot(time=0.0, records=live, parents=parents))
    notes = []
    if several and not parents:
        notes.append(
            f"{', '.join(several)} report several parents connected, but no connectivity is known: "
            "give --connectivity to tell whether the suggestion depends on the plant's history"
        )
    sums = {r.genome_checksum for r in live.values() if r.genome_checksum} - {genome.checksum()}
    if history is not None and history.get("several_parents") and sums:
        notes.append(
            f"the modules run genome {', '.join(sorted(sums))}; the steady states were found with {genome.checksum()} "
            "(give the modules' genome with --genome)"
        )
    if args.json:
        doc = {
            "source": source,
            "modules": sorted(records),
            "stale": sorted(left_out),
            "ranking": [{"port": r.port, "R": r.R, "share": r.share} for r in ranking],
            "suggestion": ranking[0].port if ranking else None,
            "history_dependent": None if history is None else history["history_dependent"],
            "history": history,
            "notes": notes,
        }
        print(json.dumps(doc, indent=2))
        return 0 if ranking else 1
    print(f"{len(records)} module(s) from {source}")
    print()
    for line in advice_lines(ranking, stale=left_out):
        print(line)
    for line in history_lines(history):
        print(line)
    for n in notes:
        print(f"note: {n}")
    return 0 if ranking else 1


def _fmt_time(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t else "?"
