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
"""

from __future__ import annotations

import csv
import io
import os
import threading
from collections.abc import Callable
from pathlib import Path

from ..telemetry.schema import STATION_CSV_COLUMNS, IterationRecord, record_to_row

STATION_FILE = "station.csv"
"""The file name of a twin run's station CSV in its ``--out`` folder."""


class _Seen:
    __slots__ = ("boot_id", "gaps", "messages", "record", "restarts")

    def __init__(self, rec: IterationRecord) -> None:
        self.record = rec
        self.boot_id = rec.boot_id
        self.restarts = 0
        self.gaps = 0
        self.messages = 0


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
        self._seen: dict[str, _Seen] = {}
        self._next = self.interval
        self._last_row_time: float | None = None
        self.rows = 0
        self._f = open(self.path, "w", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")
        self._w.writerow(STATION_CSV_COLUMNS)
        self._f.flush()

    def record(self, rec: IterationRecord) -> None:
        """Take one record (as the station takes a message); rows are due before it."""
        with self._lock:
            if self._f.closed:
                return
            while rec.time >= self._next:
                self._rows(self._next)
                self._next += self.interval
            s = self._seen.get(rec.module)
            if s is None:
                s = self._seen[rec.module] = _Seen(rec)
            else:
                if rec.boot_id != s.boot_id:
                    s.restarts += 1
                    s.boot_id = rec.boot_id
                elif rec.iteration > s.record.iteration + 1:
                    s.gaps += rec.iteration - s.record.iteration - 1
                s.record = rec
            s.messages += 1

    def _rows(self, t: float) -> None:
        present = self._present()
        parents = self._parents()
        for m in [m for m in self._seen if m not in present]:  # removed from the structure
            del self._seen[m]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        n = 0
        for m in sorted(self._seen):
            s = self._seen[m]
            age = t - s.record.time
            if age > self.stale_after + self.stale_rows_for:
                continue  # retired, as at a station
            row = {"station_time": round(t, 6), **record_to_row(s.record)}
            row.update(
                parents=";".join(parents.get(m, [])),
                inferred_parents="",
                last_seen=s.record.time,
                stale=int(age > self.stale_after),
                gaps=s.gaps,
                restarts=s.restarts,
                seq="",
                messages=s.messages,
                late=0,
                clock_step=0,
            )
            w.writerow(["" if row.get(c) is None else row.get(c, "") for c in STATION_CSV_COLUMNS])
            n += 1
        if n:
            self._f.write(buf.getvalue())
            self._f.flush()
            self.rows += n
            self._last_row_time = t

    def flush(self, now: float) -> None:
        """Write the rows due up to run time ``now`` (e.g. when a run is interrupted)."""
        with self._lock:
            if self._f.closed:
                return
            while now >= self._next:
                self._rows(self._next)
                self._next += self.interval

    def close(self, end: float | None = None) -> None:
        """Write the rows due up to ``end`` and a last set at ``end``; close the file."""
        with self._lock:
            if self._f.closed:
                return
            if end is not None:
                while end >= self._next:
                    self._rows(self._next)
                    self._next += self.interval
                if self._last_row_time is None or end > self._last_row_time + 1e-9:
                    self._rows(end)
            self._f.close()
