"""A story told again: its world over time without running a node, and its re-enactment.

* :func:`story_epochs` walks a scenario's events with nothing but a
  :class:`~vmcbraid.twin.world.World` — modules placed as the twin places them, world events
  run by the twin's own event table (:data:`vmcbraid.twin.events.EVENTS`) — and returns the
  stretches of time during which the world stands still: what the light fit predicts the
  photoresistors from.
* :func:`reenact` runs the scenario in the twin (fast wiring, the node code of every module)
  and keeps every record in memory, as :class:`~vmcbraid.calibrate.recording.ModuleTrack`\\ s
  like a recording's, plus the growths and phases the gap needs.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from ..model import ConfigError
from ..model.geometry import Placement, vec3
from ..telemetry.schema import IterationRecord
from ..twin.engine import Twin
from ..twin.events import EVENTS
from ..twin.scenario import Scenario
from ..twin.world import Environment, World
from .recording import ModuleTrack, track_of

WORLD_CHANGES = frozenset(
    {"add_module", "remove_module", "tilt", "lamp", "remove_lamp", "shade", "remove_shade", "ambient"}
)
"""The events after which the photoresistors see another world."""
_LAMP_KEYS = ("position", "direction", "intensity", "beam_width", "on")


class _WorldOnly:
    """What a world event's ``run`` needs of a twin: its world, and a check of module ids."""

    def __init__(self, world: World) -> None:
        self.world = world

    def known(self, module: str) -> str:
        if module not in self.world.placements:
            raise ConfigError(f"unknown module {module!r}", key="module")
        return module


@dataclass(slots=True)
class Epoch:
    """A stretch of the story during which the world stands still.

    Attributes:
        start, end: run time (seconds).
        placements: every module's placement then (values).
        environment: the room then (a value; events applied).
        set_by_events: what events have set by then, so that the scenario's own value no longer
            holds: ``"ambient"``, and per lamp id the keys an event gave (``lamp.left`` ->
            ``{"position"}``); a lamp added by an event has all of them.
    """

    start: float
    end: float
    placements: dict[str, Placement]
    environment: Environment
    set_by_events: dict[str, set[str]] = field(default_factory=dict)


def story_epochs(sc: Scenario) -> list[Epoch]:
    """The stretches of ``sc`` between two changes of its world, in order (see the module docstring).

    Raises:
        ConfigError: an ``add_module`` at the suggested leaf: only a run knows where it went.
    """
    world = World(sc.environment, sc.self_shading)
    for d in sc.modules:
        world.place(_placement(d.id, d.level, d.parents, d.position, d.lean, d.lean_azimuth, d.turn))
    shim = _WorldOnly(world)
    set_by: dict[str, set[str]] = {}
    out: list[Epoch] = []
    t0 = 0.0

    def close(t: float) -> None:
        if t > t0 or not out:
            out.append(Epoch(t0, t, dict(world.placements), world.environment, copy.deepcopy(set_by)))

    for ev in sc.events:
        if ev.action not in WORLD_CHANGES:
            continue
        if ev.at > t0:
            close(ev.at)
            t0 = ev.at
        p = ev.params
        if ev.action == "add_module":
            if p["parent"] == ["suggested"]:
                raise sc.error(
                    "a story for fitting braids each module onto a named leaf; 'suggested' is known only in a run",
                    "parent",
                    ev.index,
                )
            world.place(
                _placement(
                    p["id"],
                    p["level"],
                    p["parent"],
                    tuple(p.get("position", (0.0, 0.0, 0.0))),
                    p.get("lean", 0.0),
                    p.get("lean_azimuth", 180.0),
                    p.get("turn", 0.0),
                )
            )
        elif ev.action == "remove_module":
            world.remove(p["module"])
        else:
            EVENTS[ev.action].run(shim, ev)  # type: ignore[arg-type]  # a world event: it uses only .world and .known
            if ev.action == "ambient":
                set_by.setdefault("ambient", set()).add("value")
            elif ev.action == "lamp":
                known = p["id"] in sc.environment.lamps
                set_by.setdefault(f"lamp.{p['id']}", set()).update(
                    [k for k in _LAMP_KEYS if k in p] if known else _LAMP_KEYS
                )
    close(sc.duration)
    out = [e for e in out if e.end > e.start]
    return out


def _placement(
    mid: str,
    level: str,
    parents: Sequence[str],
    position: tuple[float, ...],
    lean: float,
    azimuth: float,
    turn: float,
) -> Placement:
    """The twin's placement of a module (its first parent's leaf is its mount)."""
    mount = None
    if parents:
        pm, _, leaf = parents[0].rpartition("-")
        mount = (pm, int(leaf))
    return Placement(mid, level, mount, vec3(position), lean, azimuth, turn)


@dataclass(slots=True)
class Reenactment:
    """One run of a story in the twin, kept in memory.

    Attributes:
        scenario: what ran.
        tracks: per module, its records (as a recording's).
        growths: ``(time of the first record, module, leaf port)`` of each module braided on after the start.
        marks: ``(time, label)`` of each event (its label, else its action): the phases.
        end: the run's end (seconds).
    """

    scenario: Scenario
    tracks: dict[str, ModuleTrack]
    growths: list[tuple[float, str, str]]
    marks: list[tuple[float, str]]
    end: float


def reenact(sc: Scenario, seed: int | None = None) -> Reenactment:
    """Run ``sc`` (fast wiring; ``seed`` instead of its own) and keep its records."""
    if seed is not None:
        sc = replace(sc, seed=seed)
    sc = replace(sc, wiring="fast")
    records: dict[str, list[IterationRecord]] = {}

    def keep(rec: IterationRecord) -> None:
        records.setdefault(rec.module, []).append(rec)

    tw = Twin(sc, on_record=keep)
    try:
        tw.run()
        if not tw.finished:
            tw.finish()
        added: list[tuple[str, str]] = [(m, p) for _, m, p in tw.grown]
        marks = []
        for ph in tw.phases:
            marks.append((ph.at, ph.label or ph.action))
            if ph.action == "add_module" and "module" in ph.result:
                port = ph.result["port"]
                added.append((ph.result["module"], port if isinstance(port, str) else port[0]))
    finally:
        tw.close()
    tracks = {
        m: track_of(m, f"re-enactment of {sc.name}", rs, list(range(1, len(rs) + 1)), None) for m, rs in records.items()
    }
    growths = sorted((tracks[m].first, m, p) for m, p in added if m in tracks)
    return Reenactment(sc, tracks, growths, sorted(marks), sc.duration)


@dataclass(frozen=True, slots=True)
class Reenactments:
    """Re-enactments to run, ``(scenario, seed)`` each: a part of work for the executors of
    :mod:`vmcbraid.evolve.executors` (``work=run_reenactments``), which cut it with
    :meth:`split` and put the results back in order."""

    jobs: tuple[tuple[Scenario, int], ...]

    def split(self, parts: int) -> list[Reenactments]:
        """The jobs in at most ``parts`` contiguous parts (in order)."""
        n = len(self.jobs)
        parts = max(1, min(parts, n))
        bounds = [round(i * n / parts) for i in range(parts + 1)]
        return [Reenactments(self.jobs[a:b]) for a, b in itertools.pairwise(bounds) if b > a]

    def __len__(self) -> int:
        return len(self.jobs)


def run_reenactments(problem: object, part: Reenactments) -> list[Reenactment]:
    """Run every job of ``part`` (``problem`` is unused: the jobs carry their scenarios)."""
    return [reenact(sc, seed) for sc, seed in part.jobs]


def failed_reenactments(part: Reenactments, reason: str) -> list[Reenactment]:
    """What the executors give for a part whose worker kept dying: nothing to compare."""
    raise RuntimeError(f"a re-enactment could not be run: {reason}")


REENACT = "re-enactments"
"""The executors' "problem" for re-enactments: the jobs carry their scenarios, so it says only what the work is."""


def reenactment_executor(workers: int | None, scheduler: str | None, jobs: int) -> Any:
    """Where ``jobs`` re-enactments run: on the Dask cluster at ``scheduler``, in this process
    (``workers`` 1), or in a pool of ``workers`` processes (None: as many as there are jobs and
    cores) -- the executors of ``vmcbraid evolve``. Close it when done.

    Raises:
        ConfigError: both ``workers`` and ``scheduler`` given.
    """
    from ..evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor, available_cores

    if scheduler is not None:  # an empty address is an error of the address's own check, not a local run
        if workers is not None:
            raise ConfigError("give either --workers (this machine) or --scheduler (a Dask cluster)", key="--workers")
        return DaskExecutor(REENACT, scheduler, chunks_per_worker=1, work=run_reenactments, failed=failed_reenactments)
    n = min(jobs, available_cores()) if workers is None else workers
    if n == 1:
        return SerialExecutor(REENACT, work=run_reenactments)
    return PoolExecutor(REENACT, n, chunks_per_worker=1, work=run_reenactments, failed=failed_reenactments)


def mapper(executor: Any) -> Any:
    """``map_runs`` for :func:`vmcbraid.calibrate.fit.fit_run` over ``executor`` (None: in this process)."""
    if executor is None:
        return None
    return lambda jobs: executor.map(Reenactments(tuple(jobs)))
