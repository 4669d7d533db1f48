"""Confirmation in the real twin: replay genomes in the asynchronous twin with auto-grow.

The fast evaluator decides from noise-free steady states; the asynchronous twin runs every
module's real node code with link noise, sensor noise and random waits, and auto-grow
watches the modules' records. :func:`check_genomes` grows the config's environment (the
scenario's own room) and the run's held-out rooms both ways for each genome and returns
both objectives and both decision sequences, so what the search found can be seen to hold
up, in the room it was made for and in rooms it never saw.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field, replace
from typing import Any

from ..model import Genome
from ..twin.engine import Twin
from ..twin.grow import autogrow_settings, twin_decisions
from .config import EvolveConfig
from .objectives import evaluate_objectives, fitness
from .problem import Problem, Room, aggregate, grow_in_room, spread


@dataclass(slots=True)
class GrowthReport:
    """One genome grown one way."""

    fitness: float
    objectives: dict[str, float]
    ports: list[str]
    modules: int
    seconds: float
    seed: int | None = None
    time: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "fitness": self.fitness if math.isfinite(self.fitness) else None,
            "objectives": self.objectives,
            "ports": self.ports,
            "modules": self.modules,
            "wall_seconds": self.seconds,
            "seed": self.seed,
            "time": self.time,
        }


@dataclass(slots=True)
class RoomCheck:
    """A genome in one held-out room: the fast evaluator and the twin (one report per seed)."""

    room: Room
    fast: GrowthReport
    twin: list[GrowthReport] = field(default_factory=list)


@dataclass(slots=True)
class GenomeCheck:
    """A genome in the fast evaluator and in the asynchronous twin (one report per seed), in
    the scenario's own room and in each held-out room."""

    name: str
    genome: Genome
    fast: GrowthReport
    twin: list[GrowthReport] = field(default_factory=list)
    heldout: list[RoomCheck] = field(default_factory=list)

    def agreement(self, report: GrowthReport) -> int:
        """How many decisions, from the first, the twin made as the fast evaluator did."""
        n = 0
        for a, b in zip(self.fast.ports, report.ports):
            if a != b:
                break
            n += 1
        return n

    def heldout_fitness(self, how: str, cvar: float) -> dict[str, Any]:
        """The held-out rooms' fitness, fast and in the twin (mean over seeds per room):
        the aggregate and the spread of each."""
        out: dict[str, Any] = {}
        fast = [c.fast.fitness for c in self.heldout]
        twin = [statistics.fmean(r.fitness for r in c.twin) if c.twin else math.nan for c in self.heldout]
        for name, vals in (("fast", fast), ("twin", twin)):
            ok = [v for v in vals if math.isfinite(v)]
            out[name] = {
                "fitness": aggregate(ok, how, cvar) if ok and len(ok) == len(vals) else None,
                "spread": spread(vals),
            }
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "genome": self.genome.to_dict(),
            "checksum": self.genome.checksum(),
            "fast": self.fast.to_json(),
            "twin": [dict(r.to_json(), same_decisions_from_start=self.agreement(r)) for r in self.twin],
            "heldout": [
                {
                    "room": c.room.to_json(),
                    "fast": c.fast.to_json(),
                    "twin": [r.to_json() for r in c.twin],
                }
                for c in self.heldout
            ],
        }


def check_genomes(
    cfg: EvolveConfig, genomes: dict[str, Genome], seeds: list[int] | None = None, heldout: int | None = 0
) -> list[GenomeCheck]:
    """Grow each genome in the fast evaluator and in the asynchronous twin (auto-grow to the
    budget, the scenario's events, for each seed; default: the scenario's seed), in the
    scenario's own room and in the first ``heldout`` held-out rooms (None: all of them)."""
    seeds = seeds or [cfg.scenario.seed]
    problem = Problem.from_config(cfg)
    own = Room("scenario", None, cfg.scenario.environment)
    rooms = problem.heldout_rooms(cfg.rooms.heldout if heldout is None else min(heldout, cfg.rooms.heldout))
    out = []
    for name, genome in genomes.items():
        fast, twin = _both_ways(cfg, problem, genome, own, seeds)
        check = GenomeCheck(name, genome, fast, twin)
        for room in rooms:
            f, t = _both_ways(cfg, problem, genome, room, seeds)
            check.heldout.append(RoomCheck(room, f, t))
        out.append(check)
    return out


def _both_ways(
    cfg: EvolveConfig, problem: Problem, genome: Genome, room: Room, seeds: list[int]
) -> tuple[GrowthReport, list[GrowthReport]]:
    names = list(cfg.weights)
    t = time.perf_counter()
    g = grow_in_room(problem, genome, room, stability_seed=0)
    vals = evaluate_objectives(g.structure, g.world, names, cfg.target)
    fast = GrowthReport(
        fitness(vals, cfg.weights), vals, g.ports, len(g.structure), time.perf_counter() - t, time=g.time
    )
    reports = []
    link = cfg.scenario.link if room.link_noise is None else replace(cfg.scenario.link, noise=room.link_noise)
    for seed in seeds:
        sc = replace(
            cfg.scenario,
            genome=genome,
            seed=seed,
            wiring="fast",
            link=link,
            environment=room.environment,
            autogrow=autogrow_settings(cfg.scenario, cfg.budget),
        )
        if not cfg.events:
            sc = replace(sc, events=())
        t = time.perf_counter()
        tw = Twin(sc)
        try:
            tw.run()
            vals = evaluate_objectives(tw.structure, tw.world, names, cfg.target)
            ports = [p for _, _, p in twin_decisions(tw)]
            reports.append(
                GrowthReport(
                    fitness(vals, cfg.weights),
                    vals,
                    ports,
                    len(tw.structure),
                    time.perf_counter() - t,
                    seed,
                    tw.clock.now(),
                )
            )
        finally:
            tw.close()
    return fast, reports
