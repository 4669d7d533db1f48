"""Genome evolution: the growth evaluator against the asynchronous twin, and evaluations per
second on 1 and 2 pool workers and on a Dask LocalCluster of 2 workers.

1. The same 20-module auto-grow (examples/scenarios/autogrow.toml with max_modules = 20, its
   lamp moving at 1800 s), once by the fast growth evaluator (twin/grow.py: steady states on
   the twin's World) and once by the asynchronous twin (every module's node code, link noise,
   random waits), side by side: wall time of each, the ratio, and whether they made the same
   decisions (wall and CPU time of this process). The same for a growth under the sun
   (window-winter: 5 modules over a winter day, the sun moving every 6 virtual seconds), with
   the evaluator also ranking every step of the sun on its own (the way before issue 23) beside
   it: the time, and whether the decisions, times, steps and stability estimates are the same.
2. Evaluations per second of the shipped example (the built-in config reach: a 12-module
   growth in each of 3 environments per evaluation) on a fixed set of genomes: in this
   process, on a process pool of 1 and of 2 workers, and on a Dask LocalCluster of 2 worker
   processes; the pools and the cluster are started and warmed up before the clock starts,
   and they take turns (each round runs every executor once; the best round counts).
   Scaling efficiency = rate(2 workers) / (2 × rate(1 worker)). Each executor twice: with the
   batch cut into about 2 tasks per worker, as the search sends it, and with one task per
   genome (the way before batches). What sending costs: the pool of 1 worker against the
   process itself on the same batch.
3. A population at once: ``--batch`` genomes near the paper's (each searched parameter of the
   config reach drawn within 5 % of its range around the paper's value) grown in autogrow.toml
   to 20 modules, one by one (``grow``) and all together (``grow_together``: the growths
   share the world and tree plan each history makes, and the link-aware states of growths
   with the same history are solved in one go): milliseconds per growth and per step (CPU time of
   this process and wall time), and whether every growth made the same decisions at the same
   times. The same for evaluations of the config reach (``evaluate`` one genome at a time
   against ``evaluate_batch``), the way the search's tasks run.

Other processes on the machine take cores from the pool: the load average is printed
before and after.

    .venv/bin/python benchmarks/evolve.py [--genomes 48] [--repeat 3] [--batch 64] [--skip-twin]
        [--skip-executors] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np

from _report import Report, add_json_option  # beside this file
from vmcbraid.evolve.builtin import resolve_config
from vmcbraid.evolve.config import load_evolve_config
from vmcbraid.evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor
from vmcbraid.evolve.problem import Batch, Problem, evaluate, evaluate_batch
from vmcbraid.model import Genome
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.grow import GrowthRun, SharedWorlds, grow, grow_together, twin_decisions
from vmcbraid.twin.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
REPORT = Report("evolve")


def _timed_growth(sc, runs: int, step_by_step: bool = False):
    """The best wall and CPU time of ``runs`` growths of ``sc`` (and the last growth);
    ``step_by_step``: every step of the sun ranked on its own (the way before the sun's
    steps were ranked in blocks, issue 23)."""
    real = GrowthRun._sun_candidates
    if step_by_step:
        GrowthRun._sun_candidates = lambda self, now, horizon: None  # type: ignore[method-assign]  # the way before, for the comparison
    try:
        walls, cpus = [], []
        for _ in range(runs):
            t, c = time.perf_counter(), time.process_time()
            g = grow(sc)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
    finally:
        GrowthRun._sun_candidates = real  # type: ignore[method-assign]  # restored
    return min(walls), min(cpus), g


def _side_by_side(title: str, sc, repeat: int, step_by_step: bool = False) -> dict:
    """The evaluator (best of ``max(5, repeat)``) and the twin (best of ``max(1, repeat // 2)``)
    on the same scenario; the environment is copied by ``grow`` (never changed). With
    ``step_by_step`` also the evaluator ranking every step of the sun on its own."""
    fast, fast_cpu, g = _timed_growth(sc, max(5, repeat))
    twin_times, twin_cpu = [], []
    for _ in range(max(1, repeat // 2)):
        s = dataclasses.replace(
            sc,
            environment=dataclasses.replace(
                sc.environment,
                lamps={k: dataclasses.replace(v) for k, v in sc.environment.lamps.items()},
                shades={k: dataclasses.replace(v) for k, v in sc.environment.shades.items()},
            ),
        )
        t, c = time.perf_counter(), time.process_time()
        tw = Twin(s)
        tw.run()
        twin_times.append(time.perf_counter() - t)
        twin_cpu.append(time.process_time() - c)
        decisions = twin_decisions(tw)
        tw.close()
    ports = [p for _, _, p in decisions]
    slow, slow_cpu = min(twin_times), min(twin_cpu)
    same = sum(a == b for a, b in zip(g.ports, ports))
    first = next((i for i, (a, b) in enumerate(zip(g.ports, ports)) if a != b), min(len(ports), len(g.ports)))
    print(f"\n{title}, best of the runs")
    print(f"   {'':42} {'wall':>10} {'CPU':>10} {'modules':>8}  decision times (s)")
    print(
        f"   {'fast growth evaluator':42} {fast * 1000:8.1f} ms {fast_cpu * 1000:7.1f} ms {len(g.structure):>8}  "
        + " ".join(f"{d.time:.0f}" for d in g.decisions)
    )
    out = {}
    if step_by_step:
        old, old_cpu, h = _timed_growth(sc, max(3, repeat), step_by_step=True)
        print(
            f"   {'evaluator, every step of the sun alone':42} {old * 1000:8.1f} ms {old_cpu * 1000:7.1f} ms "
            f"{len(h.structure):>8}  " + " ".join(f"{d.time:.0f}" for d in h.decisions)
        )
        alike = [d.to_json() for d in h.decisions] == [d.to_json() for d in g.decisions] and (
            h.steps,
            h.stability,
        ) == (g.steps, g.stability)
        out = {"step_by_step_s": old, "step_by_step_cpu_s": old_cpu, "same_as_step_by_step": alike}
    print(
        f"   {'asynchronous twin (node code)':42} {slow * 1000:8.1f} ms {slow_cpu * 1000:7.1f} ms "
        f"{len(sc.modules) + len(ports):>8}  " + " ".join(f"{t:.0f}" for t, _, _ in decisions)
    )
    print(
        f"   the evaluator is {slow / fast:.0f}x faster (CPU {slow_cpu / fast_cpu:.0f}x); decisions: {same} of "
        f"{len(ports)} the same (the same up to decision {first}; the evaluator made {len(g.ports)})"
    )
    if step_by_step:
        print(
            f"   ranked in blocks {out['step_by_step_cpu_s'] / fast_cpu:.1f}x faster (CPU) than step by step; the same "
            f"decisions, times, steps and stability estimates: {'yes' if out['same_as_step_by_step'] else 'NO'}"
        )
    return {
        "evaluator_s": fast,
        "evaluator_cpu_s": fast_cpu,
        "twin_s": slow,
        "twin_cpu_s": slow_cpu,
        "ratio": slow / fast,
        "ratio_cpu": slow_cpu / fast_cpu,
        "decisions": len(ports),
        "same_decisions": same,
        "evaluator_decisions": len(g.ports),
        **out,
    }


def growth_vs_twin(repeat: int) -> None:
    sc = load_scenario(ROOT / "examples" / "scenarios" / "autogrow.toml")
    sc = dataclasses.replace(sc, duration=2600.0, autogrow=dataclasses.replace(sc.autogrow, max_modules=20))
    REPORT.set(
        "autogrow_20",
        _side_by_side("1. a 20-module auto-grow (autogrow.toml, max_modules 20, 2600 s virtual)", sc, repeat),
    )
    winter = load_scenario(ROOT / "examples" / "scenarios" / "window-winter.toml")
    REPORT.set(
        "sun_window_winter",
        _side_by_side(
            "   a growth under the sun (window-winter.toml: 5 modules, a winter day in 3600 s virtual)",
            winter,
            repeat,
            step_by_step=True,
        ),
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


def _near_paper(cfg, count: int, rng: np.random.Generator) -> list[Genome]:
    """``count`` genomes around the paper's: each searched parameter within 5 % of its range."""
    paper = Genome.PAPER.to_dict()
    out = []
    for _ in range(count):
        values = dict(paper)
        for k in cfg.searched:
            lo, hi = cfg.bounds[k]
            values[k] = float(np.clip(paper[k] + rng.uniform(-0.05, 0.05) * (hi - lo), lo, hi))
        out.append(Genome(**values))
    return out


def _timed(f, repeat: int):
    """``f()``'s result and its best CPU and wall seconds over ``repeat`` runs."""
    cpu = wall = float("inf")
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        out = f()
        cpu, wall = min(cpu, time.process_time() - c), min(wall, time.perf_counter() - w)
    return out, cpu, wall


def _same_growth(a, b) -> bool:
    return (
        not isinstance(a, Exception)
        and not isinstance(b, Exception)
        and [d.to_json() for d in a.decisions] == [d.to_json() for d in b.decisions]
        and (a.steps, a.stability, a.time) == (b.steps, b.stability, b.time)
    )


def population(batch: int, repeat: int) -> dict:
    """Part 3: a population grown one by one and at once (see the module docstring)."""
    cfg = load_evolve_config(resolve_config("reach"))
    sc = load_scenario(ROOT / "examples" / "scenarios" / "autogrow.toml")
    sc = dataclasses.replace(sc, duration=2600.0, autogrow=dataclasses.replace(sc.autogrow, max_modules=20))
    genomes = _near_paper(cfg, batch, np.random.default_rng(12))

    def together():
        shared = SharedWorlds()
        return grow_together([GrowthRun(sc, g, worlds=shared) for g in genomes])

    alone, cpu1, wall1 = _timed(lambda: [grow(sc, g) for g in genomes], repeat)
    both, cpu2, wall2 = _timed(together, repeat)
    same = sum(_same_growth(a, b) for a, b in zip(alone, both))
    steps = sum(g.steps for g in alone)
    full = sum(len(g.structure) == 20 for g in alone)
    print(
        f"\n3. a population at once: {batch} genomes near the paper's (each searched value within 5 % of its range), "
        f"autogrow.toml to 20 modules ({full} of them reach 20; {steps / batch:.1f} steps per growth), best of {repeat}"
    )
    print(f"   {'':34} {'CPU ms/growth':>14} {'wall ms/growth':>15} {'CPU us/step':>12}")
    rows = {}
    for label, key, cpu, wall in (
        ("one by one (grow)", "one_by_one", cpu1, wall1),
        ("all at once (grow_together)", "together", cpu2, wall2),
    ):
        print(f"   {label:34} {cpu * 1000 / batch:14.2f} {wall * 1000 / batch:15.2f} {cpu * 1e6 / steps:12.0f}")
        rows[key] = {"cpu_ms_per_growth": cpu * 1000 / batch, "wall_ms_per_growth": wall * 1000 / batch}
    print(f"   at once {cpu1 / cpu2:.2f}x less CPU; the same decisions, times, steps and stability: {same} of {batch}")
    out = {"batch": batch, "reach_20": full, "steps_per_growth": steps / batch, "same": same, **rows}
    # the search's way: evaluations of the config reach (12 modules x 3 rooms each)
    problem = Problem.from_config(cfg)
    rng = np.random.default_rng(5)
    values = tuple({k: float(rng.uniform(*cfg.bounds[k])) for k in cfg.searched} for _ in range(min(batch, 24)))
    b = Batch(values, problem.training_rooms(1), 1)
    one, cpu1, wall1 = _timed(lambda: [evaluate(problem, v, b.rooms, b.generation) for v in values], repeat)
    many, cpu2, wall2 = _timed(lambda: evaluate_batch(problem, b), repeat)
    same_fit = [e.fitness for e in one] == [e.fitness for e in many]
    n = len(values)
    print(
        f"   config reach, {n} genomes x {len(b.rooms)} rooms: evaluate one at a time {cpu1 * 1000 / n:.1f} ms CPU per "
        f"evaluation, evaluate_batch {cpu2 * 1000 / n:.1f} ms ({cpu1 / cpu2:.2f}x); the same fitness: "
        f"{'yes' if same_fit else 'NO'}"
    )
    out["reach_evaluations"] = {
        "genomes": n,
        "rooms": len(b.rooms),
        "one_at_a_time_cpu_ms": cpu1 * 1000 / n,
        "batch_cpu_ms": cpu2 * 1000 / n,
        "one_at_a_time_wall_ms": wall1 * 1000 / n,
        "batch_wall_ms": wall2 * 1000 / n,
        "same_fitness": same_fit,
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--genomes", type=int, default=48, help="genomes per measurement of part 2 (default 48)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, the best counts (default 3)")
    ap.add_argument("--batch", type=int, default=64, help="genomes grown at once in part 3 (default 64; 0: skip)")
    ap.add_argument("--skip-twin", action="store_true", help="without part 1 (the evaluator against the twin)")
    ap.add_argument("--skip-executors", action="store_true", help="without part 2 (the executors)")
    add_json_option(ap)
    args = ap.parse_args()
    REPORT.start("vmcbraid benchmark: genome evolution")
    if not args.skip_twin:
        growth_vs_twin(args.repeat)
    if not args.skip_executors:
        for k, v in rates(args.genomes, args.repeat).items():
            REPORT.set(k, v)
    if args.batch > 0:
        REPORT.set("population", population(args.batch, args.repeat))
    print()
    REPORT.finish(args.json)


if __name__ == "__main__":
    main()
