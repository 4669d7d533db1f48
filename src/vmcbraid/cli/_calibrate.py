"""``vmcbraid twin from-run``, ``twin fit`` and ``twin compare``: the twin from the plant's own logs (docs/calibrate.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..model import ConfigError
from ._args import address, integer

if TYPE_CHECKING:  # the calibrate package is imported lazily, when its subcommand runs
    from ..calibrate.gap import RunView


def register(tsub: argparse._SubParsersAction) -> None:
    """Add the three subcommands to ``vmcbraid twin``."""
    fr = tsub.add_parser(
        "from-run",
        help="turn a recorded run into a scenario that re-enacts it",
        description=(
            "Turn a recorded run -- a folder of module CSVs (the Pis' logs, or 'twin run --out'), or a station CSV with "
            "its connectivity file -- into a scenario (a story): the recorded genome and constants, the modules at the "
            "recorded times and leaves, unplugs, replugs, crashes, restarts and tilts as events, the room taken from "
            "--environment. See docs/calibrate.md."
        ),
    )
    fr.add_argument("run", metavar="RUN", help="the run's folder, or a module or station CSV")
    fr.add_argument("-o", "--out", metavar="STORY.toml", required=True, help="the scenario to write")
    fr.add_argument(
        "--environment",
        metavar="SCENARIO",
        help="take the room (lamps, shades, room light, links, sensors, their events) from this scenario "
        "(a file or a built-in name); default: an empty room",
    )
    fr.add_argument(
        "--connectivity", metavar="FILE", help="the station's connectivity file (default: RUN's own, if any)"
    )
    fr.add_argument(
        "--genome",
        metavar="GENOME.toml",
        help="the genome the run was grown with, if not the scenario's or the paper's",
    )
    fr.add_argument(
        "--seed",
        type=integer(0, 2**63 - 1),
        default=None,
        help="the story's seed, 0..2**63-1 (default: the environment scenario's; a re-enactment of a twin's run with its own "
        "seed draws much of the same noise)",
    )
    fr.set_defaults(handler=from_run)

    ft = tsub.add_parser(
        "fit",
        help="fit a scenario's room to a recorded run",
        description=(
            "Fit the scenario's physical parameters so that the twin re-enacts the recorded run: each lamp's "
            "position, aim, beam width and intensity, the room light, each photoresistor's gain and offset (least "
            "squares on the raw readings, with the poses from the accelerometers), the sensors' and accelerometers' "
            "noise, the links' noise, quantisation and latency, the modules' waits (moments of the recording). A "
            "parameter the recording cannot tell is reported and left as the scenario has it. Writes the scenario "
            "with the fitted values (its layout and comments kept) and, with --report, the estimates, their "
            "uncertainties, the residuals of λ, S, R and V before and after, and a figure. See docs/calibrate.md."
        ),
    )
    ft.add_argument(
        "run",
        metavar="RUN",
        help="the run's folder, a module or station CSV, or a shares file (vmcbraid.shares: published shares as the target)",
    )
    ft.add_argument(
        "--scenario", metavar="SCENARIO", required=True, help="the room to start from (a file or a built-in name)"
    )
    ft.add_argument("-o", "--out", metavar="FITTED.toml", required=True, help="the fitted scenario to write")
    ft.add_argument(
        "--params",
        metavar="LIST",
        help="what to fit, comma-separated, of: lamps (or position, aim, beam_width, intensity), ambient, gains, "
        "offsets, sensor_noise, links, waits (default: all)",
    )
    ft.add_argument("--report", metavar="DIR", help="write report.json, report.md and traces.png there")
    ft.add_argument(
        "--connectivity", metavar="FILE", help="the station's connectivity file (default: RUN's own, if any)"
    )
    ft.add_argument(
        "--seeds",
        metavar="A,B",
        help="the re-enactments' seeds (default: the scenario's seed + 1 and + 2; B re-enacts the fitted room "
        "again, for the noise floor)",
    )
    ft.add_argument("--no-reenact", action="store_true", help="fit only: no re-enactment, no residuals of S, R, V")
    ft.add_argument(
        "--workers",
        type=integer(1, 4096),
        default=None,
        help="processes that run the re-enactments on this machine, 1..4096 (default: up to 3, the cores there are)",
    )
    ft.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        type=address(example="tcp://HOST:8786"),
        help="run the re-enactments on this Dask scheduler instead, tcp://HOST:PORT with port 1..65535 "
        "(a cluster you run: Dask moves Python objects between its machines)",
    )
    ft.add_argument(
        "--generations",
        type=integer(1, 100_000),
        default=200,
        help="with a shares target (RUN a vmcbraid.shares file): CMA-ES generations before the least-squares polish, "
        "1..100000 (default 200)",
    )
    ft.add_argument(
        "--repeats",
        type=integer(1, 1000),
        default=4,
        help="with a shares target: twin runs of each room measuring its shares, "
        "1..1000 (default 4, seeds from the scenario's)",
    )
    ft.set_defaults(handler=fit)

    cp = tsub.add_parser(
        "compare",
        help="the reality gap between two runs of one story",
        description=(
            "Compare two runs of one story (a recording and the twin's re-enactment of it, or two twin runs): the "
            "growth decisions that agree, the time between corresponding growths, the rank correlation of the free "
            "leaves' R over time, each phase's shares side by side, the RMS of R and V per module, and the gap score "
            "defined in docs/calibrate.md."
        ),
    )
    cp.add_argument("a", metavar="A", help="a run's folder, or a module or station CSV")
    cp.add_argument("b", metavar="B", help="the other run")
    cp.add_argument("--json", action="store_true", help="print the gap as JSON (format vmcbraid.gap)")
    cp.add_argument("-o", "--out", metavar="FIG", help="also draw the gap (PNG, SVG or PDF)")
    cp.set_defaults(handler=compare)


def from_run(args: argparse.Namespace) -> int:
    from ..calibrate.recording import load_recording
    from ..calibrate.story import build_story
    from ..twin.builtin import resolve_scenario

    rec = load_recording(args.run, args.connectivity)
    env = resolve_scenario(args.environment) if args.environment else None
    story = build_story(rec, env, args.genome, seed=args.seed)
    text = story.to_toml(Path(args.out).stem)
    story.scenario()  # what is written must read back as a scenario
    _write(args.out, text)
    _say_gaps(rec)
    n_events = sum(1 for e in story.events if e.table is None)
    print(
        f"vmcbraid twin: {args.out}: {len(story.modules)} modules, {n_events} recorded events over {story.duration:.0f} s"
        f" (genome {rec.genome_checksum})"
    )
    return 0


GAPS_SHOWN = 3
"""Stated gaps shown per module on the console (a station CSV, which samples the modules' records,
may miss hundreds of iterations); the rest are counted."""


def _say_gaps(rec: Any) -> None:
    """The stated gaps of the recording ``rec`` on stderr, one line each (file:line: module: what),
    the first :data:`GAPS_SHOWN` of each module and a count of the rest."""
    per_module: dict[str, list[Any]] = {}
    for gap in rec.gaps:
        per_module.setdefault(gap.module, []).append(gap)
    for module, gaps in per_module.items():
        for gap in gaps[:GAPS_SHOWN]:
            print(
                f"vmcbraid twin: {gap.where()}: {module}: {gap.text} ({gap.start:.1f}-{gap.end:.1f} s)", file=sys.stderr
            )
        if len(gaps) > GAPS_SHOWN:
            print(
                f"vmcbraid twin: {module}: {len(gaps) - GAPS_SHOWN} more stated gaps like these (twin fit --report "
                "lists each)",
                file=sys.stderr,
            )


def _write(path: str | Path, text: str, key: str = "--out") -> None:
    """Write ``text`` to ``path`` atomically, its folder made when missing; a path that cannot
    be written is one error line (:func:`vmcbraid.files.write_output`)."""
    from ..files import write_output

    write_output(path, text, key=key)


def _executor(args: argparse.Namespace, jobs: int) -> Any:
    from ..calibrate.replay import reenactment_executor

    return reenactment_executor(args.workers, args.scheduler, jobs)


def _mapper(executor: Any) -> Any:
    from ..calibrate.replay import mapper

    return mapper(executor)


def _seeds(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        a, b = (int(x) for x in parts)
    except ValueError:
        raise ConfigError(f"expected two seeds such as 3,4, found {text[:40]!r}", key="--seeds") from None
    if not (0 <= a < 2**63 and 0 <= b < 2**63) or a == b:
        raise ConfigError(f"expected two different seeds in [0, 2^63), found {text[:40]!r}", key="--seeds")
    return a, b


def fit(args: argparse.Namespace) -> int:
    from ..calibrate.fit import fit_run, parse_params, write_report
    from ..calibrate.recording import load_recording
    from ..calibrate.shares import is_shares_file
    from ..twin.builtin import resolve_scenario

    seeds = _seeds(args.seeds)
    if is_shares_file(args.run):
        return _fit_shares(args, seeds)
    kinds = parse_params(args.params)
    rec = load_recording(args.run, args.connectivity)
    sc = resolve_scenario(args.scenario)
    executor = None if args.no_reenact else _executor(args, jobs=3)
    try:
        res = fit_run(
            rec,
            sc,
            kinds,
            seeds,
            reenact_runs=not args.no_reenact,
            map_runs=_mapper(executor),
            progress=lambda s: print(f"vmcbraid twin: {s}", file=sys.stderr),
        )
    finally:
        if executor is not None:
            executor.close()
    _write(args.out, res.text)
    _say_gaps(rec)
    written = [r for r in res.reported if r.applied]
    unknown = [r for r in res.reported if not r.identifiable and not r.key.startswith("sensors.photoresistor")]
    light = res.light.params if res.light is not None else []
    n_sensors = sum(1 for r in light if r.kind in ("gain", "offset") and not r.identifiable)
    print(
        f"vmcbraid twin: {args.out}: {len(written)} values fitted; not identifiable from this run: {len(unknown)} of "
        f"the room's, {n_sensors} photoresistor gains and offsets (left as the scenario has them; --report lists each)"
    )
    for r in written:
        unc = "" if r.uncertainty is None else f" ± {r.uncertainty:.2g}"
        print(f"  {r.key}: {r.before} -> {r.after}{unc}")
    if res.gaps:
        g = res.gaps
        print(
            f"  gap score {g['before'].score:.3f} in the scenario's room, {g['after'].score:.3f} fitted "
            f"(noise floor {g['floor'].score:.3f}); decisions agree {g['after'].agreement:.2f} at "
            f"{len(g['after'].moments)} growth moments"
        )
    if args.report:
        for p in write_report(res, args.report):
            print(f"vmcbraid twin: wrote {p}", file=sys.stderr)
    return 0


def _fit_shares(args: argparse.Namespace, seeds: tuple[int, int] | None) -> int:
    """``twin fit SHARES.toml --scenario S``: the room fitted to published shares."""
    import json

    from ..calibrate.shares import (
        fit_shares,
        fitted_shares_text,
        load_shares,
        measured_shares,
        sensitivity,
        shares_table,
    )
    from ..files import make_output_folder, write_output
    from ..twin.builtin import resolve_scenario
    from ..twin.scenario import parse_scenario

    if args.params is not None:
        raise ConfigError("a shares target fits the room's light (room light and lamps) only", key="--params")
    target = load_shares(args.run)
    sc = resolve_scenario(args.scenario)
    say = lambda s: print(f"vmcbraid twin: {s}", file=sys.stderr)
    fit = fit_shares(target, sc, seed=sc.seed, generations=args.generations, progress=say)
    text = fitted_shares_text(fit, sc, args.run, Path(args.out).stem)
    fitted = parse_scenario(text, args.out, base_dir=Path(sc.source).parent if sc.source else None)
    _write(args.out, text)
    print(f"vmcbraid twin: {args.out}: the room fitted to {args.run} ({fit.evaluations} predictions)")
    print(
        f"  RMS of the published shares, predicted: {fit.rms_before:.2f} points in the scenario's room, {fit.rms_after:.2f} fitted"
    )
    columns = {"scenario (predicted)": fit.before.shares, "fitted (predicted)": fit.after.shares}
    if not args.no_reenact:
        s1, s2 = seeds if seeds is not None else (sc.seed, sc.seed + 1)
        runs = list(range(s1, s1 + args.repeats)) if seeds is None else [s1, s2]
        say(f"measuring the shares in the twin: {len(runs)} runs of each room (seeds {runs[0]}..{runs[-1]})")
        executor = _executor(args, jobs=len(runs))
        try:
            columns["scenario (twin)"] = measured_shares(sc, runs, _mapper(executor))
            columns["fitted (twin)"] = measured_shares(fitted, runs, _mapper(executor))
        finally:
            executor.close()
    rows = shares_table(target, columns)
    moved = {
        "scenario": sensitivity(target, sc, sc.environment),
        "fitted": sensitivity(target, sc, fit.environment),
    }
    for k, r in enumerate(rows):
        r["moved lamp: scenario"] = float(moved["scenario"][k])
        r["moved lamp: fitted"] = float(moved["fitted"][k])
    names = list(columns)
    print("  phase  share                paper  " + "  ".join(f"{n:>20}" for n in names) + "  moved lamp ±")
    for r in rows:
        cells = "  ".join(f"{'-' if r[n] is None else format(r[n], '.1f'):>20}" for n in names)
        ms = f"{r['moved lamp: scenario']:.1f} / {r['moved lamp: fitted']:.1f}"
        print(f"  {r['phase']:<5}  {r['share']:<19}  {r['paper']:5.1f}  {cells}  {ms}")
    print(
        "  (moved lamp ±: the largest change of the predicted share, scenario's room / fitted room, when the lamp "
        "moves by about 1.5 cm and 1.5 degrees: 20 such rooms)"
    )
    if args.report:
        d = make_output_folder(args.report, key="--report")
        doc = {
            "format": "vmcbraid.fit-report",
            "version": 1,
            "target": str(args.run),
            "scenario": sc.source,
            "rms_predicted": {"before": fit.rms_before, "after": fit.rms_after},
            "parameters": [
                {"key": p.key, "scenario": p.nominal, "fitted": float(x), "low": p.low, "high": p.high}
                for p, x in zip(fit.params, fit.x)
            ],
            "shares": rows,
        }
        write_output(d / "report.json", json.dumps(doc, indent=2) + "\n", key="--report")
        md = [
            "| phase | share | paper | " + " | ".join(names) + " | moved lamp ± (scenario / fitted) |",
            "|---" * (4 + len(names)) + "|",
        ]
        for r in rows:
            md.append(
                f"| {r['phase']} | {r['share']} | {r['paper']:.1f} | "
                + " | ".join("–" if r[n] is None else f"{r[n]:.1f}" for n in names)
                + f" | {r['moved lamp: scenario']:.1f} / {r['moved lamp: fitted']:.1f} |"
            )
        write_output(d / "report.md", "\n".join(md) + "\n", key="--report")
        say(f"wrote {d / 'report.json'}, {d / 'report.md'}")
    return 0


def _view(path: str) -> RunView:
    """A recording folder as the gap sees it."""
    from ..calibrate.gap import view_of_recording
    from ..calibrate.recording import load_recording

    rec = load_recording(path)
    _say_gaps(rec)
    return view_of_recording(rec, path)


def compare(args: argparse.Namespace) -> int:
    from ..calibrate.gap import gap_figure, gap_text, reality_gap

    a, b = _view(args.a), _view(args.b)
    gap = reality_gap(a, b)
    if args.out:
        from ..views.figures import save_figure

        save_figure(gap_figure(gap, a, b), args.out)
    if args.json:
        json.dump(gap.to_json(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(gap_text(gap))
    return 0
