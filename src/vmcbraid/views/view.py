"""What the dashboard and the advisor read from a running station.

The station's aggregator implements :class:`StationView`; the dashboard and
``vmcbraid station next`` only read through it. A module's health in a snapshot is a
:class:`~vmcbraid.telemetry.health.ModuleStatus`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from ..telemetry.health import ModuleStatus
from ..telemetry.schema import IterationRecord


@dataclass(slots=True)
class StationSnapshot:
    """A consistent copy of the station's state at one moment.

    Attributes:
        time: station wall-clock time of the snapshot.
        records: latest record per module.
        status: health per module.
        parents: per child module, the leaf ports its root is plugged into
            (from the connectivity file), e.g. ``{"RPN2": ["RPN1-1"]}``.
    """

    time: float
    records: dict[str, IterationRecord] = field(default_factory=dict)
    status: dict[str, ModuleStatus] = field(default_factory=dict)
    parents: dict[str, list[str]] = field(default_factory=dict)


class StationView(Protocol):
    """Read-only access to a running station."""

    def snapshot(self) -> StationSnapshot: ...

    def history(self, module: str, limit: int = 600) -> list[IterationRecord]:
        """The module's latest records, oldest first (at most ``limit``)."""
        ...
