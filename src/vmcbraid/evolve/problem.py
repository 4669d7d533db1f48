"""One evaluation: grow a structure per room with a candidate genome and score it.

A :class:`Problem` holds everything an evaluation needs (the scenario, the distribution of
rooms, the objective) and is sent once to every worker. A **room** (:class:`Room`) is one
draw from the config's distribution: the scenario's environment with lamps and shades moved
and dimmed, the room light, the sun's date and the links' noise changed within the
configured ranges. The search judges a genome on *training* rooms — drawn once for the whole
run, or afresh for every generation with the same rooms for every candidate of the
generation (common random numbers) — and reports it on *held-out* rooms drawn from the same
distribution with seeds the search never sees (:func:`room_seeds`).

:func:`evaluate_batch` is the one evaluator call an executor makes per task: a batch of
genomes, each grown in each of the batch's rooms. It is a pure function of the problem and
the batch: the same inputs give the same fitness on any worker, process or machine.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import math
import statistics
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..model import Genome, Structure
from ..twin.grow import Growth, GrowthRun, SharedWorlds, free_leaf_steady_state, grow_together
from ..twin.scenario import Scenario
from ..twin.world import Environment
from .config import EvolveConfig, Range, RoomDistribution
from .objectives import SHAPING, evaluate_measures, fitness

FAILED = -math.inf
"""The fitness of a failed growth or a NaN objective: worse than every other."""

ROOM_STREAM = 7919
"""The first word of every room seed's sequence (``[seed, ROOM_STREAM, ...]``)."""
TRAINING, HELDOUT = 1, 2
"""The second word: training rooms drawn per generation, held-out rooms."""


@dataclass(frozen=True, slots=True)
class Room:
    """One room a genome grows in.

    Attributes:
        label: ``"scenario"`` (the scenario's own room), ``"variant K"`` (drawn once for the
            run), ``"generation G room K"`` (drawn for one generation) or ``"held-out K"``.
        seed: the seed the room was drawn from (None: the scenario's own room, or a variant
            drawn once from the run's stream).
        environment: lamps, shades, room light and sun.
        link_noise: the links' noise in this room (None: the scenario's).
    """

    label: str
    seed: int | None
    environment: Environment
    link_noise: float | None = None

    def to_json(self) -> dict[str, Any]:
        env = self.environment
        return {
            "label": self.label,
            "seed": self.seed,
            "ambient": env.ambient,
            "lamps": {k: {"position": list(v.position), "intensity": v.intensity} for k, v in env.lamps.items()},
            "shades": {k: {"center": list(v.center), "opacity": v.opacity} for k, v in env.shades.items()},
            "sun_date": None if env.sun is None else env.sun.date.isoformat(),
            "link_noise": self.link_noise,
        }


@dataclass(frozen=True, slots=True)
class Batch:
    """What one task carries: genomes (the searched parameters' values), each grown in every
    room, and the generation (it seeds the growth noise)."""

    genomes: tuple[dict[str, float], ...]
    rooms: tuple[Room, ...]
    generation: int = 0

    def split(self, parts: int) -> list[Batch]:
        """The batch in ``parts`` contiguous batches of near-equal size (in order)."""
        n = len(self.genomes)
        parts = max(1, min(parts, n))
        bounds = [round(i * n / parts) for i in range(parts + 1)]
        return [Batch(self.genomes[a:b], self.rooms, self.generation) for a, b in itertools.pairwise(bounds) if b > a]


@dataclass(frozen=True, slots=True)
class Problem:
    """What an evaluation needs, picklable.

    Attributes:
        scenario: the environment's scenario (its genome is replaced by each candidate's).
        distribution: how rooms vary (``[variants]``).
        fixed_rooms: the training rooms when they are drawn once (``draw = "once"``).
        budget, events, repeats, noise: see ``[evaluation]`` in docs/evolve.md.
        weights, target: the objective.
        aggregate, cvar: ``"mean"``, ``"worst"`` or ``"cvar"`` over the rooms (``cvar``:
            the fraction of worst rooms averaged).
        shaping, shaping_weight: the smooth term added to the search's fitness (None: none).
        seed: the run's seed (room seeds and the growth noise are drawn from it).
        base: the genome's values that are not searched.
        searched: the searched parameters.
    """

    scenario: Scenario
    distribution: RoomDistribution
    fixed_rooms: tuple[Room, ...]
    budget: int
    events: bool
    repeats: int
    noise: float
    weights: dict[str, float]
    target: tuple[float, float, float] | None
    aggregate: str
    cvar: float
    shaping: str | None
    shaping_weight: float
    seed: int
    base: dict[str, float]
    searched: tuple[str, ...]
    measures: tuple[str, ...] = ()

    @classmethod
    def from_config(cls, cfg: EvolveConfig) -> Problem:
        sc = replace(cfg.scenario, text=None)
        d = cfg.rooms
        own = (Room("scenario", None, sc.environment),) if d.own else ()
        fixed = own + tuple(
            Room(f"variant {k + 1}", None, env, noise)
            for k, (env, noise) in enumerate(
                _draw_sequence(d, sc, np.random.default_rng([cfg.seed, ROOM_STREAM]), d.count)
            )
        )
        return cls(
            scenario=sc,
            distribution=d,
            fixed_rooms=fixed,
            budget=cfg.budget,
            events=cfg.events,
            repeats=cfg.repeats,
            noise=cfg.noise,
            weights=dict(cfg.weights),
            target=cfg.target,
            aggregate=d.aggregate,
            cvar=d.cvar,
            shaping=cfg.shaping,
            shaping_weight=cfg.shaping_weight,
            seed=cfg.seed,
            base={**cfg.start.to_dict(), **cfg.fixed},
            searched=cfg.searched,
            measures=tuple(
                dict.fromkeys(
                    [
                        *cfg.weights,
                        *(cfg.front.objectives if cfg.front else ()),
                        *(d.name for d in (cfg.map.descriptors if cfg.map else ())),
                    ]
                )
            ),
        )

    def genome(self, values: Mapping[str, float]) -> Genome:
        """The genome with ``values`` over the fixed ones: the searched parameters (all
        required), or a whole genome's eight (the paper's, for a report)."""
        return Genome(**{**self.base, **{k: float(values[k]) for k in self.searched}, **_extra(values, self.searched)})

    @property
    def environments(self) -> tuple[Environment, ...]:
        """The environments of the rooms drawn once (the scenario's own first)."""
        return tuple(r.environment for r in self.fixed_rooms)

    def training_rooms(self, generation: int) -> tuple[Room, ...]:
        """The rooms every candidate of ``generation`` is judged in (common random numbers):
        the rooms drawn once, or the scenario's own and ``count`` rooms drawn for this
        generation (``draw = "generation"``)."""
        d = self.distribution
        if d.draw == "once":
            return self.fixed_rooms
        own = self.fixed_rooms[:1] if d.own else ()
        seeds = room_seeds(self.seed, TRAINING, d.count, generation)
        return own + tuple(
            draw_room(d, self.scenario, s, f"generation {generation} room {k + 1}") for k, s in enumerate(seeds)
        )

    def heldout_rooms(self, count: int | None = None) -> tuple[Room, ...]:
        """The held-out rooms: ``variants.heldout`` (or ``count``) rooms from the same
        distribution, drawn from seeds the search never uses."""
        n = self.distribution.heldout if count is None else count
        return tuple(
            draw_room(self.distribution, self.scenario, s, f"held-out {k + 1}")
            for k, s in enumerate(room_seeds(self.seed, HELDOUT, n))
        )


@dataclass(slots=True)
class Evaluation:
    """The result of one genome in a batch's rooms.

    Attributes:
        fitness: the plain fitness aggregated over the rooms (:data:`FAILED` when it failed):
            the one reported.
        search: what the search is told: ``fitness`` plus the shaping term (the same
            without shaping).
        objectives: each objective's (and measure's) value, averaged over rooms and repeats.
        per_room: the plain fitness in each room (mean over repeats).
        error: why it failed (None: it did not).
        ports: the decision sequence in the first room (first repeat).
        values: per objective (and measure), its value in each room (mean over repeats).
    """

    fitness: float
    objectives: dict[str, float] = field(default_factory=dict)
    per_room: list[float] = field(default_factory=list)
    error: str | None = None
    ports: list[str] = field(default_factory=list)
    search: float = FAILED
    values: dict[str, list[float]] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return self.error is not None


def aggregate(values: Sequence[float], how: str, cvar: float = 0.25) -> float:
    """The rooms' fitness values in one number: their ``mean``, the ``worst`` (lowest) or
    ``cvar``, the mean of the lowest ``⌈cvar·n⌉`` (the conditional value at risk)."""
    if how == "mean":
        return statistics.fmean(values)
    if how == "worst":
        return min(values)
    k = max(1, math.ceil(cvar * len(values) - 1e-9))
    return statistics.fmean(sorted(values)[:k])


def spread(values: Sequence[float]) -> dict[str, float | None]:
    """Mean, standard deviation (0 for one value), lowest and highest of per-room values."""
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return {"mean": None, "sd": None, "min": None, "max": None, "n": len(values)}
    return {
        "mean": statistics.fmean(v),
        "sd": statistics.stdev(v) if len(v) > 1 else 0.0,
        "min": min(v),
        "max": max(v),
        "n": len(values),
    }


def grow_in_room(
    problem: Problem,
    genome: Genome,
    room: Room,
    *,
    seed: Sequence[int] | None = None,
    stability_seed: Sequence[int] | int = 0,
) -> Growth:
    """Grow ``genome`` in ``room`` with the fast evaluator (:func:`evaluate_batch` grows many
    at once with :func:`growth_in_room`)."""
    return growth_in_room(problem, genome, room, seed=seed, stability_seed=stability_seed).run()


def growth_in_room(
    problem: Problem,
    genome: Genome,
    room: Room,
    *,
    seed: Sequence[int] | None = None,
    stability_seed: Sequence[int] | int = 0,
    worlds: SharedWorlds | None = None,
) -> GrowthRun:
    """The growth of ``genome`` in ``room``, not yet run: the one place where evolve calls
    the twin's fast evaluator. ``worlds``: shared by the growths of one room.

    Raises ConfigError: an event the evaluator cannot apply."""
    sc = problem.scenario
    if room.link_noise is not None:
        sc = replace(sc, link=replace(sc.link, noise=room.link_noise))
    return GrowthRun(
        sc,
        genome,
        max_modules=problem.budget,
        events=problem.events,
        environment=room.environment,
        noise=problem.noise,
        seed=seed,
        stability_seed=stability_seed,
        worlds=worlds,
    )


def final_free_leaf_R(structure: Structure, genome: Genome, problem: Problem) -> dict[str, float]:
    """R at the free leaves of a grown structure at its (noise-free) steady state."""
    return free_leaf_steady_state(structure, genome, problem.scenario.constants)


Grown = Callable[[int, int], Growth]
"""The growth of an evaluation's genome in its room ``k``, repeat ``rep`` (raises what the growth raised)."""


def evaluate(
    problem: Problem,
    values: Mapping[str, float],
    rooms: Sequence[Room] | None = None,
    generation: int = 0,
    grown: Grown | None = None,
) -> Evaluation:
    """Grow and score one genome in each room (default: the training rooms of
    ``generation``). Never raises: a failure is an :class:`Evaluation` with the worst fitness
    and the reason. ``grown``: the growths, grown already (by :func:`evaluate_batch`)."""
    if rooms is None:
        rooms = problem.training_rooms(generation)
    try:
        genome = problem.genome(values)
        names = list(dict.fromkeys([*problem.weights, *problem.measures]))
        per_room: list[float] = []
        shaped: list[float] = []
        room_values: dict[str, list[float]] = {n: [] for n in names}
        sums = dict.fromkeys(names, 0.0)
        ports: list[str] = []
        count = 0
        for k, room in enumerate(rooms):
            fits, shapes = [], []
            vsum = dict.fromkeys(names, 0.0)
            for rep in range(problem.repeats):
                g = (
                    grown(k, rep)
                    if grown is not None
                    else grow_in_room(
                        problem,
                        genome,
                        room,
                        seed=_noise_seed(problem.seed, generation, k, rep),
                        stability_seed=_stability_seed(problem.seed, k, rep),
                    )
                )
                if k == 0 and rep == 0:
                    ports = g.ports
                vals = evaluate_measures(g.structure, g.world, names, problem.target)
                f = fitness(vals, problem.weights)
                if not math.isfinite(f) or not all(math.isfinite(v) for v in vals.values()):
                    bad = ", ".join(f"{n} = {v}" for n, v in vals.items() if not math.isfinite(v))
                    return Evaluation(FAILED, error=f"objective not a finite number in room {room.label}: {bad}")
                fits.append(f)
                s = f
                if problem.shaping is not None:
                    term = SHAPING[problem.shaping]
                    R = final_free_leaf_R(g.structure, genome, problem)
                    s = f + problem.shaping_weight * term.score(term.function(g.structure, g.world, R, problem.target))
                shapes.append(s)
                for n in names:
                    sums[n] += vals[n]
                    vsum[n] += vals[n]
                count += 1
            per_room.append(statistics.fmean(fits))
            shaped.append(statistics.fmean(shapes))
            for n in names:
                room_values[n].append(vsum[n] / problem.repeats)
        agg = aggregate(per_room, problem.aggregate, problem.cvar)
        search = aggregate(shaped, problem.aggregate, problem.cvar)
        return Evaluation(agg, {n: sums[n] / count for n in names}, per_room, None, ports, search, room_values)
    except Exception as exc:  # a failed growth is a result, never a crash of the run
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return Evaluation(
            FAILED, error=f"{type(exc).__name__}: {exc} ({where.filename.rsplit('/', 1)[-1]}:{where.lineno})"
        )


def evaluate_batch(problem: Problem, batch: Batch) -> list[Evaluation]:
    """Every genome of ``batch`` in every room of it, in order: the one evaluator call per
    task. The growths of all genomes, rooms and repeats are stepped side by side
    (:func:`~vmcbraid.twin.grow.grow_together`), those of one room sharing their worlds while
    they braid the same modules (:class:`~vmcbraid.twin.grow.SharedWorlds`) and the snapshots'
    numbers (one stream per room and repeat); each genome is then scored as :func:`evaluate`
    scores it alone, with the same results."""
    rooms, gen = batch.rooms, batch.generation
    shared = [SharedWorlds() for _ in rooms]
    runs: list[GrowthRun] = []
    where: list[dict[tuple[int, int], int | Exception]] = []
    for values in batch.genomes:
        mine: dict[tuple[int, int], int | Exception] = {}
        try:
            genome = problem.genome(values)
        except Exception:
            genome = None  # evaluate() reports it
        for k, room in enumerate(rooms):
            for rep in range(problem.repeats if genome is not None else 0):
                try:
                    run = growth_in_room(
                        problem,
                        genome,  # type: ignore[arg-type]  # not None: no repeats without one
                        room,
                        seed=_noise_seed(problem.seed, gen, k, rep),
                        stability_seed=_stability_seed(problem.seed, k, rep),
                        worlds=shared[k],
                    )
                except Exception as exc:  # raised again where evaluate() asks for the growth
                    mine[k, rep] = exc
                else:
                    mine[k, rep] = len(runs)
                    runs.append(run)
        where.append(mine)
    growths = grow_together(runs)

    def grown_from(mine: dict[tuple[int, int], int | Exception]) -> Grown:
        def grown(k: int, rep: int) -> Growth:
            at = mine[k, rep]
            g = at if isinstance(at, Exception) else growths[at]
            if isinstance(g, Exception):
                raise g
            return g

        return grown

    return [evaluate(problem, v, rooms, gen, grown_from(mine)) for v, mine in zip(batch.genomes, where)]


def _extra(values: Mapping[str, float], searched: tuple[str, ...]) -> dict[str, float]:
    if len(values) == len(searched):
        return {}
    return {k: float(v) for k, v in values.items() if k in Genome.KEYS}


def _stability_seed(seed: int, room: int, repeat: int) -> list[int]:
    # the growth clock's snapshots: the same for every candidate and generation in a room
    return [seed, room, repeat]


def _noise_seed(seed: int, generation: int, room: int, repeat: int) -> list[int]:
    # the same for every candidate of a generation: candidates are compared on the same noise.
    # The growth clock's snapshots are seeded without the generation: without sensor noise an
    # evaluation is a function of the genome and the room alone.
    return [seed, generation, room, repeat]


def room_seeds(seed: int, stream: int, count: int, generation: int | None = None) -> list[int]:
    """The seeds of ``count`` rooms of a stream: :data:`TRAINING` (one set per generation)
    or :data:`HELDOUT`. Each is a 63-bit integer from numpy's ``SeedSequence`` of
    ``[seed, ROOM_STREAM, stream, (generation,) k]``: the streams never share a sequence."""
    head = [seed, ROOM_STREAM, stream] + ([] if generation is None else [generation])
    return [
        int(np.random.SeedSequence([*head, k]).generate_state(1, np.uint64)[0] >> np.uint64(1)) for k in range(count)
    ]


def draw_room(d: RoomDistribution, sc: Scenario, seed: int, label: str) -> Room:
    """The room that ``seed`` draws from the distribution."""
    env, noise = _draw_sequence(d, sc, np.random.default_rng(seed), 1)[0]
    return Room(label, seed, env, noise)


def _draw_sequence(
    d: RoomDistribution, sc: Scenario, rng: np.random.Generator, count: int
) -> list[tuple[Environment, float | None]]:
    """``count`` environments drawn one after the other from ``rng``: lamps, then shades,
    then the room light, the sun's date and the links' noise (each only when configured, so a
    config that varies only lamps and shades draws what it always drew)."""
    out = []
    base = sc.environment
    for _ in range(count):
        env = base  # a value: each draw gives a new one
        for lv in d.lamps:
            lamp = env.lamps[lv.id]
            moved = replace(lamp, position=_draw3(rng, lamp.position, lv.position))
            if lv.intensity is not None:
                moved = replace(moved, intensity=_draw(rng, lv.intensity))
            env = env.with_lamp(moved)
        for sv in d.shades:
            shade = env.shades[sv.id]
            moved_shade = replace(shade, center=_draw3(rng, shade.center, sv.center))
            if sv.opacity is not None:
                moved_shade = replace(moved_shade, opacity=_draw(rng, sv.opacity))
            env = env.with_shade(moved_shade)
        if d.ambient is not None:
            env = replace(env, ambient=_draw(rng, d.ambient))
        if d.sun_days is not None and env.sun is not None:
            days = round(_draw(rng, d.sun_days))
            env = replace(env, sun=replace(env.sun, date=env.sun.date + _dt.timedelta(days=days)))
        noise = _draw(rng, d.link_noise) if d.link_noise is not None else None
        out.append((env, noise))
    return out


def environment_variants(cfg: EvolveConfig) -> list[Environment]:
    """The ``variants.count`` environments drawn once from the run's seed (``draw = "once"``)."""
    rng = np.random.default_rng([cfg.seed, ROOM_STREAM])
    return [env for env, _ in _draw_sequence(cfg.rooms, cfg.scenario, rng, cfg.variants)]


def _draw(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r.low, r.high)) if r.high > r.low else r.low


def _draw3(rng: np.random.Generator, value: Any, ranges: tuple[Range | None, ...]) -> tuple[float, float, float]:
    x, y, z = (float(v) if r is None else _draw(rng, r) for v, r in zip(value, ranges))
    return x, y, z
