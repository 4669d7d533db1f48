"""The station CSV of a twin run, written by the twin itself on the run's clock.

``vmcbraid twin run --out DIR`` writes ``DIR/station.csv`` in the station's format
(:data:`~vmcbraid.telemetry.schema.STATION_CSV_COLUMNS`) without a station: once per
``interval`` of run time, one row per module with its latest record, the leaf ports it is
plugged into (what the connectivity file says), its last-seen time, stale flag, gaps and
restarts. Its ``station_time`` and ``last_seen`` are run time (seconds since the run's start,
like the records' ``time``), so ``vmcbraid plot growth DIR/station.csv --at 600,1200`` and
the dashboard's replay speak the run's time, in fast and faithful wiring alike.

A module that stops sending (crashed) turns stale after ``stale_after`` seconds and gets
rows for ``stale_rows_for`` more, as at a station; a removed module gets no more rows.

The rows are the station's own: its health rule (:class:`~vmcbraid.telemetry.health.ModuleHealth`,
records numbered within a boot by their iterations, as the twin has no message numbers, so
``seq`` stays empty), its row builder and its file writer
(:class:`~vmcbraid.telemetry.stationcsv.StationCsv`, without fsync: a twin crash never cuts the power).
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from pathlib import Path

from ..telemetry.health import ModuleHealth
from ..telemetry.schema import IterationRecord, station_row
from ..telemetry.stationcsv import StationCsv

STATION_FILE = "station.csv"
"""The file name of a twin run's station CSV in its ``--out`` folder."""


class TwinStationLog:
    """Writes a twin run's station CSV (see the module docstring).

    Args:
        path: the CSV file (replaced if it exists: one run per folder).
        parents: called at each row time: per module, the leaf ports it is plugged into.
        present: called at each row time: the modules in the structure now.
        interval: seconds of run time between two sets of rows.
        stale_after: seconds without a record before a module is stale.
        stale_rows_for: seconds a stale module still gets rows.

    Call :meth:`record` with every record, in time order (any thread), and :meth:`close`
    with the run's end time.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        parents: Callable[[], dict[str, list[str]]],
        present: Callable[[], set[str]],
        interval: float = 1.0,
        stale_after: float = 5.0,
        stale_rows_for: float = 60.0,
    ) -> None:
        self.path = Path(path)
        self.interval = float(interval)
        self.stale_after = float(stale_after)
        self.stale_rows_for = float(stale_rows_for)
        self._parents = parents
        self._present = present
        self._lock = threading.Lock()
        self._health: dict[str, ModuleHealth] = {}
        self._latest: dict[str, IterationRecord] = {}
        self._next = self.interval
        self._last_row_time: float | None = None
        self.rows = 0
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # one run per folder: the station's writer would append
        self._csv: StationCsv | None = StationCsv(self.path, fsync=False)

    def record(self, rec: IterationRecord) -> None:
        """Take one record (as the station takes a message); rows are due before it."""
        with self._lock:
            if self._csv is None:
                return
            self._rows_until(rec.time)
            h = self._health.get(rec.module)
            if h is None:
                h = self._health[rec.module] = ModuleHealth.new(rec.module, rec.time)
            h.observe_record(rec, rec.time)
            self._latest[rec.module] = rec

    def _rows_until(self, now: float) -> None:
        while now >= self._next:
            self._rows(self._next)
            self._next += self.interval

    def _rows(self, t: float) -> None:
        assert self._csv is not None
        present = self._present()
        parents = self._parents()
        for m in [m for m in self._health if m not in present]:  # removed from the structure
            del self._health[m], self._latest[m]
        retire_after = self.stale_after + self.stale_rows_for
        rows = []
        for m in sorted(self._health):
            h = self._health[m]
            h.check_stale(t, self.stale_after)
            h.check_retired(t, retire_after)
            if h.retired:
                continue  # as at a station
            st = h.status
            rows.append(
                station_row(
                    self._latest[m],
                    station_time=round(t, 6),
                    parents=parents.get(m, []),
                    last_seen=st.last_seen,
                    stale=st.stale,
                    gaps=st.gaps,
                    restarts=st.restarts,
                    messages=h.messages,
                )
            )
        if rows:
            self.rows += self._csv.write_interval(rows)
            self._last_row_time = t

    def flush(self, now: float) -> None:
        """Write the rows due up to run time ``now`` (e.g. when a run is interrupted)."""
        with self._lock:
            if self._csv is not None:
                self._rows_until(now)

    def close(self, end: float | None = None) -> None:
        """Write the rows due up to ``end`` and a last set at ``end``; close the file."""
        with self._lock:
            if self._csv is None:
                return
            if end is not None:
                self._rows_until(end)
                if self._last_row_time is None or end > self._last_row_time + 1e-9:
                    self._rows(end)
            self._csv.close()
            self._csv = None
