"""The search: CMA-ES (pycma) with ask/tell, a checkpoint after every generation, outputs.

The searched parameters are mapped to [0, 1] each (``low + x·(high − low)`` with the
config's bounds), so one step size fits all; CMA-ES minimises, so it is told minus the
fitness (and a large number for a failed evaluation). After every generation the run
writes, into its folder:

* ``checkpoint.pickle`` — the CMA-ES object, numpy's global random state (pycma draws its
  samples from it), the history and the best so far: a resumed run continues exactly as an
  uninterrupted one would;
* ``history.csv`` — one row per generation;
* ``evaluations.csv`` — one row per evaluation (generation 0: the start genome);
* ``best-genome.toml`` — the best genome so far (``format = "vmcbraid.genome"``);
* ``summary.json`` — the run's summary (also what ``--json`` prints).

Each file is written to a temporary file and renamed over the old one; the checkpoint comes
last, and a resumed run rewrites the others from it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import pickle
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Genome
from .config import EvolveConfig
from .executors import Executor
from .problem import Batch, Evaluation, Problem, Room, aggregate, spread

CHECKPOINT = "checkpoint.pickle"
CHECKPOINT_VERSION = 1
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
    """Everything a run needs to continue: pickled whole as the checkpoint."""

    fingerprint: str
    es: Any
    numpy_random: Any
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
    version: int = CHECKPOINT_VERSION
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
    """The checkpoint in ``out``, or None when there is none; refuse another config's run."""
    p = out / CHECKPOINT
    if not p.exists():
        return None
    try:
        with p.open("rb") as f:
            state = pickle.load(f)
    except Exception as exc:
        raise ConfigError(
            f"cannot read the checkpoint ({type(exc).__name__}: {exc}); delete it to start afresh", source=str(p)
        ) from None
    if not isinstance(state, RunState) or state.version != CHECKPOINT_VERSION:
        raise ConfigError("not a checkpoint of this vmcbraid version; use another --out", source=str(p))
    if state.fingerprint != cfg.fingerprint():
        raise ConfigError(
            f"{out} holds a run of another config (or the config or its environment changed since); "
            "use another --out, or delete the folder to start afresh",
            source=cfg.source,
        )
    return state


def _atomic_bytes(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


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
    _atomic_bytes(out / CHECKPOINT, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))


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
        out / "run.json",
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
                state.start = executor.map(Batch((_searched(cfg, cfg.start.to_dict()),), rooms, 0))[0]
                _note_rooms(state, 0, rooms)
                _record(state, 0, 0, _searched(cfg, cfg.start.to_dict()), state.start)
                state.evaluations += 1
                state.failed += int(state.start.failed)
                if math.isfinite(state.start.fitness):  # generation 0: the start genome
                    state.best_fitness = state.start.fitness
                    state.best_values = _searched(cfg, cfg.start.to_dict())
                    state.best_objectives = state.start.objectives
                    state.best_ports = state.start.ports
                _save(cfg, state, out, extra())
            state.stop_reason = None
            while state.generation < cfg.generations:
                if state.es.stop():
                    state.stop_reason = "cma: " + ", ".join(f"{k}={v}" for k, v in state.es.stop().items())
                    break
                if stopper.requested:
                    interrupted = True
                    break
                _generation(cfg, problem, state, executor)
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
    if not interrupted and state.report is None:
        state.report = report(cfg, problem, state, executor)
    info = summary(cfg, state, out, extra())
    _save(cfg, state, out, extra())
    return state, info


def _searched(cfg: EvolveConfig, values: dict[str, float]) -> dict[str, float]:
    return {k: float(values[k]) for k in cfg.searched}


def _generation(cfg: EvolveConfig, problem: Problem, state: RunState, executor: Executor) -> None:
    """One generation: CMA-ES asks, the executor grows every candidate in the generation's
    rooms, CMA-ES is told the search's fitness (shaped, when configured). When the rooms are
    drawn afresh, the best so far is judged again in this generation's rooms beside the
    candidates (not told to CMA-ES; ``index`` -1 in evaluations.csv), so that the best is
    chosen on the same rooms."""
    np.random.set_state(state.numpy_random)
    es = state.es
    X = es.ask()
    state.numpy_random = np.random.get_state()
    gen = state.generation + 1
    values = [from_unit(cfg, x) for x in X]
    rooms = problem.training_rooms(gen)
    again = cfg.rooms.draw == "generation" and state.best_values is not None
    asked = values + ([state.best_values] if state.best_values is not None and again else [])
    everything = executor.map(Batch(tuple(asked), rooms, gen))
    results, incumbent = everything[: len(values)], (everything[-1] if again else None)
    losses = [-r.search if math.isfinite(r.search) else FAILED_LOSS for r in results]
    np.random.set_state(state.numpy_random)
    es.tell(X, losses)
    state.numpy_random = np.random.get_state()
    _note_rooms(state, gen, rooms)
    for i, (v, r) in enumerate(zip(values, results)):
        _record(state, gen, i, v, r)
    if incumbent is not None:
        _record(state, gen, -1, state.best_values, incumbent)  # type: ignore[arg-type]
    fits = [r.fitness for r in results]
    order = sorted(
        range(len(fits)),
        key=lambda i: (-fits[i] if math.isfinite(fits[i]) else math.inf, -results[i].search, i),
    )
    ib = order[0]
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
