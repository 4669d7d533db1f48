"""A recorded run read back for the 3D view and ``vmcbraid export``: records plus geometry.

``RUN`` is either

* **a log file** — a station CSV, a module CSV or a recording (:func:`~vmcbraid.views.logs.load_log`);
  the twin's ``world.jsonl`` beside it is used when present (or the one given); or
* **a twin output folder** (``vmcbraid twin run --out DIR``) — its ``station.csv`` when there
  is one (``twin run --dashboard --out``), else its module CSVs together, and its
  ``world.jsonl``.

With a world log the poses are the twin's; without one (hardware runs) they are estimated
from the accelerometer columns (:mod:`vmcbraid.views.poses`). Times are the records' own
``time`` (the twin's virtual seconds, the Pi's clock); ``--at`` counts seconds from the
run's first record, as ``vmcbraid plot`` does.
"""

from __future__ import annotations

import bisect
import os
from dataclasses import dataclass
from pathlib import Path

from ..model.errors import ConfigError
from ..telemetry.health import ModuleStatus
from ..telemetry.schema import IterationRecord
from ..twin.stationlog import STATION_FILE
from ..twin.worldlog import WORLD_FILE, WorldLog
from .logs import LogEntry, load_log
from .scene import AVERAGE_READINGS, Scene, averaged_accel, build_scene, tilt_failures
from .view import StationSnapshot


@dataclass
class Run:
    """A run's records by module (sorted by time) and, for twin runs, its world log.

    Attributes:
        source: what was read (for messages).
        world: the twin's world log, or None.
        start, end: the first and last record time (seconds).
    """

    source: str
    entries: list[LogEntry]
    world: WorldLog | None

    def __post_init__(self) -> None:
        self.warnings: list[str] = []  # what reading left out (Log.warnings)
        if not self.entries:
            raise ConfigError("no records in the run", source=self.source)
        self._by: dict[str, list[LogEntry]] = {}
        for e in sorted(self.entries, key=lambda e: (e.record.time, e.station_time)):
            self._by.setdefault(e.record.module, []).append(e)
        self._times = {m: [e.record.time for e in es] for m, es in self._by.items()}
        self.start = min(ts[0] for ts in self._times.values())
        self.end = max(ts[-1] for ts in self._times.values())

    @property
    def modules(self) -> list[str]:
        return list(self._by)

    def time_of(self, since_start: float, key: str = "--at") -> float:
        """Run time of ``since_start`` seconds after the first record; a time outside the
        run is a :class:`ConfigError`."""
        t = self.start + float(since_start)
        if not (since_start >= 0.0 and t <= self.end + 1e-9):
            raise ConfigError(
                f"{since_start:g} s is outside the run: expected 0 to {self.end - self.start:.1f} s since its first record",
                source=self.source,
                key=key,
            )
        return t

    def records_until(self, module: str, t: float) -> list[IterationRecord]:
        k = bisect.bisect_right(self._times.get(module, []), t)
        return [e.record for e in self._by.get(module, [])[:k]]

    def snapshot(self, t: float) -> StationSnapshot:
        """Per module its latest row at or before ``t`` (run time); parents from the
        station CSV, else from the world log's mounts."""
        snap = StationSnapshot(time=t)
        world = self.world.at(t) if self.world is not None else None
        mounts = (
            {p.id: [f"{p.mount[0]}-{p.mount[1]}"] for p in world.placements if p.mount} if world is not None else {}
        )
        present = {p.id for p in world.placements} if world is not None else None
        for m, es in self._by.items():
            k = bisect.bisect_right(self._times[m], t) - 1
            if k < 0 or (present is not None and m not in present):
                continue
            e = es[k]
            snap.records[m] = e.record
            if e.parents is not None:
                snap.parents[m] = list(e.parents)
            elif m in mounts:
                snap.parents[m] = mounts[m]
            st = e.status
            snap.status[m] = st if st is not None else ModuleStatus(m, e.record.time, boot_id=e.record.boot_id)
        return snap

    def scene(self, t: float, poses: str = "world") -> Scene:
        """The scene at run time ``t``: records at or before it, the world then."""
        snap = self.snapshot(t)
        failed = {}
        accel = {}
        for m in snap.records:
            upto = self.records_until(m, t)
            failed[m] = tilt_failures(upto)
            accel[m] = averaged_accel(upto[-AVERAGE_READINGS:])
        world = self.world.at(t) if self.world is not None else None
        return build_scene(snap, world=world, poses=poses, failed=failed, accel=accel, time=t, start=self.start)


RUN_WHAT = "a station CSV, a module CSV, a recording (.jsonl) or a run's folder (twin run --out, demo)"


def run_files(path: str | os.PathLike[str]) -> list[Path]:
    """The log files of ``RUN``: the file itself, or in a run's folder its ``station.csv`` when
    there is one, else its module CSVs (the one rule for ``export``, ``plot`` and the replay).

    Raises:
        ConfigError: nothing to read there.
    """
    p = Path(path)
    if p.is_dir():
        station = p / STATION_FILE
        if station.is_file():
            return [station]
        files = sorted(x for x in p.glob("*.csv") if x.is_file())
        if not files:
            raise ConfigError(f"no {STATION_FILE} and no module CSV in this folder; expected {RUN_WHAT}", source=str(p))
        return files
    if p.exists():
        return [p]
    raise ConfigError(f"no such file or folder; expected {RUN_WHAT}", source=str(p))


def module_log_file(path: str | os.PathLike[str], module: str | None = None) -> Path:
    """The one log to draw one module from: the file itself, or in a run's folder the module's
    own CSV (``DIR/RPN2.csv``, with ``module``), else the folder's ``station.csv``, else its only CSV.

    Raises:
        ConfigError: the folder holds several module CSVs and no module was named.
    """
    p = Path(path)
    if not p.is_dir():
        return run_files(p)[0]
    if module is not None and (p / f"{module}.csv").is_file():
        return p / f"{module}.csv"
    files = run_files(p)
    if len(files) > 1:
        names = ", ".join(f.stem for f in files[:8])
        raise ConfigError(f"the folder holds several module CSVs ({names}); name one with --module", source=str(p))
    return files[0]


def load_run(path: str | os.PathLike[str], world: str | os.PathLike[str] | None = None) -> Run:
    """Read ``RUN`` (a log file or a twin output folder, see the module docstring).

    Args:
        path: the log file or folder.
        world: a world log to use instead of the one found beside the log.
    """
    p = Path(path)
    files = run_files(p)
    entries: list[LogEntry] = []
    warnings: list[str] = []
    for f in files:
        log = load_log(f)
        entries.extend(log.entries)
        warnings += log.warnings
    found = (p if p.is_dir() else p.parent) / WORLD_FILE
    wl = None
    if world is not None:
        wl = WorldLog.load(world)
    elif found.is_file():
        wl = WorldLog.load(found)
    run = Run(str(p), entries, wl)
    run.warnings = warnings
    return run
