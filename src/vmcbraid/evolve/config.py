"""The evolution config file (``format = "vmcbraid.evolve"``, ``version = 1``).

Read through the project's one reader (:mod:`vmcbraid.model.reader`), so it gets every
file's checks: format and version, nesting depth, unknown keys in every table, types and
ranges; and here unknown objectives, lamps or shades and bounds outside the genome's own
validation ranges. Each problem is one :class:`~vmcbraid.model.ConfigError` naming the file,
the line of the key in its own table and the key (``optimiser.bounds.beta``,
``variants.lamp[1].intensity``). The format is documented in ``docs/evolve.md``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..files import load_genome, read_text
from ..model import Genome
from ..model.genome import parameter_range
from ..model.geometry import vec3
from ..model.ids import NAME_MAX_CHARS, NAME_RULE, is_name, name_from
from ..model.reader import REQUIRED, Table, check_interval, found, parse_toml, read_toml, short
from ..twin.scenario import LAMP_LIMIT, MAX_MODULES, SEED_LIMIT, SPACE_LIMIT, Scenario, load_scenario
from .objectives import MEASURES, OBJECTIVES, SHAPING

EVOLVE_FORMAT_VERSION = 1
AGGREGATES = ("mean", "worst", "cvar")
DRAWS = ("once", "generation")
DEFAULT_HELDOUT = 10
"""Held-out rooms when ``variants.heldout`` is not given and the rooms vary."""
MAX_DESCRIPTORS = 2
MAX_CELLS = 10_000
"""Most cells of a quality-diversity map (the product over its descriptors)."""
MAX_FRONT_OBJECTIVES = 3
TOP_KEYS = (
    "format",
    "version",
    "name",
    "description",
    "seed",
    "environment",
    "evaluation",
    "objective",
    "variants",
    "optimiser",
    "map",
    "front",
)
MAX_REPEATS = 1000
"""Most growths per genome and environment (``evaluation.repeats``)."""
MAX_VARIANTS = 1000
"""Most environments besides the scenario's own (``variants.count``), and most ``[[variants.lamp]]``
or ``[[variants.shade]]`` tables."""
MAX_GENERATIONS = 1_000_000
MAX_POPULATION = 10_000
WEIGHT_LIMIT = 1e6
"""Largest objective weight, either sign (the genome's weights have the same bound)."""
MIN_SIGMA0 = 1e-6
"""Smallest initial step (a fraction of each range): pycma stops at once below its ``tolx`` of
1e-11 and fails on steps near the smallest float (a negative variance, an assertion)."""
MAX_PATH = 4096
"""Longest file name ``environment`` or ``optimiser.start`` may give (Linux's PATH_MAX)."""

DEFAULT_SEARCH: dict[str, tuple[float, float]] = {
    "omega_c": (-1.0, 1.0),
    "omega_phi": (-1.0, 1.0),
    "omega_lambda": (-1.0, 1.0),
    "rho_c": (-1.0, 1.0),
    "rho_phi": (-1.0, 1.0),
    "rho_lambda": (-1.0, 1.0),
    "alpha": (0.05, 1.0),
    "beta": (0.25, 8.0),
}
"""Search bounds when the config gives none: the genome's validation ranges (α in (0, 1],
β > 0, the weights any finite number) cut to a finite box."""


@dataclass(frozen=True, slots=True)
class Range:
    """A closed interval ``[low, high]`` to draw a variant's value from (``low == high``: fixed)."""

    low: float
    high: float


@dataclass(frozen=True, slots=True)
class LampVariation:
    """How environment variants move and dim one lamp: a range per coordinate (None: as in
    the scenario) and for the intensity."""

    id: str
    position: tuple[Range | None, Range | None, Range | None]
    intensity: Range | None = None


@dataclass(frozen=True, slots=True)
class ShadeVariation:
    """How environment variants move one shade: a range per coordinate of its centre (None:
    as in the scenario) and for its opacity."""

    id: str
    center: tuple[Range | None, Range | None, Range | None]
    opacity: Range | None = None


@dataclass(frozen=True, slots=True)
class RoomDistribution:
    """How rooms vary (``[variants]``): what is drawn, how many rooms, how they are scored.

    Attributes:
        count: training rooms besides the scenario's own.
        draw: ``"once"`` (the same rooms for the whole run) or ``"generation"`` (drawn afresh
            for every generation, the same for every candidate of it).
        own: the scenario's own room is a training room too.
        aggregate, cvar: ``"mean"``, ``"worst"`` or ``"cvar"`` (the mean of the worst
            ``cvar`` fraction of the rooms).
        heldout: held-out rooms, never used by the search, reported like a test set.
        lamps, shades: how each listed lamp and shade moves.
        ambient: the room light's range (None: the scenario's).
        sun_days: days added to the sun's date (None: the scenario's date).
        link_noise: the links' noise (None: the scenario's ``[link] noise``).
    """

    count: int = 0
    draw: str = "once"
    own: bool = True
    aggregate: str = "mean"
    cvar: float = 0.25
    heldout: int = 0
    lamps: tuple[LampVariation, ...] = ()
    shades: tuple[ShadeVariation, ...] = ()
    ambient: Range | None = None
    sun_days: Range | None = None
    link_noise: Range | None = None

    @property
    def varies(self) -> bool:
        """Whether two rooms drawn from the distribution can differ."""
        return bool(self.lamps or self.shades) or any(
            r is not None for r in (self.ambient, self.sun_days, self.link_noise)
        )


@dataclass(frozen=True, slots=True)
class Descriptor:
    """One axis of the quality-diversity map: a measure of the grown structure, its range
    and its number of cells."""

    name: str
    low: float
    high: float
    cells: int


@dataclass(frozen=True, slots=True)
class MapSettings:
    """``[map]``: the archive's descriptors and pyribs' emitters.

    Attributes:
        descriptors: one or two axes.
        iterations: ask/tell rounds of the scheduler.
        emitters, batch: CMA-ES emitters and the genomes each asks per round.
        sigma0: the emitters' initial step, a fraction of each parameter's range.
        learning_rate, threshold_min: CMA-MAE's archive learning rate (1: CMA-ME, the
            archive keeps the best of each cell) and its lowest threshold.
    """

    descriptors: tuple[Descriptor, ...]
    iterations: int
    emitters: int
    batch: int
    sigma0: float
    learning_rate: float
    threshold_min: float | None


@dataclass(frozen=True, slots=True)
class FrontSettings:
    """``[front]``: the objectives traded off (each with its own direction) and NSGA-II's size."""

    objectives: tuple[str, ...]
    population: int
    generations: int


@dataclass(slots=True)
class EvolveConfig:
    """A parsed, checked evolution config. See ``docs/evolve.md`` for every key."""

    source: str
    text: str
    name: str
    description: str
    seed: int
    environment: Path
    scenario: Scenario
    budget: int
    events: bool
    repeats: int
    noise: float
    weights: dict[str, float]
    target: tuple[float, float, float] | None
    rooms: RoomDistribution
    generations: int
    population: int | None
    sigma0: float
    start: Genome
    start_name: str
    fixed: dict[str, float]
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    shaping: str | None = None
    shaping_weight: float = 0.0
    map: MapSettings | None = None
    front: FrontSettings | None = None

    @property
    def variants(self) -> int:
        """Training rooms besides the scenario's own (``variants.count``)."""
        return self.rooms.count

    @property
    def aggregate(self) -> str:
        return self.rooms.aggregate

    @property
    def lamps(self) -> tuple[LampVariation, ...]:
        return self.rooms.lamps

    @property
    def shades(self) -> tuple[ShadeVariation, ...]:
        return self.rooms.shades

    @property
    def searched(self) -> tuple[str, ...]:
        """The genome parameters the search varies (in the genome's key order)."""
        return tuple(k for k in Genome.KEYS if k not in self.fixed)

    def fingerprint(self, command: str = "run") -> str:
        """What makes two runs of ``command`` (``run``, ``map``, ``front``) the same run:
        everything they read but the length (``optimiser.generations``, ``map.iterations``,
        ``front.generations``: a finished run can be extended) and the held-out rooms
        (``variants.heldout``: they never change the search), including the environment
        file's text."""
        doc = parse_toml(self.text, self.source)
        doc.get("variants", {}).pop("heldout", None)
        opt = doc.get("optimiser", {})
        if command == "run":
            opt.pop("generations", None)
        else:  # the search space (start, fixed, bounds) counts, CMA-ES's own settings do not
            for k in ("generations", "population", "sigma0"):
                opt.pop(k, None)
        for other in ("map", "front"):
            if other != command:
                doc.pop(other, None)
        doc.get("map", {}).pop("iterations", None)
        doc.get("front", {}).pop("generations", None)
        data = {
            "config": doc,
            "scenario": hashlib.sha256((self.scenario.text or "").encode()).hexdigest(),
            "start": self.start.to_dict(),
        }
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def genome(self, values: Mapping[str, float]) -> Genome:
        """The genome with the searched parameters from ``values`` and the others fixed."""
        d = {**self.start.to_dict(), **self.fixed, **{k: float(values[k]) for k in self.searched}}
        return Genome(**d)


def load_evolve_config(path: str | os.PathLike[str]) -> EvolveConfig:
    """Read and check an evolution config; the environment path is relative to the file."""
    p = Path(path)
    return parse_evolve_config(read_text(p), str(p), base_dir=p.parent)


def parse_evolve_config(
    text: str, source: str = "evolve", base_dir: str | os.PathLike[str] | None = None
) -> EvolveConfig:
    """Parse and check config text (see :func:`load_evolve_config`)."""
    root = read_toml(text, source, "evolve", (EVOLVE_FORMAT_VERSION,)).root
    base = Path(base_dir) if base_dir is not None else Path(".")
    root.only(TOP_KEYS)
    name = root.text("name", name_from(Path(source).stem), max_len=NAME_MAX_CHARS * 4)
    if not is_name(name):
        raise root.error(f"expected a name of {NAME_RULE}, found {found(name)}", "name")
    description = root.text("description", "")
    seed = root.integer("seed", 1, low=0, high=SEED_LIMIT)
    scenario = _environment(root, base)

    ev = root.table("evaluation")
    ev.only({"budget", "events", "repeats", "noise"})
    budget = ev.integer("budget", low=1, high=MAX_MODULES)
    if budget < len(scenario.modules):
        raise ev.error(
            f"the environment starts with {len(scenario.modules)} modules; the budget must be at least that", "budget"
        )
    events = ev.boolean("events", True)
    repeats = ev.integer("repeats", 1, low=1, high=MAX_REPEATS)
    noise = ev.number("noise", 0.0, low=0.0, high=0.5)

    ob = root.table("objective")
    ob.only({"weights", "target", "shaping"})
    wt = ob.table("weights")
    if not wt and "front" not in root:
        raise ob.error(f"missing key; give at least one objective weight, from {', '.join(OBJECTIVES)}", "weights")
    weights: dict[str, float] = {}
    for k in wt:
        if k not in OBJECTIVES:
            raise wt.error(f"unknown objective {short(k)}; expected one of {', '.join(OBJECTIVES)}", k)
        weights[k] = wt.number(k, low=-WEIGHT_LIMIT, high=WEIGHT_LIMIT)
    target_xyz = ob.numbers(
        "target",
        3,
        None,
        low=-SPACE_LIMIT,
        high=SPACE_LIMIT,
        what=f"a list of 3 numbers [x, y, z] in [{-SPACE_LIMIT:g}, {SPACE_LIMIT:g}] (metres)",
    )
    target = None if target_xyz is None else vec3(target_xyz)
    if any(OBJECTIVES[k].needs_target for k in weights) and target is None:
        raise ob.error("missing key; the reach objective needs target = [x, y, z] (metres)", "target")
    shaping, shaping_weight = _shaping(ob, target)

    rooms = _rooms(root.table("variants"), scenario)
    mapping = _map(root, target) if "map" in root else None
    front = _front(root, target) if "front" in root else None

    op = root.table("optimiser")
    op.only({"generations", "population", "sigma0", "start", "fixed", "bounds"})
    # a config for `evolve map` or `evolve front` alone needs no CMA-ES length (0: `evolve run` refuses it)
    generations = op.integer("generations", 0 if (mapping or front) else REQUIRED, low=1, high=MAX_GENERATIONS)
    population = op.integer("population", None, low=2, high=MAX_POPULATION)
    sigma0 = op.number("sigma0", 0.3, low=MIN_SIGMA0, high=1.0)
    start_name = op.text("start", "paper", max_len=MAX_PATH, nonempty=True)
    start = Genome.PAPER if start_name == "paper" else _start_genome(op, start_name, base)
    fx = op.table("fixed")
    fixed: dict[str, float] = {}
    for k in fx:
        if k not in Genome.KEYS:
            raise fx.error(f"not a genome parameter; expected one of {', '.join(Genome.KEYS)}", k)
        fixed[k] = fx.number(k, **_validation(k))
    bd = op.table("bounds")
    bounds: dict[str, tuple[float, float]] = {k: DEFAULT_SEARCH[k] for k in Genome.KEYS if k not in fixed}
    for k in bd:
        if k not in Genome.KEYS:
            raise bd.error(f"not a genome parameter; expected one of {', '.join(Genome.KEYS)}", k)
        if k in fixed:
            raise bd.error(f"{k} is fixed in [optimiser.fixed]; a fixed parameter has no bounds", k)
        lo, hi = bd.interval(k, strict=True)
        low, high, low_open, high_open = parameter_range(k)
        if (low is not None and (lo <= low if low_open else lo < low)) or (
            high is not None and (hi >= high if high_open else hi > high)
        ):
            raise bd.error(f"[{lo:g}, {hi:g}] leaves the genome's range for {k} ({_range_words(k)})", k)
        bounds[k] = (lo, hi)
    cfg = EvolveConfig(
        source=source,
        text=text,
        name=name,
        description=description,
        seed=seed,
        environment=Path(scenario.source),
        scenario=scenario,
        budget=budget,
        events=events,
        repeats=repeats,
        noise=noise,
        weights=weights,
        target=target,
        rooms=rooms,
        generations=generations,
        population=population,
        sigma0=sigma0,
        start=start,
        start_name=start_name,
        fixed=fixed,
        bounds=bounds,
        shaping=shaping,
        shaping_weight=shaping_weight,
        map=mapping,
        front=front,
    )
    if len(cfg.searched) < 2:
        raise op.error(
            f"CMA-ES searches at least 2 parameters; {len(cfg.searched)} left after [optimiser.fixed]", "fixed"
        )
    return cfg


def _shaping(ob: Table, target: tuple[float, float, float] | None) -> tuple[str | None, float]:
    """``[objective.shaping]``: ``term`` (one of :data:`SHAPING`) and ``weight``."""
    if "shaping" not in ob:
        return None, 0.0
    t = ob.table("shaping")
    t.only({"term", "weight"})
    term = t.choice("term", tuple(SHAPING))
    weight = t.number("weight", low=0.0, high=WEIGHT_LIMIT, low_open=True)
    if SHAPING[term].needs_target and target is None:
        raise t.error(f"the {term} term needs [objective] target = [x, y, z] (metres)", "term")
    return term, weight


def _rooms(va: Table, scenario: Scenario) -> RoomDistribution:
    """``[variants]``: the distribution of rooms."""
    va.only(
        {"count", "draw", "own", "aggregate", "cvar", "heldout", "lamp", "shade", "ambient", "sun_days", "link_noise"}
    )
    count = va.integer("count", 0, low=0, high=MAX_VARIANTS)
    draw = va.choice("draw", DRAWS, "once")
    own = va.boolean("own", True)
    aggregate = va.choice("aggregate", AGGREGATES, "mean")
    if "cvar" in va and aggregate != "cvar":
        raise va.error('cvar is the fraction of worst rooms that aggregate = "cvar" averages; set aggregate', "cvar")
    cvar = va.number("cvar", 0.25, low=0.0, high=1.0, low_open=True)
    if not own and count == 0:
        raise va.error("no training room: own = false needs count >= 1", "own")
    lamps = tuple(_lamp(t, scenario) for t in va.tables("lamp", high=MAX_VARIANTS))
    shades = tuple(_shade(t, scenario) for t in va.tables("shade", high=MAX_VARIANTS))
    ambient = _range(va, "ambient", low=0.0, high=LAMP_LIMIT)
    sun_days = _range(va, "sun_days", low=-366.0, high=366.0)
    if sun_days is not None and scenario.environment.sun is None:
        raise va.error("the environment has no [environment.sun]; sun_days moves its date", "sun_days")
    link_noise = _range(va, "link_noise", low=0.0, high=0.5)
    d = RoomDistribution(count, draw, own, aggregate, cvar, 0, lamps, shades, ambient, sun_days, link_noise)
    heldout = va.integer("heldout", DEFAULT_HELDOUT if d.varies else 0, low=0, high=MAX_VARIANTS)
    if draw == "generation" and not d.varies:
        raise va.error("nothing varies between rooms: give [[variants.lamp]], [[variants.shade]], ambient, ...", "draw")
    return replace(d, heldout=heldout)


def _measure_names() -> str:
    return ", ".join(MEASURES)


def _map(root: Table, target: tuple[float, float, float] | None) -> MapSettings:
    """``[map]`` and its ``[[map.descriptor]]`` tables."""
    t = root.table("map")
    t.only({"descriptor", "iterations", "emitters", "batch", "sigma0", "learning_rate", "threshold_min"})
    descs = []
    for d in t.tables("descriptor", low=1, high=MAX_DESCRIPTORS, what="the map's axes"):
        d.only({"name", "range", "cells"})
        name = d.choice("name", tuple(MEASURES))
        if name == "reach" and target is None:
            raise d.error("the reach measure needs [objective] target = [x, y, z] (metres)", "name")
        lo, hi = d.interval("range", strict=True, low=-SPACE_LIMIT * 10, high=SPACE_LIMIT * 10)
        descs.append(Descriptor(name, lo, hi, d.integer("cells", low=1, high=MAX_CELLS)))
    if len({x.name for x in descs}) < len(descs):
        raise t.error("the map's descriptors must differ", "descriptor")
    total = math.prod(x.cells for x in descs)
    if total > MAX_CELLS:
        raise t.error(
            f"{total} cells; expected at most {MAX_CELLS} (the product of the descriptors' cells)", "descriptor"
        )
    lr = t.number("learning_rate", 1.0, low=0.0, high=1.0, low_open=True)
    thr = t.number("threshold_min", None, low=-WEIGHT_LIMIT, high=WEIGHT_LIMIT)
    if lr < 1.0 and thr is None:
        raise t.error(
            "CMA-MAE (learning_rate < 1) needs threshold_min: the lowest fitness a cell starts at", "threshold_min"
        )
    return MapSettings(
        tuple(descs),
        t.integer("iterations", low=1, high=MAX_GENERATIONS),
        t.integer("emitters", 2, low=1, high=100),
        t.integer("batch", 8, low=2, high=MAX_POPULATION),
        t.number("sigma0", 0.2, low=0.0, high=1.0, low_open=True),
        lr,
        thr,
    )


def _front(root: Table, target: tuple[float, float, float] | None) -> FrontSettings:
    """``[front]``: the objectives NSGA-II trades off."""
    t = root.table("front")
    t.only({"objectives", "population", "generations"})
    names = t.strings("objectives", max_items=MAX_FRONT_OBJECTIVES, what="objective names")
    for n in names:
        if n not in OBJECTIVES:
            raise t.error(f"unknown objective {short(n)}; expected {', '.join(OBJECTIVES)}", "objectives")
    if len(names) < 2 or len(set(names)) < len(names):
        raise t.error(f"expected 2 or 3 different objectives, found {names}", "objectives")
    if "reach" in names and target is None:
        raise t.error("the reach objective needs [objective] target = [x, y, z] (metres)", "objectives")
    return FrontSettings(
        tuple(names),
        t.integer("population", 16, low=4, high=MAX_POPULATION),
        t.integer("generations", low=1, high=MAX_GENERATIONS),
    )


def _validation(key: str) -> dict[str, Any]:
    low, high, low_open, high_open = parameter_range(key)
    out: dict[str, Any] = {}
    if low is not None:
        out["low"], out["low_open"] = low, low_open
    if high is not None:
        out["high"], out["high_open"] = high, high_open
    return out


def _range_words(key: str) -> str:
    low, high, low_open, high_open = parameter_range(key)
    if low is None and high is None:
        return "any finite number"
    if high is None:
        return f"{'>' if low_open else '>='} {low:g}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _lamp(t: Table, sc: Scenario) -> LampVariation:
    t.only({"id", "position", "intensity"})
    lid = t.text("id", max_len=200)
    if lid not in sc.environment.lamps:
        known = ", ".join(sc.environment.lamps) or "none"
        raise t.error(f"unknown lamp {short(lid)}; the environment's lamps: {known}", "id")
    return LampVariation(lid, _coordinates(t, "position"), _range(t, "intensity", low=0.0, high=LAMP_LIMIT))


def _shade(t: Table, sc: Scenario) -> ShadeVariation:
    t.only({"id", "center", "opacity"})
    sid = t.text("id", max_len=200)
    if sid not in sc.environment.shades:
        known = ", ".join(sc.environment.shades) or "none"
        raise t.error(f"unknown shade {short(sid)}; the environment's shades: {known}", "id")
    return ShadeVariation(sid, _coordinates(t, "center"), _range(t, "opacity", low=0.0, high=1.0))


def _range(t: Table, k: str, low: float | None = None, high: float | None = None) -> Range | None:
    """A value drawn per variant: one number (fixed) or ``[low, high]``; None when absent."""
    if k not in t:
        return None
    return Range(*t.interval(k, low=low, high=high, single=True))


_COORDINATE = (
    f"a number (fixed), [low, high] with low <= high (drawn at random), in [{-SPACE_LIMIT:g}, {SPACE_LIMIT:g}] metres, "
    'or "keep"'
)


def _coordinates(t: Table, k: str) -> tuple[Range | None, Range | None, Range | None]:
    """Three coordinates, each :func:`_range`'s value or ``"keep"`` (as in the scenario)."""
    if k not in t:
        return (None, None, None)
    v = t.get(k)
    if not isinstance(v, list) or len(v) != 3:
        raise t.error(f"expected 3 items, one per coordinate (x, y, z), each {_COORDINATE}, found {found(v)}", k)
    out: list[Range | None] = []
    for i, x in enumerate(v):
        if x == "keep":
            out.append(None)
            continue
        out.append(
            Range(
                *check_interval(
                    x,
                    single=True,
                    what=_COORDINATE,
                    low=-SPACE_LIMIT,
                    high=SPACE_LIMIT,
                    fail=lambda m, i=i: t.error(f"{m} (item {i + 1} of 3, the {'xyz'[i]} coordinate)", k),
                )
            )
        )
    return out[0], out[1], out[2]


def _referenced(t: Table, k: str, name: str, base: Path, what: str) -> Path | None:
    """The file key ``k`` names (relative to the config's folder), or None when there is none;
    a folder is an error at the key. What the file holds is checked by its own reader."""
    path = Path(name)
    if not path.is_absolute():
        path = base / path
    try:
        folder = path.is_dir()
        exists = folder or path.exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return None
    if folder:
        raise t.error(f"{short(str(path), 200)} is a folder; expected {what}", k)
    return path if exists else None


def _environment(root: Table, base: Path) -> Scenario:
    """The scenario ``environment`` names: a file (relative to the config's folder), or else
    the name of a built-in scenario (``vmcbraid twin list``)."""
    from ..twin.builtin import builtin_scenario_names, load_builtin_scenario

    name = root.text("environment", max_len=MAX_PATH, nonempty=True)
    names = builtin_scenario_names()
    expected = f"a scenario file (relative to this file) or one of {', '.join(names) or 'none'} (vmcbraid twin list)"
    path = _referenced(root, "environment", name, base, expected)
    if path is not None:
        return load_scenario(path)
    if name in names:
        return load_builtin_scenario(name)
    raise root.error(
        f"no scenario file {short(str(base / name), 200)} and no built-in scenario {short(name)}; expected {expected}",
        "environment",
    )


def _start_genome(op: Table, name: str, base: Path) -> Genome:
    """The genome file ``optimiser.start`` names (relative to the config's folder)."""
    expected = '"paper" or a genome file (relative to this file)'
    path = _referenced(op, "start", name, base, expected)
    if path is None:
        raise op.error(f"no genome file {short(str(base / name), 200)}; expected {expected}", "start")
    return load_genome(path)
