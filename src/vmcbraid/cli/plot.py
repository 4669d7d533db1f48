"""``vmcbraid plot``: the paper's figures from module or station CSV logs (PNG, SVG, PDF)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..model import ConfigError
from ..model.reader import short
from ._args import module_id

if TYPE_CHECKING:
    from ..views.figures import Slot


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot",
        help="figures from logs: the single-module figure and the growth figure (PNG, SVG, PDF)",
        description=(
            "Draw the paper's figures from a module CSV (written by a node) or the station CSV "
            "(written by the station), from hardware and twin runs alike. Works headless. The "
            "output format follows the suffix of -o: .png, .svg or .pdf."
        ),
    )
    kinds = p.add_subparsers(dest="figure", metavar="FIGURE", required=True)

    m = kinds.add_parser(
        "module",
        help="stacked time series of S, V, R, light and tilt of one module's two leaves",
        description="The single-module figure: S, V, R, light and tilt of both leaves over time, with labelled state slots.",
    )
    m.add_argument("log", metavar="LOG.csv", help="a module CSV or the station CSV")
    m.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .png, .svg or .pdf")
    m.add_argument("--module", type=module_id, help="which module (needed when the log holds several, e.g. the station CSV)")
    m.add_argument(
        "--slots",
        metavar="SPEC|FILE.toml",
        help="state slots to shade and label: 'A=0:300,B=300:600' (seconds since the log's first record) "
        "or a TOML file (format vmcbraid.slots, [[slot]] name, start, end)",
    )
    m.add_argument("--title", help="figure title")
    m.set_defaults(handler=run_module)

    g = kinds.add_parser(
        "growth",
        help="the structure at several times: V as arrow width, R as colour",
        description="The growth figure: one graph of the structure per snapshot time, from the station CSV.",
    )
    g.add_argument("log", metavar="STATION.csv", help="the station CSV (it knows which leaf each module is plugged into)")
    g.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .png, .svg or .pdf")
    g.add_argument(
        "--at",
        metavar="T1,T2,...",
        help="snapshot times in seconds since the log's first record (default: 4 spread over the log)",
    )
    g.add_argument("--title", help="figure title")
    g.set_defaults(handler=run_growth)

    e = kinds.add_parser(
        "evolution",
        help="a genome search: fitness over the generations and the searched parameters' traces",
        description="The evolution figure of a `vmcbraid evolve run` folder: best, median and best-so-far fitness per "
        "generation (the start genome's dashed), and each searched parameter of each generation's best.",
    )
    e.add_argument("dir", metavar="DIR", help="the --out folder of `vmcbraid evolve run` (its history.csv)")
    e.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .png, .svg or .pdf")
    e.add_argument("--title", help="figure title")
    e.set_defaults(handler=run_evolution)


def _slots(spec: str | None) -> list[Slot]:
    from ..views.figures import load_slots, parse_slots

    if not spec:
        return []
    if spec.endswith(".toml"):
        return load_slots(spec)
    return parse_slots(spec)


def run_module(args: argparse.Namespace) -> int:
    from ..views.figures import module_figure, module_records, save_figure
    from ..views.logs import read_log

    log = read_log(args.log)
    records = module_records(log, args.module)
    fig = module_figure(records, _slots(args.slots), title=args.title, start_time=log.start_time)
    out = save_figure(fig, args.output)
    print(f"wrote {out}: {records[0].module}, {len(records)} iterations from {args.log}")
    return 0


def run_growth(args: argparse.Namespace) -> int:
    from ..views.figures import growth_figure, save_figure
    from ..views.logs import read_log

    at = None
    if args.at:
        try:
            at = [float(x) for x in args.at.split(",") if x.strip()]
            if not at or len(at) > 100 or not all(0.0 <= t <= 1e11 for t in at):
                raise ValueError
        except ValueError:
            raise ConfigError(
                f"expected 1 to 100 times in seconds (0..1e11) separated by commas, e.g. 60,120,240; found {short(args.at)}", key="--at"
            ) from None
    log = read_log(args.log)
    fig = growth_figure(log, at, title=args.title)
    out = save_figure(fig, args.output)
    print(f"wrote {out}: {len(fig.axes) - 1} snapshots from {args.log}")
    return 0


def run_evolution(args: argparse.Namespace) -> int:
    from ..evolve.plot import evolution_figure, read_history
    from ..views.figures import save_figure

    fig = evolution_figure(args.dir, title=args.title)
    out = save_figure(fig, args.output)
    print(f"wrote {out}: {len(read_history(args.dir))} generations from {args.dir}")
    return 0
