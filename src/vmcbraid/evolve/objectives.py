"""Objectives: named, pure functions of a grown structure and its world.

Each objective reads only the structure (what is plugged into what) and the twin's
:class:`~vmcbraid.twin.world.World` (where every module is, the light at every leaf) at the
end of a growth. The **tips** are the free leaves (no module braided on): where the plant is
still growing.

=====================  ======================================================  =========
name                   value                                                   better
=====================  ======================================================  =========
``light``              sum of the tips' light λ (calibrated units)             higher
``light_per_module``   ``light`` divided by the number of modules              higher
``height``             height of the highest tip above the floor (m)           higher
``reach``              distance from the nearest tip to the target point (m)   lower
``spread``             largest horizontal distance between two tips (m)        higher
=====================  ======================================================  =========

The **fitness** of a growth is ``Σ weight × score`` over the configured objectives, where an
objective's score is its value when higher is better and minus its value when lower is
better (``reach``): the fitness is always maximised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..model import Structure
from ..twin.world import World


@dataclass(frozen=True, slots=True)
class Objective:
    """One objective.

    Attributes:
        name: its key in the config file.
        unit: of its value.
        higher_is_better: the score is the value (True) or minus the value (False).
        needs_target: it needs ``[objective] target``.
        description: one line for docs and ``--help``.
    """

    name: str
    unit: str
    higher_is_better: bool
    needs_target: bool
    description: str
    function: Callable[[Structure, World, tuple[float, float, float] | None], float]

    def score(self, value: float) -> float:
        return value if self.higher_is_better else -value


def tips(structure: Structure, world: World) -> np.ndarray:
    """World positions of the free leaf tips, ``(k, 3)``."""
    pts = []
    for port in structure.free_leaves():
        pos, _ = world.leaf_frame(port.module, port.leaf)
        pts.append(pos)
    return np.array(pts, dtype=float).reshape(-1, 3)


def light(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """Sum of the tips' λ (each the mean of the leaf's 4 photoresistors, clamped to 1)."""
    index, lam, _ = world.leaf_values()
    return float(sum(lam[index[p.module], p.leaf - 1] for p in structure.free_leaves()))


def light_per_module(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """:func:`light` per module."""
    return light(structure, world) / max(1, len(structure))


def height(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """Height (z) of the highest tip, metres."""
    t = tips(structure, world)
    return float(t[:, 2].max()) if len(t) else math.nan


def reach(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """Distance from the nearest tip to ``target``, metres."""
    if target is None:
        raise ValueError("the reach objective needs a target point")
    t = tips(structure, world)
    if not len(t):
        return math.nan
    return float(np.linalg.norm(t - np.asarray(target, dtype=float), axis=1).min())


def spread(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """Largest horizontal (x, y) distance between two tips, metres."""
    t = tips(structure, world)[:, :2]
    if len(t) < 2:
        return 0.0
    d = t[:, None, :] - t[None, :, :]
    return float(np.sqrt((d * d).sum(axis=2)).max())


OBJECTIVES: dict[str, Objective] = {
    o.name: o
    for o in (
        Objective("light", "calibrated units", True, False, "sum of the tips' light", light),
        Objective("light_per_module", "calibrated units", True, False, "the tips' light per module", light_per_module),
        Objective("height", "m", True, False, "height of the highest tip", height),
        Objective("reach", "m", False, True, "distance from the nearest tip to the target (lower is better)", reach),
        Objective("spread", "m", True, False, "largest horizontal distance between two tips", spread),
    )
}


@dataclass(frozen=True, slots=True)
class Measure:
    """A quantity of a grown structure the quality-diversity map can sort genomes by (a
    descriptor): every objective's value, and the number of modules grown."""

    name: str
    unit: str
    description: str
    function: Callable[[Structure, World, tuple[float, float, float] | None], float]


def modules(structure: Structure, world: World, target: tuple[float, float, float] | None = None) -> float:
    """The number of modules at the end of the growth."""
    return float(len(structure))


MEASURES: dict[str, Measure] = {
    **{o.name: Measure(o.name, o.unit, o.description.split(" (")[0], o.function) for o in OBJECTIVES.values()},
    "modules": Measure("modules", "modules", "modules grown by the end (the budget or the scenario's end)", modules),
}


def evaluate_measures(
    structure: Structure, world: World, names: Sequence[str], target: tuple[float, float, float] | None = None
) -> dict[str, float]:
    """The values of the named measures (:data:`MEASURES`)."""
    return {n: MEASURES[n].function(structure, world, target) for n in names}


@dataclass(frozen=True, slots=True)
class Shaping:
    """A smooth companion term for the search (``[objective.shaping]``): it moves with the
    genome even while the growth decisions stay the same, so the search can climb between
    them. Only the search sees it; the reported fitness is the plain one.

    Attributes:
        name: its key in the config.
        unit: of its value.
        higher_is_better: the score is the value (True) or minus the value (False).
        needs_target: it needs ``[objective] target``.
        description: one line for the docs.
        function: of the grown structure, its world and the free leaves' R at the end.
    """

    name: str
    unit: str
    higher_is_better: bool
    needs_target: bool
    description: str
    function: Callable[[Structure, World, Mapping[str, float], tuple[float, float, float] | None], float]

    def score(self, value: float) -> float:
        return value if self.higher_is_better else -value


def front_distance(
    structure: Structure, world: World, R: Mapping[str, float], target: tuple[float, float, float] | None
) -> float:
    """The growth front's distance to the target: the tips' distances to it, weighted by
    each tip's share of the resource at the end (metres). The next module grows where the
    resource goes, so this says how near the plant's next growth would be."""
    if target is None:
        raise ValueError("the front shaping term needs a target point")
    ports = structure.free_leaves()
    if not ports:
        return math.nan
    w = np.array([max(0.0, float(R.get(str(p), 0.0))) for p in ports])
    t = tips(structure, world)
    d = np.linalg.norm(t - np.asarray(target, dtype=float), axis=1)
    total = float(w.sum())
    return float((w * d).sum() / total) if total > 0.0 else float(d.mean())


def margin(
    structure: Structure, world: World, R: Mapping[str, float], target: tuple[float, float, float] | None
) -> float:
    """The suggested leaf's lead at the end: its share of the free leaves' resource minus the
    runner-up's (0..1). A large lead is a decision that link and sensor noise cannot topple."""
    v = sorted((max(0.0, float(x)) for x in R.values()), reverse=True)
    total = sum(v)
    if len(v) < 2 or total <= 0.0:
        return 0.0
    return (v[0] - v[1]) / total


SHAPING: dict[str, Shaping] = {
    s.name: s
    for s in (
        Shaping(
            "front",
            "m",
            False,
            True,
            "the tips' distance to the target, weighted by their share of the resource (lower is better)",
            front_distance,
        ),
        Shaping(
            "margin",
            "share",
            True,
            False,
            "the suggested leaf's share minus the runner-up's at the end (higher is better)",
            margin,
        ),
    )
}


def quantity(name: str) -> str:
    """An objective's quantity, unit and direction in words: ``distance from the nearest tip
    to the target (reach, m, lower is better)``."""
    o = OBJECTIVES[name]
    return f"{o.description.split(' (')[0]} ({name}, {o.unit}, {'higher' if o.higher_is_better else 'lower'} is better)"


def evaluate_objectives(
    structure: Structure, world: World, names: Sequence[str], target: tuple[float, float, float] | None = None
) -> dict[str, float]:
    """The values of the named objectives (NaN where one cannot be computed)."""
    return {n: OBJECTIVES[n].function(structure, world, target) for n in names}


def fitness(values: Mapping[str, float], weights: Mapping[str, float]) -> float:
    """``Σ weight × score``; NaN when any weighted value is NaN or infinite."""
    total = 0.0
    for name, w in weights.items():
        v = values[name]
        if not math.isfinite(v):
            return math.nan
        total += w * OBJECTIVES[name].score(v)
    return total
