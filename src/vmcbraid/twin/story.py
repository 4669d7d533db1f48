"""The twin's story: the agenda of a run, its phases and its summary.

A scenario's story is a list of timed events. While a run goes on, the :class:`Agenda`
says what comes next — an event, or a check of the suggestion and auto-grow — in one order
at equal times (events in file order, then the check; node iterations after both). Each
event ends the phase before it: a :class:`Phase` keeps what the run looked like at its end
(the free leaves' R and shares, the suggestion, whether it depends on the plant's history),
and :func:`run_summary` is the run's documented summary (docs/twin.md).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..model import Genome, RunConstants, Structure
from ..model.advisor import LeafRank
from ..model.multistart import history_dependent_overall, plant_history
from ..telemetry.schema import IterationRecord
from .events import Event
from .scenario import Scenario

EVENT = "event"
CHECK = "check"


class Agenda:
    """What the story does next, by run time: scenario events (and the restarts crashes
    schedule) and checks. At equal times events come first, in the order they were pushed
    (file order), then checks."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, int, str, Any]] = []
        self._seq = 0

    def push(self, t: float, kind: str, payload: Any = None) -> None:
        """Add ``kind`` (:data:`EVENT` with its event, or :data:`CHECK`) at run time ``t``."""
        self._seq += 1
        heapq.heappush(self._heap, (t, 0 if kind == EVENT else 1, self._seq, kind, payload))

    def next_time(self) -> float | None:
        """The time of what comes next (None: nothing left)."""
        return self._heap[0][0] if self._heap else None

    def pop(self) -> tuple[str, Any]:
        """What comes next, ``(kind, payload)``, taken off the agenda."""
        _, _, _, kind, payload = heapq.heappop(self._heap)
        return kind, payload

    def __len__(self) -> int:
        return len(self._heap)


@dataclass(slots=True)
class Phase:
    """What the run looked like at the end of one event's phase (until the next event).

    Attributes:
        index: event index (-1 for the start).
        at: time of the event (seconds).
        action, label: from the scenario.
        result: what the event did (e.g. ``{"port": "RPN1-1"}`` for a suggested add).
        end: time at which the shares were taken (seconds).
        free_leaf_R: R at each free leaf then.
        shares: each free leaf's share of the summed free-leaf R.
        suggestion: the free leaf with the highest R.
        history: whether that suggestion depends on the plant's history — with modules on
            several parents the plant can settle in more than one steady state
            (:func:`phase_history`: the steady states found from the modules' vessels then).
    """

    index: int
    at: float
    action: str
    label: str
    result: dict[str, Any]
    end: float = 0.0
    free_leaf_R: dict[str, float] = field(default_factory=dict)
    shares: dict[str, float] = field(default_factory=dict)
    suggestion: str | None = None
    history: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "at": self.at,
            "action": self.action,
            "label": self.label,
            "result": self.result,
            "end": self.end,
            "free_leaf_R": self.free_leaf_R,
            "shares": self.shares,
            "suggestion": self.suggestion,
            "history": self.history,
        }


def phase_history(
    structure: Structure, records: dict[str, IterationRecord], genome: Genome, constants: RunConstants
) -> dict[str, Any] | None:
    """Whether the suggestion depends on the plant's history: the steady states of the
    structure from the modules' latest records (vessels, sensors), with the run's genome and
    constants — :func:`~vmcbraid.model.multistart.plant_history`, the answer ``station next``
    and the dashboard give. None before any module has reported."""
    return plant_history(structure, records, genome, constants)


def close_phase(
    phase: Phase,
    end: float,
    ranking: Sequence[LeafRank],
    structure: Structure,
    latest: dict[str, IterationRecord],
    scenario: Scenario,
) -> Phase:
    """Fill in ``phase`` as the run stands at ``end``: the free leaves' R and shares of
    ``ranking``, its suggestion and :func:`phase_history` of the modules' latest records."""
    phase.end = end
    phase.free_leaf_R = {r.port: r.R for r in ranking}
    phase.shares = {r.port: r.share for r in ranking}
    phase.suggestion = ranking[0].port if ranking else None
    phase.history = phase_history(structure, latest, scenario.genome, scenario.constants)
    return phase


class StoryProgress:
    """Where a run is in its scenario's story: the events applied so far, the phase going on
    and the phases finished.

    Attributes:
        events: the scenario's events.
        next_event: index of the first event not applied yet.
        phase: the phase going on (None before the start's phase and after the end).
        phases: the phases finished, in order.
    """

    def __init__(self, events: Sequence[Event]) -> None:
        self.events = events
        self.next_event = 0
        starts_with_event = bool(events) and events[0].at == 0.0
        self.phase: Phase | None = None if starts_with_event else Phase(-1, 0.0, "start", "", {})
        self.phases: list[Phase] = []

    def later(self) -> Sequence[Event]:
        """The events not applied yet."""
        return self.events[self.next_event :]

    def applying(self, ev: Event) -> None:
        """``ev`` takes effect now (a scenario event moves the story on; a restart that a
        crash scheduled does not)."""
        if self.next_event < len(self.events) and self.events[self.next_event] is ev:
            self.next_event += 1

    def begin(self, ev: Event, result: dict[str, Any]) -> None:
        """The phase of ``ev`` begins (it did ``result``)."""
        self.phase = Phase(ev.index, ev.at, ev.action, ev.label, result)


def run_summary(
    sc: Scenario,
    time: float,
    wall_seconds: float | None,
    iterations: int,
    structure: Structure,
    levels: dict[str, str],
    running: dict[str, bool],
    grown: Iterable[tuple[float, str, str]],
    phases: Iterable[Any],
    wiring: str | None = None,
) -> dict[str, Any]:
    """The documented JSON summary of a run (docs/twin.md)."""
    phases = list(phases)
    return {
        "format": "vmcbraid.twin-summary",
        "version": 1,
        "scenario": sc.name,
        "source": sc.source,
        "seed": sc.seed,
        "wiring": wiring or sc.wiring,
        "duration": sc.duration,
        "time": time,
        "wall_seconds": wall_seconds,
        "iterations": iterations,
        "modules": {
            m: {"level": level, "parents": [str(x) for x in structure.module(m).parents], "running": running[m]}
            for m, level in levels.items()
        },
        "grown": [{"time": t, "module": m, "port": p} for t, m, p in grown],
        "history_dependent": history_dependent_overall(ph.history for ph in phases),
        "events": [ph.to_json() for ph in phases],
    }
