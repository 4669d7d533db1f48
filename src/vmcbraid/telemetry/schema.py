"""The record of one module iteration: what a node logs, publishes and the station keeps.

Pure data; the codec (versioned envelope, bytes) builds on it. Lists are per port:
3 parent ports (index 0..2 = parent port 1..3) and 2 leaf ports (index 0..1 = leaf 1..2).
Values of S, V and R are in [0, 1]; ``None`` marks a port that is not connected.

The flat rows of the module and station CSVs are defined here too: their columns, the range of
every cell (:data:`CELL_RANGES`, what every reader accepts), and the one builder and formatter
of station rows (:func:`station_row`, :func:`format_rows`) behind every station-CSV writer (the
station, the twin, :func:`vmcbraid.views.logs.write_station_csv`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from ..model.ids import MODULE_ID_RULE, is_module_id
from ..model.reader import MAX_INT, short


@dataclass(slots=True)
class IterationRecord:
    """The full state of one iteration of one module.

    Attributes:
        module: module id, e.g. ``RPN1``.
        boot_id: random id chosen at each start of the node process.
        iteration: iteration count, never going backwards across restarts.
        time: wall-clock time of the iteration (seconds since the Unix epoch; the twin's
            virtual clock in twin runs).
        genome_checksum: :meth:`vmcbraid.model.Genome.checksum` of the genome in use.
        R_in: resource received per parent port (None when not connected).
        R: the module's resource (generated R0 when no parent is connected).
        generated: True when R was generated (no parent connected).
        S: success per leaf port (from the child or produced by the tip).
        V: vessel per leaf port.
        R_out: resource sent per leaf port.
        S_m: the module's success.
        S_out: success sent per parent port (None when not connected).
        parent_connected, child_connected: link state per parent / leaf port.
        light_raw: per leaf, the 4 photoresistor readings as ADC fractions 0..1.
        light: per leaf, calibrated light λ 0..1.
        accel: per leaf, accelerometer reading (x, y, z) in g.
        tilt: per leaf, φ = 1 − θ/180° (0..1).
        events: what happened this iteration (``plug parent 1``, ``unplug leaf 2``,
            ``sensor light leaf 1 failed``, ``boot``, ...).
        dropped: telemetry messages dropped so far by this boot of the node.
    """

    module: str
    boot_id: str
    iteration: int
    time: float
    genome_checksum: str
    R_in: list[float | None]
    R: float
    generated: bool
    S: list[float]
    V: list[float]
    R_out: list[float]
    S_m: float
    S_out: list[float | None]
    parent_connected: list[bool]
    child_connected: list[bool]
    light_raw: list[list[float]] = field(default_factory=lambda: [[0.0] * 4, [0.0] * 4])
    light: list[float] = field(default_factory=lambda: [0.0, 0.0])
    accel: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    tilt: list[float] = field(default_factory=lambda: [1.0, 1.0])
    events: list[str] = field(default_factory=list)
    dropped: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IterationRecord:
        return cls(**data)

    def free_leaf_R(self) -> dict[str, float]:
        """R at this module's free leaf ports, keyed ``RPN1-1``/``RPN1-2``."""
        return {f"{self.module}-{i + 1}": self.R_out[i] for i in range(len(self.R_out)) if not self.child_connected[i]}


# --- flat rows for CSV logs ---------------------------------------------------------------
# The module CSV (node) and the station CSV share these columns, so the same analysis and
# figures read logs from hardware and twin runs alike. Per-port columns end in the port
# number: R_in_1..R_in_3 (parent ports), S_1, S_2 (leaf ports); light_raw_L_K is sensor K of
# leaf L; accel_L_x/y/z in g. Empty cells mean "not connected". ``events`` is ';'-joined.

N_PARENT_PORTS = 3
N_LEAF_PORTS = 2
N_LIGHT_SENSORS = 4


def _parent_cols(name: str) -> list[str]:
    return [f"{name}_{p + 1}" for p in range(N_PARENT_PORTS)]


def _leaf_cols(name: str) -> list[str]:
    return [f"{name}_{i + 1}" for i in range(N_LEAF_PORTS)]


RECORD_COLUMNS: list[str] = (
    ["time", "module", "boot_id", "iteration", "genome_checksum", "R", "generated"]
    + _parent_cols("R_in")
    + _parent_cols("parent_connected")
    + _leaf_cols("S")
    + _leaf_cols("V")
    + _leaf_cols("R_out")
    + _leaf_cols("child_connected")
    + ["S_m"]
    + _parent_cols("S_out")
    + _leaf_cols("light")
    + [f"light_raw_{i + 1}_{k + 1}" for i in range(N_LEAF_PORTS) for k in range(N_LIGHT_SENSORS)]
    + _leaf_cols("tilt")
    + [f"accel_{i + 1}_{a}" for i in range(N_LEAF_PORTS) for a in "xyz"]
    + ["dropped", "events"]
)
"""The columns of a module CSV (one row per iteration), in order."""

STATION_EXTRA_COLUMNS: list[str] = [
    "parents",
    "inferred_parents",
    "last_seen",
    "stale",
    "gaps",
    "restarts",
    "seq",
    "messages",
    "late",
    "clock_step",
]
"""What the station adds to a module's record in each station CSV row (docs/telemetry.md)."""

STATION_CSV_COLUMNS: list[str] = ["station_time", *RECORD_COLUMNS, *STATION_EXTRA_COLUMNS]
"""The columns of a station CSV, in order: the one schema that writers and readers share."""

TEXT_COLUMNS: frozenset[str] = frozenset(
    {"module", "boot_id", "genome_checksum", "events", "parents", "inferred_parents"}
)
"""The columns of a module or station CSV that hold text (ids, checksums, ``;``-joined events
and leaf ports); every other column is a number (an empty cell: no value)."""


_R_IN_COLS = _parent_cols("R_in")
_PARENT_CONNECTED_COLS = _parent_cols("parent_connected")
_S_OUT_COLS = _parent_cols("S_out")
_LEAF_COLS = [(_leaf_cols(name), name) for name in ("S", "V", "R_out", "light", "tilt")]
_CHILD_CONNECTED_COLS = _leaf_cols("child_connected")
_LIGHT_RAW_COLS = [[f"light_raw_{i + 1}_{k + 1}" for k in range(N_LIGHT_SENSORS)] for i in range(N_LEAF_PORTS)]
_ACCEL_COLS = [[f"accel_{i + 1}_{a}" for a in "xyz"] for i in range(N_LEAF_PORTS)]


def record_to_row(r: IterationRecord) -> dict[str, Any]:
    """Flatten a record into one CSV row keyed by :data:`RECORD_COLUMNS` (None → empty cell)."""
    row: dict[str, Any] = {
        "time": r.time,
        "module": r.module,
        "boot_id": r.boot_id,
        "iteration": r.iteration,
        "genome_checksum": r.genome_checksum,
        "R": r.R,
        "generated": int(r.generated),
        "S_m": r.S_m,
        "dropped": r.dropped,
        "events": ";".join(r.events),
    }
    # (column names made once: this runs for every row the station writes, 2,000 a second)
    for p in range(N_PARENT_PORTS):
        row[_R_IN_COLS[p]] = r.R_in[p]
        row[_PARENT_CONNECTED_COLS[p]] = int(r.parent_connected[p])
        row[_S_OUT_COLS[p]] = r.S_out[p]
    for cols, name in _LEAF_COLS:
        values = getattr(r, name)
        for i in range(N_LEAF_PORTS):
            row[cols[i]] = values[i]
    for i in range(N_LEAF_PORTS):
        row[_CHILD_CONNECTED_COLS[i]] = int(r.child_connected[i])
        raw, cols = r.light_raw[i], _LIGHT_RAW_COLS[i]
        for k in range(N_LIGHT_SENSORS):
            row[cols[k]] = raw[k]
        row.update(zip(_ACCEL_COLS[i], r.accel[i]))
    return row


def row_to_record(row: dict[str, Any]) -> IterationRecord:
    """Rebuild a record from a row as read back by :mod:`csv` (strings) or pandas (numbers).

    Raises ValueError or KeyError on a malformed row; callers add the file and line.
    """

    def num(key: str) -> float:
        return float(row[key])

    def opt(key: str) -> float | None:
        v = row[key]
        if v is None or v == "" or (isinstance(v, float) and v != v):
            return None
        return float(v)

    def flag(key: str) -> bool:
        return bool(int(float(row[key])))

    events = row.get("events") or ""
    if isinstance(events, float):  # pandas reads an empty column as NaN
        events = ""
    return IterationRecord(
        module=str(row["module"]),
        boot_id=str(row["boot_id"]),
        iteration=int(float(row["iteration"])),
        time=num("time"),
        genome_checksum=str(row["genome_checksum"]),
        R_in=[opt(f"R_in_{p + 1}") for p in range(N_PARENT_PORTS)],
        R=num("R"),
        generated=flag("generated"),
        S=[num(f"S_{i + 1}") for i in range(N_LEAF_PORTS)],
        V=[num(f"V_{i + 1}") for i in range(N_LEAF_PORTS)],
        R_out=[num(f"R_out_{i + 1}") for i in range(N_LEAF_PORTS)],
        S_m=num("S_m"),
        S_out=[opt(f"S_out_{p + 1}") for p in range(N_PARENT_PORTS)],
        parent_connected=[flag(f"parent_connected_{p + 1}") for p in range(N_PARENT_PORTS)],
        child_connected=[flag(f"child_connected_{i + 1}") for i in range(N_LEAF_PORTS)],
        light_raw=[[num(f"light_raw_{i + 1}_{k + 1}") for k in range(N_LIGHT_SENSORS)] for i in range(N_LEAF_PORTS)],
        light=[num(f"light_{i + 1}") for i in range(N_LEAF_PORTS)],
        accel=[[num(f"accel_{i + 1}_{a}") for a in "xyz"] for i in range(N_LEAF_PORTS)],
        tilt=[num(f"tilt_{i + 1}") for i in range(N_LEAF_PORTS)],
        events=[e for e in str(events).split(";") if e],
        dropped=int(float(row.get("dropped") or 0)),
    )


# --- the cells of a module or station CSV: what every reader accepts -------------------------
OPTIONAL_PREFIXES = ("R_in_", "S_out_")
"""Columns whose empty cell is a value (a port not connected); every other numeric cell must hold a number."""
TIME_LIMIT = 1e11
"""Largest time in a log (seconds since the epoch, or virtual seconds): the year 5138."""
_TOL = 1e-9


def _cell_ranges() -> dict[str, tuple[float, float, bool]]:
    """Per numeric column: (low, high, integer). What a node, the twin or the station writes."""
    out: dict[str, tuple[float, float, bool]] = {}
    for c in STATION_CSV_COLUMNS:
        if c in ("time", "station_time", "last_seen"):
            out[c] = (0.0, TIME_LIMIT, False)
        elif c in ("iteration", "dropped", "gaps", "restarts"):
            out[c] = (0.0, float(MAX_INT), True)
        elif c == "stale" or c.startswith(("generated", "parent_connected_", "child_connected_")):
            out[c] = (0.0, 1.0, True)
        elif c == "R" or c.startswith("R_out_"):
            out[c] = (0.0, 3.0, False)  # up to three parents' resource
        elif c == "S_m" or c.startswith("S_out_"):
            out[c] = (0.0, 2.0, False)  # two leaves' success
        elif c.startswith(("R_in_", "S_", "V_", "light", "tilt_")):
            out[c] = (0.0, 1.0, False)
        elif c.startswith("accel_"):
            out[c] = (-16.0, 16.0, False)  # g: the LIS3DH's largest full scale
    return out


CELL_RANGES = _cell_ranges()
"""The documented range of every numeric column the log readers take (docs/security.md): what a
node, the twin or the station writes."""


def _fmt(x: float) -> str:
    return str(int(x)) if x.is_integer() and abs(x) < 1e16 else f"{x:g}"


def checked_cells(row: dict[str, Any], columns: Iterable[str]) -> dict[str, Any]:
    """The numeric cells of ``row`` as floats, each finite and in its :data:`CELL_RANGES` range.

    Raises:
        ValueError: naming the column, the value and its range.
    """
    out: dict[str, Any] = {}
    for c in columns:
        rng = CELL_RANGES.get(c)
        if rng is None:
            continue
        v = row[c]
        if (v is None or v == "") and c.startswith(OPTIONAL_PREFIXES):
            out[c] = ""
            continue
        if isinstance(v, str):
            try:
                x = float(v)
            except ValueError:
                raise ValueError(f"column {c!r}: expected a number, found {short(v)}") from None
        elif isinstance(v, (int, float)):  # a recording's JSON numbers (a bool is 0/1)
            x = float(v) if not (isinstance(v, int) and abs(v) > 1e300) else math.inf
        else:
            raise ValueError(f"column {c!r}: expected a number, found {short(v)}")
        low, high, integer = rng
        kind = "an integer" if integer else "a number"
        if not math.isfinite(x) or not low - _TOL <= x <= high + _TOL or (integer and x != int(x)):
            raise ValueError(
                f"column {c!r}: {short(v)} is out of range; expected {kind} in [{_fmt(low)}, {_fmt(high)}]"
            )
        out[c] = x
    if "module" in row and not is_module_id(row["module"]):
        raise ValueError(f"column 'module': expected a module id ({MODULE_ID_RULE}), found {short(row['module'])}")
    return out


def check_cells(row: dict[str, Any]) -> dict[str, Any]:
    """The numeric cells of a log row as floats, each in its :data:`CELL_RANGES` range, and
    its module id checked (every column of the row).

    Raises:
        ValueError: naming the column, the value and its range.
    """
    return checked_cells(row, row.keys())


# --- station CSV rows: the one row builder and formatter of every station-CSV writer ----------
def station_row(
    record: IterationRecord,
    *,
    station_time: float,
    parents: Iterable[str],
    last_seen: float,
    stale: bool,
    gaps: int,
    restarts: int,
    inferred_parents: Iterable[str] = (),
    seq: int | None = None,
    messages: int | None = None,
    late: int | None = 0,
    clock_step: float | None = 0,
) -> dict[str, Any]:
    """One station CSV row (keys :data:`STATION_CSV_COLUMNS`): the record's shared columns plus
    the station's (docs/telemetry.md).

    Args:
        record: the module's latest record.
        station_time: when the row was taken (seconds: the station's wall clock, or run time).
        parents, inferred_parents: leaf ports (``RPN1-1``) from the connectivity file / inferred
            from the values; ``;``-joined in the cell.
        last_seen, stale, gaps, restarts: the module's :class:`~vmcbraid.telemetry.health.ModuleStatus`.
        seq: the last sequence number received (None where the source has none, e.g. the twin).
        messages, late: messages accepted by this station run / of those, sent before it started.
        clock_step: the step of the station's wall clock seen since the previous interval
            (seconds; 0 when none).

    ``None`` is an empty cell: a value the writer's source does not know.
    """
    row = record_to_row(record)
    row.update(
        station_time=station_time,
        parents=";".join(parents),
        inferred_parents=";".join(inferred_parents),
        last_seen=last_seen,
        stale=int(stale),
        gaps=gaps,
        restarts=restarts,
        seq=seq,
        messages=messages,
        late=late,
        clock_step=clock_step,
    )
    return row


def format_rows(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] | None = None) -> tuple[str, int]:
    """CSV text of station rows (without header) in :data:`STATION_CSV_COLUMNS` order (or
    ``columns``, an earlier version's prefix of them), and the row count.

    A cell is the value's ``str()`` (a float its shortest exact form), ``None`` or a missing key
    an empty cell; writers round their clock readings before (the station to µs and ms).
    """
    buf = io.StringIO()
    keys = list(columns or STATION_CSV_COLUMNS)
    cells = [[row.get(k) for k in keys] for row in rows]  # (csv.DictWriter's per-row checks cost as much again)
    csv.writer(buf, lineterminator="\n").writerows(cells)
    return buf.getvalue(), len(cells)


def csv_header(columns: Sequence[str] | None = None) -> str:
    """The header line of a station CSV (:data:`STATION_CSV_COLUMNS`, or ``columns``)."""
    return ",".join(columns or STATION_CSV_COLUMNS) + "\n"
