"""The module CSV log: one row per iteration, flushed and fsync'd row by row.

Columns: :data:`vmcbraid.telemetry.schema.RECORD_COLUMNS` (shared with the station CSV),
then :data:`EXTRA_COLUMNS`. No field ever needs quoting (events are cleaned of commas and
quotes), so a row torn by a crash only shortens the last line and pandas still reads the
file; on the next start the torn line is cut off.
"""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..telemetry.schema import RECORD_COLUMNS, IterationRecord, record_to_row

EXTRA_COLUMNS = [f"light_cal_{i}_{k}" for i in (1, 2) for k in (1, 2, 3, 4)] + ["light_ok_1", "light_ok_2", "tilt_ok_1", "tilt_ok_2"]
"""After the shared columns: ``light_cal_L_K``, the calibrated reading (0..1) of sensor K of
leaf L (``light_L`` is their mean); ``light_ok_L`` / ``tilt_ok_L``, 1 when that leaf's sensor
gave a fresh reading this iteration, 0 when it failed and its last good value is logged."""
COLUMNS = RECORD_COLUMNS + EXTRA_COLUMNS


def clean_event(text: str) -> str:
    """An event string safe for an unquoted CSV cell and the ';'-joined events column."""
    return " ".join(str(text).replace(",", " ").replace('"', "'").replace(";", " ").split())


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


class CsvLog:
    """Appends rows to ``folder/<module>.csv``.

    On opening an existing file, a torn last line (no final newline) is cut off and the last
    iteration logged is read (:attr:`last_iteration`). A file with other columns is renamed
    to ``<module>.<UTC time>.csv`` and a new one started.

    Args:
        folder: log folder (created if missing).
        module: module id (the file name).
        fsync: fsync after every row (True on a Pi: a crash loses at most the row being
            written; the twin may switch it off for speed).
    """

    def __init__(self, folder: str | os.PathLike[str], module: str, fsync: bool = True, columns: Sequence[str] = COLUMNS) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / f"{module}.csv"
        self.columns = list(columns)
        self.fsync = fsync
        self.last_iteration: int | None = None
        self.events: list[str] = []
        self._header = ",".join(self.columns) + "\n"
        self._repair()
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", encoding="utf-8", newline="")
        if new:
            self._write(self._header)

    def _repair(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if not data:
            return
        end = data.rfind(b"\n") + 1
        if end < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(end)
                f.flush()
                os.fsync(f.fileno())
            self.events.append(f"log {self.path.name}: cut off a torn last line ({len(data) - end} bytes)")
            data = data[:end]
        lines = data.decode("utf-8", errors="replace").splitlines()
        if not lines or lines[0] + "\n" != self._header:
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
            aside = self.path.with_name(f"{self.path.stem}.{stamp}.csv")
            os.replace(self.path, aside)
            self.events.append(f"log {self.path.name} had other columns: renamed to {aside.name}")
            return
        it = self.columns.index("iteration")
        for line in reversed(lines[1:]):
            cells = next(csv.reader(io.StringIO(line)), [])
            if len(cells) == len(self.columns):
                try:
                    self.last_iteration = int(float(cells[it]))
                    break
                except ValueError:
                    continue

    def _write(self, text: str) -> None:
        self._f.write(text)
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def append(self, record: IterationRecord, extra: Mapping[str, Any] | None = None) -> None:
        """Write one row for ``record`` (plus extra columns) and flush it to disk."""
        row = record_to_row(record)
        if extra:
            row.update(extra)
        self._write(",".join(_cell(row.get(c)) for c in self.columns) + "\n")
        self.last_iteration = record.iteration

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
