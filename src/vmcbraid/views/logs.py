"""Reading module and station CSV logs, and the recorded-messages (JSON lines) format.

Both CSVs share :data:`~vmcbraid.telemetry.schema.RECORD_COLUMNS`:

* a **module CSV** (written by the node) has those columns first, possibly more after;
* a **station CSV** (written by the station aggregator) has ``station_time`` first, then
  the record columns, then ``parents`` (the leaf ports the module's root is plugged into,
  ``;``-joined), ``last_seen``, ``stale``, ``gaps`` and ``restarts``.

A file is told apart by the presence of the ``station_time`` column. Every row becomes a
:class:`LogEntry`; a truncated or foreign file raises one :class:`ConfigError` naming the
file and line.

The **recording** format (``format = "vmcbraid.recording"``, version 1) is JSON lines: a
header line ``{"format": "vmcbraid.recording", "version": 1}`` then one message per line,
``{"station_time": t, "record": {IterationRecord fields}, "parents": [...], "status":
{ModuleStatus fields}}`` (``parents`` and ``status`` optional).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from ..files import MAX_LOG_BYTES, atomic_write_text, read_text
from ..model.advisor import natural_key
from ..model.errors import ConfigError, StructureError
from ..model.reader import read_json_lines, short
from ..model.structure import MAX_PARENTS, LeafPort, Structure
from ..telemetry.health import ModuleStatus
from ..telemetry.schema import (
    OPTIONAL_PREFIXES,
    RECORD_COLUMNS,
    STATION_CSV_COLUMNS,
    TEXT_COLUMNS,
    IterationRecord,
    checked_cells,
    csv_header,
    format_rows,
    record_to_row,
    row_to_record,
    station_row,
)

# the station columns this reader needs (a subset of STATION_EXTRA_COLUMNS; the others are optional)
_NEEDED_STATION_COLUMNS = ["parents", "last_seen", "stale", "gaps", "restarts"]
RECORDING_FORMAT = "vmcbraid.recording"
RECORDING_VERSION = 1


@dataclass(slots=True)
class LogEntry:
    """One message as the station kept it (or one module iteration from a module CSV).

    Attributes:
        station_time: when the station had it (seconds); the record's own time for a module CSV.
        record: the module's iteration.
        parents: leaf ports the module's root is plugged into; None when the log does not say.
        status: the station's view of the module's health; None when the log does not say.
        line: 1-based line in the file it came from (0 when built in memory).
    """

    station_time: float
    record: IterationRecord
    parents: list[str] | None = None
    status: ModuleStatus | None = None
    line: int = 0


@dataclass(slots=True)
class Log:
    """The entries of one log file, in file order.

    Attributes:
        path: the file.
        kind: ``"station"``, ``"module"`` or ``"recording"``.
        entries: its rows.
        warnings: what was left out when it was read: a link of the ``parents`` column that
            would make an impossible structure (:func:`check_parents`), one line each, at most
            :data:`MAX_LOG_WARNINGS` and then a count.
    """

    path: str
    kind: str
    entries: list[LogEntry]
    warnings: list[str] = field(default_factory=list)

    @property
    def start_time(self) -> float:
        """Time of the earliest record in the log (seconds): time 0 of the figures' axes."""
        return min(e.record.time for e in self.entries)

    @property
    def run_start(self) -> float:
        """Time 0 of the figures' axes: the run's start (0) when the log carries run time (a
        twin run), else :attr:`start_time` (see :mod:`vmcbraid.views.timefmt`)."""
        from .timefmt import axis_origin

        return axis_origin(self.start_time)

    @property
    def modules(self) -> list[str]:
        """Module ids in the log, in natural order (RPN2 before RPN10)."""
        return sorted({e.record.module for e in self.entries}, key=natural_key)


def _float(row: dict[str, Any], key: str) -> float:
    v = float(row[key])
    if math.isnan(v):
        raise ValueError(f"column {key!r} is empty")
    return v


def _row_error(exc: Exception, row: dict[str, Any] | None = None) -> str:
    if isinstance(exc, KeyError):
        return f"missing value for column {exc.args[0]!r}"
    if str(exc).startswith("column "):
        return str(exc)
    if row is not None:
        for key in STATION_CSV_COLUMNS:
            if key not in row:
                continue
            value = row[key]
            if key in TEXT_COLUMNS or (value == "" and key.startswith(OPTIONAL_PREFIXES)):
                continue
            try:
                float(value)
            except (TypeError, ValueError):
                return f"column {key!r}: expected a number, found {value!r}"
    return str(exc)


def load_log(path: str | os.PathLike[str], header_only_ok: bool = False) -> Log:
    """Read a module CSV, a station CSV or a recording (JSON lines), told apart by content.

    ``header_only_ok``: a CSV with its header and no rows yet (a module that had not iterated
    when the run ended) is a log of no entries instead of an error.

    Raises:
        ConfigError: naming the file and line when the file is empty, foreign (not the
            expected columns), truncated (a short row) or holds a value that is not a number.
    """
    source = str(path)
    text = read_text(path, MAX_LOG_BYTES)
    if text.lstrip().startswith("{"):
        log = _read_recording(text, source)
    else:
        log = _read_csv(text, source, header_only_ok)
    check_parents(log)
    return log


MAX_LOG_WARNINGS = 20
"""Warnings kept per log; the rest are counted in one more line."""


def check_parents(log: Log) -> None:
    """Check the ``parents`` of every row as a connectivity file's are checked
    (:meth:`vmcbraid.model.Structure.attach`, in file order, each module's latest row standing):

    * a leaf port that is no leaf port, a fourth parent, a module on itself or on the same
      leaf twice in one row are errors (a station never writes them): one
      :class:`ConfigError` at the row's line, column ``parents``;
    * a parent module that is no module of the log, a leaf that another module holds at that
      moment, or a link that would close a cycle (a log edited, or telemetry forged) are left
      out of the row's parents, with one warning naming the file and line (:attr:`Log.warnings`):
      the structure drawn from the log is always one that can be braided.
    """
    if log.kind == "module" or all(e.parents is None for e in log.entries):
        return
    st = Structure()
    for m in log.modules:
        st.add_module(m)
    held: dict[str, tuple[str, ...]] = {}  # module -> its parents as last written, when all were kept
    dropped = 0
    for e in log.entries:
        if e.parents is None:
            continue
        module = e.record.module
        written = tuple(e.parents)
        if held.get(module) == written:  # the same as the module's last row: nothing to check again
            continue
        ports = _row_ports(log.path, e, written)
        for old in list(st.module(module).parents):
            st.detach(module, old)
        kept: list[str] = []
        for port in ports:
            try:
                st.attach(module, port)
            except StructureError as exc:
                dropped += 1
                if len(log.warnings) < MAX_LOG_WARNINGS:
                    log.warnings.append(f"{log.path}:{e.line}: parents: {exc.message}; that link is left out")
                continue
            kept.append(str(port))
        if len(kept) == len(ports):
            held[module] = written
        else:
            held.pop(module, None)
        e.parents = kept
    if dropped > MAX_LOG_WARNINGS:
        log.warnings.append(f"{log.path}: parents: {dropped - MAX_LOG_WARNINGS} more links left out")


def _row_ports(source: str, e: LogEntry, written: tuple[str, ...]) -> list[LeafPort]:
    def fail(message: str) -> ConfigError:
        return ConfigError(f"bad row: column 'parents': {message}", source=source, line=e.line)

    module = e.record.module
    if len(written) > MAX_PARENTS:
        raise fail(f"{len(written)} parents; a module has at most {MAX_PARENTS} parent ports")
    ports = []
    for text in written:
        try:
            port = LeafPort.parse(text)
        except StructureError as exc:
            raise fail(exc.message) from None
        if port.module == module:
            raise fail(f"{module} is plugged into its own leaf '{port}'")
        if port in ports:
            raise fail(f"leaf port '{port}' is listed twice")
        ports.append(port)
    return ports


def _read_csv(text: str, source: str, header_only_ok: bool = False) -> Log:
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise ConfigError(
            "empty file; expected a module or station CSV with a header row", source=source, line=1
        ) from None
    except csv.Error as exc:
        raise ConfigError(f"not a CSV file ({exc})", source=source, line=1) from None
    missing = [c for c in RECORD_COLUMNS if c not in header]
    if missing:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise ConfigError(
            f"not a vmcbraid module or station CSV: the header lacks column(s) {shown} "
            f"(expected the columns of vmcbraid.telemetry.schema.RECORD_COLUMNS)",
            source=source,
            line=1,
        )
    station = "station_time" in header
    if station:
        lacking = [c for c in _NEEDED_STATION_COLUMNS if c not in header]
        if lacking:
            raise ConfigError(f"station CSV header lacks column(s) {', '.join(lacking)}", source=source, line=1)
    entries: list[LogEntry] = []
    while True:
        try:
            cells = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            raise ConfigError(f"malformed CSV ({exc})", source=source, line=reader.line_num) from None
        line = reader.line_num
        if not cells:
            continue
        if len(cells) != len(header):
            raise ConfigError(
                f"truncated or malformed row: expected {len(header)} cells as in the header, found {len(cells)}",
                source=source,
                line=line,
            )
        row = dict(zip(header, cells))
        try:
            row.update(checked_cells(row, header))
            record = row_to_record(row)
            if station:
                entry = LogEntry(
                    station_time=_float(row, "station_time"),
                    record=record,
                    parents=[p for p in row["parents"].split(";") if p],
                    status=ModuleStatus(
                        module=record.module,
                        last_seen=_float(row, "last_seen"),
                        stale=bool(int(float(row["stale"]))),
                        gaps=int(float(row["gaps"])),
                        restarts=int(float(row["restarts"])),
                        boot_id=record.boot_id,
                    ),
                    line=line,
                )
            else:
                entry = LogEntry(station_time=record.time, record=record, line=line)
        except (ValueError, KeyError, TypeError, OverflowError) as exc:
            raise ConfigError(f"bad row: {_row_error(exc, row)}", source=source, line=line) from None
        entries.append(entry)
    if not entries and not header_only_ok:
        raise ConfigError("the log has a header but no rows", source=source, line=2)
    return Log(source, "station" if station else "module", entries)


def _read_recording(text: str, source: str) -> Log:
    entries: list[LogEntry] = []
    header_seen = False
    for line_no, doc in read_json_lines(text, source, constants=False):  # NaN is no number a log may hold
        if not header_seen:
            if doc.get("format") != RECORDING_FORMAT:
                raise ConfigError(
                    f'expected a header line {{"format": "{RECORDING_FORMAT}", "version": {RECORDING_VERSION}}}',
                    source=source,
                    line=line_no,
                )
            if doc.get("version") != RECORDING_VERSION:
                raise ConfigError(
                    f"unsupported {RECORDING_FORMAT} version {doc.get('version')!r}; this program reads version {RECORDING_VERSION}",
                    source=source,
                    line=line_no,
                    key="version",
                )
            header_seen = True
            continue
        try:
            given = doc["record"]
            if not isinstance(given, dict):
                raise TypeError(f"'record' is {short(given)}, expected an object")
            row = record_to_row(IterationRecord.from_dict(given))
            row.update(checked_cells(row, RECORD_COLUMNS))
            record = row_to_record(row)
            status = doc.get("status")
            if status is not None and not isinstance(status, dict):
                raise TypeError(f"'status' is {short(status)}, expected an object")
            st_time = doc.get("station_time", record.time)
            stamp = checked_cells({"station_time": st_time}, ["station_time"])["station_time"]
            parents = doc.get("parents")
            if parents is not None and (not isinstance(parents, list) or not all(isinstance(p, str) for p in parents)):
                raise TypeError(f"'parents' is {short(parents)}, expected a list of leaf ports")
            entries.append(
                LogEntry(
                    station_time=stamp,
                    record=record,
                    parents=None if parents is None else list(parents),
                    status=None if status is None else ModuleStatus(**status),
                    line=line_no,
                )
            )
        except (KeyError, TypeError, ValueError, IndexError, OverflowError, AttributeError) as exc:
            raise ConfigError(f"bad message: {_row_error(exc)}", source=source, line=line_no) from None
    if not entries:
        raise ConfigError("the recording holds no messages", source=source, line=1)
    return Log(source, "recording", entries)


def with_breaks(t: list[float], records: Sequence[IterationRecord]) -> tuple[list[float], list[IterationRecord | None]]:
    """Insert a break (None) where records are missing, so plotted lines do not bridge a gap.

    Args:
        t: times of the records (seconds), ascending.
        records: the records.

    Returns:
        Times and records with a ``None`` record half-way into every gap longer than 2.5
        times the median interval.
    """
    steps = sorted(b - a for a, b in itertools.pairwise(t) if b > a)
    if not steps:
        return t, list(records)
    limit = 2.5 * steps[len(steps) // 2]
    out_t: list[float] = []
    out_r: list[IterationRecord | None] = []
    for i, (ti, r) in enumerate(zip(t, records)):
        if i and ti - t[i - 1] > limit:
            out_t.append((ti + t[i - 1]) / 2)
            out_r.append(None)
        out_t.append(ti)
        out_r.append(r)
    return out_t, out_r


# --- writing (examples, tests, and the station's own format) ------------------------------


def entry_row(entry: LogEntry) -> dict[str, Any]:
    """One station CSV row (keys :data:`~vmcbraid.telemetry.schema.STATION_CSV_COLUMNS`) for an
    entry; what the entry does not know (inferred parents, seq, messages) stays empty."""
    st = entry.status or ModuleStatus(entry.record.module, last_seen=entry.station_time)
    return station_row(
        entry.record,
        station_time=entry.station_time,
        parents=entry.parents or [],
        last_seen=st.last_seen,
        stale=st.stale,
        gaps=st.gaps,
        restarts=st.restarts,
        late=None,
        clock_step=None,
    )


def _csv_text(columns: list[str], rows: Iterable[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


def write_station_csv(path: str | os.PathLike[str], entries: Iterable[LogEntry]) -> None:
    """Write entries as a station CSV (atomically), in the station's format (one row per entry)."""
    text, _ = format_rows(entry_row(e) for e in entries)
    atomic_write_text(path, csv_header() + text)


def write_module_csv(path: str | os.PathLike[str], records: Iterable[IterationRecord]) -> None:
    """Write records as a module CSV (atomically)."""
    atomic_write_text(path, _csv_text(RECORD_COLUMNS, (record_to_row(r) for r in records)))


def write_recording(path: str | os.PathLike[str], entries: Iterable[LogEntry]) -> None:
    """Write entries as a recording (JSON lines, atomically)."""
    lines = [json.dumps({"format": RECORDING_FORMAT, "version": RECORDING_VERSION})]
    for e in entries:
        doc: dict[str, Any] = {"station_time": e.station_time, "record": e.record.to_dict()}
        if e.parents is not None:
            doc["parents"] = e.parents
        if e.status is not None:
            doc["status"] = asdict(e.status)
        lines.append(json.dumps(doc))
    atomic_write_text(path, "\n".join(lines) + "\n")
