"""The record of one module iteration: what a node logs, publishes and the station keeps.

Pure data; the codec (versioned envelope, bytes) builds on it. Lists are per port:
3 parent ports (index 0..2 = parent port 1..3) and 2 leaf ports (index 0..1 = leaf 1..2).
Values of S, V and R are in [0, 1]; ``None`` marks a port that is not connected.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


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
    for p in range(N_PARENT_PORTS):
        row[f"R_in_{p + 1}"] = r.R_in[p]
        row[f"parent_connected_{p + 1}"] = int(r.parent_connected[p])
        row[f"S_out_{p + 1}"] = r.S_out[p]
    for i in range(N_LEAF_PORTS):
        row[f"S_{i + 1}"] = r.S[i]
        row[f"V_{i + 1}"] = r.V[i]
        row[f"R_out_{i + 1}"] = r.R_out[i]
        row[f"child_connected_{i + 1}"] = int(r.child_connected[i])
        row[f"light_{i + 1}"] = r.light[i]
        row[f"tilt_{i + 1}"] = r.tilt[i]
        for k in range(N_LIGHT_SENSORS):
            row[f"light_raw_{i + 1}_{k + 1}"] = r.light_raw[i][k]
        for a, v in zip("xyz", r.accel[i]):
            row[f"accel_{i + 1}_{a}"] = v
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
