"""A recorded run, read for re-enactment and fitting: per module, its iterations as arrays.

A **run** is what a plant (or a twin) leaves behind: a folder of module CSVs (one per Pi, or
``twin run --out``), or a station CSV with the connectivity file kept beside it. Every file
goes through the project's readers (:func:`vmcbraid.views.logs.load_log`, the connectivity
reader), so a bad cell is already a located error; this module then checks what a fit needs
of the run as a whole and turns each module's log into arrays (:class:`ModuleTrack`).

What is checked, and what happens when it fails:

* **errors** (:class:`~vmcbraid.model.ConfigError`, naming the file and line): a clock that
  steps within one boot (time going backwards, or jumping by more than
  :data:`CLOCK_STEP_SECONDS` between two consecutive iterations); a log whose rows name another
  module than its file (an unknown id); modules grown with different genomes; a connectivity
  file that names a module without a log, misses a module that has one, or disagrees with what
  the modules' values say is plugged where; a parent port that receives values no recorded
  module sends (a module's log is missing);
* **stated gaps** (:attr:`Recording.gaps`, each with file and line; the fit leaves those
  times out and the report lists them): rows missing within a boot (the iteration count
  jumps), or a pause of the records; a link that read nothing for a few records between two
  connected stretches (a flicker); a short connected stretch whose values match no leaf; a
  module CSV with its header and no rows (a module plugged in as the run ended, before its
  first iteration: the module is left out, :attr:`Recording.unrecorded`).
  Restarts are not gaps but story (crash and restart).

Which leaf each module is plugged into, and when, comes from the values themselves: over
each stretch in which a parent port is connected, what it receives is matched against what
every occupied leaf sent just before (the station's inference matches live windows the same
way, against the nearest record); a connectivity file, when there is one, must agree with it.
"""

from __future__ import annotations

import csv
import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import MAX_LOG_BYTES, read_text
from ..model import ConfigError
from ..model.advisor import natural_key
from ..model.ids import is_module_id
from ..model.reader import path_of, read_toml
from ..station.connectivity import Connectivity, parse_connectivity
from ..telemetry.schema import IterationRecord
from ..views.logs import Log, load_log
from ..views.timefmt import axis_origin

STATION_FILE = "station.csv"
CONNECTIVITY_FILE = "connectivity.toml"
GENOME_FILE = "genome.toml"
SUMMARY_FILE = "summary.json"

CLOCK_STEP_SECONDS = 60.0
"""Two consecutive iterations of one boot further apart than this (and than
:data:`CLOCK_STEP_FACTOR` typical waits) mean the module's clock stepped: an error."""
CLOCK_STEP_FACTOR = 20.0
GAP_FACTOR = 3.0
"""A pause longer than this many of the module's longest usual waits (its 99th percentile)
is a stated gap, and so is any jump of the iteration count."""
MATCH_TOLERANCE = 0.05
"""Largest mean mismatch of R and S (0..1) between what a parent port receives and what a
leaf sends for the two to count as plugged together (link noise on hardware is about ±0.01)."""
FLICKER_RECORDS = 3
"""A parent port that reads nothing for at most this many records between two connected
stretches flickered: one stretch (and a stated gap)."""
SHORT_STRETCH = 20
"""A connected stretch of fewer records whose values match no leaf is a stated gap, when the
port has other stretches (settling values, a noisy moment of the link)."""
MATCH_WINDOW = 200
"""Most records of a connected stretch compared when matching it to a leaf."""

_ROTATED = re.compile(r"\.\d{8}T\d{6}Z$")  # CsvLog's name for a log put aside: RPN1.20260501T120000Z.csv


@dataclass(frozen=True, slots=True)
class Gap:
    """Something the run lacks that the fit works around (stated in the report).

    Attributes:
        module: the module concerned.
        start, end: run time (seconds since the run's start) of the missing stretch.
        source, line: where it shows (file and line of the first row after it).
        text: what it is, in words.
    """

    module: str
    start: float
    end: float
    source: str
    line: int
    text: str

    def where(self) -> str:
        """``FILE:LINE``."""
        return f"{self.source}:{self.line}"


@dataclass(slots=True)
class Plug:
    """One stretch during which a module's parent port was plugged into a leaf.

    Attributes:
        module: the child module.
        parent_port: its parent port (1..3).
        leaf: the leaf port it was plugged into (``RPN1-2``).
        start, end: run time of its first and last connected record (seconds).
        error: mean mismatch of the values (0..1).
        ambiguous: another leaf matched as well.
    """

    module: str
    parent_port: int
    leaf: str
    start: float
    end: float
    error: float
    ambiguous: bool = False


@dataclass(slots=True)
class Boot:
    """One boot of a module's node: indices ``first..last`` (inclusive) of its records."""

    boot_id: str
    first: int
    last: int


@dataclass(slots=True)
class ModuleTrack:
    """One module's records as arrays (times are run time: seconds since the run's start).

    Attributes:
        id: the module.
        source: the file its rows came from.
        records: the records, in time order.
        lines: each record's line in ``source``.
        t: ``(n,)`` run time.
        raw: ``(n, 2, 4)`` each photoresistor's raw reading (ADC fraction).
        light: ``(n, 2)`` λ per leaf as the node computed it.
        accel: ``(n, 2, 3)`` each leaf's accelerometer (g).
        light_ok, tilt_ok: ``(n, 2)`` the sensor gave a fresh reading (True when the log does not say).
        calibration: ``(2, 4, 2)`` the ``(dark, bright)`` the node calibrated each sensor with
            (from the logged calibrated readings; None when the log does not have them).
        S, V, R_out: ``(n, 2)`` per leaf port; R: ``(n,)``; R_in, S_out: ``(n, 3)`` (NaN: not connected).
        parent_connected: ``(n, 3)``; child_connected: ``(n, 2)``.
        boots: the boots in order.
    """

    id: str
    source: str
    records: list[IterationRecord]
    lines: list[int]
    t: np.ndarray
    raw: np.ndarray
    light: np.ndarray
    accel: np.ndarray
    light_ok: np.ndarray
    tilt_ok: np.ndarray
    calibration: np.ndarray | None
    S: np.ndarray
    V: np.ndarray
    R_out: np.ndarray
    R: np.ndarray
    R_in: np.ndarray
    S_out: np.ndarray
    parent_connected: np.ndarray
    child_connected: np.ndarray
    boots: list[Boot] = field(default_factory=list)

    @property
    def first(self) -> float:
        return float(self.t[0])

    @property
    def last(self) -> float:
        return float(self.t[-1])

    def intervals(self) -> np.ndarray:
        """The time between consecutive records of one boot (seconds), every boot together."""
        out = [np.diff(self.t[b.first : b.last + 1]) for b in self.boots]
        return np.concatenate(out) if out else np.zeros(0)

    def where(self, i: int) -> str:
        """``FILE:LINE`` of record ``i``."""
        return f"{self.source}:{self.lines[i]}"


@dataclass(slots=True)
class Recording:
    """A recorded run (see the module docstring).

    Attributes:
        source: what was given (a folder or a file).
        modules: per module id (natural order), its track.
        origin: the run's time 0 in the logs' own time (0 for a twin's run time; the first
            record for wall-clock logs).
        end: run time of the last record (seconds).
        plugs: every connected stretch, in time order.
        gaps: the stated gaps.
        genome_checksum: the genome every module ran.
        connectivity: the connectivity file, when there is one.
        station: the station CSV, when there is one.
        folder: the run's folder (None when a single file was given).
        unrecorded: modules whose CSV has a header and no rows (left out; a stated gap each).
    """

    source: str
    modules: dict[str, ModuleTrack]
    origin: float
    end: float
    plugs: list[Plug]
    gaps: list[Gap]
    genome_checksum: str
    connectivity: Connectivity | None = None
    station: Log | None = None
    folder: Path | None = None
    unrecorded: tuple[str, ...] = ()

    def plugs_of(self, module: str) -> list[Plug]:
        """The stretches ``module`` was plugged in, in time order."""
        return [p for p in self.plugs if p.module == module]

    def final_parents(self) -> dict[str, list[str]]:
        """Per module, the leaf ports it is plugged into at the end of the run."""
        out: dict[str, list[str]] = {}
        for p in sorted(self.plugs, key=lambda x: (x.module, x.parent_port)):
            track = self.modules[p.module]
            if p.end >= track.last - 1e-9:
                out.setdefault(p.module, []).append(p.leaf)
        return out


# --- reading -----------------------------------------------------------------------------------


def load_recording(path: str | os.PathLike[str], connectivity: str | os.PathLike[str] | None = None) -> Recording:
    """Read a run: a folder (module CSVs, else its ``station.csv``; ``connectivity.toml`` if
    there), or one module or station CSV (or recording) file with ``connectivity`` beside it.

    Raises:
        ConfigError: naming the file (and line) of the first problem (see the module docstring).
    """
    p = Path(path)
    folder: Path | None = None
    logs: list[Log] = []
    header_only: list[Log] = []
    station: Log | None = None
    if p.is_dir():
        folder = p
        csvs = sorted((f for f in p.glob("*.csv") if f.name != STATION_FILE), key=lambda f: natural_key(f.stem))
        module_csvs = [f for f in csvs if is_module_id(f.stem) and not _ROTATED.search(f.stem)]
        if module_csvs:  # every iteration; the station CSV only samples them
            logs = [load_log(f, header_only_ok=True) for f in module_csvs]
            header_only = [log for log in logs if not log.entries]
            logs = [log for log in logs if log.entries]
            if not logs:
                raise ConfigError(
                    "every module CSV has a header but no rows: the run recorded no iteration", source=str(p)
                )
        elif (p / STATION_FILE).is_file():
            station = load_log(p / STATION_FILE)
            logs = [station]
        else:
            raise ConfigError(
                f"no module CSVs (RPN1.csv, ...) and no {STATION_FILE}: expected the folder of a run "
                "(the Pis' logs, or the --out folder of `vmcbraid twin run`)",
                source=str(p),
            )
        if connectivity is None and (p / CONNECTIVITY_FILE).is_file():
            connectivity = p / CONNECTIVITY_FILE
    elif p.is_file() or not p.exists():
        log = load_log(p)
        logs = [log]
        if log.kind == "station":
            station = log
        if connectivity is None and (p.parent / CONNECTIVITY_FILE).is_file():
            connectivity = p.parent / CONNECTIVITY_FILE
    else:
        raise ConfigError("expected a run's folder or a module or station CSV", source=str(p))
    conn = None
    conn_doc = None
    if connectivity is not None:
        text = read_text(connectivity)
        conn = parse_connectivity(text, str(connectivity))
        conn_doc = read_toml(text, str(connectivity))
    tracks = _tracks(logs)
    checksum = _one_genome(tracks)
    origin = axis_origin(min(float(tr.t[0]) for tr in tracks.values()))
    for tr in tracks.values():
        tr.t = tr.t - origin
    gaps = [g for tr in tracks.values() for g in _check_clock(tr)]
    plugs = _plugs(tracks, gaps)
    end = max(tr.last for tr in tracks.values())
    for log in header_only:
        gaps.append(
            Gap(
                Path(log.path).stem,
                end,
                end,
                log.path,
                2,
                "the log has a header but no rows (plugged in as the run ended, before its first iteration): "
                "the module is left out",
            )
        )
    rec = Recording(
        str(p),
        tracks,
        origin,
        end,
        plugs,
        gaps,
        checksum,
        conn,
        station,
        folder,
        tuple(Path(log.path).stem for log in header_only),
    )
    if conn is not None and conn_doc is not None:
        _check_connectivity(rec, conn, conn_doc)
    return rec


def _tracks(logs: list[Log]) -> dict[str, ModuleTrack]:
    """Per module, its records as arrays; a module CSV's rows must all be its file's module."""
    by_module: dict[str, tuple[str, list[IterationRecord], list[int]]] = {}
    for log in logs:
        stem = Path(log.path).stem
        for e in log.entries:
            m = e.record.module
            if log.kind == "module" and m != stem:
                raise ConfigError(
                    f"a row of module {m!r} in the log of {stem!r}: every row of a module CSV is its own module's "
                    "(an unknown id: a log renamed, or two modules with one id)",
                    source=log.path,
                    line=e.line,
                    key="module",
                )
            src = by_module.setdefault(m, (log.path, [], []))
            src[1].append(e.record)
            src[2].append(e.line)
    out: dict[str, ModuleTrack] = {}
    for m in sorted(by_module, key=natural_key):
        source, records, lines = by_module[m]
        if len(logs) == 1 and logs[0].kind != "module":
            # a station CSV repeats a module's latest record until the next one: keep one of each
            seen: set[tuple[str, int]] = set()
            keep = []
            for r, ln in zip(records, lines):
                key = (r.boot_id, r.iteration)
                if key not in seen:
                    seen.add(key)
                    keep.append((r, ln))
            keep.sort(key=lambda x: x[0].time)
            records, lines = [r for r, _ in keep], [ln for _, ln in keep]
        extras = _module_extras(source) if logs[0].kind == "module" else None
        out[m] = track_of(m, source, records, lines, extras)
    return out


_EXTRA = [f"light_cal_{i}_{k}" for i in (1, 2) for k in (1, 2, 3, 4)] + [
    "light_ok_1",
    "light_ok_2",
    "tilt_ok_1",
    "tilt_ok_2",
]


def _module_extras(path: str) -> dict[int, list[float]] | None:
    """The module CSV's columns after the record's (calibrated readings, sensor health) by
    line, or None when the file has none of them."""
    text = read_text(path, MAX_LOG_BYTES)
    reader = csv.reader(io.StringIO(text, newline=""))
    header = next(reader, [])
    cols = [header.index(c) if c in header else -1 for c in _EXTRA]
    if all(c < 0 for c in cols):
        return None
    out: dict[int, list[float]] = {}
    for cells in reader:
        if len(cells) != len(header):
            continue
        vals = []
        for c, name in zip(cols, _EXTRA):
            v = cells[c] if c >= 0 else ""
            try:
                x = float(v) if v != "" else np.nan
            except ValueError:
                raise ConfigError(
                    f"column {name!r}: expected a number, found {v[:40]!r}", source=path, line=reader.line_num
                ) from None
            vals.append(x)
        out[reader.line_num] = vals
    return out


def _opt(values: list[float | None]) -> list[float]:
    return [np.nan if v is None else v for v in values]


def track_of(
    m: str, source: str, records: list[IterationRecord], lines: list[int], extras: dict[int, list[float]] | None = None
) -> ModuleTrack:
    """``m``'s records (in time order) as a :class:`ModuleTrack`; ``extras``: the module CSV's
    columns after the record's, by line (calibrated readings, sensor health)."""
    n = len(records)
    t = np.array([r.time for r in records], dtype=float)
    raw = np.array([r.light_raw for r in records], dtype=float).reshape(n, 2, 4)
    light_ok = np.ones((n, 2), dtype=bool)
    tilt_ok = np.ones((n, 2), dtype=bool)
    calibration = None
    if extras is not None:
        ex = np.array([extras.get(ln, [np.nan] * len(_EXTRA)) for ln in lines], dtype=float).reshape(n, len(_EXTRA))
        cal = ex[:, :8].reshape(n, 2, 4)
        light_ok = ~(ex[:, 8:10] == 0.0)
        tilt_ok = ~(ex[:, 10:12] == 0.0)
        calibration = _calibration(raw, cal, light_ok)
    boots: list[Boot] = []
    for i, r in enumerate(records):
        if not boots or r.boot_id != boots[-1].boot_id:
            boots.append(Boot(r.boot_id, i, i))
        else:
            boots[-1].last = i
    return ModuleTrack(
        id=m,
        source=source,
        records=records,
        lines=lines,
        t=t,
        raw=raw,
        light=np.array([r.light for r in records], dtype=float).reshape(n, 2),
        accel=np.array([r.accel for r in records], dtype=float).reshape(n, 2, 3),
        light_ok=light_ok,
        tilt_ok=tilt_ok,
        calibration=calibration,
        S=np.array([r.S for r in records], dtype=float).reshape(n, 2),
        V=np.array([r.V for r in records], dtype=float).reshape(n, 2),
        R_out=np.array([r.R_out for r in records], dtype=float).reshape(n, 2),
        R=np.array([r.R for r in records], dtype=float),
        R_in=np.array([_opt(r.R_in) for r in records], dtype=float).reshape(n, 3),
        S_out=np.array([_opt(r.S_out) for r in records], dtype=float).reshape(n, 3),
        parent_connected=np.array([r.parent_connected for r in records], dtype=bool).reshape(n, 3),
        child_connected=np.array([r.child_connected for r in records], dtype=bool).reshape(n, 2),
        boots=boots,
    )


def _calibration(raw: np.ndarray, cal: np.ndarray, ok: np.ndarray) -> np.ndarray | None:
    """Per sensor, the ``(dark, bright)`` with ``cal = (raw − dark)/(bright − dark)`` where the
    calibrated reading was not clamped (a straight-line fit; None when a sensor never gave two
    distinct unclamped readings)."""
    out = np.zeros((2, 4, 2))
    for leaf in range(2):
        for k in range(4):
            c = cal[:, leaf, k]
            r = raw[:, leaf, k]
            use = ok[:, leaf] & np.isfinite(c) & (c > 1e-9) & (c < 1.0 - 1e-9)
            if use.sum() < 2 or np.ptp(r[use]) <= 0.0:
                return None
            slope, intercept = np.polyfit(c[use], r[use], 1)  # raw = dark + cal·(bright − dark)
            out[leaf, k] = (intercept, intercept + slope)
    return out


def _one_genome(tracks: dict[str, ModuleTrack]) -> str:
    first: tuple[str, str] | None = None
    for tr in tracks.values():
        for r, ln in zip(tr.records, tr.lines):
            if first is None:
                first = (r.genome_checksum, f"{tr.source}:{ln}")
            elif r.genome_checksum != first[0]:
                raise ConfigError(
                    f"genome_checksum {r.genome_checksum} differs from {first[0]} ({first[1]}): the run mixes "
                    "genomes, so no one story re-enacts it (cut the log where the genome changed)",
                    source=tr.source,
                    line=ln,
                    key="genome_checksum",
                )
    assert first is not None
    return first[0]


def _check_clock(tr: ModuleTrack) -> list[Gap]:
    """Raise on a clock step within a boot, or a boot that starts before the last one ended;
    return the gaps (rows missing, pauses)."""
    gaps: list[Gap] = []
    dt = tr.intervals()
    usual = float(np.percentile(dt[dt > 0], 99)) if np.any(dt > 0) else 1.0
    for b_index, b in enumerate(tr.boots):
        if b_index:
            prev = tr.boots[b_index - 1]
            if tr.t[b.first] < tr.t[prev.last]:
                raise ConfigError(
                    f"{tr.id} boots at {tr.t[b.first]:.3f} s, before its last record of the boot before "
                    f"({tr.t[prev.last]:.3f} s, {tr.where(prev.last)}): its clock stepped back across the restart "
                    "(a Pi without a real-time clock before NTP?)",
                    source=tr.source,
                    line=tr.lines[b.first],
                    key="time",
                )
        for i in range(b.first + 1, b.last + 1):
            d = tr.t[i] - tr.t[i - 1]
            steps = tr.records[i].iteration - tr.records[i - 1].iteration
            if d < 0:
                raise ConfigError(
                    f"{tr.id}'s clock stepped back by {-d:.3f} s between iterations {tr.records[i - 1].iteration} "
                    f"and {tr.records[i].iteration} of one boot: records cannot be put in order",
                    source=tr.source,
                    line=tr.lines[i],
                    key="time",
                )
            if steps == 1 and d > max(CLOCK_STEP_SECONDS, CLOCK_STEP_FACTOR * usual):
                raise ConfigError(
                    f"{tr.id}'s clock jumped by {d:.1f} s between iterations {tr.records[i - 1].iteration} and "
                    f"{tr.records[i].iteration} (its waits are at most about {usual:.2f} s): a clock step; "
                    "align the clocks or cut the log there",
                    source=tr.source,
                    line=tr.lines[i],
                    key="time",
                )
            if steps != 1 or d > GAP_FACTOR * usual:
                what = f"{steps - 1} iterations missing" if steps > 1 else f"no record for {d:.1f} s"
                gaps.append(Gap(tr.id, float(tr.t[i - 1]), float(tr.t[i]), tr.source, tr.lines[i], what))
    return gaps


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` of each run of True in ``flags``."""
    out = []
    start = None
    for i, f in enumerate(flags):
        if f and start is None:
            start = i
        elif not f and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(flags) - 1))
    return out


def _plugs(tracks: dict[str, ModuleTrack], gaps: list[Gap]) -> list[Plug]:
    """Every connected stretch of every parent port, matched to the leaf whose values it carries.

    A link that reads nothing for at most :data:`FLICKER_RECORDS` records between two
    connected stretches flickered (a PWM receiver starved of samples, a loose plug): one
    stretch, and a stated gap. A short stretch whose values match no leaf (settling, or a link
    too noisy then) is a stated gap as well; a port none of whose stretches matches a leaf is
    plugged into a module whose log is missing: an error (in :func:`_match`)."""
    out: list[Plug] = []
    for tr in tracks.values():
        for p in range(3):
            stretches: list[tuple[int, int]] = []
            for b in tr.boots:
                flags = tr.parent_connected[b.first : b.last + 1, p]
                for i0, i1 in _runs(flags):
                    i0, i1 = i0 + b.first, i1 + b.first
                    if stretches and stretches[-1][1] >= b.first and i0 - stretches[-1][1] - 1 <= FLICKER_RECORDS:
                        j0, j1 = stretches[-1]
                        gaps.append(
                            Gap(
                                tr.id,
                                float(tr.t[j1]),
                                float(tr.t[i0]),
                                tr.source,
                                tr.lines[i0],
                                f"parent port {p + 1} read nothing for {i0 - j1 - 1} records (a flicker of the link)",
                            )
                        )
                        stretches[-1] = (j0, i1)
                    else:
                        stretches.append((i0, i1))
            matched = []
            for i0, i1 in stretches:
                short = i1 - i0 + 1 < SHORT_STRETCH and len(stretches) > 1
                plug = _match(tracks, tr, p, i0, i1, quiet=short)
                if plug is None:
                    gaps.append(
                        Gap(
                            tr.id,
                            float(tr.t[i0]),
                            float(tr.t[i1]),
                            tr.source,
                            tr.lines[i0],
                            f"parent port {p + 1}: {i1 - i0 + 1} connected records whose values match no leaf (left out)",
                        )
                    )
                else:
                    matched.append(plug)
            if stretches and not matched:  # every stretch was short and matched nothing
                i0, i1 = max(stretches, key=lambda s: s[1] - s[0])
                _match(tracks, tr, p, i0, i1, quiet=False)
            out += matched
    out.sort(key=lambda x: (x.start, natural_key(x.module), x.parent_port))
    return out


def _match(
    tracks: dict[str, ModuleTrack], tr: ModuleTrack, p: int, i0: int, i1: int, quiet: bool = False
) -> Plug | None:
    """The leaf that parent port ``p`` of ``tr`` was plugged into over records ``i0..i1``.

    Each occupied leaf is scored by how far what the port received (``R_in``) is from what the
    leaf sent (``R_out`` of that module's latest record before), and what the leaf received
    (``S``) from what the port sent (``S_out``): the larger of the two medians. The station
    matches against the nearest record in time, which suits a live window; here each value is
    compared with the one that was on the wire, so fast-moving values do not blur the match.
    """
    t0, t_end = float(tr.t[i0]), float(tr.t[i1])
    settle = min(i1, i0 + 3) if i1 - i0 >= 6 else i0  # values need an iteration or two to arrive
    idx = np.arange(settle, i1 + 1)
    r_in = tr.R_in[idx, p]
    scores: list[tuple[float, str]] = []
    for n, other in tracks.items():
        if n == tr.id:
            continue
        j = np.searchsorted(other.t, tr.t[idx], side="right") - 1
        ok = j >= 0
        for leaf in range(2):
            okl = ok & other.child_connected[np.maximum(j, 0), leaf] & np.isfinite(r_in)
            if okl.sum() < min(5, len(idx)):
                continue
            e_r = float(np.median(np.abs(r_in[okl] - other.R_out[j[okl], leaf])))
            q = np.flatnonzero((other.t >= tr.t[settle]) & (other.t <= t_end) & other.child_connected[:, leaf])
            k = np.searchsorted(tr.t, other.t[q], side="right") - 1
            okq = (k >= 0) & np.isfinite(tr.S_out[np.maximum(k, 0), p])
            e_s = float(np.median(np.abs(other.S[q[okq], leaf] - tr.S_out[k[okq], p]))) if okq.any() else e_r
            scores.append((max(e_r, e_s), f"{n}-{leaf + 1}"))
    scores.sort()
    if (not scores or scores[0][0] > MATCH_TOLERANCE) and quiet:
        return None
    if not scores or scores[0][0] > MATCH_TOLERANCE:
        best = f" (the closest, {scores[0][1]}, is off by {scores[0][0]:.3f})" if scores else ""
        raise ConfigError(
            f"{tr.id}'s parent port {p + 1} is connected from {t0:.1f} s to {t_end:.1f} s, but no recorded "
            f"module's leaf sends what it receives{best}: the log of the module it is plugged into is missing "
            f"(modules in the run: {', '.join(tracks)})",
            source=tr.source,
            line=tr.lines[i0],
            key="parent_connected_" + str(p + 1),
        )
    err, leaf_port = scores[0]
    ambiguous = len(scores) > 1 and scores[1][0] <= max(1.5 * err, 1e-9) and scores[1][0] <= MATCH_TOLERANCE
    return Plug(tr.id, p + 1, leaf_port, t0, t_end, err, ambiguous)


def _check_connectivity(rec: Recording, conn: Connectivity, doc: object) -> None:
    """The connectivity file must name the run's modules, and each module's parents as its values show them."""
    from ..model.reader import Document

    assert isinstance(doc, Document)
    index = {m: i for i, m in enumerate(conn.modules)}

    def line(m: str, key: str = "id") -> int | None:
        return doc.line(path_of(f"module[{index[m]}].{key}"))

    for m in conn.modules:
        if m not in rec.modules and m not in rec.unrecorded:
            raise ConfigError(
                f"module {m!r} is in the connectivity file but the run has no log of it (a missing module: "
                f"the run has {', '.join(rec.modules)})",
                source=conn.source,
                line=line(m),
                key=f"module[{index[m]}].id",
            )
    for m, tr in rec.modules.items():
        if m not in index:
            raise ConfigError(
                f"the run has a log of {m!r} ({tr.source}) but the connectivity file does not name it (an unknown id)",
                source=conn.source,
                key="module",
            )
    final = rec.final_parents()
    for m, ports in conn.parents().items():
        if m in rec.unrecorded:
            continue  # no record to tell where it is (a stated gap)
        got = sorted(final.get(m, []))
        if sorted(ports) != got:
            said = ", ".join(got) if got else "not plugged in"
            key = "parent" if ports else "id"
            raise ConfigError(
                f"the file has {m} on {', '.join(ports) or 'nothing'}, but its values at the end of the run say "
                f"{said}: the connectivity file disagrees with the run",
                source=conn.source,
                line=line(m, key),
                key=f"module[{index[m]}].{key}",
            )
