"""The twin in fast mode: the runtime's :class:`~vmcbraid.node.Node` per module, in virtual time.

One :class:`~vmcbraid.twin.links.VirtualClock` drives everything. Each module's node iterates
at its own random waits (drawn by the node itself from its seeded rng, ``wait_min`` ..
``wait_max``), so modules run asynchronously; values between them travel over
:class:`~vmcbraid.twin.links.FastLink` ends (latency, noise, quantisation). A heap orders
node iterations, scenario events and periodic checks (suggestion, auto-grow). Everything
random comes from the scenario's seed, so a run is reproducible.

Each module writes the same CSV log and state file as on a Pi (when an output folder is
given), publishes every record to a publisher (e.g. ZeroMQ to a station on loopback), and can
be crashed (its node object is dropped and its transmitters die) and restarted (a new node
resumes from the state file, as after a real crash).
"""

from __future__ import annotations

import heapq
import os
import random
import tempfile
import threading
import time as _time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Structure
from ..model.advisor import LeafRank, rank_free_leaves
from ..model.structure import LEVELS, LeafPort
from ..node import Child, Node, Parent, StateStore
from ..node.state import NodeState
from ..telemetry.publisher import NullPublisher, Publisher
from ..telemetry.schema import IterationRecord
from .links import FastLink, VirtualClock
from .scenario import SUGGESTED, Event, ModuleDecl, Scenario
from .sensors import TwinLight, TwinTilt
from .world import Lamp, Placement, Shade, World
from .worldlog import WORLD_FILE, WorldLog

PublisherFactory = Callable[[str], Publisher]


class _TwinStateStore(StateStore):
    """The runtime's state store as the twin uses it: the runtime's file format, written
    with temp file + rename but without fsync, at most every ``period`` virtual seconds,
    and always when the node stops (crash, removal, end of run: :meth:`flush`).

    A twin "crash" drops a node object, not the machine's power: the state it resumes from
    is the one of its last iteration either way, because the crash flushes it first.
    Writing the file after every iteration cost about ten times the rest of an iteration.
    """

    def __init__(self, path: Path, clock: VirtualClock, period: float = 10.0) -> None:
        super().__init__(path)
        self._clock = clock
        self._period = period
        self._pending: NodeState | None = None
        self._written_at = float("-inf")

    def save(self, state: NodeState) -> None:
        self._pending = state
        if self._clock.now() - self._written_at >= self._period:
            self.flush()

    def flush(self) -> None:
        """Write the latest state now (no-op when it is already on disk)."""
        if self._pending is None:
            return
        import json

        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.twin.tmp")
        tmp.write_text(json.dumps(self._pending.to_json(), separators=(",", ":")), encoding="utf-8")
        os.replace(tmp, self.path)
        self._pending = None
        self._written_at = self._clock.now()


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
) -> dict[str, Any]:
    """The documented JSON summary of a run (docs/twin.md), for both wiring modes."""
    return {
        "format": "vmcbraid.twin-summary",
        "version": 1,
        "scenario": sc.name,
        "source": sc.source,
        "seed": sc.seed,
        "wiring": sc.wiring,
        "duration": sc.duration,
        "time": time,
        "wall_seconds": wall_seconds,
        "iterations": iterations,
        "modules": {
            m: {"level": level, "parents": [str(x) for x in structure.module(m).parents], "running": running[m]}
            for m, level in levels.items()
        },
        "grown": [{"time": t, "module": m, "port": p} for t, m, p in grown],
        "events": [ph.to_json() for ph in phases],
    }


@dataclass(slots=True)
class TwinModule:
    """One simulated module: its wires, sensors and (while running) its node.

    Attributes:
        id, level: module id and level.
        parent_links: the 3 parent-port link ends (index 0 = parent port 1).
        leaf_links: the 2 leaf-port link ends.
        node: the running node (None while crashed).
        rng: the module's own randomness (waits, noise).
        boots: starts so far.
        generation: bumped at every crash so stale scheduled iterations are dropped.
    """

    id: str
    level: str
    parent_links: list[FastLink]
    leaf_links: list[FastLink]
    lights: list[TwinLight]
    tilts: list[TwinTilt]
    rng: random.Random
    node: Node | None = None
    boots: int = 0
    generation: int = 0
    plugged: dict[int, str] = field(default_factory=dict)  # parent port -> leaf port name

    @property
    def alive(self) -> bool:
        return self.node is not None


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
        }


class Twin:
    """A scenario running in fast mode.

    Args:
        scenario: the checked scenario.
        out_dir: folder for the module CSVs and state files (None: no CSV; state files go to
            a temporary folder only if the scenario crashes modules).
        publisher_factory: makes each module's publisher (default: none).
        on_record: called with every record (e.g. an in-process station view).
        on_suggestion: called ``(time, ranking)`` when the suggested leaf changes.
        on_phase: called with each finished :class:`Phase`.
        on_event: called ``(event, result)`` right after an event took effect.
        suggestion_settle: a new suggested leaf is announced (``on_suggestion``) once it
            has stayed the suggestion this long (virtual seconds; hides the transients
            right after a change).
        connectivity_path: keep a station connectivity file (``vmcbraid.connectivity``)
            there, rewritten whenever a module is plugged in or out — what the person
            braiding would keep up to date for the station.

    Attributes:
        clock: the virtual clock.
        world: the simulated world.
        structure: what is physically plugged into what.
        modules: the simulated modules.
        latest: the latest record of each module.
        phases: finished phases so far (the run's summary).
        iterations: node iterations run.
        grown: modules added by auto-grow, as ``(time, module, port)``.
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
    ) -> None:
        if scenario.wiring != "fast":
            raise ConfigError(
                f"wiring = {scenario.wiring!r}: this engine runs fast mode; use vmcbraid.twin.faithful for faithful mode",
                source=scenario.source,
                key="wiring",
            )
        self.scenario = scenario
        self.clock = VirtualClock(0.0)
        self.world = World(scenario.environment, scenario.self_shading, clock=self.clock.now)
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
        self._announced: str | None = None
        self._unplugged: dict[str, list[str]] = {}
        self.connectivity_path = Path(connectivity_path) if connectivity_path is not None else None
        self._connectivity_written: str | None = None
        self._heap: list[tuple[float, int, str, Any]] = []
        self._seq = 0
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        needs_state = any(e.action in ("crash", "restart") for e in scenario.events)
        if out_dir is not None:
            self.out_dir: Path | None = Path(out_dir)
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.state_dir: Path | None = self.out_dir
            self.log_dir: Path | None = self.out_dir
        else:
            self.out_dir = None
            self.log_dir = None
            if needs_state:
                self._tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-twin-")
                self.state_dir = Path(self._tmp.name)
            else:
                self.state_dir = None
        self._suggested: str | None = None
        self._suggested_since = 0.0
        self._last_growth = 0.0
        self._phase: Phase | None = None
        self._event_i = 0
        self.finished = False
        # place every starting module first, so the light is computed once, then boot them
        for decl in scenario.modules:
            self._new_module(decl, boot=False)
        for mid in list(self.modules):
            self._boot(self.modules[mid])
        # the world's states over the run, for the 3D view and `vmcbraid export` (world.jsonl)
        self.world_log = WorldLog(self.out_dir / WORLD_FILE if self.out_dir is not None else None)
        self._write_connectivity()
        if not (scenario.events and scenario.events[0].at == 0.0):
            self._phase = Phase(-1, 0.0, "start", "", {})
        for ev in scenario.events:
            self._push(ev.at, "event", ev)
        self._push(0.0, "check", None)

    # --- scheduling ------------------------------------------------------------------------
    def _push(self, t: float, kind: str, payload: Any) -> None:
        # at equal times: events first, then checks, then iterations (seq keeps file order)
        rank = {"event": 0, "check": 1, "iter": 2}[kind]
        self._seq += 1
        heapq.heappush(self._heap, (t, rank * 10**12 + self._seq, kind, payload))

    def run(
        self,
        until: float | None = None,
        speed: float | None = None,
        stop: threading.Event | None = None,
        progress: Callable[[float], None] | None = None,
        progress_every: float = 1.0,
    ) -> None:
        """Run to ``until`` (default: the scenario's duration) or until ``stop`` is set.

        Args:
            until: virtual time to stop at (seconds).
            speed: virtual seconds per wall second (None: as fast as possible).
            stop: set it (e.g. from a signal handler) to end the run early.
            progress: called with the virtual time about every ``progress_every`` wall seconds.
        """
        end = self.scenario.duration if until is None else min(until, self.scenario.duration)
        wall0 = _time.monotonic()
        t0 = self.clock.now()
        last_progress = wall0
        heap = self._heap
        while heap and heap[0][0] <= end:
            if stop is not None and stop.is_set():
                break
            t = heap[0][0]
            if speed is not None:
                target = wall0 + (t - t0) / speed
                while True:
                    delay = target - _time.monotonic()
                    if delay <= 0 or (stop is not None and stop.is_set()):
                        break
                    if stop is not None:
                        stop.wait(min(delay, 0.1))
                    else:
                        _time.sleep(min(delay, 0.1))
                if stop is not None and stop.is_set():
                    break
            _, _, kind, payload = heapq.heappop(heap)
            self.clock.advance_to(t)
            if kind == "iter":
                self._iterate(*payload)
            elif kind == "event":
                self._apply_event(payload)
            else:
                self._check()
            if progress is not None:
                w = _time.monotonic()
                if w - last_progress >= progress_every:
                    last_progress = w
                    progress(self.clock.now())
        if not (stop is not None and stop.is_set()):
            self.clock.advance_to(end)
        if self.clock.now() >= self.scenario.duration and not self.finished:
            self.finish()
        if progress is not None:
            progress(self.clock.now())

    def finish(self) -> None:
        """Close the last phase and the modules' logs (called at the end of the duration)."""
        if self._phase is not None:
            self._close_phase()
            self._phase = None
        for m in self.modules.values():
            if m.node is not None and isinstance(m.node.store, _TwinStateStore):
                m.node.store.flush()
            if m.node is not None and m.node.log is not None:
                m.node.log.close()
        self.finished = True

    def close(self) -> None:
        """Stop every node (logs and publishers closed) and remove temporary files."""
        for m in self.modules.values():
            if m.node is not None:
                self._close_node(m)
        self.world_log.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # --- modules ---------------------------------------------------------------------------
    def _new_module(self, decl: ModuleDecl, boot: bool = True) -> TwinModule:
        sc = self.scenario
        if decl.id in self.structure:
            raise ConfigError(f"module {decl.id!r} exists already", source=sc.source, key="id")
        rng = random.Random(f"{sc.seed}:{decl.id}")
        links_rng = random.Random(f"{sc.seed}:{decl.id}:links")
        parent_links = [FastLink(self.clock, sc.link, links_rng, f"{decl.id} parent {k}") for k in (1, 2, 3)]
        leaf_links = [FastLink(self.clock, sc.link, links_rng, f"{decl.id} leaf {k}") for k in (1, 2)]
        sens_rng = random.Random(f"{sc.seed}:{decl.id}:sensors")
        lights = [TwinLight(self.world, decl.id, k, sens_rng, sc.sensors.light_noise) for k in (1, 2)]
        tilts = [TwinTilt(self.world, decl.id, k, sens_rng, sc.sensors.accel_noise) for k in (1, 2)]
        mod = TwinModule(decl.id, decl.level, parent_links, leaf_links, lights, tilts, rng)
        self.structure.add_module(decl.id, decl.level)
        mount = None
        if decl.parents:
            first = LeafPort.parse(decl.parents[0])
            mount = (first.module, first.leaf)
        self.world.place(
            Placement(decl.id, decl.level, mount, decl.position, decl.lean, decl.lean_azimuth, decl.turn)
        )
        self.modules[decl.id] = mod
        for port in decl.parents:
            self._plug(decl.id, port)
        if boot:
            self._boot(mod)
        return mod

    def _plug(self, module: str, port: str, parent_port: int | None = None) -> None:
        lp = LeafPort.parse(port)
        self.structure.attach(module, lp)
        mod = self.modules[module]
        if parent_port is None:
            parent_port = next(k for k in (1, 2, 3) if k not in mod.plugged)
        mod.plugged[parent_port] = str(lp)
        mod.parent_links[parent_port - 1].plug(self.modules[lp.module].leaf_links[lp.leaf - 1])

    def _unplug(self, module: str, port: str | None) -> list[str]:
        mod = self.modules[module]
        done = []
        for k, p in list(mod.plugged.items()):
            if port is None or p == port:
                mod.parent_links[k - 1].unplug()
                self.structure.detach(module, p)
                del mod.plugged[k]
                done.append(p)
        return done

    def _boot(self, mod: TwinModule) -> None:
        sc = self.scenario
        state_path = self.state_dir / f"{mod.id}.state.json" if self.state_dir is not None else None
        publisher = self.publisher_factory(mod.id) if self.publisher_factory is not None else NullPublisher()
        for link in [*mod.parent_links, *mod.leaf_links]:
            link.tx.reset()
            link.tx.alive = True
        mod.boots += 1
        node = Node(
            sc.genome,
            sc.constants,
            mod.id,
            parents=[Parent(link, k + 1) for k, link in enumerate(mod.parent_links)],
            children=[Child(mod.leaf_links[k], k + 1, mod.lights[k], mod.tilts[k]) for k in (0, 1)],
            clock=self.clock,
            rng=mod.rng,
            publisher=publisher,
            state_path=state_path,
            log_dir=self.log_dir,
            boot_id=f"{mod.rng.getrandbits(48):012x}",
            fsync_log=False,
        )
        if node.store is not None:
            node.store = _TwinStateStore(node.store.path, self.clock)
        mod.node = node
        mod.generation += 1
        # the first iteration comes within one wait: modules start out of step
        self._push(self.clock.now() + mod.rng.uniform(0.0, sc.constants.wait_max), "iter", (mod.id, mod.generation))

    def _close_node(self, mod: TwinModule) -> None:
        node = mod.node
        if node is None:
            return
        if isinstance(node.store, _TwinStateStore):
            node.store.flush()
        if node.log is not None:
            node.log.close()
        try:
            node.publisher.close()
        except Exception:
            pass
        mod.node = None

    def _crash(self, mod: TwinModule) -> None:
        self._close_node(mod)
        mod.generation += 1
        for link in [*mod.parent_links, *mod.leaf_links]:
            link.tx.alive = False
        self.latest.pop(mod.id, None)

    def _iterate(self, module: str, generation: int) -> None:
        mod = self.modules.get(module)
        if mod is None or mod.node is None or mod.generation != generation:
            return
        rec = mod.node.iterate()
        self.iterations += 1
        self.latest[module] = rec
        if self.on_record is not None:
            self.on_record(rec)
        self._push(self.clock.now() + mod.node.next_wait(), "iter", (module, generation))

    # --- suggestion and auto-grow ------------------------------------------------------------
    def free_leaf_R(self) -> dict[str, float]:
        """R at every free leaf of the running modules, as their latest records report it."""
        out: dict[str, float] = {}
        for rec in self.latest.values():
            out.update(rec.free_leaf_R())
        return out

    def ranking(self) -> list[LeafRank]:
        """Free leaves from most to least R (the first is the suggestion)."""
        return rank_free_leaves(self.free_leaf_R())

    def suggestion(self) -> str | None:
        """The suggested leaf port now, or None."""
        r = self.ranking()
        return r[0].port if r else None

    def _all_reported(self) -> bool:
        return all(m in self.latest for m, mod in self.modules.items() if mod.alive)

    def _check(self) -> None:
        now = self.clock.now()
        ag = self.scenario.autogrow
        self._push(now + (ag.check_every if ag.enabled else 1.0), "check", None)
        if not self._all_reported():
            return
        ranking = self.ranking()
        if ag.enabled and ag.max_depth is not None:
            # only leaves where a module may still grow compete for the suggestion
            ranking = [r for r in ranking if self._depth(LeafPort.parse(r.port).module) + 1 < ag.max_depth]
        sug = ranking[0].port if ranking else None
        if sug is not None and self._suggested is not None and sug != self._suggested:
            # hysteresis: keep the current suggestion while it is within `margin` of the top
            shares = {r.port: r.share for r in ranking}
            if self._suggested in shares and shares[sug] - shares[self._suggested] <= ag.margin:
                sug = self._suggested
        if sug != self._suggested:
            self._suggested = sug
            self._suggested_since = now
        if sug is not None and sug != self._announced and now - self._suggested_since >= self.suggestion_settle:
            self._announced = sug
            if self.on_suggestion is not None:
                self.on_suggestion(now, ranking)
        if not ag.enabled or sug is None or now < ag.start_after:
            return
        if len(self.modules) >= ag.max_modules:
            return
        if now - max(self._suggested_since, self._last_growth) < ag.stable_for:
            return
        parent_level = self.modules[LeafPort.parse(sug).module].level
        level = LEVELS[min(LEVELS.index(parent_level) + 1, LEVELS.index(ag.max_level))]
        mid = self._next_id()
        self._new_module(ModuleDecl(mid, level, [sug]))
        self._last_growth = now
        self._suggested = None
        self._write_connectivity()
        self.grown.append((now, mid, sug))

    def _depth(self, module: str) -> int:
        """Modules between ``module`` and a root (0 for a root), along first parents."""
        d = 0
        spec = self.structure.module(module)
        while spec.parents and d <= len(self.modules):
            spec = self.structure.module(spec.parents[0].module)
            d += 1
        return d

    def _next_id(self) -> str:
        """The next free ``RPNn`` for auto-grow, skipping ids that add_module events name."""
        reserved = {e.params.get("id") for e in self.scenario.events if e.action == "add_module"}
        n = len(self.modules) + 1
        while f"RPN{n}" in self.modules or f"RPN{n}" in reserved:
            n += 1
        return f"RPN{n}"

    # --- events ------------------------------------------------------------------------------
    def _close_phase(self) -> None:
        ph = self._phase
        if ph is None:
            return
        ph.end = self.clock.now()
        ranking = self.ranking()
        ph.free_leaf_R = {r.port: r.R for r in ranking}
        ph.shares = {r.port: r.share for r in ranking}
        ph.suggestion = ranking[0].port if ranking else None
        self.phases.append(ph)
        if self.on_phase is not None:
            self.on_phase(ph)

    def _apply_event(self, ev: Event) -> None:
        self._close_phase()
        try:
            result = self._do(ev)
        except ConfigError as exc:
            raise self.scenario.error(f"at {ev.at:g} s: {exc.message}", exc.key, ev.index) from None
        self._phase = Phase(ev.index, ev.at, ev.action, ev.label, result)
        self._write_connectivity()
        if self.on_event is not None:
            self.on_event(ev, result)

    def _do(self, ev: Event) -> dict[str, Any]:
        a, p = ev.action, ev.params
        if a in WORLD_ACTIONS:
            if a == "tilt":
                self._known(p["module"])
            apply_world_event(self.world, ev)
            return {}
        if a == "add_module":
            parents = list(p["parent"])
            if parents == [SUGGESTED]:
                sug = self.suggestion()
                if sug is None:
                    raise ConfigError("no free leaf has reported a resource yet: nothing to suggest", key="parent")
                parents = [sug]
            decl = ModuleDecl(p["id"], p["level"], parents, tuple(p.get("position", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
                              p.get("lean", 0.0), p.get("lean_azimuth", 180.0), p.get("turn", 0.0))
            try:
                self._new_module(decl)
            except ConfigError as exc:
                raise ConfigError(exc.message, key="parent") from None
            return {"module": p["id"], "port": parents[0] if len(parents) == 1 else parents}
        if a == "remove_module":
            mid = self._known(p["module"])
            mod = self.modules[mid]
            for leaf, child in self.structure.children(mid):
                self._unplug(child, f"{mid}-{leaf}")
            self._unplug(mid, None)
            self._crash(mod)
            del self.modules[mid]
            self.structure.remove_module(mid)
            self.world.remove(mid)
            return {}
        if a == "unplug":
            mid = self._known(p["module"])
            ports = self._unplug(mid, p.get("port"))
            self._unplugged.setdefault(mid, []).extend(ports)
            return {"ports": ports}
        if a == "replug":
            mid = self._known(p["module"])
            waiting = self._unplugged.get(mid, [])
            port = p.get("port") or (waiting[0] if waiting else None)
            if port is None:
                raise ConfigError(f"module {mid!r} has not been unplugged: give the port to plug it into", key="port")
            self._plug(mid, port)
            if port in waiting:
                waiting.remove(port)
            return {"port": port}
        if a == "crash":
            mod = self.modules[self._known(p["module"])]
            self._crash(mod)
            if "down" in p:
                self._push(self.clock.now() + p["down"], "event", Event(ev.index, self.clock.now() + p["down"], "restart", {"module": mod.id}, ev.label))
            return {"iteration": self._iteration_of(mod)}
        if a == "restart":
            mod = self.modules[self._known(p["module"])]
            if mod.node is None:
                self._boot(mod)
            assert mod.node is not None
            return {"resumed_iteration": mod.node.iteration, "boot": mod.node.boot_count}
        raise ConfigError(f"unknown action {a!r}", key="action")

    def _iteration_of(self, mod: TwinModule) -> int:
        if self.state_dir is None:
            return -1
        st, _ = StateStore(self.state_dir / f"{mod.id}.state.json").load()
        return st.iteration if st else 0

    def _known(self, mid: str) -> str:
        if mid not in self.modules:
            raise ConfigError(f"unknown module {mid!r} (modules now: {', '.join(self.modules) or 'none'})", key="module")
        return mid

    def connectivity_toml(self) -> str:
        """The structure as a station connectivity file (``vmcbraid.connectivity``, version 1)."""
        return connectivity_toml({m.id: [str(p) for p in m.parents] for m in self.structure})

    def _write_connectivity(self) -> None:
        # called after every change of the structure: the world log follows it too
        self.world_log.observe(self.world, self.clock.now())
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
        running = {m: mod.alive for m, mod in self.modules.items()}
        return run_summary(self.scenario, self.clock.now(), wall_seconds, self.iterations, self.structure,
                           {m: mod.level for m, mod in self.modules.items()}, running, self.grown, self.phases)

    def structure_toml(self) -> str:
        """The structure as it stands now (``vmcbraid.structure``), light/tilt from the world."""
        st = self.structure.copy()
        for m in st:
            light = np.clip(self.world.light(m.id), 0.0, 1.0).mean(axis=1)
            m.light = (float(light[0]), float(light[1]))
            m.tilt = self.world.tilt(m.id)
        return st.to_toml()



WORLD_ACTIONS = ("mark", "ambient", "lamp", "remove_lamp", "shade", "remove_shade", "tilt")
"""Events that change only the world (light, shades, placements), in any wiring mode."""


def apply_world_event(world: World, ev: Event) -> None:
    """Apply one of :data:`WORLD_ACTIONS` to ``world`` (then marks it changed)."""
    a, p = ev.action, ev.params
    env = world.environment
    if a == "ambient":
        env.ambient = p["value"]
    elif a == "lamp":
        lamp = env.lamps.get(p["id"])
        if lamp is None:
            lamp = env.lamps[p["id"]] = Lamp(p["id"], tuple(p["position"]))  # type: ignore[arg-type]
        for k in ("position", "direction", "intensity", "beam_width", "on"):
            if k in p:
                setattr(lamp, k, tuple(p[k]) if isinstance(p[k], (list, tuple)) else p[k])
    elif a == "remove_lamp":
        env.lamps.pop(p["id"], None)
    elif a == "shade":
        shade = env.shades.get(p["id"])
        if shade is None:
            shade = env.shades[p["id"]] = Shade(p["id"], tuple(p["center"]))  # type: ignore[arg-type]
        for k in ("center", "normal", "size", "opacity"):
            if k in p:
                setattr(shade, k, tuple(p[k]) if isinstance(p[k], (list, tuple)) else p[k])
    elif a == "remove_shade":
        env.shades.pop(p["id"], None)
    elif a == "tilt":
        pl = world.placements[p["module"]]
        for k in ("lean", "lean_azimuth", "turn"):
            if k in p:
                setattr(pl, k, p[k])
    world.changed()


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
