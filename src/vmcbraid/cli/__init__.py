"""The ``vmcbraid`` command: parses arguments, wires the layers together, nothing else.

Each subcommand lives in its own module with ``register(subparsers)``; a command's
handler returns the process exit code.

``VMCBRAID_RUN_FOR=SECONDS`` in the environment bounds the commands that run until stopped
(``demo``, ``station listen``, ``station dashboard``, ``node run`` without ``--iterations``,
``twin run --dashboard``; their parsers set ``until_stopped``): after that many seconds such a
command is stopped as by Ctrl-C (it keeps and writes what it has) and exits with code 0. The
README/docs command test sets it, so those commands can be shown as a user types them.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable, Sequence

from .. import __version__
from ..extras import DISTRIBUTION, extra_for, require
from ..hardware.interfaces import HardwareError
from ..model import ConfigError
from . import check as _check
from . import demo as _demo
from . import evolve as _evolve
from . import export as _export
from . import keys as _keys
from . import node as _node
from . import plot as _plot
from . import solve as _solve
from . import station as _station
from . import twin as _twin
from ._args import Parser, examples, parse_args
from ._runfor import RUN_FOR, arm_run_for, interrupted_code, run_for_expired
from ._serve import DASHBOARD

_COMMANDS = [_solve, _check, _node, _station, _keys, _plot, _export, _twin, _demo, _evolve]

EXAMPLES: dict[tuple[str, ...], list[str]] = {
    (): [
        "vmcbraid demo                                   # the paper's growth experiment, live in the browser",
        "vmcbraid solve examples/paper-five-modules.toml  # where to grow next on a structure",
        "vmcbraid twin run interactive-growth --out runs/ig",
    ],
    ("solve",): [
        "vmcbraid solve examples/paper-five-modules.toml",
        "vmcbraid solve examples/two-parents.toml --starts 64 --seed 1",
        "vmcbraid solve examples/paper-five-modules.toml --json",
    ],
    ("check",): [
        "vmcbraid check examples/paper-five-modules.toml",
        "vmcbraid check examples/scenarios/interactive-growth.toml examples/logs/growth-station.csv",
    ],
    ("node",): [
        "vmcbraid node init config",
        "vmcbraid node run --mock --genome config/genome.toml --wiring config/wiring.toml --state node/state.json "
        "--log node/log --iterations 5",
        "vmcbraid node selftest --mock --no-ask",
    ],
    ("node", "run"): [
        "vmcbraid node run --mock --genome config/genome.toml --wiring config/wiring.toml --state node/state.json "
        "--log node/log --iterations 5",
        "vmcbraid node run --genome /etc/vmcbraid/genome.toml --wiring /etc/vmcbraid/wiring.toml "
        "--state /var/lib/vmcbraid/state.json --log /var/lib/vmcbraid/log --station tcp://station.local:5556",
    ],
    ("station",): [
        "vmcbraid station listen --endpoint 'tcp://*:5556' --csv station.csv --dashboard",
        "vmcbraid station next --csv examples/logs/growth-station.csv",
        "vmcbraid station dashboard --replay examples/logs/growth-station.csv",
    ],
    ("station", "listen"): [
        "vmcbraid station listen --endpoint 'tcp://*:5556' --csv station.csv --connectivity connectivity.toml",
        "vmcbraid station listen --endpoint 'tcp://*:5556' --csv station.csv --dashboard",
    ],
    ("station", "dashboard"): [
        "vmcbraid station dashboard --replay examples/logs/growth-station.csv",
        "vmcbraid station dashboard --replay runs/ig --speed 20",
    ],
    ("keys",): [
        "vmcbraid keys new station --dir keys",
        "vmcbraid keys new RPN1 --dir keys",
    ],
    ("plot",): [
        "vmcbraid plot growth examples/logs/growth-station.csv -o growth.pdf",
        "vmcbraid plot module examples/logs/growth-RPN1.csv --slots examples/logs/growth-slots.toml -o rpn1.png",
        "vmcbraid plot evolution runs/reach -o evolution.png",
    ],
    ("plot", "growth"): [
        "vmcbraid plot growth examples/logs/growth-station.csv -o growth.pdf",
        "vmcbraid plot growth runs/ig --at 10:00,30:00,45:00 -o growth.png --width 1col",
    ],
    ("plot", "module"): [
        "vmcbraid plot module examples/logs/growth-RPN1.csv --slots examples/logs/growth-slots.toml -o rpn1.png",
        "vmcbraid plot module runs/ig --module RPN2 -o rpn2.pdf --width 1col",
    ],
    ("export",): [
        "vmcbraid export runs/ig -o plant.glb",
        "vmcbraid export examples/logs/growth-station.csv --at 2:00 -o plant.ply",
    ],
    ("twin",): [
        "vmcbraid twin list",
        "vmcbraid twin run interactive-growth --out runs/ig",
        "vmcbraid twin run characterisation --json",
    ],
    ("twin", "run"): [
        "vmcbraid twin run interactive-growth --out runs/ig",
        "vmcbraid twin run autogrow --dashboard --linger 30",
        "vmcbraid twin run shelf --genome runs/reach/best-genome.toml",
    ],
    ("demo",): [
        "vmcbraid demo                       # live on http://127.0.0.1:8050/, kept in runs/demo-YYYYmmdd-HHMMSS/",
        "vmcbraid demo --duration 60         # the whole experiment within a minute",
        "vmcbraid demo --no-out --no-dashboard   # only print, keep nothing",
    ],
    ("evolve",): [
        "vmcbraid evolve list",
        "vmcbraid evolve run reach --out runs/reach",
        "vmcbraid evolve check runs/reach",
    ],
    ("evolve", "run"): [
        "vmcbraid evolve run reach --out runs/reach",
        "vmcbraid evolve run examples/evolve/reach.toml --out runs/reach --workers 2",
    ],
}
"""The examples each main command's ``--help`` ends with (as a user types them)."""

_DASHBOARD = DASHBOARD


def _node_run_needs(a: argparse.Namespace) -> tuple[str, ...]:
    return ("gpiozero",) + (() if a.mock else ("smbus2",)) + (("zmq",) if a.station else ())


NEEDS: dict[tuple[str, ...], tuple[Callable[[argparse.Namespace], Sequence[str]], str]] = {
    ("node", "run"): (_node_run_needs, "pi"),
    ("node", "calibrate"): (lambda a: ("gpiozero",) if a.mock else ("gpiozero", "smbus2"), "pi"),
    ("node", "selftest"): (lambda a: ("gpiozero",) if a.mock else ("gpiozero", "smbus2"), "pi"),
    ("node", "pinout"): (lambda a: ("gpiozero",), "pi"),
    ("station", "listen"): (lambda a: ("zmq", *(_DASHBOARD if a.dashboard else ())), "station"),
    ("station", "next"): (lambda a: ("zmq",) if a.endpoint else (), "station"),
    ("station", "dashboard"): (lambda a: _DASHBOARD, "station"),
    ("keys",): (lambda a: ("zmq",), "station"),
    ("plot", "module"): (lambda a: ("matplotlib",), "station"),
    ("plot", "growth"): (lambda a: ("matplotlib",), "station"),
    ("plot", "evolution"): (lambda a: ("matplotlib", "pandas"), "evolve"),
    ("export",): (lambda a: () if str(a.output).lower().endswith((".graphml", ".json")) else ("trimesh",), "station"),
    ("twin", "run"): (lambda a: (*(_DASHBOARD if a.dashboard else ()), *(("zmq",) if a.station else ())), "station"),
    ("evolve", "run"): (lambda a: ("cma", *(("distributed",) if a.scheduler else ())), "evolve"),
}
"""What each command imports beyond the core (import names, from its options) and the extra
that brings it: checked before the command runs, so it creates nothing it cannot finish
(:func:`vmcbraid.extras.require`). What a scenario needs (the sun: astral) is checked by the
commands that run one, once it is read."""


def _subparser(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> argparse.ArgumentParser:
    """The parser of ``vmcbraid PATH...`` (e.g. ``("twin", "run")``)."""
    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The parser of the whole ``vmcbraid`` command line, with every subcommand and its examples."""
    parser = Parser(
        prog="vmcbraid",
        description=(
            "Grow braided modular structures under the Vascular Morphogenesis Controller (VMC): "
            "solve a structure, run a module on a Raspberry Pi, collect telemetry at the station, "
            "or run the digital twin."
        ),
        epilog="Run 'vmcbraid COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"vmcbraid {__version__}")
    # the whole command line, for a handler that checks one it writes (install-service)
    parser.set_defaults(root_parser=parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _COMMANDS:
        mod.register(sub)
    for path, commands in EXAMPLES.items():
        p = _subparser(parser, path)
        p.epilog = examples(*commands, before=p.epilog or "")
    for path, (needs, extra) in NEEDS.items():
        _subparser(parser, path).set_defaults(needs=needs, needs_extra=extra, command_path=" ".join(path))
    return parser


@functools.cache
def _parser() -> argparse.ArgumentParser:
    """:func:`build_parser`, built once per process for :func:`main`: parsing never changes a
    parser, and building one takes about 20 ms (argparse looks up a translation for every
    option), which a process calling ``main`` many times (the API, the tests) pays once."""
    return build_parser()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``vmcbraid`` command with ``argv`` (default ``sys.argv[1:]``); return its exit code."""
    parser = _parser()
    args = parse_args(parser, _evolve.shorthand(list(sys.argv[1:] if argv is None else argv)))
    if isinstance(args, int):  # --help, --version or a bad option (already printed)
        return args
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    until_stopped = getattr(args, "until_stopped", False)
    if callable(until_stopped):
        until_stopped = until_stopped(args)
    timer = arm_run_for() if argv is None and until_stopped else None
    try:
        needs = getattr(args, "needs", None)
        if needs is not None:
            require(needs(args), args.command_path, prefer=args.needs_extra)
        return int(args.handler(args) or 0)
    except ConfigError as exc:
        print(f"vmcbraid: error: {exc}", file=sys.stderr)
        return 2
    except HardwareError as exc:
        print(f"vmcbraid: error: hardware: {exc}", file=sys.stderr)
        return 3
    except ModuleNotFoundError as exc:
        # a package the command's NEEDS did not name (a deeper or rarer path)
        package = (exc.name or "").split(".")[0]
        extra = extra_for([package])
        if extra is None:
            raise
        print(
            f"vmcbraid: error: this command needs the Python package '{package}', which is not installed: "
            f"pip install '{DISTRIBUTION}[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:
        # output piped into `head` or similar: stop quietly
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        if run_for_expired():
            return 0
        print("vmcbraid: interrupted", file=sys.stderr)
        return 130
    finally:
        if timer is not None:
            timer.cancel()


__all__ = ["EXAMPLES", "RUN_FOR", "build_parser", "interrupted_code", "main", "run_for_expired"]
