"""The files of a twin run, opened by one factory (:func:`open_run_files`).

``vmcbraid twin run --out DIR`` (and :func:`vmcbraid.twin.run.run_to_end`) keeps in ``DIR``:

* each module's CSV log and state file (the runtime's own :class:`~vmcbraid.node.CsvLog` and
  :class:`~vmcbraid.node.StateStore`, as on a Pi);
* ``station.csv`` — the station's format on the run's clock (:mod:`vmcbraid.twin.stationlog`);
* ``world.jsonl`` — the world over the run (:mod:`vmcbraid.twin.worldlog`);
* ``connectivity.toml`` — the structure as a station connectivity file, kept up to date
  while the run goes on (it may be kept elsewhere for a station, and is copied in at the end);
* ``summary.json`` and ``structure.toml`` — written at the end (:meth:`RunFiles.write_end`).

Without a folder a run keeps no files: the world log stays in memory, and state files go to
a temporary folder only when the scenario crashes modules (a restart reads them). The twin
(:class:`~vmcbraid.twin.engine.Twin`) is given a :class:`RunFiles`; it never opens a file itself.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..files import atomic_write_text, make_output_folder
from ..model import Structure
from ..node import CsvLog, StateStore
from ..telemetry.schema import IterationRecord
from .scenario import Scenario
from .stationlog import STATION_FILE, TwinStationLog
from .world import World
from .worldlog import WORLD_FILE, WorldLog

SUMMARY_FILE = "summary.json"
"""The run's summary in the output folder (format ``vmcbraid.twin-summary``, docs/twin.md)."""
STRUCTURE_FILE = "structure.toml"
"""The structure at the end of the run in the output folder (``vmcbraid.structure``)."""
CONNECTIVITY_FILE = "connectivity.toml"
"""The structure as a station connectivity file in the output folder (``vmcbraid.connectivity``)."""


def connectivity_toml(parents: Mapping[str, list[str]]) -> str:
    """A station connectivity file (``vmcbraid.connectivity``, version 1) for ``parents``
    (per module, the leaf ports its root is plugged into)."""
    out = ['format = "vmcbraid.connectivity"', "version = 1", "# written by the vmcbraid twin"]
    for m, ports in parents.items():
        out += ["", "[[module]]", f'id = "{m}"']
        if ports:
            out.append("parent = [" + ", ".join(f'"{p}"' for p in ports) + "]")
    return "\n".join(out) + "\n"


def write_end_files(out_dir: Path, summary: dict[str, Any], structure_toml: str) -> None:
    """``out_dir/summary.json`` (``summary``) and ``out_dir/structure.toml``."""
    atomic_write_text(out_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out_dir / STRUCTURE_FILE, structure_toml)


class RunFiles:
    """The files of one twin run (see the module docstring); made by :func:`open_run_files`.

    Attributes:
        out_dir: the run's folder (None: no files kept).
        state_dir: where the modules' state files go (``out_dir``, a temporary folder, or None).
        log_dir: where the modules' CSV logs go (``out_dir`` or None).
        connectivity_path: the connectivity file kept during the run (None: none).
        station_log: the station CSV's writer (None without ``out_dir``).
        world_log: the world's states over the run (in memory, and in ``world.jsonl``).
    """

    def __init__(
        self,
        out_dir: Path | None,
        state_dir: Path | None,
        connectivity_path: Path | None,
        station_log: TwinStationLog | None,
        world_log: WorldLog,
        tmp: tempfile.TemporaryDirectory[str] | None = None,
    ) -> None:
        self.out_dir = out_dir
        self.state_dir = state_dir
        self.log_dir = out_dir
        self.connectivity_path = connectivity_path
        self.station_log = station_log
        self.world_log = world_log
        self._tmp = tmp
        self._connectivity_written: str | None = None
        # what the station CSV's rows say about the structure; faithful nodes' threads read
        # these copies while the story changes the structure
        self._parents_now: dict[str, list[str]] = {}
        self._present_now: set[str] = set()
        self.closed = False

    # --- the modules' own files --------------------------------------------------------------
    def state_store(self, module: str) -> StateStore | None:
        """The module's state file (a twin crash never cuts the power: no fsync; one run per
        folder: no lock), or None when the run keeps no state."""
        if self.state_dir is None:
            return None
        return StateStore(self.state_dir / f"{module}.state.json", fsync=False, lock=False, reserve=0)

    def csv_log(self, module: str) -> CsvLog | None:
        """The module's CSV log, or None when the run keeps no logs."""
        return CsvLog(self.log_dir, module, fsync=False) if self.log_dir is not None else None

    # --- during the run ----------------------------------------------------------------------
    def record(self, rec: IterationRecord) -> None:
        """One module's record (any thread): the station CSV's rows."""
        if self.station_log is not None:
            self.station_log.record(rec)

    def structure_changed(self, structure: Structure, present: set[str], world: World, time: float) -> None:
        """After a change of the structure or the world (an event, a growth, the start): the
        station CSV's view of the structure, a state of the world log, the connectivity file."""
        parents = {m.id: [str(p) for p in m.parents] for m in structure if m.parents}
        self._parents_now = parents
        self._present_now = set(present)
        self.world_log.observe(world, time)
        if self.connectivity_path is None:
            return
        text = connectivity_toml({m.id: [str(p) for p in m.parents] for m in structure})
        if text != self._connectivity_written:
            atomic_write_text(self.connectivity_path, text)
            self._connectivity_written = text

    def finish(self, time: float) -> None:
        """The run ended at ``time``: the station CSV's last rows."""
        if self.station_log is not None:
            self.station_log.close(time)

    def write_end(self, summary: dict[str, Any], structure_toml: str) -> None:
        """At the end: ``summary.json``, ``structure.toml``, and the connectivity file when it
        was kept outside the folder (for a station). Nothing without a folder."""
        if self.out_dir is None:
            return
        write_end_files(self.out_dir, summary, structure_toml)
        conn = self.connectivity_path
        inside = self.out_dir / CONNECTIVITY_FILE
        if conn is not None and conn.is_file() and conn.resolve() != inside.resolve():
            atomic_write_text(inside, conn.read_text(encoding="utf-8"))

    def close(self, time: float | None = None) -> None:
        """Close every file (an unfinished run's station CSV keeps the rows up to ``time``) and
        remove the temporary state folder."""
        if self.closed:
            return
        self.closed = True
        self.world_log.close()
        if self.station_log is not None:
            self.station_log.close(time)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> RunFiles:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_run_files(
    scenario: Scenario,
    out_dir: str | os.PathLike[str] | None = None,
    connectivity_path: str | os.PathLike[str] | None = None,
) -> RunFiles:
    """Open the files of a run of ``scenario`` (a context manager: leaving it closes them).

    Args:
        scenario: the scenario (its wait bounds set when a module turns stale in the station
            CSV; crash events need state files even without a folder).
        out_dir: the run's folder (created; one run per folder: files there are replaced), or
            None to keep no files.
        connectivity_path: keep the connectivity file there during the run (None: none; a
            caller that wants it in the folder passes ``out_dir / CONNECTIVITY_FILE``).
    """
    tmp = None
    out = Path(out_dir) if out_dir is not None else None
    station_log = None
    if out is not None:
        make_output_folder(out)  # a located error for what cannot be made (a file, a FIFO, no right)
        state_dir: Path | None = out
        # the station CSV on the run's clock, as a station would write it (no station needed)
        files_ref: list[RunFiles] = []
        station_log = TwinStationLog(
            out / STATION_FILE,
            parents=lambda: files_ref[0]._parents_now,
            present=lambda: files_ref[0]._present_now,
            stale_after=3 * scenario.constants.wait_max + 1.0,
        )
    else:
        state_dir = None
        if any(e.action in ("crash", "restart") for e in scenario.events):
            tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-twin-")
            state_dir = Path(tmp.name)
    try:
        world_log = WorldLog(out / WORLD_FILE if out is not None else None)
    except BaseException:
        if station_log is not None:
            station_log.close()
        if tmp is not None:
            tmp.cleanup()
        raise
    files = RunFiles(
        out, state_dir, Path(connectivity_path) if connectivity_path is not None else None, station_log, world_log, tmp
    )
    if out is not None:
        files_ref.append(files)
    return files
