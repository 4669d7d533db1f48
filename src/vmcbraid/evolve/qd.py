"""A map of choices: quality-diversity over the grown structure (``vmcbraid evolve map``).

pyribs keeps an archive, a grid over one or two *descriptors* of the grown plant (its height,
its spread, the modules it grew, the light it gathers, how near it gets to a target:
:data:`~vmcbraid.evolve.objectives.MEASURES`, chosen in ``[[map.descriptor]]``), and in every
cell the best genome found whose plant falls there. CMA-ES emitters (CMA-ME; with
``learning_rate < 1`` CMA-MAE) ask for genomes through pyribs' ``Scheduler`` ask/tell; the
same evaluator, executors, rooms, checkpoints and reader as ``vmcbraid evolve run`` judge them.

Every genome is grown in the run's training rooms drawn once (the scenario's own and
``variants.count`` more; with ``draw = "generation"`` those of generation 0): a cell's elite
is compared with a newcomer on the same rooms. Its descriptors are the means over the rooms,
its fitness the configured aggregate. When the map is done, every elite and the paper's
genome are grown in the held-out rooms too.

Into ``--out DIR``, after every iteration (each file written atomically, the checkpoint
last): ``checkpoint.json`` (what each iteration asked, a digest, and was told: a resumed map
rebuilds the scheduler from the config and replays them, :mod:`.checkpoint`), ``history.csv``
(per iteration: evaluations, cells filled, best and mean fitness of the elites),
``archive.csv`` (one row per elite, pandas reads it), ``genomes/cell-I[-J].toml`` (each
elite as a genome file), ``summary.json``, ``run.json``; and at the end ``map.png``, the
heat map.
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
from .config import MAX_GENERATIONS, EvolveConfig, MapSettings
from .executors import Executor
from .objectives import MEASURES
from .problem import FAILED, Batch, Evaluation, Problem, Room, aggregate, spread
from .run import MAX_SAVED_TEXT, RUN_RECORD, Stopper, from_unit, to_unit

CHECKPOINT_KIND = "map-elites"
FAILED_OBJECTIVE = -1e12
"""What the archive is told for a failed evaluation (a later genome in its cell replaces it;
failed elites are left out of every output)."""
EMITTER_STREAM = 104651
HISTORY_COLUMNS = ["iteration", "evaluations", "failed", "cells", "coverage", "best_fitness", "mean_fitness"]


@dataclass(slots=True)
class MapState:
    """A map being built: the scheduler (with its archive) and what the outputs need."""

    scheduler: Any
    archive: Any
    result: Any
    iteration: int = 0
    evaluations: int = 0
    failed: int = 0
    journal: list[dict[str, Any]] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    paper: dict[str, Any] | None = None
    heldout: dict[str, Any] | None = None


def training_rooms(problem: Problem) -> tuple[Room, ...]:
    """The rooms every genome of a map (and of a front) is judged in: those drawn once."""
    return problem.training_rooms(0)


def measures_of(settings: MapSettings, r: Evaluation) -> list[float]:
    """A genome's descriptors: each measure's mean over the rooms."""
    return [float(np.mean(r.values[d.name])) for d in settings.descriptors]


def _new_state(cfg: EvolveConfig) -> MapState:
    # pyribs (the evolve extra) only for a quality-diversity map
    from ribs.archives import GridArchive
    from ribs.emitters import EvolutionStrategyEmitter
    from ribs.schedulers import Scheduler

    m = cfg.map
    assert m is not None
    n = len(cfg.searched)
    dims = [d.cells for d in m.descriptors]
    ranges = [(d.low, d.high) for d in m.descriptors]
    mae = m.learning_rate < 1.0
    archive = GridArchive(
        solution_dim=n,
        dims=dims,
        ranges=ranges,
        learning_rate=m.learning_rate if mae else None,
        threshold_min=m.threshold_min if mae and m.threshold_min is not None else -np.inf,
        seed=_seed(cfg.seed, 0),
    )
    result = GridArchive(solution_dim=n, dims=dims, ranges=ranges, seed=_seed(cfg.seed, 1)) if mae else None
    x0 = np.asarray(to_unit(cfg, cfg.start.to_dict()), dtype=float)
    emitters = [
        EvolutionStrategyEmitter(
            archive,
            x0=x0,
            sigma0=m.sigma0,
            ranker="imp" if mae else "2imp",
            bounds=[(0.0, 1.0)] * n,
            batch_size=m.batch,
            seed=_seed(cfg.seed, 2 + i),
        )
        for i in range(m.emitters)
    ]
    scheduler = Scheduler(archive, emitters, result_archive=result)
    return MapState(scheduler, archive, result if result is not None else archive)


def _seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence([seed, EMITTER_STREAM, k]).generate_state(1, np.uint32)[0])


def _iteration(cfg: EvolveConfig, state: MapState, told: Any) -> None:
    """One ask/tell round; ``told(X, values)`` gives the evaluations (the executor, or a
    replayed checkpoint)."""
    m = cfg.map
    assert m is not None
    X = state.scheduler.ask()
    values = [from_unit(cfg, x) for x in X]
    results: list[Evaluation] = told(X, values)
    objective = [r.fitness if not r.failed and math.isfinite(r.fitness) else FAILED_OBJECTIVE for r in results]
    measures = [measures_of(m, r) if not r.failed else [d.low for d in m.descriptors] for r in results]
    state.scheduler.tell(np.asarray(objective, dtype=float), np.asarray(measures, dtype=float))
    state.iteration += 1
    state.evaluations += len(results)
    n_failed = sum(r.failed for r in results)
    state.failed += n_failed
    state.journal.append(
        {
            "asked": points_digest(X),
            "objective": [None if r.failed else r.fitness for r in results],
            "measures": [None if r.failed else mv for r, mv in zip(results, measures)],
            "errors": {str(i): r.error for i, r in enumerate(results) if r.error is not None},
        }
    )
    elites = _elites(state)
    fits = [e["fitness"] for e in elites]
    state.history.append(
        {
            "iteration": state.iteration,
            "evaluations": state.evaluations,
            "failed": n_failed,
            "cells": len(elites),
            "coverage": len(elites) / math.prod(d.cells for d in m.descriptors),
            "best_fitness": max(fits) if fits else math.nan,
            "mean_fitness": float(np.mean(fits)) if fits else math.nan,
        }
    )


def _replayed(cfg: EvolveConfig, g: Table, X: Any) -> list[Evaluation]:
    """What a replayed iteration was told, once it is checked to ask the saved points."""
    m = cfg.map
    assert m is not None
    g.only({"asked", "objective", "measures", "errors"})
    check_replay(g, X)
    obj, mea = g.get("objective"), g.get("measures")
    if not isinstance(obj, list) or len(obj) != len(X) or not isinstance(mea, list) or len(mea) != len(X):
        raise g.error(f"expected {len(X)} objective values and measures (the batch)", "objective")
    errs = g.table("errors")
    out = []
    for i, (o, mv) in enumerate(zip(obj, mea)):
        if o is None:
            out.append(Evaluation(FAILED, error=errs.text(str(i), max_len=MAX_SAVED_TEXT)))
            continue
        f = check_number(o, fail=lambda msg, i=i: g.error(f"{msg} (item {i})", "objective"))
        if not isinstance(mv, list) or len(mv) != len(m.descriptors):
            raise g.error(f"expected {len(m.descriptors)} measures for item {i}", "measures")
        vals = [check_number(v, fail=lambda msg, i=i: g.error(f"{msg} (item {i})", "measures")) for v in mv]
        out.append(Evaluation(f, values={d.name: [v] for d, v in zip(m.descriptors, vals)}, search=f))
    return out


def load_state(out: Path, cfg: EvolveConfig) -> MapState | None:
    """The map saved in ``out``, rebuilt by replaying its checkpoint (None: none there)."""
    root = read_checkpoint(out, CHECKPOINT_KIND, cfg.fingerprint("map"), cfg.source)
    if root is None:
        return None
    root.only({"format", "version", "kind", "fingerprint", "iterations", "paper"})
    state = _new_state(cfg)
    pt = root.table("paper")
    if pt:
        state.paper = {k: pt.get(k) for k in pt}
    for g in root.tables("iterations", high=MAX_GENERATIONS):
        _iteration(cfg, state, lambda X, values, g=g: _replayed(cfg, g, X))
    return state


def _elites(state: MapState) -> list[dict[str, Any]]:
    """The archive's elites (failed ones left out), in cell order."""
    d = state.result.data()
    if not len(d["index"]):
        return []
    grid = state.result.int_to_grid_index(d["index"])
    out = []
    for k in np.argsort(d["index"], kind="stable"):
        if d["objective"][k] <= FAILED_OBJECTIVE:
            continue
        out.append(
            {
                "cell": [int(c) for c in grid[k]],
                "fitness": float(d["objective"][k]),
                "measures": [float(x) for x in d["measures"][k]],
                "x": [float(x) for x in d["solution"][k]],
            }
        )
    return out


def cell_name(cell: list[int]) -> str:
    """``cell-3-7``: the genome file stem of a cell."""
    return "cell-" + "-".join(str(c) for c in cell)


def archive_rows(cfg: EvolveConfig, state: MapState) -> list[dict[str, Any]]:
    """One row per elite: its cell, descriptors, fitness (training, held-out) and genome."""
    m = cfg.map
    assert m is not None
    held = (state.heldout or {}).get("elites", {})
    rows = []
    for e in _elites(state):
        genome = cfg.genome(from_unit(cfg, e["x"]))
        name = cell_name(e["cell"])
        h = held.get(name) or {}
        row: dict[str, Any] = {"cell": name}
        for d, c, v in zip(m.descriptors, e["cell"], e["measures"]):
            row[f"{d.name}_cell"] = c
            row[d.name] = v
        row["fitness"] = e["fitness"]
        row["heldout_fitness"] = h.get("fitness")
        row["heldout_sd"] = (h.get("spread") or {}).get("sd")
        row["genome"] = f"genomes/{name}.toml"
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


def summary(cfg: EvolveConfig, state: MapState, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The map's summary (``summary.json``, ``--json``)."""
    m = cfg.map
    assert m is not None
    elites = _elites(state)
    best = max(elites, key=lambda e: e["fitness"]) if elites else None
    cells = math.prod(d.cells for d in m.descriptors)
    return {
        "format": "vmcbraid.evolve-map-summary",
        "version": 1,
        "config": cfg.source,
        "name": cfg.name,
        "out": str(out),
        "fingerprint": cfg.fingerprint("map"),
        "seed": cfg.seed,
        "iteration": state.iteration,
        "iterations": m.iterations,
        "evaluations": state.evaluations,
        "failed": state.failed,
        "algorithm": "CMA-MAE" if m.learning_rate < 1.0 else "CMA-ME",
        "descriptors": [
            {
                "name": d.name,
                "unit": MEASURES[d.name].unit,
                "description": MEASURES[d.name].description,
                "range": [d.low, d.high],
                "cells": d.cells,
            }
            for d in m.descriptors
        ],
        "weights": cfg.weights,
        "searched": list(cfg.searched),
        "cells": cells,
        "filled": len(elites),
        "coverage": len(elites) / cells,
        "best": None
        if best is None
        else {
            "cell": cell_name(best["cell"]),
            "fitness": best["fitness"],
            "measures": dict(zip((d.name for d in m.descriptors), best["measures"])),
            "genome": cfg.genome(from_unit(cfg, best["x"])).to_dict(),
        },
        "paper": state.paper,
        "heldout": state.heldout,
        **(extra or {}),
    }


def _save(cfg: EvolveConfig, state: MapState, out: Path, extra: dict[str, Any] | None = None) -> None:
    from ..files import atomic_write_text

    m = cfg.map
    assert m is not None
    atomic_write_text(out / "history.csv", _csv(HISTORY_COLUMNS, state.history))
    rows = archive_rows(cfg, state)
    cols = ["cell"]
    for d in m.descriptors:
        cols += [f"{d.name}_cell", d.name]
    cols += ["fitness", "heldout_fitness", "heldout_sd", "genome", *Genome.KEYS]
    atomic_write_text(out / "archive.csv", _csv(cols, rows))
    folder = out / "genomes"
    folder.mkdir(exist_ok=True)
    keep = set()
    for row in rows:
        name = row["cell"]
        keep.add(f"{name}.toml")
        genome = Genome(**{k: row[k] for k in Genome.KEYS})
        where = ", ".join(f"{d.name} {row[d.name]:.4g} {MEASURES[d.name].unit}" for d in m.descriptors)
        text = f"# vmcbraid evolve map ({cfg.name}): {name}, {where}; fitness {row['fitness']:.6g}\n" + genome.to_toml(
            name=f"{cfg.name}-{name}"
        )
        p = folder / f"{name}.toml"
        if not p.exists() or p.read_text(encoding="utf-8") != text:
            atomic_write_text(p, text)
    for p in folder.glob("cell-*.toml"):
        if p.name not in keep:  # a failed elite's cell, taken by no genome that grew
            p.unlink()
    atomic_write_text(out / "summary.json", json.dumps(summary(cfg, state, out, extra), indent=2) + "\n")
    body: dict[str, Any] = {"iterations": state.journal}
    if state.paper is not None:
        body["paper"] = state.paper
    write_checkpoint(out, CHECKPOINT_KIND, cfg.fingerprint("map"), body)


def run_map(
    cfg: EvolveConfig, out: Path, executor: Executor, *, progress: bool = True
) -> tuple[MapState, dict[str, Any]]:
    """Build (or resume) the map in ``out`` until ``map.iterations``; return the state and
    the summary. Ctrl-C stops after the running iteration is saved."""
    if cfg.map is None:
        raise ConfigError("no [map] table; expected [[map.descriptor]] tables and map.iterations", source=cfg.source)
    m = cfg.map
    out.mkdir(parents=True, exist_ok=True)
    state = load_state(out, cfg)
    resumed_from = None if state is None else state.iteration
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
                "fingerprint": cfg.fingerprint("map"),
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
            total=m.iterations, initial=min(state.iteration, m.iterations), unit="it", desc="map", file=sys.stderr
        )
    interrupted = False
    try:
        with Stopper() as stopper:
            if state.paper is None:
                r = executor.map(Batch((Genome.PAPER.to_dict(),), rooms, 0))[0]
                state.paper = {
                    "fitness": None if r.failed else r.fitness,
                    "measures": None if r.failed else measures_of(m, r),
                    "error": r.error,
                }
                _save(cfg, state, out, extra())
            while state.iteration < m.iterations:
                if stopper.requested:
                    interrupted = True
                    break
                it = state.iteration + 1
                _iteration(cfg, state, lambda X, values, it=it: executor.map(Batch(tuple(values), rooms, it)))
                _save(cfg, state, out, extra())
                if bar is not None:
                    bar.update(1)
            interrupted = interrupted or (stopper.requested and state.iteration < m.iterations)
    finally:
        if bar is not None:
            bar.close()
    if not interrupted:
        state.heldout = _heldout(cfg, problem, state, executor)
    info = summary(cfg, state, out, extra())
    _save(cfg, state, out, extra())
    if not interrupted:
        from .plot import map_figure

        fig = map_figure(out)
        fig.savefig(out / "map.png", dpi=150)
        # matplotlib (the evolve extra, slow to import) only when a figure is drawn
        import matplotlib.pyplot as plt

        plt.close(fig)
    info["stopped"] = "interrupted" if interrupted else "iterations"
    return state, info


def _heldout(cfg: EvolveConfig, problem: Problem, state: MapState, executor: Executor) -> dict[str, Any]:
    """Every elite and the paper's genome in the held-out rooms."""
    rooms = problem.heldout_rooms()
    elites = _elites(state)
    out: dict[str, Any] = {"rooms": [r.to_json() for r in rooms], "elites": {}, "paper": None}
    if not rooms:
        return out
    genomes = [Genome.PAPER.to_dict()] + [cfg.genome(from_unit(cfg, e["x"])).to_dict() for e in elites]
    res = executor.map(Batch(tuple(genomes), rooms, 0))
    for name, r in zip(["paper"] + [cell_name(e["cell"]) for e in elites], res):
        entry = (
            {"fitness": None, "error": r.error}
            if r.failed
            else {"fitness": aggregate(r.per_room, cfg.rooms.aggregate, cfg.rooms.cvar), "spread": spread(r.per_room)}
        )
        if name == "paper":
            out["paper"] = entry
        else:
            out["elites"][name] = entry
    return out
