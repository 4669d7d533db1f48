"""The twin: a scenario told once, over either wiring back end.

:class:`Twin` holds the structure and the modules and does to them what the story says; the
parts it is made of have one job each:

* the story — :mod:`vmcbraid.twin.story`: the agenda (events and checks by time), the phases
  and the run's summary; the events themselves are the table of :mod:`vmcbraid.twin.events`;
* the growth policy — :mod:`vmcbraid.twin.policy` (which leaf, which id, which level, what is
  reserved), watched over time by :mod:`vmcbraid.twin.autogrow`;
* the run's files — :mod:`vmcbraid.twin.runfiles`, opened by a factory and given to the twin;
* the world — :mod:`vmcbraid.twin.world` (placements, light, gravity);
* the wiring back end — :mod:`vmcbraid.twin.backend`: fast (one virtual clock, in-memory
  links, :mod:`vmcbraid.twin.wiring`) or faithful (real time, gpiozero ``MockFactory`` PWM
  pins, a thread per node, :mod:`vmcbraid.twin.faithful`). Both run the runtime's own
  :class:`~vmcbraid.node.Node` with its state store, CSV log and publisher, so each module
  writes the same files as on a Pi and can be crashed and restarted from its state file.

:func:`vmcbraid.twin.run.run_to_end` runs a scenario to its end with its files; the command
line, the Python API and the faithful mode all use it.
"""

from __future__ import annotations

import threading
import time as _time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import Clock
from ..model import ConfigError, Structure
from ..model.advisor import LeafRank, rank_free_leaves
from ..model.geometry import Placement, vec3
from ..model.structure import LeafPort
from ..node import Child, Node, Parent
from ..telemetry.publisher import Publisher
from ..telemetry.schema import IterationRecord
from . import policy
from .autogrow import AutoGrowWatch
from .backend import Backend
from .events import AUTOGROW_NEEDS, EVENTS, Event
from .faithful import FaithfulWiring
from .runfiles import RunFiles, connectivity_toml, open_run_files
from .scenario import SUGGESTED, ModuleDecl, Scenario
from .story import CHECK, EVENT, Agenda, Phase, StoryProgress, close_phase, run_summary
from .wiring import FastWiring
from .world import World
from .worldlog import WorldLog

__all__ = ["STATE_EVERY", "PublisherFactory", "Twin", "TwinModule", "open_backend", "reference_structure"]

PublisherFactory = Callable[[str], Publisher]

STATE_EVERY = 10.0
"""Seconds (of the run's clock) between two writes of a twin module's state file; it is also
written whenever the node stops (crash, removal, end of the run), which is all a restart
reads. (Writing it after every iteration made fast runs with files about four times slower.)"""


class TwinModule:
    """One module of the twin as the story sees it.

    Attributes:
        id, level: module id and level.
        plugged: parent port (1..3) -> the leaf port it is plugged into.
        running: its node is up (False after a crash, until a restart).
        booted: ``(iteration, boot count)`` its latest node started from (the state file's
            iteration), read before the node ran one (faithful wiring: in its own thread).
        node: its node (None while crashed; after the end of the run, the closed node).
    """

    __slots__ = ("_final", "_twin", "booted", "id", "last_iteration", "level", "plugged", "running")

    def __init__(self, id: str, level: str, twin: Twin) -> None:
        self.id = id
        self.level = level
        self.plugged: dict[int, str] = {}
        self.running = False
        self.last_iteration = 0
        self.booted = (0, 0)
        self._twin = twin
        self._final: Node | None = None

    @property
    def node(self) -> Node | None:
        n = self._twin.wiring.node(self.id)
        return n if n is not None else self._final

    @property
    def alive(self) -> bool:
        return self.running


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
        scenario: the checked scenario (never changed by the run).
        files: the run's files (:func:`~vmcbraid.twin.runfiles.open_run_files`), closed by
            :meth:`close`. None: no files (state files in a temporary folder when the scenario
            crashes modules). :func:`~vmcbraid.twin.run.run_to_end` opens them, runs the twin
            to its end and writes the summary.
        publisher_factory: makes each module's publisher (default: none).
        on_record: called with every record (e.g. an in-process station view; in faithful
            wiring from the nodes' threads).
        on_suggestion: called ``(time, ranking)`` when the suggested leaf changes.
        on_phase: called with each finished :class:`~vmcbraid.twin.story.Phase`.
        on_event: called ``(event, result)`` right after an event took effect.
        suggestion_settle: a new suggested leaf is announced (``on_suggestion``) once it
            has stayed the suggestion this long (seconds; hides the transients right after
            a change).
        wiring: ``"fast"``, ``"faithful"`` (default: the scenario's ``wiring``), or a factory
            ``(scenario, world) -> Backend`` of another back end (:class:`~vmcbraid.twin.backend.Backend`).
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
        files: the run's files; ``files.world_log`` (also :attr:`world_log`) holds the
            world's states over the run, one per change (event, module placed or removed).
    """

    def __init__(
        self,
        scenario: Scenario,
        files: RunFiles | None = None,
        publisher_factory: PublisherFactory | None = None,
        on_record: Callable[[IterationRecord], None] | None = None,
        on_suggestion: Callable[[float, list[LeafRank]], None] | None = None,
        on_phase: Callable[[Phase], None] | None = None,
        on_event: Callable[[Event, dict[str, Any]], None] | None = None,
        suggestion_settle: float = 5.0,
        wiring: str | Callable[[Scenario, World], Backend] | None = None,
        decoder: str = "edge",
    ) -> None:
        self.scenario = scenario
        # the world's clock (the sun's position) is the back end's, given once it exists below
        self.world = World(scenario.environment, scenario.self_shading)
        self.structure = Structure()
        self.modules: dict[str, TwinModule] = {}
        self.latest: dict[str, IterationRecord] = {}
        self.iterations = 0
        self.grown: list[tuple[float, str, str]] = []
        self.publisher_factory = publisher_factory
        self.on_record = on_record
        self.on_suggestion = on_suggestion
        self.on_phase = on_phase
        self.on_event = on_event
        self.finished = False
        self._lock = threading.Lock()  # latest and iterations (faithful nodes publish from threads)
        self.story = StoryProgress(scenario.events)
        self.agenda = Agenda()
        self.watch = AutoGrowWatch(scenario.autogrow, suggestion_settle)
        self._unplugged: dict[str, list[str]] = {}  # module -> leaf ports it was unplugged from
        self._reserved_at: tuple[int, frozenset[str]] = (-1, frozenset())
        self._event_ids = policy.event_ids(scenario.events)  # ids auto-grow leaves to add_module events

        self.wiring = open_backend(scenario.wiring if wiring is None else wiring, scenario, self.world, decoder)
        self._check_wiring()
        # the sun stands where it stands at the run's time: virtual in fast wiring, real in faithful
        self.world.clock = self.wiring.clock.now
        self.files = files if files is not None else open_run_files(scenario)
        # place every starting module first (the light is computed once), then boot them
        for decl in scenario.modules:
            self._add(decl)
        for decl in scenario.modules:
            self._start(decl.id)
        self._structure_changed()
        for ev in scenario.events:
            self.agenda.push(ev.at, EVENT, ev)
        self.agenda.push(0.0, CHECK)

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

    # --- what the parts hold -------------------------------------------------------------------
    @property
    def phases(self) -> list[Phase]:
        """The phases finished so far (:class:`~vmcbraid.twin.story.StoryProgress`)."""
        return self.story.phases

    @property
    def world_log(self) -> WorldLog:
        """The world's states over the run (the run files' world log)."""
        return self.files.world_log

    @property
    def out_dir(self) -> Path | None:
        """The run's folder (None: no files kept)."""
        return self.files.out_dir

    # --- time --------------------------------------------------------------------------------
    @property
    def clock(self) -> Clock:
        """The run's clock (virtual in fast wiring, real seconds since the start in faithful)."""
        return self.wiring.clock

    def now(self) -> float:
        """The run's time (seconds since its start)."""
        return float(self.wiring.clock.now())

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

        tick = None
        if progress is not None:

            def tick() -> None:
                w = _time.monotonic()
                if w - last[0] >= progress_every:
                    last[0] = w
                    progress(self.now())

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
                    if tick is not None:  # a slow run waits long for its next moment: progress goes on
                        tick()
                return not stopped()

        agenda = self.agenda
        while (t := agenda.next_time()) is not None and t <= end and not stopped():
            self.wiring.advance(t, False, pace, stop, tick)
            if stopped() or (pace is not None and not pace(t)):
                break
            kind, payload = agenda.pop()
            if kind == EVENT:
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
        if self.story.phase is not None:
            self._close_phase()
            self.story.phase = None
        running = [mod for mod in self.modules.values() if mod.running]
        for mod in running:
            mod._final = self.wiring.node(mod.id)
        self.wiring.stop(*(mod.id for mod in running))
        self.files.finish(self.now())
        self.finished = True

    def close(self) -> None:
        """Stop every node and release the back end; close the run's files. (An unfinished
        run's station CSV keeps the rows up to now.)"""
        self.wiring.close()
        self.files.close(self.now())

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
        log = None
        publisher = _StoryPublisher(
            self, self.publisher_factory(module) if self.publisher_factory is not None else None
        )
        try:
            store = self.files.state_store(module)
            log = self.files.csv_log(module)
            node = Node(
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
        self.modules[module].booted = (node.iteration, node.boot_count)
        return node

    def _record(self, rec: IterationRecord) -> None:
        with self._lock:
            self.latest[rec.module] = rec
            self.iterations += 1
        self.files.record(rec)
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
            self._add(ModuleDecl(module, level, tuple(parents), vec3(position), lean, lean_azimuth, turn))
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
            self.agenda.push(t, EVENT, Event(ev.index, t, "restart", {"module": module}, ev.label))
        return mod.last_iteration

    def restart(self, module: str) -> tuple[int, int]:
        """Boot the module again (it resumes from its state file); returns
        ``(resumed iteration, boot count)``."""
        mod = self.modules[module]
        node = self.wiring.node(module) if mod.running else None
        if node is not None:
            return node.iteration, node.boot_count
        self._start(module)
        return mod.booted  # not node.iteration: a node in its own thread may be iterating already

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
        later = self.story.later()
        if self._reserved_at[0] != self.story.next_event:  # the named ports change only with the next event
            self._reserved_at = (self.story.next_event, policy.event_ports(later))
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
        self.agenda.push(now + (ag.check_every if ag.enabled else 1.0), CHECK)
        if not self._all_reported():
            return
        ranking = self._decision_ranking(depth_limit=True)
        if self.watch.check(now, ranking) and self.on_suggestion is not None:
            self.on_suggestion(now, ranking)
        port = self.watch.due(now, len(self.modules))
        if port is None:
            return
        level = policy.child_level(self.modules[LeafPort.parse(port).module].level, ag.max_level)
        mid = policy.next_id(self.modules, self._event_ids)
        self._add(ModuleDecl(mid, level, (port,)))
        self._start(mid)
        self.watch.grew(now)
        self._structure_changed()
        self.grown.append((now, mid, port))

    # --- events ------------------------------------------------------------------------------
    def _close_phase(self) -> None:
        ph = self.story.phase
        if ph is None:
            return
        with self._lock:
            latest = dict(self.latest)
        self.phases.append(close_phase(ph, self.now(), self.ranking(), self.structure, latest, self.scenario))
        if self.on_phase is not None:
            self.on_phase(ph)

    def _apply_event(self, ev: Event) -> None:
        self._close_phase()
        self.story.applying(ev)
        try:
            result = EVENTS[ev.action].run(self, ev)
        except ConfigError as exc:
            raise self.scenario.error(f"at {ev.at:g} s: {exc.message}", exc.key, ev.index) from None
        self.story.begin(ev, result)
        self._structure_changed()
        if self.on_event is not None:
            self.on_event(ev, result)

    def connectivity_toml(self) -> str:
        """The structure as a station connectivity file (``vmcbraid.connectivity``, version 1)."""
        return connectivity_toml({m.id: [str(p) for p in m.parents] for m in self.structure})

    def _structure_changed(self) -> None:
        # after every event, auto-grow step and the start: the run's files follow them
        self.files.structure_changed(self.structure, set(self.modules), self.world, self.now())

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


def open_backend(
    wiring: str | Callable[[Scenario, World], Backend], scenario: Scenario, world: World, decoder: str = "edge"
) -> Backend:
    """The wiring back end ``wiring`` names (``fast`` or ``faithful``, or a factory of another)
    for ``scenario`` over ``world``; a ConfigError naming the scenario's key for another name."""
    if wiring == "fast":
        return FastWiring(scenario, world)
    if wiring == "faithful":
        return FaithfulWiring(scenario, world, decoder)
    if callable(wiring):
        return wiring(scenario, world)
    raise ConfigError(f"unknown wiring {wiring!r}; expected fast or faithful", source=scenario.source, key="wiring")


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
