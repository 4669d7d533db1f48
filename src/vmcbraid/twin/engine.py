"""The twin's story: a scenario told once, over either wiring back end.

:class:`Twin` is what a scenario means — the structure at the start, the timed events (the
table of :mod:`vmcbraid.twin.events`), the free-leaf ranking and suggestion, auto-grow,
module placement in the world, the phases and the run summary, the reference structure for
the solver, the connectivity file — and it is the same whatever runs the modules. The
modules themselves run on a wiring back end (:mod:`vmcbraid.twin.wiring`): fast (one virtual
clock, in-memory links, far faster than real time) or faithful (real time, gpiozero
``MockFactory`` PWM pins, a thread per node). Both run the runtime's own
:class:`~vmcbraid.node.Node` with its state store, CSV log and publisher, so each module
writes the same files as on a Pi and can be crashed and restarted from its state file.
"""

from __future__ import annotations

import heapq
import os
import tempfile
import threading
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import Clock
from ..model import ConfigError, Structure
from ..model.advisor import LeafRank, rank_free_leaves
from ..model.multistart import history_summary, plant_steady_states
from ..model.structure import LeafPort
from ..node import Child, CsvLog, Node, Parent, StateStore
from ..telemetry.publisher import Publisher
from ..telemetry.schema import IterationRecord
from . import policy
from .events import AUTOGROW_NEEDS, EVENTS
from .scenario import SUGGESTED, Event, ModuleDecl, Scenario
from .stationlog import STATION_FILE, TwinStationLog
from .wiring import FastWiring, Wiring
from .world import Placement, World
from .worldlog import WORLD_FILE, WorldLog

PublisherFactory = Callable[[str], Publisher]

STATE_EVERY = 10.0
"""Seconds (of the run's clock) between two writes of a twin module's state file; it is also
written whenever the node stops (crash, removal, end of the run), which is all a restart
reads. (Writing it after every iteration made fast runs with files about four times slower.)"""


def run_summary(
    sc: Scenario,
    time: float,
    wall_seconds: float | None,
    iterations: int,
    structure: Structure,
    levels: dict[str, str],
    running: dict[str, bool],
    grown: Iterable[tuple[float, str, str]],
    phases: Iterable[Any],
    wiring: str | None = None,
) -> dict[str, Any]:
    """The documented JSON summary of a run (docs/twin.md)."""
    phases = list(phases)
    return {
        "format": "vmcbraid.twin-summary",
        "version": 1,
        "scenario": sc.name,
        "source": sc.source,
        "seed": sc.seed,
        "wiring": wiring or sc.wiring,
        "duration": sc.duration,
        "time": time,
        "wall_seconds": wall_seconds,
        "iterations": iterations,
        "modules": {
            m: {"level": level, "parents": [str(x) for x in structure.module(m).parents], "running": running[m]}
            for m, level in levels.items()
        },
        "grown": [{"time": t, "module": m, "port": p} for t, m, p in grown],
        "history_dependent": any(bool(ph.history and ph.history.get("history_dependent")) for ph in phases),
        "events": [ph.to_json() for ph in phases],
    }


class TwinModule:
    """One module of the twin as the story sees it.

    Attributes:
        id, level: module id and level.
        plugged: parent port (1..3) -> the leaf port it is plugged into.
        running: its node is up (False after a crash, until a restart).
        node: its node (None while crashed; after the end of the run, the closed node).
    """

    __slots__ = ("_final", "_twin", "id", "last_iteration", "level", "plugged", "running")

    def __init__(self, id: str, level: str, twin: Twin) -> None:
        self.id = id
        self.level = level
        self.plugged: dict[int, str] = {}
        self.running = False
        self.last_iteration = 0
        self._twin = twin
        self._final: Node | None = None

    @property
    def node(self) -> Node | None:
        n = self._twin.wiring.node(self.id)
        return n if n is not None else self._final

    @property
    def alive(self) -> bool:
        return self.running


@dataclass(slots=True)
class Phase:
    """What the run looked like at the end of one event's phase (until the next event).

    Attributes:
        index: event index (-1 for the start).
        at: time of the event (seconds).
        action, label: from the scenario.
        result: what the event did (e.g. ``{"port": "RPN1-1"}`` for a suggested add).
        end: time at which the shares were taken (seconds).
        free_leaf_R: R at each free leaf then.
        shares: each free leaf's share of the summed free-leaf R.
        suggestion: the free leaf with the highest R.
        history: whether that suggestion depends on the plant's history — with modules on
            several parents the plant can settle in more than one steady state
            (:func:`phase_history`: the steady states found from the modules' vessels then).
    """

    index: int
    at: float
    action: str
    label: str
    result: dict[str, Any]
    end: float = 0.0
    free_leaf_R: dict[str, float] = field(default_factory=dict)
    shares: dict[str, float] = field(default_factory=dict)
    suggestion: str | None = None
    history: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "at": self.at,
            "action": self.action,
            "label": self.label,
            "result": self.result,
            "end": self.end,
            "free_leaf_R": self.free_leaf_R,
            "shares": self.shares,
            "suggestion": self.suggestion,
            "history": self.history,
        }


def phase_history(structure: Structure, records: dict[str, Any], genome: Any, constants: Any) -> dict[str, Any] | None:
    """Whether the suggestion depends on the plant's history: the steady states of the
    structure from the modules' latest records (vessels, sensors), with the run's genome and
    constants; :func:`~vmcbraid.model.multistart.history_summary` plus ``several_parents``.
    None before any module has reported."""
    if not records or len(structure) == 0:
        return None
    multi = [m.id for m in structure if len(m.parents) > 1]
    if not multi:
        return {"history_dependent": False, "uniqueness": "proved", "several_parents": []}
    res = plant_steady_states(structure, records, genome, constants, rng=np.random.default_rng(0))
    out = history_summary(res)
    out["several_parents"] = multi
    return out


class _StoryPublisher:
    """Every node's publisher in the twin: hands each record to the story, then to the
    publisher the caller asked for (e.g. ZeroMQ to a station)."""

    __slots__ = ("inner", "twin")

    def __init__(self, twin: Twin, inner: Publisher | None) -> None:
        self.twin = twin
        self.inner = inner

    @property
    def dropped(self) -> int:
        return int(getattr(self.inner, "dropped", 0)) if self.inner is not None else 0

    def publish(self, record: IterationRecord) -> None:
        self.twin._record(record)
        if self.inner is not None:
            self.inner.publish(record)

    def heartbeat(self, module: str, boot_id: str, iteration: int, time: float) -> None:
        if self.inner is not None:
            self.inner.heartbeat(module, boot_id, iteration, time)

    def close(self) -> None:
        if self.inner is not None:
            self.inner.close()


class Twin:
    """A scenario running in the twin, in the scenario's wiring (or the one given).

    Args:
        scenario: the checked scenario.
        out_dir: folder for the module CSVs and state files (None: no CSV; state files go to
            a temporary folder only if the scenario crashes modules).
        publisher_factory: makes each module's publisher (default: none).
        on_record: called with every record (e.g. an in-process station view; in faithful
            wiring from the nodes' threads).
        on_suggestion: called ``(time, ranking)`` when the suggested leaf changes.
        on_phase: called with each finished :class:`Phase`.
        on_event: called ``(event, result)`` right after an event took effect.
        suggestion_settle: a new suggested leaf is announced (``on_suggestion``) once it
            has stayed the suggestion this long (seconds; hides the transients right after
            a change).
        connectivity_path: keep a station connectivity file (``vmcbraid.connectivity``)
            there, rewritten whenever a module is plugged in or out — what the person
            braiding would keep up to date for the station.
        wiring: ``"fast"``, ``"faithful"`` (default: the scenario's ``wiring``), or a factory
            ``(scenario, world) -> Wiring`` of another back end (:class:`~vmcbraid.twin.wiring.Wiring`).
        decoder: faithful wiring's link decoder, ``edge`` or ``paper``.

    Raises:
        ConfigError: the wiring cannot do one of the scenario's events (or auto-grow), named
            with the file and line of the event.

    Attributes:
        wiring: the back end.
        world: the simulated world.
        structure: what is physically plugged into what.
        modules: the modules (:class:`TwinModule`).
        latest: the latest record of each running module.
        phases: finished phases so far (the run's summary).
        iterations: node iterations run.
        grown: modules added by auto-grow, as ``(time, module, port)``.
        world_log: the world's states over the run (:class:`~vmcbraid.twin.worldlog.WorldLog`),
            one per change (event, module placed or removed); with ``out_dir`` also written
            to ``out_dir/world.jsonl``.
    """

    def __init__(
        self,
        scenario: Scenario,
        out_dir: str | os.PathLike[str] | None = None,
        publisher_factory: PublisherFactory | None = None,
        on_record: Callable[[IterationRecord], None] | None = None,
        on_suggestion: Callable[[float, list[LeafRank]], None] | None = None,
        on_phase: Callable[[Phase], None] | None = None,
        on_event: Callable[[Event, dict[str, Any]], None] | None = None,
        suggestion_settle: float = 5.0,
        connectivity_path: str | os.PathLike[str] | None = None,
        wiring: str | Callable[[Scenario, World], Wiring] | None = None,
        decoder: str = "edge",
    ) -> None:
        self.scenario = scenario
        # the world's clock (the sun's position) is the back end's, given once it exists below
        self.world = World(scenario.environment, scenario.self_shading)
        self.structure = Structure()
        self.modules: dict[str, TwinModule] = {}
        self.latest: dict[str, IterationRecord] = {}
        self.phases: list[Phase] = []
        self.iterations = 0
        self.grown: list[tuple[float, str, str]] = []
        self.publisher_factory = publisher_factory
        self.on_record = on_record
        self.on_suggestion = on_suggestion
        self.on_phase = on_phase
        self.on_event = on_event
        self.suggestion_settle = suggestion_settle
        self.connectivity_path = Path(connectivity_path) if connectivity_path is not None else None
        self.finished = False
        self._lock = threading.Lock()  # latest and iterations (faithful nodes publish from threads)
        self._announced: str | None = None
        self._suggested: str | None = None
        self._suggested_since = 0.0
        self._last_growth = 0.0
        self._unplugged: dict[str, list[str]] = {}  # module -> leaf ports it was unplugged from
        self._connectivity_written: str | None = None
        self._agenda: list[tuple[float, int, int, str, Any]] = []
        self._seq = 0
        self._next_event = 0  # index of the first scenario event not applied yet
        self._reserved_at: tuple[int, frozenset[str]] = (-1, frozenset())
        self._event_ids = policy.event_ids(scenario.events)  # ids auto-grow leaves to add_module events
        self._phase: Phase | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self.station_log: TwinStationLog | None = None
        self._parents_now: dict[str, list[str]] = {}  # copies for the station log (faithful nodes'
        self._present_now: set[str] = set()  # threads read them while the story changes)

        if wiring is None:
            wiring = scenario.wiring
        if wiring == "fast":
            self.wiring: Wiring = FastWiring(scenario, self.world)
        elif wiring == "faithful":
            from .faithful import FaithfulWiring

            self.wiring = FaithfulWiring(scenario, self.world, decoder)
        elif callable(wiring):
            self.wiring = wiring(scenario, self.world)
        else:
            raise ConfigError(
                f"unknown wiring {wiring!r}; expected fast or faithful", source=scenario.source, key="wiring"
            )
        self._check_wiring()
        # the sun stands where it stands at the run's time: virtual in fast wiring, real in faithful
        self.world.clock = self.wiring.clock.now

        needs_state = any(e.action in ("crash", "restart") for e in scenario.events)
        self.out_dir: Path | None = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.state_dir: Path | None = self.out_dir
            self.log_dir: Path | None = self.out_dir
            # the station CSV on the run's clock, as a station would write it (no station needed)
            self.station_log = TwinStationLog(
                self.out_dir / STATION_FILE,
                parents=lambda: self._parents_now,
                present=lambda: self._present_now,
                stale_after=3 * scenario.constants.wait_max + 1.0,
            )
        else:
            self.log_dir = None
            self.state_dir = None
            if needs_state:
                self._tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-twin-")
                self.state_dir = Path(self._tmp.name)
        # place every starting module first (the light is computed once), then boot them
        for decl in scenario.modules:
            self._add(decl)
        for decl in scenario.modules:
            self._start(decl.id)
        # the world's states over the run, for the 3D view and `vmcbraid export` (world.jsonl)
        self.world_log = WorldLog(self.out_dir / WORLD_FILE if self.out_dir is not None else None)
        self._write_connectivity()
        if not (scenario.events and scenario.events[0].at == 0.0):
            self._phase = Phase(-1, 0.0, "start", "", {})
        for ev in scenario.events:
            self._push(ev.at, "event", ev)
        self._push(0.0, "check", None)

    def _check_wiring(self) -> None:
        """Refuse, before anything runs, an event (or auto-grow) the back end cannot do."""
        sc, can = self.scenario, self.wiring.can
        for ev in sc.events:
            missing = EVENTS[ev.action].needs_of(ev) - can
            if missing:
                raise sc.error(
                    f"{ev.action} events need a wiring that can {', '.join(sorted(missing))} modules; "
                    f"the {self.wiring.name} wiring cannot",
                    "action",
                    ev.index,
                )
        if sc.autogrow.enabled and AUTOGROW_NEEDS - can:
            raise sc.error(
                f"auto-grow needs a wiring that can {', '.join(sorted(AUTOGROW_NEEDS - can))} modules; "
                f"the {self.wiring.name} wiring cannot",
                "autogrow.enabled",
            )

    # --- time --------------------------------------------------------------------------------
    @property
    def clock(self) -> Clock:
        """The run's clock (virtual in fast wiring, real seconds since the start in faithful)."""
        return self.wiring.clock

    def now(self) -> float:
        """The run's time (seconds since its start)."""
        return float(self.wiring.clock.now())

    def _push(self, t: float, kind: str, payload: Any) -> None:
        # at equal times: events first (in file order), then the check; node iterations after both
        self._seq += 1
        heapq.heappush(self._agenda, (t, 0 if kind == "event" else 1, self._seq, kind, payload))

    def run(
        self,
        until: float | None = None,
        speed: float | None = None,
        stop: threading.Event | None = None,
        progress: Callable[[float], None] | None = None,
        progress_every: float = 1.0,
    ) -> None:
        """Run to ``until`` (default: the scenario's duration) or until ``stop`` is set; run()
        again continues. At the end of the duration the run is finished (:meth:`finish`).

        Args:
            until: run time to stop at (seconds).
            speed: fast wiring: virtual seconds per wall second (None: as fast as possible);
                faithful wiring runs in real time.
            stop: set it (e.g. from a signal handler) to end the run early.
            progress: called with the run time about every ``progress_every`` wall seconds.
        """
        end = self.scenario.duration if until is None else min(until, self.scenario.duration)
        wall0 = _time.monotonic()
        t0 = self.now()
        last = [wall0]

        def stopped() -> bool:
            return stop is not None and stop.is_set()

        pace = None
        if speed is not None and self.wiring.virtual:

            def pace(t: float) -> bool:
                target = wall0 + (t - t0) / speed
                while True:
                    delay = target - _time.monotonic()
                    if delay <= 0 or stopped():
                        break
                    if stop is not None:
                        stop.wait(min(delay, 0.1))
                    else:
                        _time.sleep(min(delay, 0.1))
                return not stopped()

        tick = None
        if progress is not None:

            def tick() -> None:
                w = _time.monotonic()
                if w - last[0] >= progress_every:
                    last[0] = w
                    progress(self.now())

        agenda = self._agenda
        while agenda and agenda[0][0] <= end and not stopped():
            t = agenda[0][0]
            self.wiring.advance(t, False, pace, stop, tick)
            if stopped() or (pace is not None and not pace(t)):
                break
            _, _, _, kind, payload = heapq.heappop(agenda)
            if kind == "event":
                self._apply_event(payload)
            else:
                self._check()
            if tick is not None:
                tick()
        if not stopped():
            self.wiring.advance(end, True, pace, stop, tick)
        if self.now() >= self.scenario.duration and not self.finished:
            self.finish()
        if progress is not None:
            progress(self.now())

    def finish(self) -> None:
        """End the run: close the last phase and stop every node (its last state written,
        its log and publisher closed). ``modules[m].node`` still shows the closed node."""
        if self._phase is not None:
            self._close_phase()
            self._phase = None
        running = [mod for mod in self.modules.values() if mod.running]
        for mod in running:
            mod._final = self.wiring.node(mod.id)
        self.wiring.stop(*(mod.id for mod in running))
        if self.station_log is not None:
            self.station_log.close(self.now())
        self.finished = True

    def close(self) -> None:
        """Stop every node and release the back end; close the world log; remove temporary
        files. (An unfinished run's station CSV keeps the rows up to now.)"""
        self.wiring.close()
        self.world_log.close()
        if self.station_log is not None:
            self.station_log.close(self.now())
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # --- modules -----------------------------------------------------------------------------
    def _add(self, decl: ModuleDecl) -> TwinModule:
        """Put a module into the structure and the world and plug it into its parents."""
        sc = self.scenario
        if decl.id in self.structure:
            raise ConfigError(f"module {decl.id!r} exists already", source=sc.source, key="id")
        self.structure.add_module(decl.id, decl.level)
        mount = None
        if decl.parents:
            first = LeafPort.parse(decl.parents[0])
            mount = (first.module, first.leaf)
        self.world.place(Placement(decl.id, decl.level, mount, decl.position, decl.lean, decl.lean_azimuth, decl.turn))
        mod = self.modules[decl.id] = TwinModule(decl.id, decl.level, self)
        for port in decl.parents:
            self._plug(decl.id, port)
        return mod

    def _plug(self, module: str, port: str) -> None:
        lp = LeafPort.parse(port)
        self.structure.attach(module, lp)
        mod = self.modules[module]
        k = next(k for k in (1, 2, 3) if k not in mod.plugged)
        mod.plugged[k] = str(lp)
        self.wiring.plug(module, k, lp)

    def _unplug(self, module: str, port: str | None) -> list[str]:
        mod = self.modules[module]
        done = []
        for k, p in list(mod.plugged.items()):
            if port is None or p == port:
                self.wiring.unplug(module, k, LeafPort.parse(p))
                self.structure.detach(module, p)
                del mod.plugged[k]
                done.append(p)
        return done

    def _start(self, module: str) -> Node:
        node = self.wiring.start(module, self._make_node)
        self.modules[module].running = True
        return node

    def _stop(self, module: str) -> None:
        mod = self.modules[module]
        node = self.wiring.node(module)
        self.wiring.stop(module)
        if node is not None:
            # read once stopped: a node in its own thread (faithful wiring) ends the iteration
            # it is in, and closing it writes that one to the state file a restart resumes from
            mod.last_iteration = node.iteration
        mod.running = False
        with self._lock:
            self.latest.pop(module, None)

    def _make_node(
        self,
        module: str,
        parents: Sequence[Parent],
        children: Sequence[Child],
        *,
        clock: Clock,
        rng: Any,
        boot_id: str | None = None,
        extra_events: Callable[[], list[str]] | None = None,
        startup_events: Sequence[str] = (),
    ) -> Node:
        """The runtime's node for ``module``, with the twin's state store, CSV log and publisher."""
        store = log = None
        publisher = _StoryPublisher(
            self, self.publisher_factory(module) if self.publisher_factory is not None else None
        )
        try:
            if self.state_dir is not None:
                # a twin crash never cuts the power: no fsync; one run per folder: no lock
                store = StateStore(self.state_dir / f"{module}.state.json", fsync=False, lock=False, reserve=0)
            if self.log_dir is not None:
                log = CsvLog(self.log_dir, module, fsync=False)
            return Node(
                self.scenario.genome,
                self.scenario.constants,
                module,
                parents,
                children,
                clock=clock,
                rng=rng,
                publisher=publisher,
                store=store,
                log=log,
                boot_id=boot_id,
                save_every=STATE_EVERY,
                extra_events=extra_events,
                startup_events=startup_events,
            )
        except BaseException:
            if log is not None:
                log.close()
            publisher.close()
            raise

    def _record(self, rec: IterationRecord) -> None:
        with self._lock:
            self.latest[rec.module] = rec
            self.iterations += 1
        if self.station_log is not None:
            self.station_log.record(rec)
        if self.on_record is not None:
            self.on_record(rec)

    def known(self, module: str) -> str:
        """``module`` if it is in the twin now; else a ConfigError naming the modules there are."""
        if module not in self.modules:
            raise ConfigError(
                f"unknown module {module!r} (modules now: {', '.join(self.modules) or 'none'})", key="module"
            )
        return module

    # --- what events do (called from the table in twin/events.py) ------------------------------
    def add_module(
        self,
        module: str,
        level: str,
        parents: list[str],
        position: tuple[float, ...] = (0.0, 0.0, 0.0),
        lean: float = 0.0,
        lean_azimuth: float = 180.0,
        turn: float = 0.0,
    ) -> list[str]:
        """Braid a module on (``parents == ["suggested"]``: at the suggested leaf); boot it;
        return the leaf ports it went into."""
        if parents == [SUGGESTED]:
            sug = self._decision(depth_limit=False)
            if sug is None:
                raise ConfigError("no free leaf has reported a resource yet: nothing to suggest", key="parent")
            parents = [sug]
        try:
            self._add(ModuleDecl(module, level, parents, position, lean, lean_azimuth, turn))  # type: ignore[arg-type]
        except ConfigError as exc:
            raise ConfigError(exc.message, key="parent") from None
        self._start(module)
        return parents

    def remove_module(self, module: str) -> None:
        """Take a module away; its children stay, as roots."""
        for leaf, child in self.structure.children(module):
            self._unplug(child, f"{module}-{leaf}")
        self._unplug(module, None)
        if self.modules[module].running:
            self._stop(module)
        self.wiring.remove(module)
        del self.modules[module]
        self._unplugged.pop(module, None)
        self.structure.remove_module(module)
        self.world.remove(module)

    def unplug(self, module: str, port: str | None) -> list[str]:
        """Pull the module's root out of ``port`` (None: all its parents); remembered for a
        replug without a port. Returns the ports it was pulled out of."""
        ports = self._unplug(module, port)
        self._unplugged.setdefault(module, []).extend(ports)
        return ports

    def replug(self, module: str, port: str | None) -> str:
        """Plug the module back into ``port`` (None: the first port it was unplugged from)."""
        waiting = self._unplugged.get(module, [])
        port = policy.replug_port(module, port, waiting)
        self._plug(module, port)
        if port in waiting:
            waiting.remove(port)
        return port

    def crash(self, module: str, down: float | None, ev: Event) -> int:
        """The module's Pi goes down (restarting after ``down`` seconds if given); returns the
        iteration it had reached (the one its state file holds). The restart is due ``down``
        seconds after the crash's time in the scenario, however late a busy machine handled it."""
        mod = self.modules[module]
        if mod.running:
            self._stop(module)
        if down is not None:
            t = ev.at + down
            self._push(t, "event", Event(ev.index, t, "restart", {"module": module}, ev.label))
        return mod.last_iteration

    def restart(self, module: str) -> tuple[int, int]:
        """Boot the module again (it resumes from its state file); returns
        ``(resumed iteration, boot count)``."""
        node = self.wiring.node(module) if self.modules[module].running else None
        if node is None:
            node = self._start(module)
        return node.iteration, node.boot_count

    # --- suggestion and auto-grow ------------------------------------------------------------
    def free_leaf_R(self) -> dict[str, float]:
        """R at every free leaf of the running modules, as their latest records report it —
        what the station sees — except a leaf a running module has just been plugged into
        (left out even before its parent's next record shows it). The leaf of a crashed
        module is a free tip, as its parent sees it."""
        out: dict[str, float] = {}
        with self._lock:
            records = list(self.latest.values())
        for rec in records:
            out.update(rec.free_leaf_R())
        child_at, modules = self.structure.child_at, self.modules
        for p in [p for p in out if (c := child_at(p)) is not None and modules[c].running]:
            del out[p]
        return out

    def ranking(self) -> list[LeafRank]:
        """Free leaves from most to least R (the first is the suggestion)."""
        return rank_free_leaves(self.free_leaf_R())

    def suggestion(self) -> str | None:
        """The suggested leaf port now, or None."""
        r = self.ranking()
        return r[0].port if r else None

    def _reserved(self) -> frozenset[str]:
        """Leaves that later events plug into (:func:`~vmcbraid.twin.policy.reserved_ports`):
        auto-grow and a suggested add never take them, so no event finds its leaf taken."""
        later = self.scenario.events[self._next_event :]
        if self._reserved_at[0] != self._next_event:  # the named ports change only with the next event
            self._reserved_at = (self._next_event, policy.event_ports(later))
        return self._reserved_at[1] | policy.waiting_ports(later, self._unplugged)

    def _decision_ranking(self, depth_limit: bool) -> list[LeafRank]:
        """The ranking where a module may be braided on (:func:`~vmcbraid.twin.policy.candidates`);
        with ``depth_limit`` and auto-grow on, within its ``max_depth``."""
        ag = self.scenario.autogrow
        max_depth = ag.max_depth if depth_limit and ag.enabled else None
        return policy.candidates(self.ranking(), self.structure, self._reserved(), max_depth)

    def _decision(self, depth_limit: bool) -> str | None:
        r = self._decision_ranking(depth_limit)
        return r[0].port if r else None

    def _all_reported(self) -> bool:
        with self._lock:
            return all(m in self.latest for m, mod in self.modules.items() if mod.running)

    def _check(self) -> None:
        now = self.now()
        ag = self.scenario.autogrow
        self._push(now + (ag.check_every if ag.enabled else 1.0), "check", None)
        if not self._all_reported():
            return
        ranking = self._decision_ranking(depth_limit=True)
        top = policy.keep_with_margin(ranking, self._suggested, ag.margin)
        sug = top.port if top is not None else None
        if sug != self._suggested:
            self._suggested = sug
            self._suggested_since = now
        if sug is not None and sug != self._announced and now - self._suggested_since >= self.suggestion_settle:
            self._announced = sug
            if self.on_suggestion is not None:
                self.on_suggestion(now, ranking)
        if sug is None or not policy.may_grow(ag, now, len(self.modules)):
            return
        if now - max(self._suggested_since, self._last_growth) < ag.stable_for:
            return
        level = policy.child_level(self.modules[LeafPort.parse(sug).module].level, ag.max_level)
        mid = policy.next_id(self.modules, self._event_ids)
        self._add(ModuleDecl(mid, level, [sug]))
        self._start(mid)
        self._last_growth = now
        self._suggested = None
        self._write_connectivity()
        self.grown.append((now, mid, sug))

    # --- events ------------------------------------------------------------------------------
    def _close_phase(self) -> None:
        ph = self._phase
        if ph is None:
            return
        ph.end = self.now()
        ranking = self.ranking()
        ph.free_leaf_R = {r.port: r.R for r in ranking}
        ph.shares = {r.port: r.share for r in ranking}
        ph.suggestion = ranking[0].port if ranking else None
        with self._lock:
            latest = dict(self.latest)
        ph.history = phase_history(self.structure, latest, self.scenario.genome, self.scenario.constants)
        self.phases.append(ph)
        if self.on_phase is not None:
            self.on_phase(ph)

    def _apply_event(self, ev: Event) -> None:
        self._close_phase()
        events = self.scenario.events
        if self._next_event < len(events) and events[self._next_event] is ev:
            self._next_event += 1
        try:
            result = EVENTS[ev.action].run(self, ev)
        except ConfigError as exc:
            raise self.scenario.error(f"at {ev.at:g} s: {exc.message}", exc.key, ev.index) from None
        self._phase = Phase(ev.index, ev.at, ev.action, ev.label, result)
        self._write_connectivity()
        if self.on_event is not None:
            self.on_event(ev, result)

    def connectivity_toml(self) -> str:
        """The structure as a station connectivity file (``vmcbraid.connectivity``, version 1)."""
        return connectivity_toml({m.id: [str(p) for p in m.parents] for m in self.structure})

    def _write_connectivity(self) -> None:
        self._parents_now = {m.id: [str(p) for p in m.parents] for m in self.structure if m.parents}
        self._present_now = set(self.modules)
        # called after every event, auto-grow step and the start: the world log follows them too
        self.world_log.observe(self.world, self.now())
        if self.connectivity_path is None:
            return
        text = self.connectivity_toml()
        if text != self._connectivity_written:
            from ..files import atomic_write_text

            atomic_write_text(self.connectivity_path, text)
            self._connectivity_written = text

    # --- summary -----------------------------------------------------------------------------
    def summary(self, wall_seconds: float | None = None) -> dict[str, Any]:
        """The documented JSON summary of a run (see docs/twin.md)."""
        running = {m: mod.running for m, mod in self.modules.items()}
        return run_summary(
            self.scenario,
            self.now(),
            wall_seconds,
            self.iterations,
            self.structure,
            {m: mod.level for m, mod in self.modules.items()},
            running,
            self.grown,
            self.phases,
            wiring=self.wiring.name,
        )

    def structure_toml(self) -> str:
        """The structure as it stands now (``vmcbraid.structure``), light/tilt from the world."""
        return reference_structure(self).to_toml()


SUMMARY_FILE = "summary.json"
"""The run's summary in the output folder (format ``vmcbraid.twin-summary``, docs/twin.md)."""
STRUCTURE_FILE = "structure.toml"
"""The structure at the end of the run in the output folder (``vmcbraid.structure``)."""


def write_run_files(twin: Twin, out_dir: str | os.PathLike[str], summary: dict[str, Any]) -> None:
    """Write what ``twin run --out DIR`` keeps besides the CSVs: ``DIR/summary.json`` (``summary``)
    and ``DIR/structure.toml`` (the structure as it stands, each leaf's light and tilt from the world)."""
    import json

    out = Path(out_dir)
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (out / STRUCTURE_FILE).write_text(twin.structure_toml(), encoding="utf-8")


def connectivity_toml(parents: dict[str, list[str]]) -> str:
    """A station connectivity file (``vmcbraid.connectivity``, version 1) for ``parents``
    (per module, the leaf ports its root is plugged into)."""
    out = ['format = "vmcbraid.connectivity"', "version = 1", "# written by the vmcbraid twin"]
    for m, ports in parents.items():
        out += ["", "[[module]]", f'id = "{m}"']
        if ports:
            out.append("parent = [" + ", ".join(f'"{p}"' for p in ports) + "]")
    return "\n".join(out) + "\n"


def reference_structure(twin: Twin, ids: Iterable[str] | None = None) -> Structure:
    """The twin's structure with each leaf's noise-free light and tilt, for the reference solver."""
    st = twin.structure.copy()
    for m in st:
        if ids is not None and m.id not in ids:
            continue
        light = np.clip(twin.world.light(m.id), 0.0, 1.0).mean(axis=1)  # as the sensors clamp each photoresistor
        m.light = (float(light[0]), float(light[1]))
        m.tilt = twin.world.tilt(m.id)
    return st
