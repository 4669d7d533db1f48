"""The evolution config file (``format = "vmcbraid.evolve"``, ``version = 1``).

Checked completely when it is loaded, like every vmcbraid file: unknown keys, wrong types,
values out of range, unknown objectives, lamps or shades, bounds outside the genome's own
validation ranges — each is one :class:`~vmcbraid.model.ConfigError` naming the file, the
line and the key (``optimiser.bounds.beta``). The format is documented in ``docs/evolve.md``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..files import load_genome, read_text
from ..model import ConfigError, Genome
from ..model.genome import parameter_range
from ..model.tomldoc import check_format, parse_toml, require_number
from ..twin.scenario import Scenario, load_scenario
from .objectives import OBJECTIVES

EVOLVE_FORMAT_VERSION = 1
AGGREGATES = ("mean", "worst")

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
    variants: int
    aggregate: str
    lamps: list[LampVariation]
    shades: list[ShadeVariation]
    generations: int
    population: int | None
    sigma0: float
    start: Genome
    start_name: str
    fixed: dict[str, float]
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def searched(self) -> tuple[str, ...]:
        """The genome parameters the search varies (in the genome's key order)."""
        return tuple(k for k in Genome.KEYS if k not in self.fixed)

    def fingerprint(self) -> str:
        """What makes two runs the same run: everything but ``optimiser.generations`` (so a
        finished run can be extended), including the environment file's text."""
        doc = parse_toml(self.text, self.source)
        doc.get("optimiser", {}).pop("generations", None)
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


def parse_evolve_config(text: str, source: str = "evolve", base_dir: str | os.PathLike[str] | None = None) -> EvolveConfig:
    """Parse and check config text (see :func:`load_evolve_config`)."""
    doc = parse_toml(text, source)
    check_format(doc, "evolve", (EVOLVE_FORMAT_VERSION,), source)
    r = _Reader(source, text)
    base = Path(base_dir) if base_dir is not None else Path(".")
    r.only(doc, "", {"format", "version", "name", "description", "seed", "environment", "evaluation", "objective",
                     "variants", "optimiser"})
    name = r.string(doc, "name", "", default=Path(source).stem)
    description = r.string(doc, "description", "", default="")
    seed = r.integer(doc, "seed", "", default=1, low=0)
    env_name = r.string(doc, "environment", "")
    env_path = Path(env_name)
    if not env_path.is_absolute():
        env_path = base / env_path
    scenario = load_scenario(env_path)

    ev = r.table(doc, "evaluation")
    r.only(ev, "evaluation", {"budget", "events", "repeats", "noise"})
    budget = r.integer(ev, "budget", "evaluation", low=1)
    if budget < len(scenario.modules):
        raise r.err(f"the environment starts with {len(scenario.modules)} modules; the budget must be at least that",
                    "evaluation", "budget")
    events = r.boolean(ev, "events", "evaluation", default=True)
    repeats = r.integer(ev, "repeats", "evaluation", default=1, low=1)
    noise = r.number(ev, "noise", "evaluation", default=0.0, low=0.0, high=0.5)

    ob = r.table(doc, "objective")
    r.only(ob, "objective", {"weights", "target"})
    wt = r.table(ob, "weights", "objective")
    if not wt:
        raise r.err(f"missing key; give at least one objective weight, from {', '.join(OBJECTIVES)}", "objective", "weights")
    weights: dict[str, float] = {}
    for k, v in wt.items():
        if k not in OBJECTIVES:
            raise r.err(f"unknown objective; expected one of {', '.join(OBJECTIVES)}", "objective.weights", k)
        weights[k] = r.number(wt, k, "objective.weights")
    target = None
    if "target" in ob:
        target = r.vector(ob, "target", "objective", 3)
    if any(OBJECTIVES[k].needs_target for k in weights) and target is None:
        raise r.err("missing key; the reach objective needs target = [x, y, z] (metres)", "objective", "target")

    va = r.table(doc, "variants")
    r.only(va, "variants", {"count", "aggregate", "lamp", "shade"})
    variants = r.integer(va, "count", "variants", default=0, low=0)
    aggregate = r.string(va, "aggregate", "variants", default="mean")
    if aggregate not in AGGREGATES:
        raise r.err(f"expected one of {', '.join(AGGREGATES)}, found {aggregate!r}", "variants", "aggregate")
    lamps = [_lamp(d, i, r, scenario) for i, d in enumerate(r.array(va, "lamp", "variants"))]
    shades = [_shade(d, i, r, scenario) for i, d in enumerate(r.array(va, "shade", "variants"))]

    op = r.table(doc, "optimiser")
    r.only(op, "optimiser", {"generations", "population", "sigma0", "start", "fixed", "bounds"})
    generations = r.integer(op, "generations", "optimiser", low=1)
    population = r.integer(op, "population", "optimiser", low=2) if "population" in op else None
    sigma0 = r.number(op, "sigma0", "optimiser", default=0.3, low=0.0, high=1.0, low_open=True)
    start_name = r.string(op, "start", "optimiser", default="paper")
    if start_name == "paper":
        start = Genome.PAPER
    else:
        sp = Path(start_name)
        start = load_genome(sp if sp.is_absolute() else base / sp)
    fx = r.table(op, "fixed", "optimiser")
    fixed: dict[str, float] = {}
    for k in fx:
        if k not in Genome.KEYS:
            raise r.err(f"not a genome parameter; expected one of {', '.join(Genome.KEYS)}", "optimiser.fixed", k)
        fixed[k] = r.number(fx, k, "optimiser.fixed", **_validation(k))
    bd = r.table(op, "bounds", "optimiser")
    bounds: dict[str, tuple[float, float]] = {}
    for k in Genome.KEYS:
        if k not in fixed:
            bounds[k] = DEFAULT_SEARCH[k]
    for k, v in bd.items():
        if k not in Genome.KEYS:
            raise r.err(f"not a genome parameter; expected one of {', '.join(Genome.KEYS)}", "optimiser.bounds", k)
        if k in fixed:
            raise r.err(f"{k} is fixed in [optimiser.fixed]; a fixed parameter has no bounds", "optimiser.bounds", k)
        lo, hi = r.pair(bd, k, "optimiser.bounds")
        low, high, low_open, high_open = parameter_range(k)
        rng = _range_words(k)
        if (low is not None and (lo <= low if low_open else lo < low)) or (high is not None and (hi >= high if high_open else hi > high)):
            raise r.err(f"[{lo:g}, {hi:g}] leaves the genome's range for {k} ({rng})", "optimiser.bounds", k)
        bounds[k] = (lo, hi)
    cfg = EvolveConfig(source, text, name, description, seed, env_path, scenario, budget, events, repeats, noise,
                       weights, target, variants, aggregate, lamps, shades, generations, population, sigma0, start,
                       start_name, fixed, bounds)
    if len(cfg.searched) < 2:
        raise r.err(f"CMA-ES searches at least 2 parameters; {len(cfg.searched)} left after [optimiser.fixed]",
                    "optimiser", "fixed")
    return cfg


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


def _lamp(d: Any, i: int, r: "_Reader", sc: Scenario) -> LampVariation:
    path = f"variants.lamp[{i}]"
    if not isinstance(d, Mapping):
        raise r.err("expected a table", path, None, index=("variants.lamp", i))
    r.only(d, path, {"id", "position", "intensity"}, index=("variants.lamp", i))
    lid = r.string(d, "id", path, index=("variants.lamp", i))
    if lid not in sc.environment.lamps:
        known = ", ".join(sc.environment.lamps) or "none"
        raise r.err(f"unknown lamp {lid!r}; the environment's lamps: {known}", path, "id", index=("variants.lamp", i))
    pos = r.ranges(d, "position", path, 3, index=("variants.lamp", i)) if "position" in d else (None, None, None)
    inten = r.range(d, "intensity", path, low=0.0, index=("variants.lamp", i)) if "intensity" in d else None
    return LampVariation(lid, pos, inten)  # type: ignore[arg-type]


def _shade(d: Any, i: int, r: "_Reader", sc: Scenario) -> ShadeVariation:
    path = f"variants.shade[{i}]"
    if not isinstance(d, Mapping):
        raise r.err("expected a table", path, None, index=("variants.shade", i))
    r.only(d, path, {"id", "center", "opacity"}, index=("variants.shade", i))
    sid = r.string(d, "id", path, index=("variants.shade", i))
    if sid not in sc.environment.shades:
        known = ", ".join(sc.environment.shades) or "none"
        raise r.err(f"unknown shade {sid!r}; the environment's shades: {known}", path, "id", index=("variants.shade", i))
    center = r.ranges(d, "center", path, 3, index=("variants.shade", i)) if "center" in d else (None, None, None)
    opacity = r.range(d, "opacity", path, low=0.0, high=1.0, index=("variants.shade", i)) if "opacity" in d else None
    return ShadeVariation(sid, center, opacity)  # type: ignore[arg-type]


class _Reader:
    """Typed access to the document with errors that name the file, line and dotted key."""

    def __init__(self, source: str, text: str) -> None:
        self.source = source
        self.text = text
        self.lines = text.splitlines()

    def line(self, table: str, key: str | None, index: tuple[str, int] | None = None) -> int | None:
        """The line of ``key`` inside ``[table]`` (or the ``index``-th ``[[array]]``)."""
        if index is not None:
            header = re.compile(r"^\s*\[\[\s*" + re.escape(index[0]) + r"\s*\]\]")
            starts = [i for i, ln in enumerate(self.lines) if header.match(ln)]
            if index[1] >= len(starts):
                return None
            start = starts[index[1]]
        elif table:
            header = re.compile(r"^\s*\[\s*" + re.escape(table) + r"\s*\]")
            start = next((i for i, ln in enumerate(self.lines) if header.match(ln)), None)  # type: ignore[assignment]
            if start is None:
                # an inline or dotted table: look for its last part as a key
                return self._find(0, len(self.lines), key or table.split(".")[-1]) if key else None
        else:
            start = -1
        stop = next((i for i in range(start + 1, len(self.lines)) if re.match(r"^\s*\[", self.lines[i])), len(self.lines))
        if key is None:
            return start + 1
        found = self._find(start + 1, stop, key)
        return found if found is not None else (start + 1 if start >= 0 else None)

    def _find(self, lo: int, hi: int, key: str) -> int | None:
        pattern = re.compile(r"^\s*(\w+\s*=\s*\{.*)?\b" + re.escape(key) + r"\s*=")
        for i in range(max(lo, 0), hi):
            if pattern.match(self.lines[i]):
                return i + 1
        return None

    def err(self, message: str, table: str, key: str | None, index: tuple[str, int] | None = None) -> ConfigError:
        full = ".".join(x for x in (table, key) if x)
        return ConfigError(message, source=self.source, key=full or None, line=self.line(table, key, index))

    def only(self, d: Mapping[str, Any], table: str, allowed: set[str], index: tuple[str, int] | None = None) -> None:
        for k in d:
            if k not in allowed:
                raise self.err(f"unknown key; expected one of {', '.join(sorted(allowed))}", table, k, index)

    def table(self, d: Mapping[str, Any], key: str, table: str = "") -> Mapping[str, Any]:
        v = d.get(key, {})
        if not isinstance(v, Mapping):
            raise self.err(f"expected a table, found {type(v).__name__} {v!r}", table, key)
        return v

    def array(self, d: Mapping[str, Any], key: str, table: str) -> list[Any]:
        v = d.get(key, [])
        if not isinstance(v, list):
            raise self.err(f"expected [[{table}.{key}]] tables", table, key)
        return v

    def number(self, d: Mapping[str, Any], key: str, table: str, default: float | None = None,
               index: tuple[str, int] | None = None, **rng: Any) -> float:
        if key not in d:
            if default is None:
                raise self.err("missing key; expected a number", table, key, index)
            return default
        return require_number(d[key], key=".".join(x for x in (table, key) if x), source=self.source,
                              line=self.line(table, key, index), **rng)

    def integer(self, d: Mapping[str, Any], key: str, table: str, default: int | None = None, low: int | None = None) -> int:
        if key not in d:
            if default is None:
                raise self.err("missing key; expected an integer", table, key)
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(f"expected an integer, found {v!r}", table, key)
        if low is not None and v < low:
            raise self.err(f"expected an integer >= {low}, found {v}", table, key)
        return v

    def string(self, d: Mapping[str, Any], key: str, table: str, default: str | None = None,
               index: tuple[str, int] | None = None) -> str:
        if key not in d:
            if default is None:
                raise self.err("missing key; expected a string", table, key, index)
            return default
        v = d[key]
        if not isinstance(v, str):
            raise self.err(f"expected a string, found {v!r}", table, key, index)
        return v

    def boolean(self, d: Mapping[str, Any], key: str, table: str, default: bool) -> bool:
        if key not in d:
            return default
        v = d[key]
        if not isinstance(v, bool):
            raise self.err(f"expected true or false, found {v!r}", table, key)
        return v

    def vector(self, d: Mapping[str, Any], key: str, table: str, n: int) -> tuple[float, ...]:
        v = d[key]
        if not isinstance(v, list) or len(v) != n or not all(_finite(x) for x in v):
            raise self.err(f"expected a list of {n} finite numbers, found {v!r}", table, key)
        return tuple(float(x) for x in v)

    def pair(self, d: Mapping[str, Any], key: str, table: str) -> tuple[float, float]:
        v = d[key]
        if not isinstance(v, list) or len(v) != 2 or not all(_finite(x) for x in v) or not float(v[0]) < float(v[1]):
            raise self.err(f"expected [low, high] with low < high, found {v!r}", table, key)
        return float(v[0]), float(v[1])

    def range(self, d: Mapping[str, Any], key: str, table: str, low: float | None = None, high: float | None = None,
              index: tuple[str, int] | None = None) -> Range:
        v = d[key]
        r = _as_range(v)
        if r is None or (low is not None and r.low < low) or (high is not None and r.high > high):
            lim = "" if low is None else f" within [{low:g}, {'inf' if high is None else f'{high:g}'}]"
            raise self.err(f"expected a number or [low, high] with low <= high{lim}, found {v!r}", table, key, index)
        return r

    def ranges(self, d: Mapping[str, Any], key: str, table: str, n: int,
               index: tuple[str, int] | None = None) -> tuple[Range | None, ...]:
        v = d[key]
        msg = (f"expected {n} items, one per coordinate, each a number (fixed), [low, high] (drawn at random) "
               f"or \"keep\", found {v!r}")
        if not isinstance(v, list) or len(v) != n:
            raise self.err(msg, table, key, index)
        out: list[Range | None] = []
        for x in v:
            if x == "keep":
                out.append(None)
                continue
            r = _as_range(x)
            if r is None:
                raise self.err(msg, table, key, index)
            out.append(r)
        return tuple(out)


def _finite(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(float(x))


def _as_range(v: Any) -> Range | None:
    if _finite(v):
        return Range(float(v), float(v))
    if isinstance(v, list) and len(v) == 2 and all(_finite(x) for x in v) and float(v[0]) <= float(v[1]):
        return Range(float(v[0]), float(v[1]))
    return None
