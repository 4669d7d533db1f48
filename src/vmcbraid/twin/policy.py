"""The growth policy: where, with which id and at which level a module is braided on.

One set of rules for both ways the twin grows a structure — the asynchronous twin
(:class:`vmcbraid.twin.engine.Twin`, which watches the modules' records) and the fast growth
evaluator (:mod:`vmcbraid.twin.grow`, which solves steady states) — so they can only differ in
*when* they see a ranking, never in what they do with it:

* **where**: :func:`candidates` — the free leaves a module may be braided on: none that holds
  a module (a crashed one too), none that a later event needs (:func:`reserved_ports`), none
  at ``max_depth``; :func:`keep_with_margin` — the hysteresis that keeps the current
  suggestion while another leaf beats it by no more than ``margin``;
* **with which id**: :func:`next_id` — the next free ``RPNn``, skipping the ids that
  ``add_module`` events name (:func:`event_ids`);
* **at which level**: :func:`child_level` — L0 → L1 → L2 along a branch, capped at ``max_level``;
* **whether at all**: :func:`may_grow` — auto-grow on, not before ``start_after``, below
  ``max_modules`` (:func:`within_budget`).

Pure: no clock (times are passed in), no I/O, no randomness.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Protocol

from ..model import ConfigError, Structure
from ..model.advisor import LeafRank
from ..model.structure import LEVELS, LeafPort
from .scenario import SUGGESTED, AutoGrow, Event, Scenario


def depth(structure: Structure, module: str) -> int:
    """Modules between ``module`` and a root along first parents (0 for a root)."""
    d = 0
    spec = structure.module(module)
    while spec.parents and d <= len(structure):
        spec = structure.module(spec.parents[0].module)
        d += 1
    return d


def event_ids(events: Iterable[Event]) -> frozenset[str]:
    """The module ids that ``add_module`` events name (auto-grow never takes them)."""
    return frozenset(e.params["id"] for e in events if e.action == "add_module")


class Taken(Protocol):
    """What :func:`next_id` needs of the modules there are: how many, and whether an id is one of
    them (a :class:`~vmcbraid.model.Structure`, a dict by id, a set of ids)."""

    def __len__(self) -> int: ...

    def __contains__(self, item: object, /) -> bool: ...


def next_id(taken: Taken, reserved: Collection[str] = ()) -> str:
    """The next free ``RPNn`` for auto-grow: from ``len(taken) + 1`` on, the first id that
    is neither in ``taken`` (the modules there are) nor ``reserved`` (:func:`event_ids`)."""
    n = len(taken) + 1
    while f"RPN{n}" in taken or f"RPN{n}" in reserved:
        n += 1
    return f"RPN{n}"


def child_level(parent_level: str, max_level: str) -> str:
    """The level of a module braided onto a module of ``parent_level``: one level up
    (L0 → L1 → L2), never above ``max_level``."""
    return LEVELS[min(LEVELS.index(parent_level) + 1, LEVELS.index(max_level))]


def replug_port(module: str, port: str | None, waiting: Sequence[str]) -> str:
    """Where a ``replug`` of ``module`` plugs it: ``port`` if given, else the first port it
    was unplugged from (``waiting``); a ConfigError when it has none to go back to."""
    port = port or (waiting[0] if waiting else None)
    if port is None:
        raise ConfigError(f"module {module!r} has not been unplugged: give the port to plug it into", key="port")
    return port


def event_ports(later: Iterable[Event]) -> frozenset[str]:
    """The leaf ports later events plug into by name: an ``add_module`` parent (not the
    suggested leaf) or a ``replug`` port."""
    ports: set[str] = set()
    for ev in later:
        if ev.action == "add_module" and list(ev.params["parent"]) != [SUGGESTED]:
            ports.update(ev.params["parent"])
        elif ev.action == "replug" and ev.params.get("port"):
            ports.add(ev.params["port"])
    return frozenset(ports)


def waiting_ports(later: Sequence[Event], unplugged: Mapping[str, Sequence[str]]) -> frozenset[str]:
    """The leaf ports unplugged modules wait at: those a module was pulled out of when a
    later ``replug`` of it gives no port (it goes back where it was)."""
    out: set[str] = set()
    for module, ports in unplugged.items():
        if ports and any(
            e.action == "replug" and e.params["module"] == module and not e.params.get("port") for e in later
        ):
            out.update(ports)
    return frozenset(out)


def reserved_ports(later: Sequence[Event], unplugged: Mapping[str, Sequence[str]] | None = None) -> frozenset[str]:
    """Leaves that neither auto-grow nor a suggested ``add_module`` may take, so that no later
    event finds its leaf taken: :func:`event_ports` and :func:`waiting_ports`."""
    ports = event_ports(later)
    return ports | waiting_ports(later, unplugged) if unplugged else ports


def candidates(
    ranking: Sequence[LeafRank],
    structure: Structure,
    reserved: Collection[str] = (),
    max_depth: int | None = None,
) -> list[LeafRank]:
    """The ranked free leaves a module may be braided on, best first: not ``reserved``, not a
    leaf that holds a module (the leaf of a crashed module is a free tip to its parent, but
    the module is still plugged in), and — with ``max_depth`` — only leaves of modules less
    than ``max_depth - 1`` modules from a root (the new module must stay within it)."""
    child_at = structure.child_at
    out = [r for r in ranking if r.port not in reserved and child_at(r.port) is None]
    if max_depth is not None:
        out = [r for r in out if depth(structure, LeafPort.parse(r.port).module) + 1 < max_depth]
    return out


def keep_with_margin(ranking: Sequence[LeafRank], current: str | None, margin: float) -> LeafRank | None:
    """The suggestion after a new ranking: the top leaf, unless ``current`` (the suggestion so
    far) is still ranked and the top beats its share by no more than ``margin`` — then the
    current one stays (near ties do not reset how long it has been the suggestion)."""
    if not ranking:
        return None
    top = ranking[0]
    if current is None or top.port == current:
        return top
    for r in ranking:
        if r.port == current:
            return r if top.share - r.share <= margin else top
    return top


def within_budget(autogrow: AutoGrow, modules: int) -> bool:
    """Whether auto-grow may still add a module to a structure of ``modules`` modules."""
    return modules < autogrow.max_modules


def may_grow(autogrow: AutoGrow, now: float, modules: int) -> bool:
    """Whether auto-grow may add a module now: it is enabled, ``now`` is not before
    ``start_after`` (seconds) and the structure is :func:`within_budget`."""
    return autogrow.enabled and now >= autogrow.start_after and within_budget(autogrow, modules)


def earliest_growth(autogrow: AutoGrow, t: float) -> float:
    """The first time at or after ``t`` (seconds) at which auto-grow may grow (``start_after``)."""
    return max(t, autogrow.start_after)


def autogrow_settings(scenario: Scenario, max_modules: int | None = None) -> AutoGrow:
    """The scenario's auto-grow settings, enabled, with ``max_modules`` if given."""
    ag = scenario.autogrow
    return replace(ag, enabled=True, max_modules=ag.max_modules if max_modules is None else max_modules)
