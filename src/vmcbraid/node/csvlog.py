"""The module CSV log: one row per iteration, written (and fsync'd) row by row.

Columns: :data:`vmcbraid.telemetry.schema.RECORD_COLUMNS` (shared with the station CSV),
then :data:`EXTRA_COLUMNS`. No field ever needs quoting (events are cleaned of commas and
quotes), so a row torn by a crash only shortens the last line and pandas still reads the
file; on the next start the torn line is cut off.

A row the disk refuses (full, read-only, gone) is never left half-written: the file is cut
back to its last complete row and the row is held in memory (:attr:`CsvLog.pending_rows`,
at most ``max_pending``, the oldest dropped beyond that) until :meth:`CsvLog.flush` can
write it.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import os
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..model import check_module_id
from ..telemetry.schema import RECORD_COLUMNS, IterationRecord, record_to_row

EXTRA_COLUMNS = [f"light_cal_{i}_{k}" for i in (1, 2) for k in (1, 2, 3, 4)] + [
    "light_ok_1",
    "light_ok_2",
    "tilt_ok_1",
    "tilt_ok_2",
]
"""After the shared columns: ``light_cal_L_K``, the calibrated reading (0..1) of sensor K of
leaf L (``light_L`` is their mean); ``light_ok_L`` / ``tilt_ok_L``, 1 when that leaf's sensor
gave a fresh reading this iteration, 0 when it failed and its last good value is logged."""
COLUMNS = RECORD_COLUMNS + EXTRA_COLUMNS

MAX_PENDING_ROWS = 20_000
"""Rows held in memory while the disk refuses them (about 15 MB; 11 hours at 2 s per
iteration); beyond that the oldest are dropped and counted."""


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
        module: module id (the file name); checked against the module-id pattern, so it is
            never a path.
        fsync: fsync after every write (True on a Pi: a crash loses at most the row being
            written; the twin switches it off for speed).
        max_pending: rows held in memory while the disk refuses them.

    Raises:
        ConfigError: ``module`` is not a module id.
        OSError: the folder or the file cannot be created or opened for writing.

    Attributes:
        path: the CSV file.
        module: the module id.
        last_iteration: the last iteration logged (or held in memory to be logged).
        events: what opening the file found (torn line cut, file renamed).
        dropped_rows: rows dropped because more than ``max_pending`` were held.
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        module: str,
        fsync: bool = True,
        columns: Sequence[str] = COLUMNS,
        max_pending: int = MAX_PENDING_ROWS,
    ) -> None:
        self.module = check_module_id(module, key="module")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / f"{module}.csv"
        self.columns = list(columns)
        self.fsync = fsync
        self.max_pending = max(1, int(max_pending))
        self.last_iteration: int | None = None
        self.events: list[str] = []
        self.dropped_rows = 0
        self._header = ",".join(self.columns) + "\n"
        self._repair()
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644)
        self._size = os.fstat(self._fd).st_size
        self._need_header = self._size == 0
        self._pending: deque[bytes] = deque()
        with contextlib.suppress(OSError):  # a full disk: the header waits in memory with the rows
            self.flush()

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

    @property
    def pending_rows(self) -> int:
        """Rows held in memory, not yet on disk."""
        return len(self._pending)

    def add(self, record: IterationRecord, extra: Mapping[str, Any] | None = None) -> None:
        """Hold the row of ``record`` (plus extra columns) in memory for :meth:`flush`; never fails."""
        row = record_to_row(record)
        if extra:
            row.update(extra)
        self._pending.append((",".join(_cell(row.get(c)) for c in self.columns) + "\n").encode("utf-8"))
        while len(self._pending) > self.max_pending:
            self._pending.popleft()
            self.dropped_rows += 1
        self.last_iteration = record.iteration

    def append(self, record: IterationRecord, extra: Mapping[str, Any] | None = None) -> None:
        """Write one row for ``record`` (after any rows still held); raise OSError when the
        disk refuses it (the row is then held in memory, see :meth:`flush`)."""
        self.add(record, extra)
        self.flush()

    def flush(self) -> None:
        """Write the rows held in memory, oldest first.

        Raises:
            OSError: the disk refused a row. The file is cut back to its last complete row
                and that row and the ones after it stay in memory for the next call.
        """
        if self._fd is None:
            raise OSError(errno.EBADF, "the log is closed")
        wrote = False
        if self._need_header:
            self._write(self._header.encode("utf-8"))
            self._need_header = False
            wrote = True
        pending = self._pending
        while pending:
            self._write(pending[0])
            pending.popleft()
            wrote = True
        if wrote and self.fsync:
            os.fsync(self._fd)

    def _write(self, data: bytes) -> None:
        assert self._fd is not None
        try:
            n = os.write(self._fd, data)
        except OSError:
            self._cut()
            raise
        if n != len(data):  # the disk took part of the row: take it back
            self._cut()
            raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (wrote {n} of {len(data)} bytes)")
        self._size += n

    def _cut(self) -> None:
        """Cut the file back to its last complete row (best effort: a torn line left behind
        is cut off when the log is opened next)."""
        try:
            if self._fd is not None:
                os.ftruncate(self._fd, self._size)
        except OSError:
            pass

    def close(self) -> None:
        """Close the file. Rows still held in memory are lost: call :meth:`flush` first."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                os.close(fd)
