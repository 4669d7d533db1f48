"""Trade-offs: the Pareto front of several objectives (``vmcbraid evolve front``, pymoo's NSGA-II).

``[front] objectives = ["reach", "light"]`` names two or three objectives, each with its own
direction (:data:`~vmcbraid.evolve.objectives.OBJECTIVES`); NSGA-II (pymoo, ask/tell) evolves
a population of genomes towards the genomes that no other beats on every objective at once.
The same evaluator, executors, rooms, checkpoints and reader as ``vmcbraid evolve run`` judge
them: every genome is grown in the training rooms drawn once (as for the map,
:func:`vmcbraid.evolve.qd.training_rooms`), each objective aggregated over the rooms as
``[variants] aggregate`` says (the worst of a lower-is-better objective is its highest value).
At the end the front's genomes and the paper's are grown in the held-out rooms too.

Into ``--out DIR`` after every generation (the checkpoint last): ``checkpoint.json`` (what each
generation asked, a digest, and the values it was told: a resumed front rebuilds NSGA-II from
the config, seeded, and replays them), ``history.csv``, ``front.csv`` (one row per genome of
the front: each objective in training and held-out rooms, the genome), ``genomes/front-K.toml``,
``summary.json``, ``run.json``; at the end ``front.png``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Genome
from ..model.reader import Table, check_number
from .checkpoint import check_replay, points_digest, read_checkpoint, write_checkpoint
from .config import MAX_GENERATIONS, EvolveConfig, FrontSettings
from .executors import Executor
from .objectives import OBJECTIVES
from .problem import Batch, Evaluation, Problem, aggregate, spread
from .qd import training_rooms
from .run import MAX_SAVED_TEXT, RUN_RECORD, Stopper, from_unit

CHECKPOINT_KIND = "nsga2"
FAILED_VALUE = 1e12
"""What NSGA-II is told, per objective, for a failed evaluation (it minimises)."""
SEED_STREAM = 130363


@dataclass(slots=True)
class FrontState:
    """A front being built: pymoo's algorithm and what the outputs need."""

    algorithm: Any
    problem: Any
    generation: int = 0
    evaluations: int = 0
    failed: int = 0
    journal: list[dict[str, Any]] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    evaluated: list[dict[str, Any]] = field(default_factory=list)
    paper: dict[str, Any] | None = None
    heldout: dict[str, Any] | None = None


def objective_values(f: FrontSettings, cfg: EvolveConfig, r: Evaluation) -> dict[str, float]:
    """Each objective's value over the rooms, in its unit: the configured aggregate of its
    score (so ``worst`` of a lower-is-better objective is its highest value)."""
    out = {}
    for n in f.objectives:
        o = OBJECTIVES[n]
        scores = [o.score(v) for v in r.values[n]]
        out[n] = o.score(aggregate(scores, cfg.rooms.aggregate, cfg.rooms.cvar))
    return out


def _minimised(f: FrontSettings, values: dict[str, float] | None) -> list[float]:
    if values is None:
        return [FAILED_VALUE] * len(f.objectives)
    return [-OBJECTIVES[n].score(values[n]) for n in f.objectives]


def _new_state(cfg: EvolveConfig) -> FrontState:
    # pymoo (the evolve extra) only for a Pareto front
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem as PymooProblem
    from pymoo.operators.sampling.rnd import FloatRandomSampling

    f = cfg.front
    assert f is not None
    n = len(cfg.searched)
    problem = PymooProblem(n_var=n, n_obj=len(f.objectives), xl=np.zeros(n), xu=np.ones(n))
    # NSGA-II starts from a random population over the bounds (the paper's genome is reported beside it)
    algorithm = NSGA2(pop_size=f.population, sampling=FloatRandomSampling(), eliminate_duplicates=True)
    seed = int(np.random.SeedSequence([cfg.seed, SEED_STREAM]).generate_state(1, np.uint32)[0])
    algorithm.setup(problem, termination=("n_gen", MAX_GENERATIONS), seed=seed, verbose=False)
    return FrontState(algorithm, problem)


def _generation(cfg: EvolveConfig, state: FrontState, told: Any) -> None:
    # pymoo (the evolve extra) only for a Pareto front
    from pymoo.core.evaluator import Evaluator
    from pymoo.problems.static import StaticProblem

    f = cfg.front
    assert f is not None
    pop = state.algorithm.ask()
    X = pop.get("X")
    values = [from_unit(cfg, x) for x in X]
    rows: list[tuple[dict[str, float] | None, str | None]] = told(X, values)
    F = np.asarray([_minimised(f, v) for v, _ in rows], dtype=float)
    Evaluator().eval(StaticProblem(state.problem, F=F), pop)
    state.algorithm.tell(infills=pop)
    state.generation += 1
    state.evaluations += len(rows)
    n_failed = sum(v is None for v, _ in rows)
    state.failed += n_failed
    for i, (v, err) in enumerate(rows):
        x = [float(u) for u in X[i]]
        state.evaluated.append({"generation": state.generation, "index": i, "values": v, "error": err, "x": x})
    state.journal.append(
        {
            "asked": points_digest(X),
            "values": [v for v, _ in rows],
            "errors": {str(i): e for i, (_, e) in enumerate(rows) if e is not None},
        }
    )
    front = _front(state)
    state.history.append(
        {
            "generation": state.generation,
            "evaluations": state.evaluations,
            "failed": n_failed,
            "front": len(front),
            **{f"best_{n}": _best(n, [e["values"][n] for e in front]) for n in f.objectives},
        }
    )


def _best(name: str, vals: list[float]) -> float:
    if not vals:
        return math.nan
    return max(vals) if OBJECTIVES[name].higher_is_better else min(vals)


def _told(cfg: EvolveConfig, executor: Executor, rooms: Any, gen: int) -> Any:
    f = cfg.front
    assert f is not None

    def told(X: Any, values: list[dict[str, float]]) -> list[tuple[dict[str, float] | None, str | None]]:
        res = executor.map(Batch(tuple(values), rooms, gen))
        return [(None, r.error) if r.failed else (objective_values(f, cfg, r), None) for r in res]

    return told


def _replayed(cfg: EvolveConfig, g: Table, X: Any) -> list[tuple[dict[str, float] | None, str | None]]:
    f = cfg.front
    assert f is not None
    g.only({"asked", "values", "errors"})
    check_replay(g, X)
    vals = g.get("values")
    if not isinstance(vals, list) or len(vals) != len(X):
        raise g.error(f"expected {len(X)} values (the population)", "values")
    errs = g.table("errors")
    out: list[tuple[dict[str, float] | None, str | None]] = []
    for i, v in enumerate(vals):
        if v is None:
            out.append((None, errs.text(str(i), max_len=MAX_SAVED_TEXT)))
            continue
        if not isinstance(v, dict) or set(v) != set(f.objectives):
            raise g.error(f"expected the values of {', '.join(f.objectives)} for item {i}", "values")
        out.append(
            (
                {
                    n: check_number(v[n], fail=lambda m, i=i, n=n: g.error(f"{m} (item {i}, {n})", "values"))
                    for n in f.objectives
                },
                None,
            )
        )
    return out


def load_state(out: Path, cfg: EvolveConfig) -> FrontState | None:
    """The front saved in ``out``, rebuilt by replaying its checkpoint (None: none there)."""
    root = read_checkpoint(out, CHECKPOINT_KIND, cfg.fingerprint("front"), cfg.source)
    if root is None:
        return None
    root.only({"format", "version", "kind", "fingerprint", "generations", "paper"})
    state = _new_state(cfg)
    pt = root.table("paper")
    if pt:
        state.paper = {k: pt.get(k) for k in pt}
    for g in root.tables("generations", high=MAX_GENERATIONS):
        _generation(cfg, state, lambda X, values, g=g: _replayed(cfg, g, X))
    return state


def _front(state: FrontState) -> list[dict[str, Any]]:
    """The non-dominated genomes among every genome evaluated so far (duplicates once), in the
    order they were found."""
    ok = [e for e in state.evaluated if e["values"] is not None]
    if not ok:
        return []
    # pymoo (the evolve extra) only for a Pareto front
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    names = list(ok[0]["values"])
    F = np.asarray([[-OBJECTIVES[n].score(e["values"][n]) for n in names] for e in ok])
    idx = NonDominatedSorting().do(F, only_non_dominated_front=True)
    seen, out = set(), []
    for i in sorted(int(k) for k in idx):
        key = tuple(F[i])
        if key in seen:
            continue
        seen.add(key)
        out.append(ok[i])
    return out


def front_rows(cfg: EvolveConfig, state: FrontState) -> list[dict[str, Any]]:
    f = cfg.front
    assert f is not None
    held = (state.heldout or {}).get("front", [])
    rows = []
    for k, e in enumerate(_front(state)):
        genome = cfg.genome(from_unit(cfg, e["x"]))
        row: dict[str, Any] = {"name": f"front-{k + 1}", "generation": e["generation"]}
        for n in f.objectives:
            row[n] = e["values"][n]
        h = held[k] if k < len(held) else None
        for n in f.objectives:
            row[f"heldout_{n}"] = None if not h or h.get("values") is None else h["values"][n]
        row["genome"] = f"genomes/front-{k + 1}.toml"
        row.update(genome.to_dict())
        rows.append(row)
    return rows


def _csv(columns: list[str], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, columns, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def summary(cfg: EvolveConfig, state: FrontState, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    f = cfg.front
    assert f is not None
    rows = front_rows(cfg, state)
    return {
        "format": "vmcbraid.evolve-front-summary",
        "version": 1,
        "config": cfg.source,
        "name": cfg.name,
        "out": str(out),
        "fingerprint": cfg.fingerprint("front"),
        "seed": cfg.seed,
        "generation": state.generation,
        "generations": f.generations,
        "population": f.population,
        "evaluations": state.evaluations,
        "failed": state.failed,
        "objectives": [
            {
                "name": n,
                "unit": OBJECTIVES[n].unit,
                "higher_is_better": OBJECTIVES[n].higher_is_better,
                "description": OBJECTIVES[n].description,
            }
            for n in f.objectives
        ],
        "aggregate": cfg.rooms.aggregate,
        "front": [{k: r[k] for k in ("name", *f.objectives, *(f"heldout_{n}" for n in f.objectives))} for r in rows],
        "paper": state.paper,
        "heldout": None
        if state.heldout is None
        else {"rooms": state.heldout["rooms"], "paper": state.heldout["paper"]},
        **(extra or {}),
    }


def _save(cfg: EvolveConfig, state: FrontState, out: Path, extra: dict[str, Any] | None = None) -> None:
    from ..files import atomic_write_text

    f = cfg.front
    assert f is not None
    cols = ["generation", "evaluations", "failed", "front", *(f"best_{n}" for n in f.objectives)]
    atomic_write_text(out / "history.csv", _csv(cols, state.history))
    rows = front_rows(cfg, state)
    cols = ["name", "generation", *f.objectives, *(f"heldout_{n}" for n in f.objectives), "genome", *Genome.KEYS]
    atomic_write_text(out / "front.csv", _csv(cols, rows))
    ev = [
        {
            "generation": e["generation"],
            "index": e["index"],
            **{n: (None if e["values"] is None else e["values"][n]) for n in f.objectives},
            "error": e["error"] or "",
        }
        for e in state.evaluated
    ]
    atomic_write_text(out / "evaluations.csv", _csv(["generation", "index", *f.objectives, "error"], ev))
    folder = out / "genomes"
    folder.mkdir(exist_ok=True)
    keep = set()
    for row in rows:
        keep.add(f"{row['name']}.toml")
        genome = Genome(**{k: row[k] for k in Genome.KEYS})
        where = ", ".join(f"{n} {row[n]:.4g} {OBJECTIVES[n].unit}" for n in f.objectives)
        text = f"# vmcbraid evolve front ({cfg.name}): {row['name']}, {where}\n" + genome.to_toml(
            name=f"{cfg.name}-{row['name']}"
        )
        p = folder / f"{row['name']}.toml"
        if not p.exists() or p.read_text(encoding="utf-8") != text:
            atomic_write_text(p, text)
    for p in folder.glob("front-*.toml"):
        if p.name not in keep:  # the front shrank or moved: its old members go
            p.unlink()
    atomic_write_text(out / "summary.json", json.dumps(summary(cfg, state, out, extra), indent=2) + "\n")
    body: dict[str, Any] = {"generations": state.journal}
    if state.paper is not None:
        body["paper"] = state.paper
    write_checkpoint(out, CHECKPOINT_KIND, cfg.fingerprint("front"), body)


def run_front(
    cfg: EvolveConfig, out: Path, executor: Executor, *, progress: bool = True
) -> tuple[FrontState, dict[str, Any]]:
    """Build (or resume) the front in ``out`` until ``front.generations``."""
    if cfg.front is None:
        raise ConfigError("no [front] table; expected front.objectives and front.generations", source=cfg.source)
    f = cfg.front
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
                "fingerprint": cfg.fingerprint("front"),
            },
            indent=2,
        )
        + "\n",
    )
    problem = Problem.from_config(cfg)
    rooms = training_rooms(problem)
    wall = time.perf_counter()
    before = state.evaluations

    def extra() -> dict[str, Any]:
        dt = time.perf_counter() - wall
        n = state.evaluations - before
        return {
            "executor": executor.description,
            "workers": executor.workers,
            "resumed_from": resumed_from,
            "wall_seconds": dt,
            "evaluations_per_second": (n / dt) if dt > 0 and n else None,
        }

    bar = None
    if progress:
        # tqdm only when a progress bar is shown
        from tqdm import tqdm

        bar = tqdm(
            total=f.generations, initial=min(state.generation, f.generations), unit="gen", desc="front", file=sys.stderr
        )
    interrupted = False
    try:
        with Stopper() as stopper:
            if state.paper is None:
                r = executor.map(Batch((Genome.PAPER.to_dict(),), rooms, 0))[0]
                state.paper = {"values": None if r.failed else objective_values(f, cfg, r), "error": r.error}
                _save(cfg, state, out, extra())
            while state.generation < f.generations:
                if stopper.requested:
                    interrupted = True
                    break
                _generation(cfg, state, _told(cfg, executor, rooms, state.generation + 1))
                _save(cfg, state, out, extra())
                if bar is not None:
                    bar.update(1)
            interrupted = interrupted or (stopper.requested and state.generation < f.generations)
    finally:
        if bar is not None:
            bar.close()
    if not interrupted:
        state.heldout = _heldout(cfg, problem, state, executor)
    info = summary(cfg, state, out, extra())
    _save(cfg, state, out, extra())
    if not interrupted:
        # matplotlib (the evolve extra, slow to import) only when a figure is drawn
        import matplotlib.pyplot as plt

        from .plot import front_figure

        fig = front_figure(out)
        fig.savefig(out / "front.png", dpi=150)
        plt.close(fig)
    info["stopped"] = "interrupted" if interrupted else "generations"
    return state, info


def _heldout(cfg: EvolveConfig, problem: Problem, state: FrontState, executor: Executor) -> dict[str, Any]:
    f = cfg.front
    assert f is not None
    rooms = problem.heldout_rooms()
    out: dict[str, Any] = {"rooms": [r.to_json() for r in rooms], "front": [], "paper": None}
    if not rooms:
        return out
    front = _front(state)
    genomes = [Genome.PAPER.to_dict()] + [cfg.genome(from_unit(cfg, e["x"])).to_dict() for e in front]
    res = executor.map(Batch(tuple(genomes), rooms, 0))
    judged = [
        {"values": None, "error": r.error}
        if r.failed
        else {
            "values": objective_values(f, cfg, r),
            "spread": {n: spread(r.values[n]) for n in f.objectives},
        }
        for r in res
    ]
    out["paper"], out["front"] = judged[0], judged[1:]
    return out
