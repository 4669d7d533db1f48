"""The one station-CSV file writer (the station's and the twin's), and the reader of its last rows.

Columns: ``station_time``, then the shared :data:`~vmcbraid.telemetry.schema.RECORD_COLUMNS`
(the module's latest record, as in the module CSV), then
:data:`~vmcbraid.telemetry.schema.STATION_EXTRA_COLUMNS`; rows are built by
:func:`~vmcbraid.telemetry.schema.station_row` and formatted by
:func:`~vmcbraid.telemetry.schema.format_rows`. Each interval is written with one ``write``
(and fsynced, unless the writer is told not to), so a crash loses at most the current interval
and the file stays readable by pandas. A failed write (a full disk) is cut back to the last full
row and retried with the next interval. An existing file with the same header is appended to; a
half-written last line (from a crash mid-write) is cut off first.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import logging
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..files import check_input_file
from ..model import ConfigError
from .schema import (
    STATION_CSV_COLUMNS,
    STATION_EXTRA_COLUMNS,
    TIME_LIMIT,
    IterationRecord,
    check_cells,
    csv_header,
    format_rows,
    row_to_record,
)

log = logging.getLogger("vmcbraid.station")


MAX_PENDING_BYTES = 16 * 1024 * 1024
"""Rows kept in memory while the disk refuses them (about 16,000 rows); older ones are dropped."""


class StationCsv:
    """Appends interval rows to a station CSV file; never leaves a torn row behind.

    Each interval is one ``write`` of whole rows. When a write fails (a full disk, an I/O
    error) the file is truncated back to its last full row, the rows are kept in memory and
    written again with the next interval (at most :data:`MAX_PENDING_BYTES`; beyond that
    the oldest are dropped and counted in ``rows_lost``). The first failure is logged with
    what happens next, the recovery with what was caught up.

    Args:
        path: the CSV file (created with a header if missing).
        fsync: also fsync after each interval (survives a power cut, not only a crash).

    Attributes:
        columns: the file's columns (:data:`STATION_CSV_COLUMNS`, or an earlier version's,
            which were a prefix of them).
        rows_written, rows_lost: rows in the file / dropped after a long failure.
        pending_rows: rows waiting for the disk.

    Raises:
        ConfigError: the file exists with a different header, or cannot be opened.
    """

    def __init__(self, path: str | os.PathLike[str], fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.rows_written = 0
        self.rows_lost = 0
        self.columns = list(STATION_CSV_COLUMNS)
        self._pending: collections.deque[tuple[bytes, int]] = collections.deque()
        self._pending_bytes = 0
        self._failing_since: float | None = None
        self._torn = False  # a failed write could not be truncated away: retry that first
        self._fd = -1
        try:
            if self.path.exists() and not self.path.is_file():
                raise ConfigError("is not a regular file", source=str(self.path))
            fresh = not self.path.exists() or self.path.stat().st_size == 0
            if not fresh:
                self._repair()
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            self._size = os.fstat(self._fd).st_size
            if fresh:
                self._append(csv_header(self.columns).encode("utf-8"))
        except OSError as exc:
            if self._fd >= 0:
                os.close(self._fd)
            raise ConfigError(f"cannot write the station CSV: {exc.strerror}", source=str(self.path)) from None

    @property
    def pending_rows(self) -> int:
        """Rows waiting for the disk (not in the file yet)."""
        return sum(n for _, n in self._pending)

    def _repair(self) -> None:
        header = ",".join(STATION_CSV_COLUMNS)
        with open(self.path, "rb") as f:
            first = f.readline(1 << 20).decode("utf-8", "replace").rstrip("\r\n")
            cols = first.split(",")
            if first != header:
                if first and cols == STATION_CSV_COLUMNS[: len(cols)] and "late" in cols:
                    log.warning(
                        "station CSV %s has the columns of an earlier version (without %s); appending in that layout",
                        self.path,
                        ", ".join(STATION_CSV_COLUMNS[len(cols) :]),
                    )
                    self.columns = cols
                else:
                    raise ConfigError(
                        "exists with other columns; give a new file name (or move the old file away)",
                        source=str(self.path),
                        line=1,
                    )
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 65536))
            tail = f.read()
        if not tail.endswith(b"\n"):
            cut = size - (len(tail) - (tail.rfind(b"\n") + 1))
            with open(self.path, "r+b") as f:
                f.truncate(cut)
            log.warning("station CSV %s: cut off a half-written last line (%d bytes)", self.path, size - cut)

    def write_interval(self, rows: Iterable[Mapping[str, Any]]) -> int:
        """Write one interval's rows (:func:`~vmcbraid.telemetry.schema.station_row` dicts); flush.

        Returns:
            The number of rows given (written now, or kept to be written when the disk lets).
        """
        text, n = format_rows(rows, self.columns)
        self.write_text(text, n)
        return n

    def write_text(self, text: str, n_rows: int) -> bool:
        """Append already formatted rows (see :func:`format_rows`) with one write; fsync.

        Returns:
            True when these rows and all that waited before them are in the file.
        """
        if n_rows:
            data = text.encode("utf-8")
            self._pending.append((data, n_rows))
            self._pending_bytes += len(data)
            while self._pending_bytes > MAX_PENDING_BYTES and len(self._pending) > 1:
                old, k = self._pending.popleft()
                self._pending_bytes -= len(old)
                self.rows_lost += k
                if self.rows_lost == k:
                    log.error(
                        "station CSV %s: more than %d MB of rows wait for the disk; dropping the oldest "
                        "(counted in rows_lost)",
                        self.path,
                        MAX_PENDING_BYTES >> 20,
                    )
        return self._write_pending()

    def _write_pending(self) -> bool:
        if not self._pending:
            return True
        caught = len(self._pending)
        rows = 0
        try:
            while self._pending:
                data, n = self._pending[0]
                self._append(data)
                self._pending.popleft()
                self._pending_bytes -= len(data)
                self.rows_written += n
                rows += n
        except OSError as exc:
            if self._failing_since is None:
                self._failing_since = time.monotonic()
                cut = (
                    "ends at its last full row" if not self._torn else "could not be cut back to its last full row yet"
                )
                log.error(
                    "station CSV %s: cannot write (%s); the file %s; %d row(s) kept in memory and written "
                    "again with every interval",
                    self.path,
                    exc.strerror or exc,
                    cut,
                    self.pending_rows,
                )
            return False
        if self._failing_since is not None:
            log.warning(
                "station CSV %s: written again after %.0f s; caught up %d row(s) of %d interval(s)%s",
                self.path,
                time.monotonic() - self._failing_since,
                rows,
                caught,
                f"; {self.rows_lost} row(s) lost" if self.rows_lost else "",
            )
            self._failing_since = None
        return True

    def _append(self, data: bytes) -> None:
        """Append whole rows or nothing: on an error, truncate back to the last full row."""
        fd = self._fd
        if self._torn:  # an earlier failed write is still in the file
            os.ftruncate(fd, self._size)
            self._torn = False
        start = self._size
        try:
            view = memoryview(data)
            while view:
                k = os.write(fd, view)
                view = view[k:]
            if self.fsync:
                os.fsync(fd)
        except OSError:
            try:
                os.ftruncate(fd, start)
            except OSError:
                self._torn = True
            raise
        self._size = start + len(data)

    def close(self) -> None:
        """Write what waits (if the disk takes it) and close the file; a second call does nothing."""
        if self._fd < 0:
            return
        if self._pending and not self._write_pending():
            log.error(
                "station CSV %s: %d row(s) could not be written before closing (the disk refused them)",
                self.path,
                self.pending_rows,
            )
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = -1


def read_latest(path: str | os.PathLike[str]) -> tuple[float, dict[str, IterationRecord], dict[str, dict[str, str]]]:
    """The last row of every module in a station CSV (for ``station next``).

    Returns:
        ``(station_time of the last interval, records by module, station columns by module)``.

    Raises:
        ConfigError: the file is missing or not a station CSV; a row cannot be read.
    """
    p = check_input_file(path, "station CSV")  # a FIFO or a device is refused before it is opened
    try:
        with open(p, encoding="utf-8", newline="") as f:  # row by row: the file may be larger than the memory
            last_time, latest, lines = _last_rows(f, p)
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source=str(p)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not a UTF-8 text file ({exc.reason})", source=str(p)) from None
    except csv.Error as exc:
        raise ConfigError(f"malformed CSV ({exc})", source=str(p)) from None
    records: dict[str, IterationRecord] = {}
    extra: dict[str, dict[str, str]] = {}
    for m, row in latest.items():
        try:
            check_cells({k: v for k, v in row.items() if k is not None})
            records[m] = row_to_record(row)
        except (KeyError, ValueError, TypeError) as exc:
            # a half-written last row after a crash, or a value no station writes: skip that row
            log.warning("%s:%d: the last row of %r cannot be read (%s); skipped", p, lines[m], m[:40], exc)
            continue
        extra[m] = {k: row.get(k) or "" for k in STATION_CSV_COLUMNS[:1] + STATION_EXTRA_COLUMNS}
    return last_time, records, extra


def _last_rows(f: Iterable[str], p: Path) -> tuple[float, dict[str, dict[str, str]], dict[str, int]]:
    """The latest station_time, and per module its last row and that row's line."""
    reader = csv.DictReader(f)
    if reader.fieldnames is None or "station_time" not in reader.fieldnames or "module" not in reader.fieldnames:
        raise ConfigError("not a station CSV (expected a header with station_time and module)", source=str(p), line=1)
    latest: dict[str, dict[str, str]] = {}
    lines: dict[str, int] = {}
    last_time = 0.0
    for row in reader:
        if row.get("module") is None or row.get("station_time") in (None, ""):
            continue
        try:
            t = float(row["station_time"])
        except ValueError:
            continue
        if not 0.0 <= t <= TIME_LIMIT:  # NaN and inf too
            log.warning("%s:%d: station_time %r is out of range; row skipped", p, reader.line_num, row["station_time"])
            continue
        last_time = max(last_time, t)
        latest[row["module"]] = row
        lines[row["module"]] = reader.line_num
    return last_time, latest, lines
