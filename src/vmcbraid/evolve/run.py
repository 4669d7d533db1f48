"""The search: CMA-ES (pycma) with ask/tell, a checkpoint after every generation, outputs.

The searched parameters are mapped to [0, 1] each (``low + x·(high − low)`` with the
config's bounds), so one step size fits all; CMA-ES minimises, so it is told minus the
fitness (and a large number for a failed evaluation). After every generation the run
writes, into its folder:

* ``checkpoint.json`` — what each generation asked (a digest) and was told (the fitness
  values, the reasons of failures, the objectives and decisions of its best): a resumed run
  builds CMA-ES afresh from the config and replays them (:mod:`.checkpoint`), so it
  continues exactly as an uninterrupted one would, and nothing is unpickled;
* ``history.csv`` — one row per generation;
* ``evaluations.csv`` — one row per evaluation (generation 0: the start genome);
* ``rooms.csv`` — the training rooms of every generation (label and seed);
* ``best-genome.toml`` — the best genome so far (``format = "vmcbraid.genome"``);
* ``summary.json`` — the run's summary (also what ``--json`` prints).

Each file is written to a temporary file and renamed over the old one; the checkpoint comes
last, and a resumed run rewrites the others from it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import statistics
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Genome
from ..model.reader import Table, check_number, read_json
from .checkpoint import check_replay, points_digest, read_checkpoint, write_checkpoint
from .config import MAX_GENERATIONS, MAX_PATH, EvolveConfig
from .executors import Executor
from .problem import FAILED, Batch, Evaluation, Problem, Room, aggregate, spread

CHECKPOINT_KIND = "cma-es"
"""The ``kind`` of ``vmcbraid evolve run``'s checkpoints."""
MAX_SAVED_TEXT = 100_000
"""Longest failure reason a checkpoint may hold."""
FAILED_LOSS = 1e12
"""What CMA-ES is told for a failed evaluation (it minimises minus the fitness)."""

HISTORY_COLUMNS = [
    "generation",
    "evaluations",
    "best_fitness",
    "median_fitness",
    "worst_fitness",
    "failed",
    "sigma",
    "best_so_far",
    *Genome.KEYS,
]


@dataclass(slots=True)
class RunState:
    """Everything a run needs to continue; its checkpoint saves ``start`` and ``journal``
    (the rest follows from replaying them)."""

    fingerprint: str
    es: Any
    numpy_random: Any
    journal: list[dict[str, Any]] = field(default_factory=list)
    generation: int = 0
    evaluations: int = 0
    failed: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    evaluated: list[dict[str, Any]] = field(default_factory=list)
    best_fitness: float = -math.inf
    best_values: dict[str, float] | None = None
    best_generation: int = 0
    best_objectives: dict[str, float] = field(default_factory=dict)
    best_ports: list[str] = field(default_factory=list)
    start: Evaluation | None = None
    stop_reason: str | None = None
    rooms: list[dict[str, Any]] = field(default_factory=list)
    report: dict[str, Any] | None = None


class Stopper:
    """Ctrl-C handling: the first stops after the running generation is saved, the second
    at once (the last saved generation stays)."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> Stopper:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(
            "\nvmcbraid evolve: stopping after this generation is saved (Ctrl-C again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def to_unit(cfg: EvolveConfig, values: dict[str, float]) -> list[float]:
    out = []
    for k in cfg.searched:
        lo, hi = cfg.bounds[k]
        out.append(min(1.0, max(0.0, (values[k] - lo) / (hi - lo))))
    return out


def from_unit(cfg: EvolveConfig, x: Any) -> dict[str, float]:
    out = {}
    for k, u in zip(cfg.searched, x):
        lo, hi = cfg.bounds[k]
        out[k] = float(lo + min(1.0, max(0.0, float(u))) * (hi - lo))
    return out


def _new_state(cfg: EvolveConfig) -> RunState:
    # pycma (the evolve extra) only when a search starts
    import cma

    x0 = to_unit(cfg, cfg.start.to_dict())
    opts = {
        "bounds": [0.0, 1.0],
        "seed": 1 + cfg.seed % (2**31 - 2),  # pycma takes 0 as "seed from the clock"
        "verbose": -9,
        "verb_log": 0,
        "verb_disp": 0,
        # growth decisions are discrete: flat fitness is common and no reason to stop
        "tolflatfitness": 10**9,
        "tolfun": 0.0,
        "tolfunhist": 0.0,
        "tolstagnation": 10**9,
    }
    if cfg.population is not None:
        opts["popsize"] = cfg.population
    es = cma.CMAEvolutionStrategy(x0, cfg.sigma0, opts)
    return RunState(fingerprint=cfg.fingerprint(), es=es, numpy_random=np.random.get_state())


def load_state(out: Path, cfg: EvolveConfig) -> RunState | None:
    """The run saved in ``out``, rebuilt by replaying its checkpoint, or None when there is
    none; another config's run, or a checkpoint that is not one, is a ConfigError."""
    root = read_checkpoint(out, CHECKPOINT_KIND, cfg.fingerprint(), cfg.source)
    if root is None:
        return None
    root.only({"format", "version", "kind", "fingerprint", "start", "generations"})
    state = _new_state(cfg)
    problem = Problem.from_config(cfg)
    _apply_start(cfg, state, _saved_evaluation(root.table("start", required=True), cfg))
    _note_rooms(state, 0, problem.training_rooms(0))
    for g in root.tables("generations", high=MAX_GENERATIONS):
        if state.es.stop():
            raise g.error("CMA-ES, replayed from the config, stops before this generation; the checkpoint was changed")

        def replayed(X: Sequence[Sequence[float]], values: list[dict[str, float]], g: Table = g) -> list[Evaluation]:
            return _replayed(cfg, g, X, len(values))

        _generation(cfg, problem, state, replayed)
    return state


RUN_RECORD = "run.json"
"""The file in a search's ``--out`` folder that names its config (for ``evolve check``)."""


def recorded_config(out: Path) -> str:
    """The config path that ``out``'s ``run.json`` records (read through the one reader)."""
    from ..files import read_text

    p = out / RUN_RECORD
    if not os.path.lexists(p):
        raise ConfigError(
            f"no {RUN_RECORD} here; expected the --out folder of `vmcbraid evolve run` (or give --config)",
            source=str(out),
        )
    root = read_json(read_text(p), str(p), "evolve-run", (1,)).root
    root.only({"format", "version", "config", "fingerprint"})
    return root.text("config", max_len=MAX_PATH, nonempty=True)


def _saved_evaluation(t: Table, cfg: EvolveConfig) -> Evaluation:
    """An evaluation as the checkpoint saved it (``start``, a generation's ``best``)."""
    t.only({"fitness", "objectives", "ports", "error", "index", "search"})
    fitness = _saved_fitness(t, "fitness", t.get("fitness"))
    error = t.text("error", max_len=MAX_SAVED_TEXT) if t.get("error") is not None else None
    if (fitness == FAILED) != (error is not None):
        raise t.error("expected a failure reason exactly when the fitness is null (failed)", "error")
    ob = t.table("objectives")
    objectives = {k: ob.number(k) for k in ob}
    if objectives and set(objectives) != set(cfg.weights):
        raise ob.error(f"expected the config's objectives ({', '.join(cfg.weights)}), found {', '.join(objectives)}")
    ports = t.strings("ports", [], max_items=cfg.budget, what="leaf ports")
    if any(len(p) > 200 for p in ports):
        raise t.error("expected leaf ports of at most 200 characters", "ports")
    search = _saved_fitness(t, "search", t.get("search", t.get("fitness")))
    return Evaluation(fitness, objectives, [], error, ports, search)


def _saved_fitness(t: Table, key: str, v: Any) -> float:
    if v is None:
        return FAILED
    return check_number(v, fail=lambda m: t.error(f"{m} (or null: a failed evaluation)", key))


def _replayed(cfg: EvolveConfig, g: Table, X: Sequence[Sequence[float]], asked: int) -> list[Evaluation]:
    """The results a replayed generation was told, once it is checked to ask the saved points:
    the candidates', then (``asked`` > the population) the best so far judged again."""
    g.only({"asked", "fitness", "search", "errors", "best", "again"})
    check_replay(g, X)
    values = _saved_list(g, "fitness", len(X))
    search = _saved_list(g, "search", len(X)) if "search" in g else values
    errs = g.table("errors")
    errors: dict[int, str] = {}
    for k in errs:
        if not (k.isascii() and k.isdigit()) or int(k) >= len(X):
            raise errs.error(f"expected the index of an evaluation, 0..{len(X) - 1}", k)
        errors[int(k)] = errs.text(k, max_len=MAX_SAVED_TEXT)
    for i, f in enumerate(values):
        if (f == FAILED) != (i in errors):
            raise g.error(f"expected a failure reason in errors exactly when fitness[{i}] is null", "fitness")
    bt = g.table("best", required=True)
    best = _saved_evaluation(bt, cfg)
    index = bt.integer("index", low=0, high=len(X) - 1)
    if index != _best_index(values, search):
        raise bt.error(f"expected the generation's best evaluation, {_best_index(values, search)}", "index")
    if best.fitness != values[index] or best.error != errors.get(index):
        raise bt.error(f"expected the fitness and error of evaluation {index}", "fitness")
    out = [
        best if i == index else Evaluation(f, error=errors.get(i), search=s)
        for i, (f, s) in enumerate(zip(values, search))
    ]
    if asked > len(X):
        out.append(_saved_evaluation(g.table("again", required=True), cfg))
    elif "again" in g:
        raise g.error("this generation had no best so far to judge again", "again")
    return out


def _saved_list(g: Table, key: str, n: int) -> list[float]:
    v = g.get(key)
    if not isinstance(v, list) or len(v) != n:
        shown = f"{len(v)} values" if isinstance(v, list) else type(v).__name__
        raise g.error(f"expected a list of {n} fitness values (the population), found {shown}", key)
    return [_saved_fitness(g, f"{key}[{i}]", x) for i, x in enumerate(v)]


def _best_index(fits: Sequence[float], search: Sequence[float] | None = None) -> int:
    """The generation's best: the highest fitness, then the highest shaped fitness, the first
    of equals; failed ones last."""
    sv = search if search is not None else fits
    return min(
        range(len(fits)),
        key=lambda i: (-fits[i] if math.isfinite(fits[i]) else math.inf, -sv[i] if math.isfinite(sv[i]) else 0.0, i),
    )


def _saved(r: Evaluation, index: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"fitness": _num(r.fitness), "objectives": r.objectives, "ports": r.ports, "error": r.error}
    if r.search != r.fitness and math.isfinite(r.search):
        out["search"] = r.search
    if index is not None:
        out["index"] = index
    return out


def checkpoint_body(state: RunState) -> dict[str, Any]:
    """What the checkpoint saves of a run (besides its format, kind and fingerprint)."""
    assert state.start is not None
    return {"start": _saved(state.start), "generations": state.journal}


def history_csv(state: RunState) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, HISTORY_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in state.history:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def evaluations_csv(cfg: EvolveConfig, state: RunState) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["generation", "index", "fitness", "failed", "error", *cfg.searched], lineterminator="\n")
    w.writeheader()
    for row in state.evaluated:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _record(state: RunState, generation: int, index: int, values: dict[str, float], r: Evaluation) -> None:
    state.evaluated.append(
        {
            "generation": generation,
            "index": index,
            "fitness": r.fitness,
            "failed": int(r.failed),
            "error": r.error or "",
            **values,
        }
    )


ROOM_COLUMNS = ["generation", "room", "seed"]


def rooms_csv(state: RunState) -> str:
    """Every training room the search judged genomes in: generation, the room's label and seed
    (empty: the scenario's own room, or a variant drawn once from the run's stream)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, ROOM_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in state.rooms:
        w.writerow({k: ("" if row[k] is None else row[k]) for k in ROOM_COLUMNS})
    return buf.getvalue()


def _note_rooms(state: RunState, generation: int, rooms: tuple[Room, ...]) -> None:
    state.rooms.extend({"generation": generation, "room": r.label, "seed": r.seed} for r in rooms)


def best_genome(cfg: EvolveConfig, state: RunState) -> Genome:
    return cfg.genome(state.best_values) if state.best_values is not None else cfg.start


def summary(cfg: EvolveConfig, state: RunState, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run's summary (``summary.json``, ``--json``)."""
    best = best_genome(cfg, state)
    start = state.start
    return {
        "format": "vmcbraid.evolve-summary",
        "version": 1,
        "config": cfg.source,
        "name": cfg.name,
        "out": str(out),
        "fingerprint": state.fingerprint,
        "seed": cfg.seed,
        "generation": state.generation,
        "generations": cfg.generations,
        "evaluations": state.evaluations,
        "failed": state.failed,
        "population": int(state.es.popsize),
        "sigma": float(state.es.sigma),
        "searched": list(cfg.searched),
        "bounds": {k: list(v) for k, v in cfg.bounds.items()},
        "fixed": cfg.fixed,
        "weights": cfg.weights,
        "stopped": state.stop_reason,
        "best": {
            "fitness": _num(state.best_fitness),
            "generation": state.best_generation,
            "objectives": state.best_objectives,
            "genome": best.to_dict(),
            "checksum": best.checksum(),
            "ports": state.best_ports,
        },
        "start": None
        if start is None
        else {
            "genome": cfg.start_name,
            "fitness": _num(start.fitness),
            "objectives": start.objectives,
            "ports": start.ports,
            "error": start.error,
        },
        "rooms": {
            "training": _training_words(cfg),
            "aggregate": cfg.rooms.aggregate,
            "cvar": cfg.rooms.cvar if cfg.rooms.aggregate == "cvar" else None,
            "heldout": cfg.rooms.heldout,
        },
        "shaping": None if cfg.shaping is None else {"term": cfg.shaping, "weight": cfg.shaping_weight},
        "report": state.report,
        **(extra or {}),
    }


def _training_words(cfg: EvolveConfig) -> str:
    d = cfg.rooms
    own = "the scenario's own room" + (" and " if d.count else "") if d.own else ""
    if not d.count:
        return own
    return own + (
        f"{d.count} rooms drawn once for the run"
        if d.draw == "once"
        else f"{d.count} rooms drawn afresh each generation"
    )


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _save(cfg: EvolveConfig, state: RunState, out: Path, extra: dict[str, Any] | None = None) -> None:
    from ..files import atomic_write_text

    atomic_write_text(out / "history.csv", history_csv(state))
    atomic_write_text(out / "evaluations.csv", evaluations_csv(cfg, state))
    atomic_write_text(out / "rooms.csv", rooms_csv(state))
    best = best_genome(cfg, state)
    note = (
        (
            f"# evolved by vmcbraid evolve ({cfg.name}): fitness {state.best_fitness:.6g} at generation "
            f"{state.best_generation} of {state.generation}\n"
        )
        if state.best_values is not None
        else ""
    )
    atomic_write_text(out / "best-genome.toml", note + best.to_toml(name=f"{cfg.name}-best"))
    atomic_write_text(out / "summary.json", json.dumps(summary(cfg, state, out, extra), indent=2) + "\n")
    write_checkpoint(out, CHECKPOINT_KIND, state.fingerprint, checkpoint_body(state))


def run_search(
    cfg: EvolveConfig,
    out: Path,
    executor: Executor,
    *,
    progress: bool = True,
    on_generation: Callable[[RunState], None] | None = None,
) -> tuple[RunState, dict[str, Any]]:
    """Run (or resume) the search in ``out`` until ``optimiser.generations``; return the
    final state and the summary. Ctrl-C: see :class:`Stopper`."""
    out.mkdir(parents=True, exist_ok=True)
    state = load_state(out, cfg)
    resumed_from = None if state is None else state.generation
    if state is None:
        state = _new_state(cfg)
    from ..files import atomic_write_text

    atomic_write_text(
        out / RUN_RECORD,
        json.dumps(
            {
                "format": "vmcbraid.evolve-run",
                "version": 1,
                "config": str(Path(cfg.source).resolve()),
                "fingerprint": state.fingerprint,
            },
            indent=2,
        )
        + "\n",
    )
    wall = time.perf_counter()
    evals_before = state.evaluations
    bar = None
    if progress:
        # tqdm only when a progress bar is shown
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.generations,
            initial=min(state.generation, cfg.generations),
            unit="gen",
            desc="evolve",
            file=sys.stderr,
            disable=None,
            dynamic_ncols=True,
        )
        if state.best_values is not None:
            bar.set_postfix_str(f"best {state.best_fitness:.4g}")

    def extra() -> dict[str, Any]:
        dt = time.perf_counter() - wall
        n = state.evaluations - evals_before
        return {
            "executor": executor.description,
            "workers": executor.workers,
            "resumed_from": resumed_from,
            "wall_seconds": dt,
            "evaluations_per_second": (n / dt) if dt > 0 and n else None,
        }

    problem = Problem.from_config(cfg)
    interrupted = False
    try:
        with Stopper() as stopper:
            if state.start is None:
                rooms = problem.training_rooms(0)
                _apply_start(cfg, state, executor.map(Batch((_searched(cfg, cfg.start.to_dict()),), rooms, 0))[0])
                _note_rooms(state, 0, rooms)
                _save(cfg, state, out, extra())
            state.stop_reason = None
            while state.generation < cfg.generations:
                if state.es.stop():
                    state.stop_reason = "cma: " + ", ".join(f"{k}={v}" for k, v in state.es.stop().items())
                    break
                if stopper.requested:
                    interrupted = True
                    break
                gen = state.generation + 1
                rooms = problem.training_rooms(gen)

                def evaluated(
                    X: Sequence[Sequence[float]],
                    values: list[dict[str, float]],
                    gen: int = gen,
                    rooms: tuple[Room, ...] = rooms,
                ) -> list[Evaluation]:
                    return executor.map(Batch(tuple(values), rooms, gen))

                _generation(cfg, problem, state, evaluated)
                _save(cfg, state, out, extra())
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"best {state.best_fitness:.4g}")
                if on_generation is not None:
                    on_generation(state)
            if stopper.requested and not interrupted and state.generation < cfg.generations:
                interrupted = True
    finally:
        if bar is not None:
            bar.close()
    if interrupted:
        state.stop_reason = "interrupted"
    elif state.stop_reason is None:
        state.stop_reason = "generations"
    if not interrupted:
        state.report = report(cfg, problem, state, executor)
    info = summary(cfg, state, out, extra())
    _save(cfg, state, out, extra())
    return state, info


def _searched(cfg: EvolveConfig, values: dict[str, float]) -> dict[str, float]:
    return {k: float(values[k]) for k in cfg.searched}


def _apply_start(cfg: EvolveConfig, state: RunState, start: Evaluation) -> None:
    """Generation 0: the start genome's evaluation."""
    state.start = start
    _record(state, 0, 0, _searched(cfg, cfg.start.to_dict()), start)
    state.evaluations += 1
    state.failed += int(start.failed)
    if math.isfinite(start.fitness):
        state.best_fitness = start.fitness
        state.best_values = _searched(cfg, cfg.start.to_dict())
        state.best_objectives = start.objectives
        state.best_ports = start.ports


Results = Callable[[Sequence[Sequence[float]], list[dict[str, float]]], list[Evaluation]]
"""A generation's evaluations, from its asked points (unit coordinates) and the genome values
to evaluate (the candidates', then possibly the best so far's)."""


def _generation(cfg: EvolveConfig, problem: Problem, state: RunState, results_for: Results) -> None:
    """One generation: ask, evaluate (``results_for``: the executor, or a replayed
    checkpoint), tell the search's fitness (shaped, when configured), and keep the books.
    When the rooms are drawn afresh, the best so far is judged again in this generation's
    rooms beside the candidates (not told to CMA-ES; ``index`` -1 in evaluations.csv), so that
    the best is chosen on the same rooms."""
    np.random.set_state(state.numpy_random)
    es = state.es
    X = es.ask()
    state.numpy_random = np.random.get_state()
    gen = state.generation + 1
    values = [from_unit(cfg, x) for x in X]
    again = state.best_values if cfg.rooms.draw == "generation" else None
    everything = results_for(X, values + ([again] if again is not None else []))
    results = everything[: len(values)]
    incumbent = everything[len(values)] if again is not None else None
    losses = [-r.search if math.isfinite(r.search) else FAILED_LOSS for r in results]
    np.random.set_state(state.numpy_random)
    es.tell(X, losses)
    state.numpy_random = np.random.get_state()
    _note_rooms(state, gen, problem.training_rooms(gen))
    for i, (v, r) in enumerate(zip(values, results)):
        _record(state, gen, i, v, r)
    if incumbent is not None and again is not None:
        _record(state, gen, -1, again, incumbent)
    fits = [r.fitness for r in results]
    search = [r.search for r in results]
    ib = _best_index(fits, search)
    entry: dict[str, Any] = {
        "asked": points_digest(X),
        "fitness": [_num(f) for f in fits],
        "errors": {str(i): r.error for i, r in enumerate(results) if r.error is not None},
        "best": _saved(results[ib], ib),
    }
    if search != fits:
        entry["search"] = [_num(f) for f in search]
    if incumbent is not None:
        entry["again"] = _saved(incumbent)
    state.journal.append(entry)
    state.generation = gen
    state.evaluations += len(everything)
    n_failed = sum(r.failed for r in everything)
    state.failed += n_failed
    if incumbent is not None:  # the best so far, in this generation's rooms
        state.best_fitness = incumbent.fitness
        state.best_objectives = incumbent.objectives
        state.best_ports = incumbent.ports
    if math.isfinite(fits[ib]) and fits[ib] > state.best_fitness:
        state.best_fitness = fits[ib]
        state.best_values = values[ib]
        state.best_generation = gen
        state.best_objectives = results[ib].objectives
        state.best_ports = results[ib].ports
    genome = cfg.genome(values[ib]).to_dict()
    state.history.append(
        {
            "generation": gen,
            "evaluations": state.evaluations,
            "best_fitness": fits[ib],
            "median_fitness": _median(fits),
            "worst_fitness": min(fits),
            "failed": n_failed,
            "sigma": float(es.sigma),
            "best_so_far": state.best_fitness,
            **genome,
        }
    )


def report(cfg: EvolveConfig, problem: Problem, state: RunState, executor: Executor) -> dict[str, Any]:
    """The test-set report: the best genome, the paper's (and the start genome when it is
    another) in the training rooms (those of the last generation) and in the held-out rooms,
    each with its aggregate, its spread over the rooms and each objective's spread."""
    genomes: dict[str, dict[str, float]] = {"paper": Genome.PAPER.to_dict()}
    if cfg.start != Genome.PAPER:
        genomes[f"start ({cfg.start_name})"] = cfg.start.to_dict()
    genomes["best"] = best_genome(cfg, state).to_dict()
    sets = {"training": problem.training_rooms(state.generation), "heldout": problem.heldout_rooms()}
    out: dict[str, Any] = {"genomes": list(genomes), "rooms": {}}
    for which, rooms in sets.items():
        out["rooms"][which] = [r.to_json() for r in rooms]
        if not rooms:
            out[which] = None
            continue
        res = executor.map(Batch(tuple(genomes.values()), rooms, state.generation))
        out[which] = {name: _judged(cfg, r) for name, r in zip(genomes, res)}
    return out


def _judged(cfg: EvolveConfig, r: Evaluation) -> dict[str, Any]:
    if r.failed:
        return {"fitness": None, "error": r.error}
    return {
        "fitness": _num(aggregate(r.per_room, cfg.rooms.aggregate, cfg.rooms.cvar)),
        "per_room": r.per_room,
        "spread": spread(r.per_room),
        "objectives": {n: spread(v) for n, v in r.values.items() if n in cfg.weights},
        "objectives_per_room": {n: v for n, v in r.values.items() if n in cfg.weights},
    }


def _median(xs: list[float]) -> float:
    # -inf counts as the lowest value; a median among -inf is -inf
    return float(statistics.median(sorted(xs)))
