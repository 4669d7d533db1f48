"""``vmcbraid export RUN --at T -o plant.glb``: the structure at one moment for design tools."""

from __future__ import annotations

import argparse

from ..model import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="the structure at a moment as a mesh (GLB, OBJ, PLY) or a graph (GraphML, JSON) for design tools",
        description=(
            "Write the grown structure at time T of a run as a 3D mesh for design tools (Blender, Rhino, ...): "
            "each module's braided Y as tubes and nodes, in metres with z up, the tube radius showing V and the "
            "colour R as in the dashboard's 3D view; or its structure graph for networkx users. RUN is a station "
            "CSV, a module CSV or a recording (the twin's world.jsonl beside it is used when present), or a twin "
            "output folder (twin run --out DIR: its station.csv or module CSVs, and its world.jsonl). With the "
            "twin's world the poses are the twin's; otherwise they are estimated from the modules' accelerometers."
        ),
        epilog="Formats by the suffix of -o: .glb (glTF binary), .obj, .ply, .graphml, .json (networkx node-link). "
        'See docs/dashboard.md ("Export").',
    )
    p.add_argument("run", metavar="RUN", help="a station CSV, module CSV, recording (.jsonl) or a twin --out folder")
    p.add_argument(
        "--at",
        default="end",
        metavar="T",
        help="seconds (or mm:ss) since the run's first record, or 'end' for the last record (default)",
    )
    p.add_argument(
        "-o", "--output", required=True, metavar="OUT", help="output file: .glb, .obj, .ply, .graphml or .json"
    )
    p.add_argument(
        "--poses",
        choices=("world", "sensors"),
        default="world",
        help="world: the twin's own poses (default, when the run has a world.jsonl); sensors: estimated from "
        "the accelerometers",
    )
    p.add_argument(
        "--world",
        metavar="FILE",
        help="the twin's world log to use (default: world.jsonl beside the log or in the folder)",
    )
    p.add_argument("--environment", action="store_true", help="also write the lamps and shades (twin runs) as objects")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..files import check_output
    from ..views.export import EXPORT_FORMATS, export_scene
    from ..views.run import load_run

    check_output(args.output, key="-o")  # before anything: a FIFO, a device, a folder, a dangling link
    suffix = Path(args.output).suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise ConfigError(
            f"unknown output format {suffix or '(no suffix)'!r}; expected one of {', '.join(EXPORT_FORMATS)}", key="-o"
        )
    from ..views.timefmt import parse_time

    at = None if args.at.strip().lower() == "end" else parse_time(args.at, key="--at")
    from ._args import warn_all

    r = load_run(args.run, args.world)
    warn_all(r.warnings)
    t = r.end if at is None else r.time_of(at)
    scene = r.scene(t, args.poses)
    info = export_scene(scene, args.output, environment=args.environment)
    what = (
        f"{info['objects']} objects, {info['vertices']} vertices"
        if "objects" in info
        else f"{info['nodes']} nodes, {info['edges']} edges"
    )
    lo, hi = info["bounds"]
    print(
        f"wrote {info['path']}: {info['modules']} modules at {t - r.start:.1f} s ({what}; "
        f"{hi[0] - lo[0]:.2f} × {hi[1] - lo[1]:.2f} × {hi[2] - lo[2]:.2f} m)"
    )
    print(scene.poses_text())  # as the 3D view's caption says it
    return 0
