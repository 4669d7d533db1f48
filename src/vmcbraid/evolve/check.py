"""Confirmation in the real twin: replay genomes in the asynchronous twin with auto-grow.

The fast evaluator decides from noise-free steady states; the asynchronous twin runs every
module's real node code with link noise, sensor noise and random waits, and auto-grow
watches the modules' records. :func:`check_genomes` grows the config's environment (the
scenario's own, not the variants) both ways for each genome and returns both objectives
and both decision sequences, so what the search found can be seen to hold up.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

from ..model import Genome
from ..twin.engine import Twin
from ..twin.grow import autogrow_settings, grow, twin_decisions
from ..twin.world import Environment
from .config import EvolveConfig
from .objectives import evaluate_objectives, fitness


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
class GenomeCheck:
    """A genome in the fast evaluator and in the asynchronous twin (one report per seed)."""

    name: str
    genome: Genome
    fast: GrowthReport
    twin: list[GrowthReport] = field(default_factory=list)

    def agreement(self, report: GrowthReport) -> int:
        """How many decisions, from the first, the twin made as the fast evaluator did."""
        n = 0
        for a, b in zip(self.fast.ports, report.ports):
            if a != b:
                break
            n += 1
        return n

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "genome": self.genome.to_dict(),
            "checksum": self.genome.checksum(),
            "fast": self.fast.to_json(),
            "twin": [dict(r.to_json(), same_decisions_from_start=self.agreement(r)) for r in self.twin],
        }


def _copy_env(env: Environment) -> Environment:
    return Environment(
        ambient=env.ambient,
        lamps={k: replace(v) for k, v in env.lamps.items()},
        shades={k: replace(v) for k, v in env.shades.items()},
        sun=env.sun,
    )


def check_genomes(cfg: EvolveConfig, genomes: dict[str, Genome], seeds: list[int] | None = None) -> list[GenomeCheck]:
    """Grow each genome in the fast evaluator and in the asynchronous twin (auto-grow to the
    budget, the scenario's events, for each seed; default: the scenario's seed)."""
    names = list(cfg.weights)
    seeds = seeds or [cfg.scenario.seed]
    out = []
    for name, genome in genomes.items():
        t = time.perf_counter()
        g = grow(cfg.scenario, genome, max_modules=cfg.budget, events=cfg.events)
        vals = evaluate_objectives(g.structure, g.world, names, cfg.target)
        fast = GrowthReport(
            fitness(vals, cfg.weights), vals, g.ports, len(g.structure), time.perf_counter() - t, time=g.time
        )
        check = GenomeCheck(name, genome, fast)
        for seed in seeds:
            sc = replace(
                cfg.scenario,
                genome=genome,
                seed=seed,
                wiring="fast",
                environment=_copy_env(cfg.scenario.environment),
                autogrow=autogrow_settings(cfg.scenario, cfg.budget),
            )
            if not cfg.events:
                sc = replace(sc, events=[])
            t = time.perf_counter()
            tw = Twin(sc)
            try:
                tw.run()
                vals = evaluate_objectives(tw.structure, tw.world, names, cfg.target)
                ports = [p for _, _, p in twin_decisions(tw)]
                check.twin.append(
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
        out.append(check)
    return out
