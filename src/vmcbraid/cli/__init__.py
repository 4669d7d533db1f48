"""The ``vmcbraid`` command: parses arguments, wires the layers together, nothing else.

Each subcommand lives in its own module with ``register(subparsers)``; a command's
handler returns the process exit code.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .. import __version__
from ..hardware.interfaces import HardwareError
from ..model import ConfigError
from ._args import Parser, parse_args
from . import check as _check
from . import keys as _keys
from . import node as _node
from . import plot as _plot
from . import solve as _solve
from . import station as _station
from . import twin as _twin
from . import demo as _demo
from . import export as _export
from . import evolve as _evolve

# optional packages and the extra of pyproject.toml that brings each
_EXTRAS = {
    "gpiozero": "pi",
    "smbus2": "pi",
    "zmq": "station",
    "pandas": "station",
    "matplotlib": "station",
    "dash": "station",
    "dash_cytoscape": "station",
    "plotly": "station",
    "waitress": "station",
    "trimesh": "station",
    "astral": "twin",
    "cma": "evolve",
    "distributed": "evolve",
}

_COMMANDS = [_solve, _check, _node, _station, _keys, _plot, _export, _twin, _demo, _evolve]



def build_parser() -> argparse.ArgumentParser:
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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _COMMANDS:
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(parser, _evolve.shorthand(list(sys.argv[1:] if argv is None else argv)))
    if isinstance(args, int):  # --help, --version or a bad option (already printed)
        return args
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except ConfigError as exc:
        print(f"vmcbraid: error: {exc}", file=sys.stderr)
        return 2
    except HardwareError as exc:
        print(f"vmcbraid: error: hardware: {exc}", file=sys.stderr)
        return 3
    except ModuleNotFoundError as exc:
        extra = _EXTRAS.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        print(
            f"vmcbraid: error: this command needs the Python package '{exc.name}', which is not installed: "
            f"pip install 'vmc-braid[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:
        # output piped into `head` or similar: stop quietly
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("vmcbraid: interrupted", file=sys.stderr)
        return 130
