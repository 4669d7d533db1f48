"""``vmcbraid evolve``: search the genome for an objective (CMA-ES), check it in the twin."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ._args import integer

SUBCOMMANDS = ("run", "check", "list")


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
    r.add_argument(
        "config",
        metavar="CONFIG",
        help="the evolution config: a file, or the name of a built-in one (vmcbraid evolve list), e.g. reach",
    )
    r.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="folder for the checkpoint and the outputs (resumed if it holds a run)",
    )
    r.add_argument(
        "--workers",
        type=integer(1, 1024),
        default=None,
        metavar="N",
        help="worker processes on this machine, 1..1024 (default: every core this process may use; 1: no pool)",
    )
    r.add_argument("--scheduler", metavar="tcp://HOST:8786", help="send the evaluations to this Dask scheduler instead")
    r.add_argument("--json", action="store_true", help="print the run's summary as JSON on stdout")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(handler=run)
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
    c.add_argument("--json", action="store_true", help="print the comparison as JSON on stdout")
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


def _executor(args: argparse.Namespace, problem: Any) -> Any:
    from ..evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor, available_cores

    if args.scheduler:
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

    configs = []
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
            f"  {c['name']:<{width}}  in {c['environment']} (+{c['environments'] - 1} variants), {c['budget']} modules, "
            f"{c['generations']} generations, fitness = {c['fitness']}: {c['description']}"
        )
    print(f"folder: {folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..evolve.builtin import resolve_config
    from ..evolve.config import load_evolve_config
    from ..evolve.problem import Problem
    from ..evolve.run import run_search
    from ..twin.builtin import require_scenario_extras

    cfg = load_evolve_config(resolve_config(args.config))
    require_scenario_extras(cfg.scenario)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError("exists and is not a folder", source=str(out), key="--out")
    problem = Problem.from_config(cfg)
    executor = _executor(args, problem)
    try:
        print(
            f"vmcbraid evolve: {cfg.name}: {len(cfg.searched)} parameters, {cfg.generations} generations, "
            f"{len(problem.environments)} environment(s), on {executor.description}; output in {out}",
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
    print(f"  wrote {info['out']}/best-genome.toml, history.csv, summary.json")


def _objs(d: dict[str, float]) -> str:
    return " ".join(f"{k} {v:.4g}" for k, v in d.items())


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
    seeds = [cfg.scenario.seed + k for k in range(args.seeds)]
    from ..model import Genome

    genomes = (
        {"paper": Genome.PAPER}
        if cfg.start == Genome.PAPER
        else {"paper": Genome.PAPER, f"start ({cfg.start_name})": cfg.start}
    )
    checks = check_genomes(cfg, {**genomes, "best": best}, seeds)
    if args.json:
        json.dump(
            {
                "format": "vmcbraid.evolve-check",
                "version": 1,
                "config": str(config),
                "weights": cfg.weights,
                "budget": cfg.budget,
                "genomes": [c.to_json() for c in checks],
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
