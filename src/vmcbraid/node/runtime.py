"""The module runtime: one :class:`Node` runs the VMC loop of one RPN module.

Everything it touches is injected as objects (ports wrapping links and sensors, clock, rng,
publisher, state store, CSV log), so the same code runs on a Pi, over gpiozero's
MockFactory, and inside the digital twin in virtual time. :meth:`Node.from_files` builds the
state store and the log from paths.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
import threading
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..clock import Clock, SystemClock
from ..model import ConfigError, Genome, ModuleState, RunConstants, StepInputs, check_module_id, step
from ..telemetry.publisher import NullPublisher, Publisher
from ..telemetry.schema import N_PARENT_PORTS, IterationRecord
from .csvlog import CsvLog, clean_event
from .ports import Child, Parent
from .state import NodeState, StateStore

_logger = logging.getLogger("vmcbraid.node")


class GenomeChanged(ConfigError):
    """The genome differs from the one the state file was grown with."""


def other_module_error(saved: str, module: str, store: StateStore | None) -> ConfigError:
    """The error for a state file of another module."""
    return ConfigError(
        f"the state file belongs to module {saved!r}, not {module!r}; use --module {saved} "
        f"(or no --module) to resume it, or another state file",
        source=str(store.path if store else ""),
        key="module",
    )


class Node:
    """One module's VMC loop.

    The node is built from objects: its ports, a clock, an rng, a publisher and, when it
    keeps files, a :class:`~vmcbraid.node.state.StateStore` and a
    :class:`~vmcbraid.node.csvlog.CsvLog` (:meth:`from_files` makes both from paths). It
    loads the saved state from the store when it is built and closes store, log, publisher
    and ports in :meth:`close`.

    Args:
        genome: the genome (never written by the node).
        constants: run constants (R0, sigma, V0, wait bounds).
        module: module id; None takes it from the saved state.
        parents: up to 3 parent ports (index 0 = parent port 1).
        children: the 2 leaf ports.
        clock: time source (default: the system clock).
        rng: ``random.Random`` or numpy ``Generator`` for the waits (default: unseeded).
        publisher: where each record goes (default: :class:`NullPublisher`).
        store: the state store (None: no state kept).
        log: the CSV log, opened for this module (None: no CSV).
        boot_id: id of this start (default: random).
        accept_genome: continue a state grown with another genome (logged as an event)
            instead of raising :class:`GenomeChanged`.
        save_every: write the state at most every this many seconds of ``clock`` (0: after
            every iteration, as on a Pi); :meth:`close` always writes the last one.
        extra_events: called at each iteration for more events (e.g. button presses).
        startup_events: events to log with the first iteration (e.g. hardware problems).

    Attributes:
        iteration: iterations done (resumed from the state file and the CSV).
        boot_count: starts of this module, this one included.
        disk_trouble: True while the disk refuses the state or the log (full, read-only):
            the state is kept in memory and written again as soon as it can be, before the
            log rows held meanwhile.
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
        store: StateStore | None = None,
        log: CsvLog | None = None,
        boot_id: str | None = None,
        accept_genome: bool = False,
        save_every: float = 0.0,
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
        self.clock: Clock = clock or SystemClock()
        self.rng = rng if rng is not None else random.Random()
        self.publisher: Publisher = publisher or NullPublisher()
        self.boot_id = boot_id or uuid.uuid4().hex[:12]
        self.extra_events = extra_events
        self.store = store
        self.log = log
        self.save_every = float(save_every)
        self._pending: list[str] = [clean_event(e) for e in startup_events]
        self.iteration = 0
        self.boot_count = 1
        self.last_record: IterationRecord | None = None
        self.disk_trouble = False
        self._trouble_since = 0
        self._saved_at = float("-inf")
        self._closed = False

        saved: NodeState | None = None
        if store is not None:
            saved, evs = store.load()
            self._pending += evs
        if saved is not None:
            if module is not None and saved.module != module:
                raise other_module_error(saved.module, module, store)
            if saved.genome_checksum != self.checksum:
                msg = f"genome changed: the state was grown with genome {saved.genome_checksum}, this genome is {self.checksum}"
                if not accept_genome:
                    raise GenomeChanged(
                        msg
                        + "; pass --accept-genome to continue this state with the new genome, or start a new state file",
                        source=str(store.path if store else ""),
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
        self.module = check_module_id(module, key="module")
        self._saved_iteration = self.iteration  # what the state file holds now

        if log is not None:
            if log.module != self.module:
                raise ConfigError(
                    f"the CSV log {log.path} is the log of module {log.module!r}, not {self.module!r}", key="module"
                )
            self._pending += log.events
            if log.last_iteration is not None and log.last_iteration > self.iteration:
                # the CSV row of an iteration is written before its state: a crash between the two
                self._pending.append(f"log is ahead of the state: continue after iteration {log.last_iteration}")
                self.iteration = log.last_iteration
        self._pending.insert(0, f"boot {self.boot_count}")
        boot_events: list[str] = []
        if saved is not None:
            # Until its first iteration a node's transmitters would send 0, and a neighbour
            # reading them then takes that for the module's success or resource: one such
            # reading moves a vessel by α towards 0. Send what was sent before the stop instead.
            for c, r in zip(self.children, saved.R_out):
                c.send_R(r, boot_events)
            for p, s in zip(self.parents, saved.S_out):
                p.send_S(s, boot_events)
        # sensors are read at the end of every iteration; read them once before the first
        for c in self.children:
            c.read_sensors(boot_events)
        self._pending += boot_events

    @classmethod
    def from_files(
        cls,
        genome: Genome,
        constants: RunConstants,
        module: str | None,
        parents: Sequence[Parent],
        children: Sequence[Child],
        state_path: str | os.PathLike[str] | None = None,
        log_dir: str | os.PathLike[str] | None = None,
        fsync: bool = True,
        lock: bool = True,
        **kwargs: Any,
    ) -> Node:
        """A node keeping its state at ``state_path`` and its CSV log in ``log_dir`` (the
        paths case: :func:`open_node_files`, then the constructor with its store and log).
        Other keyword arguments go to the constructor."""
        files = open_node_files(state_path, log_dir, module, fsync=fsync, lock=lock)
        try:
            return cls(genome, constants, files.module, parents, children, store=files.store, log=files.log, **kwargs)
        except BaseException:
            files.close()
            raise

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
        leaf1, leaf2 = self.children
        new_state, out = step(self.genome, self.constants, ModuleState((leaf1.V, leaf2.V)), inputs)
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
        self._persist(record)
        try:
            self.publisher.publish(record)
        except Exception as exc:  # the publisher must not raise; never let it stop the loop
            self._pending.append(f"publish failed: {exc}")
        self.last_record = record
        return record

    # -- files: the CSV row, then the state; on a full disk the state first ------------------
    def _persist(self, record: IterationRecord) -> None:
        log, store = self.log, self.store
        if log is not None:
            log.add(record, self._extra_columns())
        if not self.disk_trouble:
            if log is not None:
                try:
                    log.flush()  # the row of an iteration goes to disk before its state
                except OSError as exc:
                    self._begin_trouble(f"log write failed: {exc}")
            if store is not None and (
                self.disk_trouble
                or self.save_every <= 0.0
                or float(self.clock.now()) - self._saved_at >= self.save_every
            ):
                try:
                    self._save_state()
                except OSError as exc:
                    self._begin_trouble(f"state write failed: {exc}")
            return
        # the disk refused a write before: the state first, then the rows held in memory,
        # and those only once the state store has its reserve back (the disk has room again)
        if store is not None:
            try:
                self._save_state()
            except OSError:
                return
        if log is not None and log.pending_rows:
            if store is not None and not store.has_reserve:
                return
            try:
                log.flush()
            except OSError:
                return
        self._end_trouble()

    def _save_state(self) -> None:
        assert self.store is not None
        self.store.save(self.state())
        self._saved_iteration = self.iteration
        self._saved_at = float(self.clock.now())

    def _begin_trouble(self, what: str) -> None:
        if self.disk_trouble:
            return
        self.disk_trouble = True
        self._trouble_since = self.iteration
        self._pending.append(what)
        _logger.error(
            "module %s: %s; keeping the state in memory and writing it again as soon as the disk takes it "
            "(then the CSV rows held meanwhile)",
            self.module,
            what,
        )

    def _end_trouble(self) -> None:
        self.disk_trouble = False
        n = self.iteration - self._trouble_since
        dropped = self.log.dropped_rows if self.log is not None else 0
        what = f"disk writes work again after {n} iterations: state at iteration {self._saved_iteration}"
        if self.log is not None:
            what += ", the CSV rows held in memory written" + (
                f" except {dropped} dropped (too many held)" if dropped else ""
            )
        self._pending.append(what)
        _logger.warning("module %s: %s", self.module, what)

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
            event = stop if isinstance(stop, threading.Event) else None
            while remaining > 0 and not stopped():
                chunk = min(remaining, heartbeat_interval)
                self.clock.sleep(chunk, event)  # a real clock returns early when stop is set
                remaining -= chunk
                if remaining > 0:
                    with contextlib.suppress(Exception):
                        self.publisher.heartbeat(self.module, self.boot_id, self.iteration, float(self.clock.now()))
        return done

    def close(self) -> None:
        """Write the last state (and the CSV rows still held in memory) if the disk takes
        them, then close log, publisher, ports and the state store (its lock). Never raises
        for a disk that refuses the writes: what could not be written is logged. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.store is not None and self._saved_iteration != self.iteration:
            try:
                self._save_state()
            except OSError as exc:
                _logger.error(
                    "module %s: the last state (iteration %d) could not be written: %s",
                    self.module,
                    self.iteration,
                    exc,
                )
        if self.log is not None:
            try:
                self.log.flush()
            except OSError as exc:
                _logger.error(
                    "module %s: %d CSV rows held in memory could not be written: %s",
                    self.module,
                    self.log.pending_rows,
                    exc,
                )
            self.log.close()
        with contextlib.suppress(Exception):
            self.publisher.close()
        for port in [*self.parents, *self.children]:
            with contextlib.suppress(Exception):
                port.close()
        if self.store is not None:
            self.store.close()


@dataclass
class NodeFiles:
    """A node's state store and CSV log, opened from paths by :func:`open_node_files`.

    Attributes:
        module: the module id (given, or from the state file; None if neither has one).
        store: the locked state store (None: no state file).
        log: the CSV log of ``module`` (None: no log folder).
    """

    module: str | None
    store: StateStore | None
    log: CsvLog | None

    def close(self) -> None:
        """Close the log and release the state file's lock (for a node never built)."""
        if self.log is not None:
            self.log.close()
        if self.store is not None:
            self.store.close()


def open_node_files(
    state_path: str | os.PathLike[str] | None,
    log_dir: str | os.PathLike[str] | None,
    module: str | None = None,
    fsync: bool = True,
    lock: bool = True,
) -> NodeFiles:
    """Open a node's files: lock the state file first (a second node on it raises
    :class:`~vmcbraid.node.state.StateLocked`), take the module id (``module``, else the one
    in the state file), then open ``log_dir/<module>.csv``.

    Raises:
        ConfigError: a module id that is not valid, a state file of another module, a folder
            that cannot be written (read-only file system, not a folder), a locked state file,
            a log folder but no module id.
    """
    if module is not None:
        check_module_id(module, key="module")
    store = StateStore(state_path, fsync=fsync, lock=lock) if state_path is not None else None
    try:
        if store is not None:
            saved_module = store.peek_module()
            if module is None:
                module = saved_module
            elif saved_module is not None and saved_module != module:
                raise other_module_error(saved_module, module, store)
        log = None
        if log_dir is not None:
            if module is None:
                raise ConfigError("no module id: give one (--module) or a state file that has it", key="module")
            try:
                log = CsvLog(log_dir, module, fsync=fsync)
            except OSError as exc:
                where = Path(log_dir) / f"{module}.csv"
                raise ConfigError(f"cannot write the CSV log here ({exc.strerror or exc})", source=str(where)) from None
        return NodeFiles(module, store, log)
    except BaseException:
        if store is not None:
            store.close()
        raise
