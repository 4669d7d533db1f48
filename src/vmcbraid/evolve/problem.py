"""One evaluation: grow a structure per environment with a candidate genome and score it.

A :class:`Problem` holds everything an evaluation needs (the scenario, the environments,
the objective) and is sent once to every worker. :func:`evaluate` is a pure function of the
problem, the genome's values and the generation: the same inputs give the same fitness on
any worker, process or machine.
"""

from __future__ import annotations

import math
import statistics
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..model import Genome
from ..twin.grow import grow
from ..twin.scenario import Scenario
from ..twin.world import Environment
from .config import EvolveConfig, Range
from .objectives import evaluate_objectives, fitness

FAILED = -math.inf
"""The fitness of a failed growth or a NaN objective: worse than every other."""


@dataclass(frozen=True, slots=True)
class Problem:
    """What an evaluation needs, picklable.

    Attributes:
        scenario: the environment's scenario (its genome is replaced by each candidate's).
        environments: the scenario's own environment first, then the variants.
        budget, events, repeats, noise: see ``[evaluation]`` in docs/evolve.md.
        weights, target: the objective.
        aggregate: ``"mean"`` or ``"worst"`` over the environments.
        seed: the run's seed (the growth noise is drawn from it).
        base: the genome's values that are not searched.
        searched: the searched parameters.
    """

    scenario: Scenario
    environments: tuple[Environment, ...]
    budget: int
    events: bool
    repeats: int
    noise: float
    weights: dict[str, float]
    target: tuple[float, float, float] | None
    aggregate: str
    seed: int
    base: dict[str, float]
    searched: tuple[str, ...]

    @classmethod
    def from_config(cls, cfg: EvolveConfig) -> Problem:
        sc = replace(cfg.scenario, text=None)
        return cls(
            scenario=sc,
            environments=tuple([sc.environment, *environment_variants(cfg)]),
            budget=cfg.budget,
            events=cfg.events,
            repeats=cfg.repeats,
            noise=cfg.noise,
            weights=dict(cfg.weights),
            target=cfg.target,
            aggregate=cfg.aggregate,
            seed=cfg.seed,
            base={**cfg.start.to_dict(), **cfg.fixed},
            searched=cfg.searched,
        )

    def genome(self, values: Mapping[str, float]) -> Genome:
        return Genome(**{**self.base, **{k: float(values[k]) for k in self.searched}})


@dataclass(slots=True)
class Evaluation:
    """The result of one evaluation.

    Attributes:
        fitness: aggregated over the environments (:data:`FAILED` when it failed).
        objectives: each objective's value, averaged over environments and repeats.
        per_environment: the fitness in each environment.
        error: why it failed (None: it did not).
        ports: the decision sequence in the scenario's own environment (first repeat).
    """

    fitness: float
    objectives: dict[str, float] = field(default_factory=dict)
    per_environment: list[float] = field(default_factory=list)
    error: str | None = None
    ports: list[str] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.error is not None


def evaluate(problem: Problem, values: Mapping[str, float], generation: int = 0) -> Evaluation:
    """Grow and score one genome. Never raises: a failure is an :class:`Evaluation` with
    the worst fitness and the reason."""
    try:
        genome = problem.genome(values)
        names = list(problem.weights)
        per_env: list[float] = []
        sums = dict.fromkeys(names, 0.0)
        ports: list[str] = []
        count = 0
        for k, env in enumerate(problem.environments):
            fits = []
            for rep in range(problem.repeats):
                g = grow(
                    problem.scenario,
                    genome,
                    max_modules=problem.budget,
                    events=problem.events,
                    environment=env,
                    noise=problem.noise,
                    seed=_noise_seed(problem.seed, generation, k, rep),
                    stability_seed=[problem.seed, k, rep],
                )
                if k == 0 and rep == 0:
                    ports = g.ports
                vals = evaluate_objectives(g.structure, g.world, names, problem.target)
                f = fitness(vals, problem.weights)
                if not math.isfinite(f):
                    bad = ", ".join(f"{n} = {v}" for n, v in vals.items() if not math.isfinite(v))
                    return Evaluation(FAILED, error=f"objective not a finite number in environment {k}: {bad}")
                fits.append(f)
                for n in names:
                    sums[n] += vals[n]
                count += 1
            per_env.append(statistics.fmean(fits))
        agg = statistics.fmean(per_env) if problem.aggregate == "mean" else min(per_env)
        return Evaluation(agg, {n: sums[n] / count for n in names}, per_env, None, ports)
    except Exception as exc:  # a failed growth is a result, never a crash of the run
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return Evaluation(
            FAILED, error=f"{type(exc).__name__}: {exc} ({where.filename.rsplit('/', 1)[-1]}:{where.lineno})"
        )


def _noise_seed(seed: int, generation: int, environment: int, repeat: int) -> list[int]:
    # the same for every candidate of a generation: candidates are compared on the same noise.
    # The growth clock's snapshots are seeded without the generation: without sensor noise an
    # evaluation is a function of the genome alone.
    return [seed, generation, environment, repeat]


def environment_variants(cfg: EvolveConfig) -> list[Environment]:
    """``variants.count`` environments, seeded by the run's seed: lamps and shades of the
    scenario moved (and dimmed) at random within the configured ranges."""
    rng = np.random.default_rng([cfg.seed, 7919])
    out = []
    base = cfg.scenario.environment
    for _ in range(cfg.variants):
        env = Environment(
            ambient=base.ambient,
            lamps={k: replace(v) for k, v in base.lamps.items()},
            shades={k: replace(v) for k, v in base.shades.items()},
            sun=base.sun,
        )
        for lv in cfg.lamps:
            lamp = env.lamps[lv.id]
            lamp.position = _draw3(rng, lamp.position, lv.position)
            if lv.intensity is not None:
                lamp.intensity = _draw(rng, lv.intensity)
        for sv in cfg.shades:
            shade = env.shades[sv.id]
            shade.center = _draw3(rng, shade.center, sv.center)
            if sv.opacity is not None:
                shade.opacity = _draw(rng, sv.opacity)
        out.append(env)
    return out


def _draw(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r.low, r.high)) if r.high > r.low else r.low


def _draw3(rng: np.random.Generator, value: Any, ranges: tuple[Range | None, ...]) -> tuple[float, float, float]:
    x, y, z = (float(v) if r is None else _draw(rng, r) for v, r in zip(value, ranges))
    return x, y, z
