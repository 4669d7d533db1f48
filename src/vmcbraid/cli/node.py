"""``vmcbraid node``: run a module's VMC loop on its Pi (or on mock hardware), calibrate light."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from typing import Any

from ..files import atomic_write_text, load_experiment, read_text
from ..model import ConfigError, RunConstants, check_module_id
from ..model.genome import DEFAULT_L_MAX, DEFAULT_WAIT_MAX, DEFAULT_WAIT_MIN, L_MAX_LIMIT, WAIT_LIMIT
from ..telemetry.publisher import NullPublisher, Publisher
from . import bringup as _bringup
from ._args import address, integer, module_id, number, seconds


def make_publisher(
    station: str | None,
    module: str | None = None,
    curve_secret: str | None = None,
    curve_server: str | None = None,
) -> Publisher:
    """The publisher a node hands its records to.

    Args:
        station: the station's ZeroMQ endpoint from ``--station`` (None: no station).
        module: the module id, if known (unused: every message names its module).
        curve_secret: the module's ``NAME.key_secret`` for CurveZMQ (with ``curve_server``).
        curve_server: the station's public ``.key`` file.

    Returns:
        A :class:`~vmcbraid.telemetry.zmqpub.ZmqPublisher` connecting to ``station``, or a
        :class:`NullPublisher` without a station.

    Raises:
        ConfigError: only one of the CURVE files given, a key file that cannot be read, or
            an endpoint ZeroMQ cannot connect to.
    """
    if (curve_secret is None) != (curve_server is None):
        raise ConfigError("CURVE needs both --curve-secret and --curve-server", key="--curve-secret")
    if station is None:
        if curve_secret is not None:
            raise ConfigError("--curve-secret needs --station", key="--curve-secret")
        return NullPublisher()
    # pyzmq (the station and pi extras) only when there is a station to talk to
    import zmq

    from ..telemetry.zmqpub import ZmqPublisher, load_curve_client

    curve = load_curve_client(curve_secret, curve_server) if curve_secret and curve_server else None
    try:
        return ZmqPublisher(station, curve=curve)
    except zmq.ZMQError as exc:  # a malformed endpoint
        raise ConfigError(f"cannot connect to the station at {station!r}: {exc}", key="--station") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "node",
        help="run a module's VMC loop on its Raspberry Pi (or mock hardware); calibrate, self-test, pinout, service",
    )
    nsub = p.add_subparsers(dest="node_command", metavar="NODE_COMMAND")
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])

    r = nsub.add_parser(
        "run",
        help="run the VMC loop of this module",
        description=(
            "Run the VMC loop of one module: read R from the parents and S from the children over the PWM "
            "links, update the vessels, send R and S on, read the sensors, append a CSV row, write the state "
            "file, publish the record, wait a random time, repeat. Resumes from the state file, which it locks "
            "(a second node on the same state file refuses to start). On a full disk the state is written first "
            "when space returns. SIGTERM or Ctrl-C stops after the current iteration."
        ),
    )
    r.add_argument(
        "--genome", required=True, metavar="G.toml", help="genome file (format vmcbraid.genome); never written"
    )
    r.add_argument(
        "--state", required=True, metavar="S.json", help="state file (created if missing; resumed if present)"
    )
    r.add_argument("--wiring", metavar="W.toml", help="wiring file (default: the shipped RN board wiring)")
    r.add_argument("--log", required=True, metavar="DIR", help="folder of the CSV log (DIR/<module>.csv)")
    r.add_argument(
        "--mock", action="store_true", help="simulated hardware: gpiozero MockFactory, fake MCP3008 and LIS3DH"
    )
    r.add_argument(
        "--module",
        type=module_id,
        metavar="ID",
        help="module id: a letter, then up to 31 letters, digits, '_' or '.' (default: from the state file, else the host name)",
    )
    r.add_argument(
        "--iterations",
        type=integer(1),
        metavar="N",
        help="stop after N iterations, N >= 1 (default: run until stopped)",
    )
    r.add_argument(
        "--station",
        metavar="ENDPOINT",
        type=address(example="tcp://STATION:5556"),
        help="ZeroMQ endpoint of the station, tcp://HOST:PORT with port 1..65535, e.g. tcp://station:5556",
    )
    r.add_argument("--curve-secret", metavar="FILE", help="this module's NAME.key_secret: CurveZMQ to the station")
    r.add_argument("--curve-server", metavar="FILE", help="the station's public .key file (with --curve-secret)")
    r.add_argument("--experiment", metavar="E.toml", help="read run constants from the [constants] table of this file")
    r.add_argument("--R0", type=number(0.0, 1.0), help="resource generated with no parent connected, 0..1 (default 1)")
    g = r.add_mutually_exclusive_group()
    g.add_argument(
        "--l-max",
        type=integer(1, L_MAX_LIMIT),
        help=f"most leaves the structure may grow to, 1..{L_MAX_LIMIT}; sigma = 1/l_max (default {DEFAULT_L_MAX}; see docs/model.md)",
    )
    g.add_argument(
        "--sigma",
        type=number(0.0, 1.0, low_open=True),
        help="success scale at a growing tip, in (0, 1] (instead of --l-max)",
    )
    r.add_argument("--V0", type=number(0.0, 1.0), help="initial vessels of a fresh state, 0..1 (default 1)")
    r.add_argument(
        "--wait-min",
        type=seconds(high=WAIT_LIMIT, low_open=False),
        help=f"shortest random wait between iterations, 0..{WAIT_LIMIT:g} s (default {DEFAULT_WAIT_MIN:g})",
    )
    r.add_argument(
        "--wait-max",
        type=seconds(high=WAIT_LIMIT, low_open=False),
        help=f"longest random wait between iterations, 0..{WAIT_LIMIT:g} s (default {DEFAULT_WAIT_MAX:g})",
    )
    r.add_argument(
        "--decoder",
        choices=("edge", "paper"),
        help="use this link decoder on every port (default: as in the wiring file)",
    )
    r.add_argument("--seed", type=integer(0, 2**63 - 1), help="seed of the random waits, 0..2**63-1")
    r.add_argument("--accept-genome", action="store_true", help="continue a state grown with another genome (logged)")
    r.add_argument("--quiet", action="store_true", help="print nothing per iteration")
    r.set_defaults(handler=run, until_stopped=lambda a: a.iterations is None)

    i = nsub.add_parser(
        "init",
        help="write the shipped RN wiring and the paper's genome into a folder, to edit",
        description="Write wiring.toml (the RN board's default wiring) and genome.toml (the paper's genome) into DIR; existing files are kept.",
    )
    i.add_argument("dir", metavar="DIR", help="folder, e.g. /etc/vmcbraid")
    i.set_defaults(handler=init)

    c = nsub.add_parser(
        "calibrate",
        help="record dark or bright readings of the light sensors into the wiring file",
        description=(
            "Cover the photoresistors (--dark) or light them fully (--bright), then run this: it averages "
            "--samples readings of every sensor of the chosen leaves and writes them as 'dark' or 'bright' into "
            "the [[leaf]] tables of the wiring file, keeping its comments."
        ),
    )
    c.add_argument("--wiring", required=True, metavar="W.toml", help="wiring file to read and update")
    which = c.add_mutually_exclusive_group(required=True)
    which.add_argument("--dark", action="store_true", help="record the readings as 'dark'")
    which.add_argument("--bright", action="store_true", help="record the readings as 'bright'")
    c.add_argument(
        "--leaf", type=integer(1, 2), action="append", help="leaf to calibrate, 1 or 2 (repeatable; default both)"
    )
    c.add_argument(
        "--samples", type=integer(1, 10_000), default=20, help="readings averaged per sensor, 1..10000 (default 20)"
    )
    c.add_argument("--mock", action="store_true", help="simulated hardware (for trying it out)")
    c.add_argument("--dry-run", action="store_true", help="print the readings, do not write the file")
    c.set_defaults(handler=calibrate)

    _bringup.register_node(nsub)


def constants_from_args(args: argparse.Namespace) -> RunConstants:
    """Run constants from ``--experiment`` and the single options (options win).

    What neither gives follows the one default rule of docs/model.md (σ = 1/16, waits 1..3 s).
    """
    table: dict[str, Any] = {}
    source = "command line"
    if args.experiment:
        table.update(load_experiment(args.experiment).given)  # checked completely, errors name its lines
        source = f"{args.experiment} and the command line"
    for opt, key in (("R0", "R0"), ("V0", "V0"), ("wait_min", "wait_min"), ("wait_max", "wait_max")):
        v = getattr(args, opt)
        if v is not None:
            table[key] = v
    if args.l_max is not None:
        table.pop("sigma", None)
        table["l_max"] = args.l_max
    if args.sigma is not None:
        table.pop("l_max", None)
        table["sigma"] = args.sigma
    return RunConstants.from_mapping(table, source=source)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..files import check_input_file, check_output
    from ..node.app import default_module_id, open_node

    for p in (args.curve_secret, args.curve_server):
        if p is not None and Path(p).exists():
            check_input_file(p)  # a FIFO or a device would block (a missing file is its reader's to report)
    check_output(args.state, key="--state")  # read and written: a FIFO, a folder, a dangling link refused
    check_output(args.log, key="--log", folder=True)
    if args.module is not None:
        check_module_id(args.module, key="--module")  # it names the CSV file: never a path
    constants = constants_from_args(args)
    module = args.module or default_module_id(args.state)
    publisher = make_publisher(args.station, module, args.curve_secret, args.curve_server)
    setup = open_node(
        args.genome,
        args.state,
        args.wiring,
        args.log,
        constants,
        module=module,
        mock=args.mock,
        publisher=publisher,
        seed=args.seed,
        accept_genome=args.accept_genome,
        decoder=args.decoder,
    )
    node = setup.node
    # the node's own warnings (a full or read-only disk, and when writes work again) on stderr
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("vmcbraid node: %(levelname)s: %(message)s"))
    node_log = logging.getLogger("vmcbraid.node")
    node_log.addHandler(handler)
    node_log.setLevel(logging.INFO)
    node_log.propagate = False
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = signal.signal(signal.SIGTERM, on_signal)
    print(
        f"vmcbraid node {node.module}: boot {node.boot_count} ({node.boot_id}), {'resuming after iteration ' + str(node.iteration) if node.iteration else 'starting'}, "
        f"genome {node.checksum}, log {node.log.path if node.log else '-'}, {'mock hardware' if args.mock else 'hardware'}",
        flush=True,
    )
    for event in node.pending_events[1:]:  # what start-up found (state, log, hardware), also for the journal
        print(f"vmcbraid node {node.module}: {event}", file=sys.stderr, flush=True)

    def show(rec: Any) -> None:
        leaves = " ".join(f"R{i + 1}={rec.R_out[i]:.3f}" for i in range(2))
        ev = f"  [{'; '.join(rec.events)}]" if rec.events else ""
        print(f"{rec.module} #{rec.iteration} R={rec.R:.3f} {leaves} S_m={rec.S_m:.4f}{ev}", flush=True)

    try:
        node.run(stop, iterations=args.iterations, on_record=None if args.quiet else show)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        setup.close()
        node_log.removeHandler(handler)
    print(f"vmcbraid node {node.module}: stopped after iteration {node.iteration}", flush=True)
    return 0


def init(args: argparse.Namespace) -> int:
    from importlib import resources

    from ..files import check_output, make_output_folder, write_output

    folder = make_output_folder(args.dir, key="DIR")
    data = resources.files("vmcbraid").joinpath("data")
    for name, shipped in (("wiring.toml", "wiring-rn.toml"), ("genome.toml", "genome-paper.toml")):
        target = check_output(folder / name, key="DIR")
        if target.exists():
            print(f"kept {target} (exists)")
            continue
        write_output(target, data.joinpath(shipped).read_text(encoding="utf-8"), key="DIR")
        print(f"wrote {target}")
    return 0


def calibrate(args: argparse.Namespace) -> int:
    from ..hardware.wiring import parse_wiring, set_leaf_values
    from ..node.app import open_hardware

    text = read_text(args.wiring)
    wiring = parse_wiring(text, args.wiring)
    leaves = sorted(set(args.leaf or [1, 2]))
    key = "dark" if args.dark else "bright"
    mock = None
    if args.mock:
        from ..hardware.mock import MockEnvironment, open_mock_board

        level = 0.03 if args.dark else 0.93
        mock = open_mock_board(wiring, MockEnvironment(light=[[level] * 4, [level + 0.01] * 4], noise=0.005))
        board = mock.board
    else:
        board = open_hardware(wiring)
    try:
        values: dict[int, list[float]] = {}
        for leaf in leaves:
            sensor = board.light[leaf - 1]
            sums = [0.0] * 4
            for _ in range(args.samples):
                raw = sensor.read_raw()
                sums = [s + r for s, r in zip(sums, raw)]
                time.sleep(0.01)
            values[leaf] = [s / args.samples for s in sums]
            print(f"leaf {leaf} {key}: " + "  ".join(f"{v:.4f}" for v in values[leaf]))
    finally:
        if mock is not None:
            mock.close()
        else:
            board.close()
    for leaf, vals in values.items():
        text = set_leaf_values(text, leaf - 1, key, vals, source=args.wiring)
    if args.dry_run:
        print("dry run: wiring file not written")
        return 0
    atomic_write_text(args.wiring, text)
    print(f"wrote {key} of leaf {', '.join(map(str, leaves))} into {args.wiring}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(2)
