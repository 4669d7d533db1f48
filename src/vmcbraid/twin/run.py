"""One call that runs a scenario to its end and keeps its files: :func:`run_to_end`.

``vmcbraid twin run``, ``vmcbraid demo``, the Python API (:func:`vmcbraid.run_scenario`) and
the faithful mode (:func:`run_faithful`) all run a scenario the same way: open the run's files
(:func:`~vmcbraid.twin.runfiles.open_run_files`), build the :class:`~vmcbraid.twin.engine.Twin`,
run it to ``until`` or to its duration (or until stopped), finish it (the last phase's shares,
every node's last state, the station CSV's last rows), take its summary, write the summary and
the structure into the folder, and close everything — whatever goes wrong on the way.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..model.advisor import LeafRank
from ..telemetry.schema import IterationRecord
from .backend import Backend
from .engine import PublisherFactory, Twin
from .events import Event
from .runfiles import CONNECTIVITY_FILE, open_run_files
from .scenario import Scenario
from .story import Phase
from .world import World


@dataclass
class RunResult:
    """A finished run of :func:`run_to_end`.

    Attributes:
        twin: the twin after the run (closed): its ``structure``, ``world``, ``modules``,
            ``phases``, ``grown``, ``world_log``.
        summary: the run's summary (format ``vmcbraid.twin-summary``, docs/twin.md), as
            ``summary.json`` holds it; ``"interrupted": true`` when stopped before its end.
        folder: the run's folder (None: no files kept).
        complete: the run reached the scenario's duration.
        interrupted: it was stopped (``stop``) before that.
    """

    twin: Twin
    summary: dict[str, Any]
    folder: Path | None
    complete: bool
    interrupted: bool


def run_to_end(
    scenario: Scenario,
    out: str | os.PathLike[str] | None = None,
    *,
    connectivity_path: str | os.PathLike[str] | None = None,
    wiring: str | Callable[[Scenario, World], Backend] | None = None,
    decoder: str = "edge",
    until: float | None = None,
    speed: float | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[float], None] | None = None,
    progress_every: float = 1.0,
    publisher_factory: PublisherFactory | None = None,
    on_record: Callable[[IterationRecord], None] | None = None,
    on_suggestion: Callable[[float, list[LeafRank]], None] | None = None,
    on_event: Callable[[Event, dict[str, Any]], None] | None = None,
    on_phase: Callable[[Phase], None] | None = None,
    on_start: Callable[[Twin], None] | None = None,
    after: Callable[[RunResult], None] | None = None,
) -> RunResult:
    """Run ``scenario`` to its end (or ``until``, or until ``stop`` is set) with its files.

    Args:
        scenario: the checked scenario (never changed by the run).
        out: the run's folder (see :mod:`vmcbraid.twin.runfiles`), or None to keep no files.
        connectivity_path: keep the connectivity file there while the run goes on (for a
            station; copied into ``out`` at the end). Default: ``out/connectivity.toml``.
        wiring, decoder: the back end (default: the scenario's wiring), see :class:`Twin`.
        until: stop at this run time (seconds); the run is then finished as at its duration.
        speed: fast wiring: virtual seconds per wall second (default: as fast as possible).
        stop: set it (e.g. on Ctrl-C) to end the run early; it is kept and marked interrupted.
        progress, progress_every: called with the run time about every ``progress_every``
            wall seconds.
        publisher_factory, on_record, on_suggestion, on_event, on_phase: see :class:`Twin`.
        on_start: called with the twin once it is built, before it runs (e.g. to show it on
            a dashboard).
        after: called with the result once the files are written, before the twin is closed
            (e.g. a dashboard that stays up a while).

    Raises:
        ConfigError: an event the wiring cannot do, naming the scenario's file, line and key.
    """
    if connectivity_path is None and out is not None:
        connectivity_path = Path(out) / CONNECTIVITY_FILE
    files = open_run_files(scenario, out, connectivity_path)
    twin: Twin | None = None
    try:
        twin = Twin(
            scenario,
            files,
            publisher_factory=publisher_factory,
            on_record=on_record,
            on_suggestion=on_suggestion,
            on_phase=on_phase,
            on_event=on_event,
            wiring=wiring,
            decoder=decoder,
        )
        if on_start is not None:
            on_start(twin)
        wall = time.perf_counter()
        twin.run(until=until, speed=speed, stop=stop, progress=progress, progress_every=progress_every)
        wall = time.perf_counter() - wall
        complete = twin.finished
        interrupted = stop is not None and stop.is_set() and not complete
        if not twin.finished:
            twin.finish()  # the last phase's shares, every node's last state, the station CSV's last rows
        summary = twin.summary(wall_seconds=wall)
        if interrupted:
            summary["interrupted"] = True
        files.write_end(summary, twin.structure_toml())
        result = RunResult(twin, summary, files.out_dir, complete, interrupted)
        if after is not None:
            after(result)
        return result
    finally:
        end = None
        if twin is not None:
            end = twin.now()
            twin.close()  # the modules' publishers before anything of the caller's (a station's context)
        files.close(end)


def run_faithful(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    until: float | None = None,
    progress: bool = True,
    decoder: str = "edge",
) -> dict[str, Any]:
    """Run ``scenario`` in faithful wiring for ``until`` seconds (default: its duration), with
    a progress bar of the real time; return the summary (:func:`run_to_end` with
    ``wiring="faithful"``)."""
    bar = None
    if progress:
        end = scenario.duration if until is None else min(until, scenario.duration)
        bar = tqdm(total=round(end), unit="s", desc="real time", file=sys.stderr, disable=None)

    def show(t: float) -> None:
        if bar is not None:
            bar.n = min(round(t), bar.total)
            bar.refresh()

    try:
        return run_to_end(
            scenario, out_dir, wiring="faithful", decoder=decoder, until=until, progress=show if bar else None
        ).summary
    finally:
        if bar is not None:
            bar.close()
