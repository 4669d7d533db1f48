"""Genome evolution: the growth evaluator against the asynchronous twin, and evaluations per
second on 1 and 2 pool workers and on a Dask LocalCluster of 2 workers.

1. The same 20-module auto-grow (examples/scenarios/autogrow.toml with max_modules = 20, its
   lamp moving at 1800 s), once by the fast growth evaluator (twin/grow.py: steady states on
   the twin's World) and once by the asynchronous twin (every module's node code, link noise,
   random waits), side by side: wall time of each, the ratio, and whether they made the same
   decisions. The same for a growth under the sun (window-winter: 5 modules over a winter
   day, the sun moving every 2.5 virtual seconds).
2. Evaluations per second of the shipped example (the built-in config reach: a 12-module
   growth in each of 3 environments per evaluation) on a fixed set of genomes: in this
   process, on a process pool of 1 and of 2 workers, and on a Dask LocalCluster of 2 worker
   processes; the pools and the cluster are started and warmed up before the clock starts,
   and they take turns (each round runs every executor once; the best round counts).
   Scaling efficiency = rate(2 workers) / (2 × rate(1 worker)). Each executor twice: with the
   batch cut into about 2 tasks per worker, as the search sends it, and with one task per
   genome (the way before batches). What sending costs: the pool of 1 worker against the
   process itself on the same batch.

Other processes on the machine take cores from the pool: the load average is printed
before and after.

    .venv/bin/python benchmarks/evolve.py [--genomes 48] [--repeat 3] [--skip-twin] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np

from vmcbraid.evolve.builtin import resolve_config
from vmcbraid.evolve.config import load_evolve_config
from vmcbraid.evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor, available_cores
from vmcbraid.evolve.problem import Batch, Problem
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.grow import grow, twin_decisions
from vmcbraid.twin.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{platform.node()} · {cpu} · {os.cpu_count()} cores ({available_cores()} usable) · "
        f"Python {platform.python_version()} · numpy {np.__version__}"
    )


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def _side_by_side(title: str, sc, repeat: int) -> None:
    """The evaluator (best of ``max(5, repeat)``) and the twin (best of ``max(1, repeat // 2)``)
    on the same scenario; the environment is copied by ``grow`` (never changed)."""
    fast_times = []
    for _ in range(max(5, repeat)):
        t = time.perf_counter()
        g = grow(sc)
        fast_times.append(time.perf_counter() - t)
    twin_times = []
    for _ in range(max(1, repeat // 2)):
        s = dataclasses.replace(
            sc,
            environment=dataclasses.replace(
                sc.environment,
                lamps={k: dataclasses.replace(v) for k, v in sc.environment.lamps.items()},
                shades={k: dataclasses.replace(v) for k, v in sc.environment.shades.items()},
            ),
        )
        t = time.perf_counter()
        tw = Twin(s)
        tw.run()
        twin_times.append(time.perf_counter() - t)
        decisions = twin_decisions(tw)
        tw.close()
    ports = [p for _, _, p in decisions]
    fast, slow = min(fast_times), min(twin_times)
    same = sum(a == b for a, b in zip(g.ports, ports))
    first = next((i for i, (a, b) in enumerate(zip(g.ports, ports)) if a != b), min(len(ports), len(g.ports)))
    print(f"\n{title}, best of the runs")
    print(f"   {'':34} {'wall':>10} {'modules':>8}  decision times (s)")
    print(
        f"   {'fast growth evaluator':34} {fast * 1000:8.1f} ms {len(g.structure):>8}  "
        + " ".join(f"{d.time:.0f}" for d in g.decisions)
    )
    print(
        f"   {'asynchronous twin (node code)':34} {slow * 1000:8.1f} ms {len(sc.modules) + len(ports):>8}  "
        + " ".join(f"{t:.0f}" for t, _, _ in decisions)
    )
    print(
        f"   the evaluator is {slow / fast:.0f}x faster; decisions: {same} of {len(ports)} the same "
        f"(the same up to decision {first}; the evaluator made {len(g.ports)})"
    )


def growth_vs_twin(repeat: int) -> None:
    sc = load_scenario(ROOT / "examples" / "scenarios" / "autogrow.toml")
    sc = dataclasses.replace(sc, duration=2600.0, autogrow=dataclasses.replace(sc.autogrow, max_modules=20))
    _side_by_side("1. a 20-module auto-grow (autogrow.toml, max_modules 20, 2600 s virtual)", sc, repeat)
    winter = load_scenario(ROOT / "examples" / "scenarios" / "window-winter.toml")
    _side_by_side(
        "   a growth under the sun (window-winter.toml: 5 modules, a winter day in 3600 s virtual)", winter, repeat
    )


def rates(genomes: int, repeat: int) -> dict:
    """Evaluations per second of one batch of genomes on every executor, batched as the search
    sends them (about 2 tasks per worker) and one genome per task (the way before batches)."""
    cfg = load_evolve_config(resolve_config("reach"))
    problem = Problem.from_config(cfg)
    rng = np.random.default_rng(12)
    values = tuple({k: float(rng.uniform(*cfg.bounds[k])) for k in cfg.searched} for _ in range(genomes))
    rooms = problem.training_rooms(1)
    batch = Batch(values, rooms, 1)
    warm = Batch(values[:4], rooms, 1)
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    one = genomes  # chunks per worker so large that every task is one genome: the way before batches
    executors = [
        ("this process (--workers 1)", SerialExecutor(problem), 1),
        ("pool, 1 worker, batched", PoolExecutor(problem, 1), 1),
        ("pool, 2 workers, batched", PoolExecutor(problem, 2), 2),
        ("Dask 2 workers, batched", DaskExecutor(problem, client), 2),
        ("pool, 1 worker, a task per genome", PoolExecutor(problem, 1, chunks_per_worker=one), 1),
        ("pool, 2 workers, a task per genome", PoolExecutor(problem, 2, chunks_per_worker=one), 2),
        ("Dask 2 workers, a task per genome", DaskExecutor(problem, client, chunks_per_worker=one), 2),
    ]
    best: dict[str, float] = {}
    results: dict[str, list[float]] = {}
    try:
        for _, ex, _ in executors:
            ex.map(warm)  # start the processes, import, first growths
        # the executors take turns, so that the machine's other load falls on all of them alike
        for _ in range(repeat):
            for name, ex, _ in executors:
                t = time.perf_counter()
                res = ex.map(batch)
                dt = time.perf_counter() - t
                best[name] = min(best.get(name, dt), dt)
                results[name] = [r.fitness for r in res]
    finally:
        for _, ex, _ in executors:
            ex.close()
        client.close()
        cluster.close()
    rate = {name: len(values) / best[name] for name, _, _ in executors}
    print(
        f"\n2. evaluations per second: the built-in config reach ({cfg.budget} modules x {len(rooms)} rooms per "
        f"evaluation), a batch of {len(values)} genomes, best of {repeat}; tasks: batched = "
        f"{executors[2][1].chunks_per_worker} per worker, else one per genome"
    )
    print(f"   {'':36} {'eval/s':>8} {'vs pool 1':>10} {'efficiency':>11} {'tasks':>6}")
    out: dict = {"executors": {}}
    for name, ex, w in executors:
        base = (
            rate["pool, 1 worker, batched"]
            if "batched" in name or name.startswith("this")
            else rate["pool, 1 worker, a task per genome"]
        )
        tasks = (
            1
            if w == 1 and name.startswith("this")
            else len(batch.split(ex.workers * getattr(ex, "chunks_per_worker", 1)))
        )
        eff = rate[name] / base / w
        print(f"   {name:36} {rate[name]:8.2f} {rate[name] / base:9.2f}x {eff * 100:10.1f} % {tasks:>6}")
        out["executors"][name] = {"eval_per_s": rate[name], "workers": w, "efficiency": eff, "tasks": tasks}
    same = all(r == results[executors[0][0]] for r in results.values())
    print(f"   the same fitness values on every executor: {'yes' if same else 'NO'}")
    out["same_fitness"] = same
    # what sending costs beside the work: the pool of 1 against the process itself, the same batch
    serial = len(values) / rate["this process (--workers 1)"]
    for label, key in (
        ("batched", "pool, 1 worker, batched"),
        ("a task per genome", "pool, 1 worker, a task per genome"),
    ):
        t = len(values) / rate[key]
        share = (t - serial) / t * 100
        tasks = out["executors"][key]["tasks"]
        print(
            f"   sending, {label}: {(t - serial) * 1000 / tasks:.2f} ms per task ({tasks} tasks), "
            f"{share:.1f} % of the pool's time for the batch"
        )
        out[f"send_share_{'batched' if label == 'batched' else 'per_genome'}"] = share / 100
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--genomes", type=int, default=48, help="genomes per measurement (default 48)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, the best counts (default 3)")
    ap.add_argument("--skip-twin", action="store_true", help="only the executors (part 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object of the figures as the last line")
    args = ap.parse_args()
    print("vmcbraid benchmark: genome evolution")
    print("command:", " ".join([Path(sys.executable).name, *sys.argv]))
    print("machine:", machine())
    before = load()
    print("load average before:", before)
    if not args.skip_twin:
        growth_vs_twin(args.repeat)
    figures = rates(args.genomes, args.repeat)
    after = load()
    print("\nload average after:", after)
    if args.json:
        import json

        print(json.dumps({"benchmark": "evolve", "load_before": before, "load_after": after, **figures}))


if __name__ == "__main__":
    main()
