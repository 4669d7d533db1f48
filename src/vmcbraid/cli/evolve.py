"""``vmcbraid evolve``: search the genome for an objective (CMA-ES), check it in the twin."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ._args import address, integer

SUBCOMMANDS = ("run", "check", "list", "map", "front", "explain")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evolve",
        help="evolve the genome for an objective (CMA-ES over fast twin growths), check the result in the twin",
        description=(
            "Search the VMC genome with CMA-ES so that the structure auto-grown in an environment scores best on an "
            "objective (light, height, reach of a target, spread, or a weighted sum), then replay the result in the "
            "asynchronous twin. The guide and the config format: docs/evolve.md. "
            "'vmcbraid evolve CONFIG.toml --out DIR' is short for 'vmcbraid evolve run CONFIG.toml --out DIR'."
        ),
    )
    esub = p.add_subparsers(dest="evolve_command", metavar="COMMAND")
    r = esub.add_parser(
        "run",
        help="run (or resume) a search",
        description=(
            "Run the search of CONFIG (format vmcbraid.evolve) into DIR: after every generation DIR gets "
            "checkpoint.json, history.csv, evaluations.csv, best-genome.toml and summary.json. The same command on the same DIR "
            "resumes where it stopped (after a crash, a kill or Ctrl-C); with the same seed a resumed run ends as an "
            "uninterrupted one. Ctrl-C stops after the running generation is saved (twice: at once). Evaluations run "
            "on this machine's cores (--workers) or on an existing Dask cluster (--scheduler)."
        ),
    )
    _search_arguments(r, "run")
    r.set_defaults(handler=run)
    mp = esub.add_parser(
        "map",
        help="a map of choices: the best genome per cell of the grown plant's descriptors (pyribs)",
        description=(
            "Quality-diversity with pyribs (CMA-ME, or CMA-MAE with map.learning_rate < 1): an archive over the "
            "descriptors of the grown structure that [[map.descriptor]] chooses (height, spread, modules, light, "
            "reach), the best genome of each cell. DIR gets archive.csv, genomes/cell-*.toml, history.csv, "
            "summary.json, checkpoint.json and, at the end, map.png (the heat map); every elite is also grown in "
            "the held-out rooms. The same command on the same DIR resumes."
        ),
    )
    _search_arguments(mp, "map")
    mp.set_defaults(handler=map_command)
    fr = esub.add_parser(
        "front",
        help="trade-offs: the Pareto front of the objectives [front] names (pymoo NSGA-II)",
        description=(
            "NSGA-II (pymoo) over the objectives of [front] objectives, each with its own direction: DIR gets "
            "front.csv (the non-dominated genomes, training and held-out values), genomes/front-*.toml, "
            "history.csv, summary.json, checkpoint.json and, at the end, front.png with the paper genome marked. "
            "The same command on the same DIR resumes."
        ),
    )
    _search_arguments(fr, "front")
    fr.set_defaults(handler=front_command)
    ex = esub.add_parser(
        "explain",
        help="why the winner wins: the genomes side by side, a sensitivity on held-out rooms, the plants drawn",
        description=(
            "For the best genome of DIR (an `evolve run` folder) beside the paper's: both genomes parameter by "
            "parameter; a one-at-a-time sensitivity on the run's held-out rooms (each searched parameter set to the "
            "paper's value, and swept across its bounds, the rest at the winner's); the plant each grows in the "
            "scenario's room drawn in 2D and exported to glTF. Writes explain.json, sensitivity.csv, explain.png, "
            "best.glb and paper.glb into DIR/explain (or --out)."
        ),
    )
    ex.add_argument("dir", metavar="DIR", help="the --out folder of `vmcbraid evolve run`")
    ex.add_argument("--config", metavar="CONFIG", help="the run's config (default: the one the run recorded)")
    ex.add_argument("--out", metavar="OUT", help="where to write (default: DIR/explain)")
    ex.add_argument(
        "--points", type=integer(2, 50), default=5, metavar="K", help="values per parameter sweep, 2..50 (default 5)"
    )
    ex.add_argument(
        "--workers",
        type=integer(1, 1024),
        default=None,
        metavar="N",
        help="worker processes on this machine, 1..1024 (default: every core this process may use; 1: no pool)",
    )
    _scheduler_argument(ex, "growths")
    ex.add_argument("--json", action="store_true", help="print explain.json on stdout")
    ex.set_defaults(handler=explain_command)
    c = esub.add_parser(
        "check",
        help="replay the best genome and the paper's genome in the asynchronous twin",
        description=(
            "Grow the run's environment with the best genome of DIR and with the paper's genome (and the start "
            "genome when the run started from another), once in the fast evaluator and once per seed in the "
            "asynchronous twin (the real node code, link "
            "noise, random waits, auto-grow to the budget), and show both objectives and both decision sequences."
        ),
    )
    c.add_argument("dir", metavar="DIR", help="the --out folder of a run")
    c.add_argument(
        "--config",
        metavar="CONFIG",
        help="the run's config, a file or a built-in name (default: the one the run recorded)",
    )
    c.add_argument(
        "--seeds",
        type=integer(1, 10_000),
        default=1,
        metavar="K",
        help="twin runs per genome, 1..10000: seeds 1..K after the scenario's (default 1)",
    )
    c.add_argument(
        "--heldout",
        type=integer(0, 1000),
        default=3,
        metavar="K",
        help="also grow the first K of the run's held-out rooms both ways, 0..1000 (default 3; 0: none)",
    )
    c.add_argument("--json", action="store_true", help="print the comparison as JSON on stdout")
    c.add_argument(
        "--against",
        metavar="RUN",
        help="instead: compare a recorded run of the plant grown with the best genome (a folder of module CSVs, or a "
        "station CSV) with the growth the twin predicts for it in the config's room, by the reality gap of "
        "docs/calibrate.md",
    )
    c.add_argument(
        "--connectivity", metavar="FILE", help="with --against: the run's connectivity file (default: its own)"
    )
    c.set_defaults(handler=check)
    ls = esub.add_parser(
        "list",
        help="list the built-in evolution configs (run one with 'vmcbraid evolve run NAME --out DIR')",
        description=(
            "List the evolution configs shipped with vmcbraid: name, the built-in scenario it grows in, the "
            "budget, the objective and the generations. Run one by name with 'vmcbraid evolve run NAME --out DIR'; "
            "copy its file (the folder is printed) to change it."
        ),
    )
    ls.add_argument("--json", action="store_true", help="print the list as JSON")
    ls.set_defaults(handler=list_configs)
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


def shorthand(argv: list[str]) -> list[str]:
    """``evolve CONFIG ...`` means ``evolve run CONFIG ...``."""
    if len(argv) >= 2 and argv[0] == "evolve" and argv[1] not in SUBCOMMANDS and not argv[1].startswith("-"):
        return ["evolve", "run", *argv[1:]]
    return argv


def _search_arguments(r: argparse.ArgumentParser, what: str) -> None:
    """CONFIG, --out, --workers, --scheduler, --json, --no-progress: the same for every search."""
    r.add_argument(
        "config",
        metavar="CONFIG",
        help="the evolution config: a file, or the name of a built-in one (vmcbraid evolve list), e.g. reach",
    )
    r.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help=f"folder for the checkpoint and the outputs (resumed if it holds a {what})",
    )
    r.add_argument(
        "--workers",
        type=integer(1, 1024),
        default=None,
        metavar="N",
        help="worker processes on this machine, 1..1024 (default: every core this process may use; 1: no pool)",
    )
    _scheduler_argument(r, "evaluations")
    r.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")


def _scheduler_argument(r: argparse.ArgumentParser, what: str) -> None:
    """--scheduler: a Dask scheduler's address, checked as it is parsed."""
    r.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        type=address(example="tcp://HOST:8786"),
        help=f"send the {what} to this Dask scheduler instead, tcp://HOST:PORT with port 1..65535 "
        "(a cluster you run: Dask moves Python objects between its machines)",
    )


def _search(args: argparse.Namespace, what: str, runner: Any) -> tuple[Any, dict[str, Any], Any] | int:
    """Load the config, check --out, start the executor, run ``runner(cfg, out, executor)``."""
    from ..evolve.builtin import resolve_config
    from ..evolve.config import load_evolve_config
    from ..evolve.problem import Problem
    from ..files import check_output, make_output_folder

    cfg = load_evolve_config(resolve_config(args.config))
    table = {"map": cfg.map, "front": cfg.front}[what]
    if table is None:
        raise ConfigError(f"no [{what}] table; `evolve {what}` needs it (docs/evolve.md)", source=cfg.source, key=what)
    out = check_output(args.out, key="--out", folder=True)
    executor = _executor(args, Problem.from_config(cfg))  # a scheduler is checked here: nothing is made for a bad one
    try:
        make_output_folder(out, key="--out")
        print(f"vmcbraid evolve {what}: {cfg.name} on {executor.description}; output in {out}", file=sys.stderr)
        try:
            state, info = runner(cfg, out, executor, progress=not args.no_progress)
        except KeyboardInterrupt:
            print(f"vmcbraid evolve {what}: stopped; run the same command to resume", file=sys.stderr)
            return 130
    finally:
        executor.close()
    return state, info, cfg


def map_command(args: argparse.Namespace) -> int:
    from ..evolve.qd import run_map

    got = _search(args, "map", run_map)
    if isinstance(got, int):
        return got
    _, info, _ = got
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_map(info)
    return 130 if info.get("stopped") == "interrupted" else 0


def _print_map(info: dict[str, Any]) -> None:
    from ..evolve.plot import formula

    axes = ", ".join(
        f"{d['name']} ({d['unit']}, {d['cells']} cells in [{d['range'][0]:g}, {d['range'][1]:g}])"
        for d in info["descriptors"]
    )
    print(
        f"{info['name']}: {info['algorithm']}, iteration {info['iteration']}/{info['iterations']}, "
        f"{info['evaluations']} evaluations ({info['failed']} failed); {info['filled']} of {info['cells']} cells "
        f"filled ({100 * info['coverage']:.0f} %) over {axes}"
    )
    print(f"  fitness = {formula(info['weights'])} (higher is better)")
    best, paper = info.get("best"), info.get("paper") or {}
    held = info.get("heldout") or {}
    if best:
        h = (held.get("elites") or {}).get(best["cell"]) or {}
        hf = h.get("fitness")
        print(
            f"  best cell {best['cell']}: fitness {best['fitness']:.4g} in the training rooms"
            + ("" if hf is None else f", {hf:.4g} in the {len(held.get('rooms') or [])} held-out rooms")
            + "; "
            + ", ".join(f"{k} {v:.4g}" for k, v in best["measures"].items())
        )
    if paper.get("fitness") is not None:
        hp = (held.get("paper") or {}).get("fitness")
        print(
            f"  paper genome: fitness {paper['fitness']:.4g}"
            + ("" if hp is None else f" ({hp:.4g} held-out)")
            + "; "
            + ", ".join(f"{d['name']} {v:.4g}" for d, v in zip(info["descriptors"], paper["measures"]))
        )
    print(
        f"  wrote {info['out']}/archive.csv, genomes/, history.csv, summary.json"
        + (", map.png" if info.get("heldout") is not None else "")
    )


def front_command(args: argparse.Namespace) -> int:
    from ..evolve.front import run_front

    got = _search(args, "front", run_front)
    if isinstance(got, int):
        return got
    _, info, _ = got
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_front(info)
    return 130 if info.get("stopped") == "interrupted" else 0


def _print_front(info: dict[str, Any]) -> None:
    from ..evolve.objectives import quantity

    names = [o["name"] for o in info["objectives"]]
    held = info.get("heldout") or {}
    n_held = len(held.get("rooms") or [])
    print(
        f"{info['name']}: NSGA-II, generation {info['generation']}/{info['generations']} of {info['population']}, "
        f"{info['evaluations']} evaluations ({info['failed']} failed); the front: {len(info['front'])} genomes "
        f"({info['aggregate']} over the training rooms; held-out: {n_held} rooms never searched)"
    )
    for n in names:
        print(f"  {n} = {quantity(n)}")
    print(f"  {'genome':<10} " + " ".join(f"{n + ' train / held-out':>28}" for n in names))
    rows = list(info["front"])
    paper = (info.get("paper") or {}).get("values")
    hp = (held.get("paper") or {}).get("values") or {}
    if paper:
        rows.append({"name": "paper", **paper, **{f"heldout_{n}": hp.get(n) for n in names}})
    for r in rows:
        cells = []
        for n in names:
            h = r.get(f"heldout_{n}")
            cells.append((f"{r[n]:.4g} / " + ("-" if h is None else f"{h:.4g}")).rjust(28))
        print(f"  {r['name']:<10} " + " ".join(cells))
    print(f"  wrote {info['out']}/front.csv, genomes/, history.csv, summary.json, front.png")


def _executor(args: argparse.Namespace, problem: Any) -> Any:
    from ..evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor, available_cores

    if args.scheduler is not None:
        if args.workers is not None:
            raise ConfigError("give either --workers (this machine) or --scheduler (a Dask cluster)", key="--workers")
        return DaskExecutor(problem, args.scheduler)
    workers = available_cores() if args.workers is None else args.workers
    if workers < 1:
        raise ConfigError(f"expected at least 1 worker, found {workers}", key="--workers")
    return SerialExecutor(problem) if workers == 1 else PoolExecutor(problem, workers)


def list_configs(args: argparse.Namespace) -> int:
    from ..evolve.builtin import builtin_config_names, config_folder, resolve_config
    from ..evolve.config import load_evolve_config
    from ..evolve.plot import formula

    configs: list[dict[str, Any]] = []
    for name in builtin_config_names():
        cfg = load_evolve_config(resolve_config(name))
        configs.append(
            {
                "name": name,
                "environment": cfg.scenario.name,
                "budget": cfg.budget,
                "environments": 1 + cfg.variants,
                "fitness": formula(cfg.weights),
                "generations": cfg.generations,
                "commands": [
                    c for c, ok in (("run", cfg.generations > 0), ("map", cfg.map), ("front", cfg.front)) if ok
                ],
                "description": cfg.description,
            }
        )
    folder = str(config_folder())
    if args.json:
        json.dump({"configs": configs, "folder": folder}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    width = max([len(c["name"]) for c in configs] + [4])
    print("built-in evolution configs (run one with 'vmcbraid evolve run NAME --out DIR'):")
    for c in configs:
        print(
            f"  {c['name']:<{width}}  evolve {'/'.join(c['commands'])}, in {c['environment']} "
            f"(+{c['environments'] - 1} rooms), {c['budget']} modules"
            + (f", fitness = {c['fitness']}" if c["fitness"] else "")
            + f": {c['description']}"
        )
    print(f"folder: {folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..evolve.builtin import resolve_config
    from ..evolve.config import load_evolve_config
    from ..evolve.problem import Problem
    from ..evolve.run import run_search
    from ..files import check_output, make_output_folder
    from ..twin.builtin import require_scenario_extras

    cfg = load_evolve_config(resolve_config(args.config))
    if not cfg.weights or not cfg.generations:
        key = "objective.weights" if not cfg.weights else "optimiser.generations"
        raise ConfigError(
            "missing key; `evolve run` needs [objective] weights and optimiser.generations "
            "(this config is for `evolve map` or `evolve front`)",
            source=cfg.source,
            key=key,
        )
    require_scenario_extras(cfg.scenario)
    out = check_output(args.out, key="--out", folder=True)
    problem = Problem.from_config(cfg)
    executor = _executor(args, problem)  # a scheduler is checked here: nothing is made for a bad one
    try:
        make_output_folder(out, key="--out")
        print(
            f"vmcbraid evolve: {cfg.name}: {len(cfg.searched)} parameters, {cfg.generations} generations, "
            f"{len(problem.training_rooms(1))} training room(s) per generation ({cfg.rooms.draw}), "
            f"{cfg.rooms.heldout} held-out, on {executor.description}; output in {out}",
            file=sys.stderr,
        )
        try:
            state, info = run_search(cfg, out, executor, progress=not args.no_progress)
        except KeyboardInterrupt:
            print(
                f"vmcbraid evolve: stopped; the last saved generation is in {out}: run the same command to resume",
                file=sys.stderr,
            )
            return 130
    finally:
        executor.close()
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_run(info)
    if state.stop_reason == "interrupted":
        print(
            f"vmcbraid evolve: stopped after generation {state.generation}; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    return 0


def _fmt(x: Any) -> str:
    return "failed" if x is None else f"{x:.4g}"


def _print_run(info: dict[str, Any]) -> None:
    best, start = info["best"], info["start"] or {}
    print(
        f"{info['name']}: generation {info['generation']}/{info['generations']}, {info['evaluations']} evaluations "
        f"({info['failed']} failed), step size {info['sigma']:.3g}, stopped: {info['stopped']}"
    )
    print(
        f"  start genome ({start.get('genome', '?')}): fitness {_fmt(start.get('fitness'))}  {_objs(start.get('objectives') or {})}"
    )
    print(f"  best (generation {best['generation']}): fitness {_fmt(best['fitness'])}  {_objs(best['objectives'])}")
    print("  best genome: " + ", ".join(f"{k} {v:.4g}" for k, v in best["genome"].items()))
    if info.get("report"):
        print_report(info["report"], info["weights"], info["rooms"])
    print(f"  wrote {info['out']}/best-genome.toml, history.csv, rooms.csv, summary.json")


def print_report(rep: dict[str, Any], weights: dict[str, float], rooms: dict[str, Any]) -> None:
    """The test-set table: each genome in the training and the held-out rooms."""
    from ..evolve.objectives import quantity
    from ..evolve.plot import formula

    how = rooms.get("aggregate", "mean")
    agg = f"CVaR {rooms['cvar']:g}" if how == "cvar" else how
    print(
        f"  training rooms: {rooms.get('training')}; held-out rooms: {len(rep['rooms'].get('heldout') or [])}, "
        f"never used by the search. fitness = {formula(weights)} ({agg} over the rooms, higher is better)"
    )
    for n in weights:
        print(f"  {n} = {quantity(n)}")
    names = list(weights)
    print(
        f"  {'genome':<18} {'rooms':<15} {'fitness':>9}  "
        + "  ".join(f"{n + ' mean ± sd [min, max]':>34}" for n in names)
    )
    for which, label in (("training", "training"), ("heldout", "held-out")):
        part = rep.get(which)
        if not part:
            continue
        for g, r in part.items():
            n_rooms = len(rep["rooms"][which])
            if r.get("fitness") is None:
                print(f"  {g:<18} {label + f' ({n_rooms})':<15} {'failed':>9}  {r.get('error') or ''}")
                continue
            cells = []
            for n in names:
                sp = r["objectives"][n]
                cells.append(f"{sp['mean']:.4g} ± {sp['sd']:.2g} [{sp['min']:.4g}, {sp['max']:.4g}]".rjust(34))
            print(f"  {g:<18} {label + f' ({n_rooms})':<15} {r['fitness']:>9.4g}  " + "  ".join(cells))


def _objs(d: dict[str, float]) -> str:
    return " ".join(f"{k} {v:.4g}" for k, v in d.items())


def explain_command(args: argparse.Namespace) -> int:
    from ..evolve.builtin import resolve_config
    from ..evolve.config import load_evolve_config
    from ..evolve.explain import explain
    from ..evolve.objectives import quantity
    from ..evolve.problem import Problem
    from ..evolve.run import recorded_config
    from ..files import check_output, load_genome, make_output_folder

    d = Path(args.dir)
    cfg = load_evolve_config(resolve_config(args.config or recorded_config(d)))
    best = load_genome(d / "best-genome.toml")
    out = check_output(args.out if args.out else d / "explain", key="--out", folder=True)
    executor = _executor(args, Problem.from_config(cfg))
    try:
        make_output_folder(out, key="--out")
        info = explain(cfg, best, executor, out, points=args.points)
    finally:
        executor.close()
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    from ..evolve.plot import formula

    fb, fp = info["fitness"]["best"], info["fitness"]["paper"]
    print(f"{cfg.name}: the best genome of {d} beside the paper's; fitness = {formula(cfg.weights)} (higher is better)")
    for n in cfg.weights:
        print(f"  {n} = {quantity(n)}")
    print(f"  in the {info['rooms']} rooms ({len(info['heldout_rooms'])}), {info['aggregate']} over them:")
    for name, f in (("best", fb), ("paper", fp)):
        sp = f.get("spread") or {}
        print(
            f"    {name:<6} fitness {_fmt(f.get('fitness'))}"
            + (
                ""
                if sp.get("mean") is None
                else f"  (per room {sp['mean']:.4g} ± {sp['sd']:.2g}, [{sp['min']:.4g}, {sp['max']:.4g}])"
            )
        )
    print(f"  {'parameter':<14} {'best':>9} {'paper':>9}  held-out fitness with the paper's value (change)")
    for s in info["sensitivity"]:
        ch = s["change"]
        print(
            f"  {s['parameter']:<14} {s['best']:>9.4g} {s['paper']:>9.4g}  {_fmt(s['fitness_with_paper_value'])}"
            + ("" if ch is None else f" ({ch:+.4g})")
        )
    fixed = [k for k in info["genomes"]["best"] if k not in cfg.searched]
    if fixed:
        print("  fixed: " + ", ".join(f"{k} {info['genomes']['best'][k]:.4g}" for k in fixed))
    for name, p in info["plants"].items():
        print(f"  {name} grows {p['modules']} modules in the scenario's room: {' '.join(p['ports'])}")
    print(f"  wrote {out}/explain.json, sensitivity.csv, explain.png, best.glb, paper.glb")
    return 0


def check(args: argparse.Namespace) -> int:
    from ..evolve.check import check_genomes
    from ..evolve.config import load_evolve_config
    from ..files import load_genome

    d = Path(args.dir)
    if args.seeds < 1:
        raise ConfigError(f"expected at least 1 seed, found {args.seeds}", key="--seeds")
    config = args.config
    if config is None:
        from ..evolve.run import recorded_config

        config = recorded_config(d)
    from ..evolve.builtin import resolve_config
    from ..twin.builtin import require_scenario_extras

    cfg = load_evolve_config(resolve_config(config))
    require_scenario_extras(cfg.scenario)
    best = load_genome(d / "best-genome.toml")
    if args.against:
        return _against(args, cfg, best)
    seeds = [cfg.scenario.seed + k for k in range(args.seeds)]
    from ..model import Genome

    genomes = (
        {"paper": Genome.PAPER}
        if cfg.start == Genome.PAPER
        else {"paper": Genome.PAPER, f"start ({cfg.start_name})": cfg.start}
    )
    checks = check_genomes(cfg, {**genomes, "best": best}, seeds, heldout=args.heldout)
    how, cvar = cfg.rooms.aggregate, cfg.rooms.cvar
    if args.json:
        json.dump(
            {
                "format": "vmcbraid.evolve-check",
                "version": 1,
                "config": str(config),
                "weights": cfg.weights,
                "budget": cfg.budget,
                "genomes": [dict(c.to_json(), heldout_fitness=c.heldout_fitness(how, cvar)) for c in checks],
            },
            sys.stdout,
            indent=2,
        )
        sys.stdout.write("\n")
        return 0
    names = list(cfg.weights)
    from ..evolve.plot import formula

    print(f"{cfg.name}: grown to {cfg.budget} modules in {cfg.environment}; fitness = {formula(cfg.weights)}")
    head = (
        f"{'genome':<16} {'where':<18} {'fitness':>9} "
        + " ".join(f"{n:>10}" for n in names)
        + "  modules  same decisions"
    )
    print(head)
    for c in checks:
        rows = [("fast evaluator", c.fast, None)] + [(f"twin, seed {r.seed}", r, c.agreement(r)) for r in c.twin]
        for label, r, same in rows:
            fit = "failed" if not math.isfinite(r.fitness) else f"{r.fitness:.4f}"
            vals = " ".join(f"{r.objectives.get(n, float('nan')):10.4f}" for n in names)
            agree = "" if same is None else f"{same}/{len(c.fast.ports)}"
            print(f"{c.name:<16} {label:<18} {fit:>9} {vals}  {r.modules:>7}  {agree}")
    if any(c.heldout for c in checks):
        from ..evolve.objectives import quantity

        print()
        k = len(checks[0].heldout)
        agg = f"CVaR {cvar:g}" if how == "cvar" else how
        print(f"held-out rooms ({k}, never used by the search): fitness ({agg} over the rooms, higher is better)")
        for n in names:
            print(f"  {n} = {quantity(n)}")
        print(f"{'genome':<16} {'where':<18} {'fitness':>9} {'mean ± sd':>18} {'[min, max]':>22}")
        for c in checks:
            hf = c.heldout_fitness(how, cvar)
            for label, key in (("fast evaluator", "fast"), (f"twin, {len(seeds)} seed(s)", "twin")):
                sp = hf[key]["spread"]
                fit = hf[key]["fitness"]
                if sp["mean"] is None:
                    print(f"{c.name:<16} {label:<18} {'failed':>9}")
                    continue
                print(
                    f"{c.name:<16} {label:<18} {'failed' if fit is None else f'{fit:.4f}':>9} "
                    f"{sp['mean']:>9.4f} ± {sp['sd']:<6.3f} [{sp['min']:.4f}, {sp['max']:.4f}]".rstrip()
                )
    print()
    for c in checks:
        print(f"{c.name} decisions:")
        print(f"  fast evaluator: {' '.join(c.fast.ports)}")
        for r in c.twin:
            print(f"  twin, seed {r.seed}:  {' '.join(r.ports)}")
            if r.modules < cfg.budget:
                print(
                    f"  (the twin grew {r.modules} of {cfg.budget} modules by the end of the scenario, "
                    f"{r.time:g} s: a longer duration lets it reach the budget)"
                )
    return 0


def _against(args: argparse.Namespace, cfg: Any, best: Any) -> int:
    """``evolve check DIR --against RUN``: the best genome's predicted growth against the recorded one."""
    from ..calibrate.against import check_against
    from ..calibrate.gap import gap_text

    res = check_against(cfg, best, args.against, args.connectivity)
    if args.json:
        json.dump(
            {"format": "vmcbraid.evolve-against", "version": 1, "config": cfg.source, **res.to_json()},
            sys.stdout,
            indent=2,
        )
        sys.stdout.write("\n")
        return 0
    print(
        f"{cfg.name}: the best genome ({best.checksum()}) grown in {cfg.environment} against the recording {args.against}"
    )
    print(f"  recorded decisions:       {' '.join(res.recorded_ports) or '-'}")
    print(
        f"  fast evaluator predicted: {' '.join(res.fast_ports) or '-'} ({res.same_from_start} the same from the start)"
    )
    print(gap_text(res.gap))
    return 0
