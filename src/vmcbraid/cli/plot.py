"""``vmcbraid plot``: the paper's figures from module or station CSV logs (PNG, SVG, PDF).

Each figure is a subcommand registered in :func:`register` with its own handler. A new
figure (e.g. ``plot evolution``) adds a parser to the ``kinds`` subparsers, calls
:func:`add_figure_options` on it (``-o``, ``--width``, ``--height``, ``--dpi``,
``--font-size``, ``--style``, ``--title``) and builds its figure inside
``figure_style(args).context()``, then saves it with ``save_figure(fig, args.output,
figure_style(args))``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..model import ConfigError
from ._args import module_id, number, warn_all

if TYPE_CHECKING:
    from ..views.figures import FigureStyle, Slot


def add_figure_options(p: argparse.ArgumentParser) -> None:
    """The output and journal options every figure takes."""
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .png, .svg or .pdf")
    p.add_argument(
        "--width",
        metavar="W",
        help="figure width: 1col (3.5 in, one journal column), 2col (7.2 in, "
        "the default), or a length such as 89mm, 8.9cm, 3.5in",
    )
    p.add_argument("--height", metavar="H", help="figure height, as --width (default: fits the content)")
    p.add_argument("--dpi", type=number(20, 2400), default=300.0, help="dots per inch of a PNG, 20..2400 (default 300)")
    p.add_argument(
        "--font-size", type=number(3, 40), metavar="PT", help="font size in points, 3..40 (default 8, or the style's)"
    )
    p.add_argument(
        "--style",
        metavar="STYLE",
        help="a matplotlib style sheet: a name (e.g. seaborn-v0_8-paper, grayscale) or a .mplstyle file",
    )
    p.add_argument("--title", help="figure title")


def figure_style(args: argparse.Namespace) -> FigureStyle:
    """The :class:`~vmcbraid.views.figures.FigureStyle` of :func:`add_figure_options`' options."""
    from ..views.figures import FigureStyle, parse_width

    if not 20 <= args.dpi <= 2400:
        raise ConfigError(f"expected a dpi between 20 and 2400, found {args.dpi:g}", key="--dpi")
    if args.font_size is not None and not 3 <= args.font_size <= 40:
        raise ConfigError(f"expected a font size between 3 and 40 points, found {args.font_size:g}", key="--font-size")
    return FigureStyle(
        width=parse_width(args.width) if args.width else None,
        height=parse_width(args.height, key="--height") if args.height else None,
        dpi=args.dpi,
        font_size=args.font_size,
        style=args.style,
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot",
        help="three figures: one module over time, the growth of a structure, a genome search (PNG, SVG, PDF)",
        description=(
            "Draw the paper's figures: the single-module figure (plot module) and the growth figure (plot growth) "
            "from a module CSV (written by a node), the station CSV (written by the station, or by 'twin run --out "
            "DIR' and 'demo' as DIR/station.csv) or a run's folder, from hardware and twin runs alike; and the "
            "evolution figure (plot evolution) of an 'evolve run' folder. Works headless. The output format follows "
            "the suffix of -o: .png, .svg or .pdf. Sized for a journal: --width 1col or 2col, --dpi, --font-size, "
            "--style. Times are seconds since the run's start."
        ),
    )
    kinds = p.add_subparsers(dest="figure", metavar="FIGURE", required=True)

    m = kinds.add_parser(
        "module",
        help="stacked time series of S, V, R, light and tilt of one module's two leaves",
        description=(
            "The single-module figure: S, V, R, light and tilt of both leaves over time, with labelled state slots. "
            "For a twin run's folder the slots come from its summary.json (the labelled events) unless --slots is "
            "given; notable events of the log (restarts, faults) are marked."
        ),
    )
    m.add_argument(
        "log",
        metavar="LOG",
        help="a module CSV, the station CSV or a run's folder (twin run --out, demo: the module's CSV in it)",
    )
    m.add_argument(
        "--module", type=module_id, help="which module (needed when the log holds several, e.g. the station CSV)"
    )
    m.add_argument(
        "--slots",
        metavar="SPEC|FILE",
        help="state slots to shade and label: 'A=0:300,B=300:600' (seconds since the run's start), a TOML file "
        "(format vmcbraid.slots, [[slot]] name, start, end), a twin summary.json, or 'none' (default: the "
        "summary.json beside the log, if any)",
    )
    add_figure_options(m)
    m.set_defaults(handler=run_module)

    g = kinds.add_parser(
        "growth",
        help="the structure at several times: V as arrow width, R as colour",
        description="The growth figure: one graph of the structure per snapshot time, from the station CSV.",
    )
    g.add_argument(
        "log",
        metavar="STATION.csv|DIR",
        help="the station CSV (it knows which leaf each module is plugged into), or a run's folder holding one",
    )
    g.add_argument(
        "--at",
        metavar="T1,T2,...",
        help="snapshot times: seconds (or mm:ss) since the run's start, e.g. 600,1200,40:00 "
        "(default: just after each change of the story: a module braided on, a branch bent over, a lamp switched; at most 6)",
    )
    add_figure_options(g)
    g.set_defaults(handler=run_growth)

    e = kinds.add_parser(
        "evolution",
        help="a genome search: fitness over the generations and the searched parameters' traces",
        description="The evolution figure of a `vmcbraid evolve run` folder: best, median and best-so-far fitness per "
        "generation (the start genome's dashed), and each searched parameter of each generation's best and of the "
        "best so far, with the paper genome's value dotted.",
    )
    e.add_argument("dir", metavar="DIR", help="the --out folder of `vmcbraid evolve run` (its history.csv)")
    add_figure_options(e)
    e.set_defaults(handler=run_evolution)


def _slots(spec: str | None, log_path: str) -> tuple[list[Slot], str]:
    from ..views.figures import slots_for

    slots, found = slots_for(spec, log_path)
    return slots, (f", slots from {found}" if found is not None else "")


def run_module(args: argparse.Namespace) -> int:
    from ..files import check_output
    from ..views.figures import module_figure, module_records, save_figure
    from ..views.logs import load_log
    from ..views.run import module_log_file

    check_output(args.output, key="-o")  # before the log is read: a FIFO, a device, a folder
    style = figure_style(args)
    path = module_log_file(args.log, args.module)
    log = load_log(path)
    warn_all(log.warnings)
    records = module_records(log, args.module)
    slots, where = _slots(args.slots, str(path))
    fig = module_figure(records, slots, title=args.title, start_time=log.run_start, style=style)
    out = save_figure(fig, args.output, style)
    print(f"wrote {out}: {records[0].module}, {len(records)} iterations from {path}{where}")
    return 0


def run_growth(args: argparse.Namespace) -> int:
    from ..files import check_output
    from ..views.figures import growth_figure, save_figure
    from ..views.logs import load_log
    from ..views.run import run_files
    from ..views.timefmt import parse_times

    check_output(args.output, key="-o")
    style = figure_style(args)
    at = parse_times(args.at) if args.at else None
    files = run_files(args.log)
    if len(files) > 1:
        raise ConfigError(
            "the growth figure needs the station CSV (it knows which leaf each module is plugged into); "
            "this folder has only module CSVs",
            source=args.log,
        )
    log = load_log(files[0])
    warn_all(log.warnings)
    fig = growth_figure(log, at, title=args.title, style=style)
    out = save_figure(fig, args.output, style)
    panels = sum(1 for ax in fig.axes if ax.get_visible()) - 1  # less the colour bar
    print(f"wrote {out}: {panels} snapshots from {files[0]}")
    return 0


def run_evolution(args: argparse.Namespace) -> int:
    from ..evolve.plot import evolution_figure, read_history
    from ..files import check_output
    from ..views.figures import save_figure

    check_output(args.output, key="-o")
    style = figure_style(args)
    fig = evolution_figure(args.dir, title=args.title, style=style)
    out = save_figure(fig, args.output, style)
    print(f"wrote {out}: {len(read_history(args.dir))} generations from {args.dir}")
    return 0
