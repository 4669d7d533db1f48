"""An in-process :class:`~vmcbraid.views.view.StationView` fed by the twin's records.

Used by ``vmcbraid demo`` and ``vmcbraid twin run --dashboard`` so the dashboard shows a twin
run live without a separate station process. Times are the twin's virtual seconds.
It sits in the station layer (above the twin) and implements the station's read protocol.
"""

from __future__ import annotations

import threading
from collections import deque

from ..telemetry.health import ModuleStatus
from ..telemetry.schema import IterationRecord
from .view import StationSnapshot


class TwinStationView:
    """Latest record, history and health per module, as a station would keep them.

    Args:
        history_limit: records kept per module.
        stale_after: seconds (virtual) without a record after which a module is stale.

    Call :meth:`record` with each record and :meth:`update` after each change of the
    structure or the clock (both from the twin's thread); the dashboard reads from its own.
    """

    def __init__(self, history_limit: int = 600, stale_after: float = 5.0) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, IterationRecord] = {}
        self._history: dict[str, deque[IterationRecord]] = {}
        self._status: dict[str, ModuleStatus] = {}
        self._parents: dict[str, list[str]] = {}
        self._now = 0.0
        self.history_limit = history_limit
        self.stale_after = stale_after

    def record(self, rec: IterationRecord) -> None:
        """Take one record (as the station takes one message)."""
        with self._lock:
            self._latest[rec.module] = rec
            self._history.setdefault(rec.module, deque(maxlen=self.history_limit)).append(rec)
            st = self._status.get(rec.module)
            if st is None:
                st = self._status[rec.module] = ModuleStatus(rec.module, rec.time, boot_id=rec.boot_id)
            elif st.boot_id != rec.boot_id:
                st.restarts += 1
                st.boot_id = rec.boot_id
            st.last_seen = rec.time
            if rec.time > self._now:
                self._now = rec.time

    def update(self, now: float, parents: dict[str, list[str]], present: set[str] | None = None) -> None:
        """Set the current (virtual) time and the connectivity; forget removed modules."""
        with self._lock:
            self._now = max(self._now, now)
            self._parents = {m: list(p) for m, p in parents.items()}
            if present is not None:
                for m in list(self._latest):
                    if m not in present:
                        self._latest.pop(m, None)
                        self._status.pop(m, None)
                        self._history.pop(m, None)

    def snapshot(self) -> StationSnapshot:
        with self._lock:
            for st in self._status.values():
                st.stale = self._now - st.last_seen > self.stale_after
            return StationSnapshot(
                time=self._now,
                records=dict(self._latest),
                status={
                    m: ModuleStatus(s.module, s.last_seen, s.stale, s.gaps, s.restarts, s.boot_id)
                    for m, s in self._status.items()
                },
                parents={m: list(p) for m, p in self._parents.items()},
            )

    def history(self, module: str, limit: int = 600) -> list[IterationRecord]:
        with self._lock:
            h = self._history.get(module)
            if not h:
                return []
            return list(h)[-limit:]
