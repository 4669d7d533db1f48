"""A :class:`~vmcbraid.views.view.StationView` that replays recorded messages.

:class:`RecordedStation` plays back the entries of a station CSV, a module CSV or a
recording (see :mod:`vmcbraid.views.logs`) on its own clock: at replay time ``t`` the
snapshot holds, per module, the latest entry the station had at or before ``t``. It feeds
the dashboard in tests and in ``vmcbraid station dashboard --replay FILE``.
"""

from __future__ import annotations

import bisect
import itertools
import os
import threading
from collections.abc import Sequence

from ..clock import Clock, SystemClock
from ..model.errors import ConfigError
from ..telemetry.health import ModuleHealth, ModuleStatus
from ..telemetry.schema import IterationRecord
from .logs import LogEntry, load_log
from .view import StationSnapshot


class RecordedStation:
    """Replays recorded entries as if they arrived live.

    Args:
        entries: recorded entries (any order; sorted by ``station_time``).
        speed: recorded seconds played per wall-clock second.
        loop: start over after the last entry (otherwise hold the last state).
        stale_after: a module is stale when its latest entry is older than this many
            recorded seconds (on top of the ``stale`` flag a station CSV carries).
            Default: 3 times the median interval between a module's entries.
        clock: the replay's pace follows its ``monotonic()`` (default the system clock).

    Attributes:
        start_time, end_time: station times of the first and last entry (seconds).
    """

    def __init__(
        self,
        entries: Sequence[LogEntry],
        *,
        speed: float = 1.0,
        loop: bool = False,
        stale_after: float | None = None,
        clock: Clock | None = None,
    ) -> None:
        if not entries:
            raise ValueError("a recorded station needs at least one entry")
        if speed <= 0:
            raise ValueError("speed must be > 0")
        self._entries = sorted(entries, key=lambda e: e.station_time)
        self._times = [e.station_time for e in self._entries]
        self._by_module: dict[str, list[int]] = {}
        for i, e in enumerate(self._entries):
            self._by_module.setdefault(e.record.module, []).append(i)
        self.start_time = self._times[0]
        self.end_time = self._times[-1]
        self.speed = float(speed)
        self.loop = loop
        self.stale_after = self._default_stale_after() if stale_after is None else float(stale_after)
        self._clock = (clock if clock is not None else SystemClock()).monotonic
        self._lock = threading.Lock()
        self._anchor_wall = self._clock()
        self._anchor_time = self.start_time
        self._paused = False
        self.warnings: list[str] = []  # what reading the logs left out (Log.warnings)

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        *,
        speed: float = 1.0,
        loop: bool = False,
        stale_after: float | None = None,
        clock: Clock | None = None,
    ) -> RecordedStation:
        """Replay a station CSV, module CSV or recording file (see :func:`load_log`); options as the class's."""
        return cls.from_files([path], speed=speed, loop=loop, stale_after=stale_after, clock=clock)

    @classmethod
    def from_files(
        cls,
        paths: Sequence[str | os.PathLike[str]],
        *,
        speed: float = 1.0,
        loop: bool = False,
        stale_after: float | None = None,
        clock: Clock | None = None,
    ) -> RecordedStation:
        """Replay several files together (e.g. one module CSV per module); options as the class's."""
        entries: list[LogEntry] = []
        warnings: list[str] = []
        for p in paths:
            log = load_log(p)
            entries.extend(log.entries)
            warnings += log.warnings
        if not entries:
            raise ConfigError("nothing to replay", source=", ".join(map(str, paths)))
        station = cls(entries, speed=speed, loop=loop, stale_after=stale_after, clock=clock)
        station.warnings = warnings
        return station

    def _default_stale_after(self) -> float:
        steps = []
        for idx in self._by_module.values():
            steps += [
                self._times[b] - self._times[a] for a, b in itertools.pairwise(idx) if self._times[b] > self._times[a]
            ]
        if not steps:
            return 10.0
        steps.sort()
        return 3.0 * steps[len(steps) // 2]

    # --- the replay clock -------------------------------------------------------------
    def now(self) -> float:
        """The replay position: the recorded station time being shown (seconds)."""
        with self._lock:
            if self._paused:
                return self._anchor_time
            t = self._anchor_time + (self._clock() - self._anchor_wall) * self.speed
        duration = self.end_time - self.start_time
        if t > self.end_time and self.loop and duration > 0:
            t = self.start_time + (t - self.start_time) % duration
        return min(t, self.end_time) if not self.loop else t

    def seek(self, t: float, *, pause: bool = True) -> None:
        """Jump to recorded station time ``t``; hold there when ``pause`` (else play on)."""
        with self._lock:
            self._anchor_time = float(t)
            self._anchor_wall = self._clock()
            self._paused = pause

    def play(self) -> None:
        """Continue from the current position."""
        t = self.now()
        self.seek(t, pause=False)

    # --- StationView ------------------------------------------------------------------
    def _index_at(self, t: float) -> int:
        return bisect.bisect_right(self._times, t)

    def snapshot(self) -> StationSnapshot:
        """Per module the latest entry at or before :meth:`now`."""
        t = self.now()
        end = self._index_at(t)
        snap = StationSnapshot(time=t)
        for module, idx in self._by_module.items():
            k = bisect.bisect_left(idx, end) - 1
            if k < 0:
                continue
            entry = self._entries[idx[k]]
            snap.records[module] = entry.record
            if entry.parents is not None:
                snap.parents[module] = list(entry.parents)
            snap.status[module] = self._status(module, idx[: k + 1], entry, t)
        return snap

    def _status(self, module: str, upto: list[int], entry: LogEntry, t: float) -> ModuleStatus:
        too_old = t - entry.station_time > self.stale_after
        if entry.status is not None:
            st = entry.status
            return ModuleStatus(
                module=module,
                last_seen=st.last_seen,
                stale=st.stale or too_old,
                gaps=st.gaps,
                restarts=st.restarts,
                boot_id=st.boot_id or entry.record.boot_id,
            )
        # a module CSV or a recording without status: the station's health rule, records
        # numbered within a boot by their iterations (a module CSV has no message numbers)
        health = ModuleHealth.new(module, self._entries[upto[0]].station_time)
        for i in upto:
            e = self._entries[i]
            health.observe_record(e.record, e.station_time)
        health.status.stale = too_old
        return health.status

    def history(self, module: str, limit: int = 600) -> list[IterationRecord]:
        """The module's records up to :meth:`now`, oldest first, one per iteration."""
        end = self._index_at(self.now())
        idx = self._by_module.get(module, [])
        k = bisect.bisect_left(idx, end)
        out: list[IterationRecord] = []
        seen: set[tuple[str, int]] = set()
        for i in reversed(idx[:k]):
            r = self._entries[i].record
            key = (r.boot_id, r.iteration)
            if key in seen:
                continue
            seen.add(key)
            out.append(r)
            if len(out) >= limit:
                break
        out.reverse()
        return out
