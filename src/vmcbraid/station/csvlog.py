"""The station CSV: per interval, one row per module, flushed at the end of each interval.

Columns: ``station_time``, then the shared :data:`~vmcbraid.telemetry.schema.RECORD_COLUMNS`
(the module's latest record, as in the module CSV), then :data:`~vmcbraid.telemetry.schema.STATION_EXTRA_COLUMNS`. Each
interval is written with one ``write`` and flushed (and fsynced), so a crash loses at most
the current interval and the file stays readable by pandas. An existing file with the same
header is appended to; a half-written last line (from a crash mid-write) is cut off first.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ..telemetry.schema import STATION_CSV_COLUMNS, STATION_EXTRA_COLUMNS, IterationRecord, record_to_row, row_to_record

log = logging.getLogger("vmcbraid.station")



class StationCsv:
    """Appends interval rows to a station CSV file.

    Args:
        path: the CSV file (created with a header if missing).
        fsync: also fsync after each interval (survives a power cut, not only a crash).

    Raises:
        ConfigError: the file exists with a different header, or cannot be opened.
    """

    def __init__(self, path: str | os.PathLike[str], fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.rows_written = 0
        header = ",".join(STATION_CSV_COLUMNS)
        try:
            if self.path.exists() and self.path.stat().st_size > 0:
                self._repair(header)
                self._file = open(self.path, "a", encoding="utf-8", newline="")
            else:
                self._file = open(self.path, "w", encoding="utf-8", newline="")
                self._file.write(header + "\n")
                self._file.flush()
        except OSError as exc:
            raise ConfigError(f"cannot write the station CSV: {exc.strerror}", source=str(self.path)) from None

    def _repair(self, header: str) -> None:
        with open(self.path, "rb") as f:
            first = f.readline().decode("utf-8", "replace").rstrip("\r\n")
            if first != header:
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

    def write_interval(self, station_time: float, rows: Iterable[Mapping[str, Any]]) -> int:
        """Write one interval's rows (dicts with record and station columns); flush.

        Returns:
            The number of rows written.
        """
        text, n = format_rows(station_time, rows)
        self.write_text(text, n)
        return n

    def write_text(self, text: str, n_rows: int) -> None:
        """Append already formatted rows (see :func:`format_rows`) with one write; flush, fsync."""
        if not n_rows:
            return
        self._file.write(text)
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self.rows_written += n_rows

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:  # pragma: no cover
            pass


def format_rows(station_time: float, rows: Iterable[Mapping[str, Any]]) -> tuple[str, int]:
    """CSV text of rows (without header) in :data:`STATION_CSV_COLUMNS` order, and the row count."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=STATION_CSV_COLUMNS, lineterminator="\n", extrasaction="ignore")
    n = 0
    stamp = f"{station_time:.6f}"
    for row in rows:
        w.writerow({"station_time": stamp, **row})
        n += 1
    return buf.getvalue(), n


def station_row(
    record: IterationRecord,
    *,
    parents: Iterable[str],
    inferred_parents: Iterable[str],
    last_seen: float,
    stale: bool,
    gaps: int,
    restarts: int,
    seq: int,
    messages: int,
    late: int = 0,
) -> dict[str, Any]:
    """One CSV row: the record's shared columns plus the station columns."""
    row = record_to_row(record)
    row.update(
        parents=";".join(parents),
        inferred_parents=";".join(inferred_parents),
        last_seen=f"{last_seen:.3f}",
        stale=int(stale),
        gaps=gaps,
        restarts=restarts,
        seq=seq,
        messages=messages,
        late=late,
    )
    return row


def read_latest(path: str | os.PathLike[str]) -> tuple[float, dict[str, IterationRecord], dict[str, dict[str, str]]]:
    """The last row of every module in a station CSV (for ``station next``).

    Returns:
        ``(station_time of the last interval, records by module, station columns by module)``.

    Raises:
        ConfigError: the file is missing or not a station CSV; a row cannot be read.
    """
    p = Path(path)
    try:
        f = open(p, encoding="utf-8", newline="")
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", source=str(p)) from None
    latest: dict[str, dict[str, str]] = {}
    last_time = 0.0
    with f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "station_time" not in reader.fieldnames or "module" not in reader.fieldnames:
            raise ConfigError("not a station CSV (expected a header with station_time and module)", source=str(p), line=1)
        for row in reader:
            if row.get("module") is None or row.get("station_time") in (None, ""):
                continue
            try:
                t = float(row["station_time"])
            except ValueError:
                continue
            last_time = max(last_time, t)
            latest[row["module"]] = row
    records: dict[str, IterationRecord] = {}
    extra: dict[str, dict[str, str]] = {}
    for m, row in latest.items():
        try:
            records[m] = row_to_record(row)
        except (KeyError, ValueError, TypeError):
            # a half-written last row after a crash: skip that module's broken row
            log.warning("%s: the last row of %s cannot be read; skipped", p, m)
            continue
        extra[m] = {k: row.get(k) or "" for k in STATION_CSV_COLUMNS[:1] + STATION_EXTRA_COLUMNS}
    return last_time, records, extra
