"""The module runtime: one :class:`Node` runs the VMC loop of one RPN module.

Everything it touches is injected (ports wrapping links and sensors, clock, rng, publisher,
file locations), so the same code runs on a Pi, over gpiozero's MockFactory, and inside the
digital twin in virtual time.
"""

from __future__ import annotations

import os
import random
import threading
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..model import ConfigError, Genome, ModuleState, RunConstants, StepInputs, step
from ..telemetry.publisher import NullPublisher, Publisher
from ..telemetry.schema import N_PARENT_PORTS, IterationRecord
from .clock import Clock, SystemClock
from .csvlog import CsvLog, clean_event
from .ports import Child, Parent
from .state import NodeState, StateStore


class GenomeChanged(ConfigError):
    """The genome differs from the one the state file was grown with."""


class Node:
    """One module's VMC loop.

    Args:
        genome: the genome (never written by the node).
        constants: run constants (R0, sigma, V0, wait bounds).
        module: module id; None takes it from the state file.
        parents: up to 3 parent ports (index 0 = parent port 1).
        children: the 2 leaf ports.
        clock: time source (default: the system clock).
        rng: ``random.Random`` or numpy ``Generator`` for the waits (default: unseeded).
        publisher: where each record goes (default: :class:`NullPublisher`).
        state_path: state file (None: no state kept).
        log_dir: folder of the CSV log (None: no CSV).
        boot_id: id of this start (default: random).
        accept_genome: continue a state grown with another genome (logged as an event)
            instead of raising :class:`GenomeChanged`.
        fsync_log: fsync the CSV after every row.
        extra_events: called at each iteration for more events (e.g. button presses).
        startup_events: events to log with the first iteration (e.g. hardware problems).

    Attributes:
        iteration: iterations done (resumed from the state file and the CSV).
        boot_count: starts of this module, this one included.
        state_events: what happened while loading state and log.
    """

    def __init__(
        self,
        genome: Genome,
        constants: RunConstants,
        module: str | None,
        parents: Sequence[Parent],
        children: Sequence[Child],
        clock: Clock | None = None,
        rng: Any = None,
        publisher: Publisher | None = None,
        state_path: str | os.PathLike[str] | None = None,
        log_dir: str | os.PathLike[str] | None = None,
        boot_id: str | None = None,
        accept_genome: bool = False,
        fsync_log: bool = True,
        extra_events: Callable[[], list[str]] | None = None,
        startup_events: Sequence[str] = (),
    ) -> None:
        if len(parents) > N_PARENT_PORTS:
            raise ValueError(f"at most {N_PARENT_PORTS} parent ports")
        if len(children) != 2:
            raise ValueError("a module has exactly 2 leaf ports")
        self.genome = genome
        self.constants = constants
        self.checksum = genome.checksum()
        self.parents = list(parents)
        self.children = list(children)
        self.clock = clock or SystemClock()
        self.rng = rng if rng is not None else random.Random()
        self.publisher: Publisher = publisher or NullPublisher()
        self.boot_id = boot_id or uuid.uuid4().hex[:12]
        self.extra_events = extra_events
        self.store = StateStore(state_path) if state_path is not None else None
        self._pending: list[str] = [clean_event(e) for e in startup_events]
        self.iteration = 0
        self.boot_count = 1
        self.last_record: IterationRecord | None = None
        self._log_failing = False
        self._state_failing = False

        saved: NodeState | None = None
        if self.store is not None:
            saved, evs = self.store.load()
            self._pending += evs
        if saved is not None:
            if module is not None and saved.module != module:
                raise ConfigError(
                    f"the state file belongs to module {saved.module!r}, not {module!r}; use --module {saved.module} "
                    f"(or no --module) to resume it, or another state file",
                    source=str(self.store.path if self.store else ""),
                    key="module",
                )
            if saved.genome_checksum != self.checksum:
                msg = f"genome changed: the state was grown with genome {saved.genome_checksum}, this genome is {self.checksum}"
                if not accept_genome:
                    raise GenomeChanged(
                        msg + "; pass --accept-genome to continue this state with the new genome, or start a new state file",
                        source=str(self.store.path if self.store else ""),
                        key="genome_checksum",
                    )
                self._pending.append(msg + " (accepted)")
            module = saved.module
            self.iteration = saved.iteration
            self.boot_count = saved.boot_count + 1
            for c, v in zip(self.children, saved.V):
                c.V = v
            self._pending.append(f"resume iteration {saved.iteration} V {saved.V[0]:.6g} {saved.V[1]:.6g}")
        else:
            for c in self.children:
                c.V = constants.V0
        if module is None:
            raise ConfigError("no module id: give one (--module) or a state file that has it", key="module")
        self.module = module

        self.log: CsvLog | None = None
        if log_dir is not None:
            self.log = CsvLog(log_dir, module, fsync=fsync_log)
            self._pending += self.log.events
            if self.log.last_iteration is not None and self.log.last_iteration > self.iteration:
                # the CSV row of an iteration is written before its state: a crash between the two
                self._pending.append(f"log is ahead of the state: continue after iteration {self.log.last_iteration}")
                self.iteration = self.log.last_iteration
        self._pending.insert(0, f"boot {self.boot_count}")
        # sensors are read at the end of every iteration; read them once before the first
        boot_events: list[str] = []
        for c in self.children:
            c.read_sensors(boot_events)
        self._pending += boot_events

    @property
    def pending_events(self) -> list[str]:
        """Events waiting for the next iteration's record (after start-up: boot, resume,
        state or log repairs, hardware problems)."""
        return list(self._pending)

    # -- one iteration ---------------------------------------------------------------------
    def iterate(self) -> IterationRecord:
        """One iteration in the paper's order: R in, S in, V, R out, S out; then sensors, log,
        state, publish. Returns the record."""
        t = float(self.clock.now())
        events = self._pending
        self._pending = []
        if self.extra_events is not None:
            try:
                events += self.extra_events()
            except Exception as exc:
                events.append(f"events source failed: {exc}")

        # 1. R in, 2. S in
        R_in = [p.receive_R(events) for p in self.parents]
        S_child = [c.receive_S(events) for c in self.children]
        inputs = StepInputs(
            R_in=R_in,
            S_child=S_child,
            tilt=[c.tilt_value for c in self.children],
            light=[c.light_value for c in self.children],
        )
        # 3. vessels (and 4., 5. computed) by the model
        new_state, out = step(self.genome, self.constants, ModuleState(tuple(c.V for c in self.children)), inputs)  # type: ignore[arg-type]
        for c, v in zip(self.children, new_state.V):
            c.V = v
        # 4. R out
        for c, r in zip(self.children, out.R_out):
            c.send_R(r, events)
        # 5. S out
        for p, s in zip(self.parents, out.S_out):
            p.send_S(s, events)
        # then the sensors, for the next iteration
        for c in self.children:
            c.read_sensors(events)

        self.iteration += 1
        pad = N_PARENT_PORTS - len(self.parents)
        record = IterationRecord(
            module=self.module,
            boot_id=self.boot_id,
            iteration=self.iteration,
            time=t,
            genome_checksum=self.checksum,
            R_in=list(R_in) + [None] * pad,
            R=out.R,
            generated=out.generated,
            S=list(out.S),
            V=list(out.V),
            R_out=list(out.R_out),
            S_m=out.S_m,
            S_out=list(out.S_out) + [None] * pad,
            parent_connected=[r is not None for r in R_in] + [False] * pad,
            child_connected=[s is not None for s in S_child],
            light_raw=[list(c.light_reading.raw) if c.light_reading else [0.0] * 4 for c in self.children],
            light=[c.light_value for c in self.children],
            accel=[list(c.tilt_reading.accel) if c.tilt_reading else [0.0, 0.0, 1.0] for c in self.children],
            tilt=[c.tilt_value for c in self.children],
            events=[clean_event(e) for e in events],
            dropped=int(getattr(self.publisher, "dropped", 0)),
        )
        if self.log is not None:
            try:
                self.log.append(record, self._extra_columns())
                self._log_failing = False
            except OSError as exc:  # disk full, card gone: keep the loop (and the links) going
                if not self._log_failing:
                    self._pending.append(f"log write failed: {exc}")
                self._log_failing = True
        if self.store is not None:
            try:
                self.store.save(self.state())
                self._state_failing = False
            except OSError as exc:
                if not self._state_failing:
                    self._pending.append(f"state write failed: {exc}")
                self._state_failing = True
        try:
            self.publisher.publish(record)
        except Exception as exc:  # the publisher must not raise; never let it stop the loop
            self._pending.append(f"publish failed: {exc}")
        self.last_record = record
        return record

    def _extra_columns(self) -> dict[str, Any]:
        """The module CSV's columns after the shared ones (see ``csvlog.EXTRA_COLUMNS``)."""
        extra: dict[str, Any] = {}
        for i, c in enumerate(self.children, 1):
            cal = c.light_reading.calibrated if c.light_reading else (0.0,) * 4
            for k, v in enumerate(cal, 1):
                extra[f"light_cal_{i}_{k}"] = v
            extra[f"light_ok_{i}"] = int(not c.light_failed)
            extra[f"tilt_ok_{i}"] = int(not c.tilt_failed)
        return extra

    def state(self) -> NodeState:
        """The resumable state after the last iteration."""
        r = self.last_record
        pad = N_PARENT_PORTS - len(self.parents)
        return NodeState(
            module=self.module,
            iteration=self.iteration,
            boot_count=self.boot_count,
            boot_id=self.boot_id,
            genome_checksum=self.checksum,
            time=r.time if r else float(self.clock.now()),
            V=[c.V for c in self.children],
            R=r.R if r else 0.0,
            R_in=list(r.R_in) if r else [None] * N_PARENT_PORTS,
            S=list(r.S) if r else [0.0, 0.0],
            R_out=list(r.R_out) if r else [0.0, 0.0],
            S_m=r.S_m if r else 0.0,
            S_out=list(r.S_out) if r else [None] * (len(self.parents) + pad),
        )

    # -- the loop ----------------------------------------------------------------------------
    def next_wait(self) -> float:
        """A random wait (seconds) within ``[wait_min, wait_max]`` from the injected rng."""
        lo, hi = self.constants.wait_min, self.constants.wait_max
        if hi <= lo:
            return lo
        return float(self.rng.uniform(lo, hi))

    def run(
        self,
        stop: threading.Event | Callable[[], bool] | None = None,
        iterations: int | None = None,
        heartbeat_interval: float = 1.0,
        on_record: Callable[[IterationRecord], None] | None = None,
    ) -> int:
        """Loop: iterate, then wait :meth:`next_wait` on the clock, until ``stop`` is set or
        ``iterations`` iterations are done.

        Args:
            stop: a ``threading.Event`` or a callable returning True to stop; checked before
                every iteration and during waits (None: run until ``iterations``).
            iterations: stop after this many iterations (None: no limit).
            heartbeat_interval: during long waits a heartbeat goes to the publisher every
                this many seconds.
            on_record: called with each iteration's record (e.g. to print it).

        Returns:
            The number of iterations done.
        """

        def stopped() -> bool:
            if stop is None:
                return False
            if isinstance(stop, threading.Event):
                return stop.is_set()
            return bool(stop())

        done = 0
        while not stopped():
            record = self.iterate()
            done += 1
            if on_record is not None:
                on_record(record)
            if iterations is not None and done >= iterations:
                break
            remaining = self.next_wait()
            while remaining > 0 and not stopped():
                chunk = min(remaining, heartbeat_interval)
                if isinstance(stop, threading.Event) and isinstance(self.clock, SystemClock):
                    stop.wait(chunk)
                else:
                    self.clock.sleep(chunk)
                remaining -= chunk
                if remaining > 0:
                    try:
                        self.publisher.heartbeat(self.module, self.boot_id, self.iteration, float(self.clock.now()))
                    except Exception:
                        pass
        return done

    def close(self) -> None:
        """Close log, publisher and ports."""
        if self.log is not None:
            self.log.close()
        try:
            self.publisher.close()
        except Exception:
            pass
        for port in [*self.parents, *self.children]:
            try:
                port.close()
            except Exception:
                pass
