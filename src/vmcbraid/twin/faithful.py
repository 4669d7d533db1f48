"""The twin in faithful mode: real time, real gpiozero PWM links on ``MockFactory`` pins.

Every module gets the runtime's simulated board (:func:`vmcbraid.hardware.mock.open_mock_board`:
gpiozero's ``MockFactory`` beneath the real link, MCP3008 and LIS3DH classes), wires between
boards carry PWM waveforms in real time (:func:`vmcbraid.hardware.mock.connect`), and each
module's :class:`~vmcbraid.node.Node` runs its own loop (``Node.run`` on the system clock) in
its own thread, exactly as ``vmcbraid node run --mock`` does. The world (lamps, shades,
tilt) feeds each board's simulated sensors: the 4 photoresistor levels as ADC fractions and
the arm's angle for the accelerometer.

Supported events: the world's (``mark``, ``ambient``, ``lamp``, ``shade``, ``tilt``, ...),
``add_module`` (also at the suggested leaf), ``unplug``/``replug``, ``crash`` (the board is
switched off: its transmitters stop) and ``restart`` (a fresh board resumes from the state
file, like a replaced Pi). ``remove_module`` is fast mode only.
"""

from __future__ import annotations

import random
import sys
import zlib
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Structure
from ..model.advisor import rank_free_leaves
from ..model.structure import LeafPort
from ..telemetry.schema import IterationRecord
from .engine import WORLD_ACTIONS, Phase, apply_world_event, run_summary
from .scenario import SUGGESTED, Event, ModuleDecl, Scenario
from .world import Placement, World

FAITHFUL_ACTIONS = (*WORLD_ACTIONS, "add_module", "unplug", "replug", "crash", "restart")


class _Recorder:
    """A publisher that hands every record to the run (thread-safe)."""

    def __init__(self, run: "FaithfulRun") -> None:
        self.run = run
        self.dropped = 0

    def publish(self, record: IterationRecord) -> None:
        with self.run.lock:
            self.run.latest[record.module] = record
            self.run.iterations += 1

    def heartbeat(self, module: str, boot_id: str, iteration: int, time: float) -> None:
        return None

    def close(self) -> None:
        return None


@dataclass
class _Module:
    id: str
    level: str
    mock: Any = None
    node: Any = None
    thread: threading.Thread | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    wires: dict[str, Any] = field(default_factory=dict)  # leaf port -> (up, down) wires to its parent


class FaithfulRun:
    """A scenario in faithful mode (see the module docstring).

    Args:
        scenario: the checked scenario (its ``wiring`` may be anything; this runs it faithfully).
        out_dir: module CSVs and state files (default: a temporary folder).
        decoder: ``edge`` (default) or ``paper`` (``SmoothedInputDevice``; its 5000-sample
            queue can take about 11 s to fill on mocked pins, docs/performance.md).
    """

    def __init__(self, scenario: Scenario, out_dir: str | Path | None = None, decoder: str = "edge") -> None:
        try:
            from ..hardware.mock import MockEnvironment  # noqa: F401
        except ImportError as exc:
            raise ConfigError(f"faithful wiring needs gpiozero ({exc}); pip install 'vmc-braid[pi]'", source=scenario.source, key="wiring") from None
        for ev in scenario.events:
            if ev.action not in FAITHFUL_ACTIONS:
                raise scenario.error(f"{ev.action} events run in fast wiring only; faithful wiring supports {', '.join(FAITHFUL_ACTIONS)}", "action", ev.index)
        from ..node.app import load_wiring

        self.scenario = scenario
        self.wiring = load_wiring(None).with_decoder(decoder)
        self.world = World(scenario.environment, scenario.self_shading)
        self.structure = Structure()
        self.modules: dict[str, _Module] = {}
        self.latest: dict[str, IterationRecord] = {}
        self.iterations = 0
        self.lock = threading.Lock()
        self.phases: list[Phase] = []
        self._tmp = None
        if out_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="vmcbraid-faithful-")
            out_dir = self._tmp.name
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.t0 = time.monotonic()
        for d in scenario.modules:
            self._place(d)
        for d in scenario.modules:
            self._start(self.modules[d.id])
        self._phase: Phase | None = None
        if not (scenario.events and scenario.events[0].at == 0.0):
            self._phase = Phase(-1, 0.0, "start", "", {})

    def now(self) -> float:
        """Seconds since the start of the run."""
        return time.monotonic() - self.t0

    # --- modules ---------------------------------------------------------------------------
    def _place(self, d: ModuleDecl) -> _Module:
        self.structure.add_module(d.id, d.level)
        mount = None
        if d.parents:
            first = LeafPort.parse(d.parents[0])
            mount = (first.module, first.leaf)
        self.world.place(Placement(d.id, d.level, mount, d.position, d.lean, d.lean_azimuth, d.turn))
        for p in d.parents:
            self.structure.attach(d.id, p)
        m = self.modules[d.id] = _Module(d.id, d.level)
        return m

    def _environment(self, mid: str) -> tuple[list[list[float]], list[float]]:
        light = np.clip(self.world.light(mid), 0.0, 1.0).tolist()
        theta = [(1.0 - phi) * 180.0 for phi in self.world.tilt(mid)]
        return light, theta

    def _start(self, m: _Module) -> None:
        from ..hardware.mock import MockEnvironment, connect, open_mock_board
        from ..node.app import node_for_board

        sc = self.scenario
        light, theta = self._environment(m.id)
        env = MockEnvironment(light=light, theta=theta, noise=sc.sensors.light_noise, seed=zlib.crc32(f"{sc.seed}:{m.id}".encode()))
        m.mock = open_mock_board(self.wiring, env)
        m.node = node_for_board(
            m.mock.board,
            sc.genome,
            sc.constants,
            m.id,
            state_path=self.out_dir / f"{m.id}.state.json",
            log_dir=self.out_dir,
            publisher=_Recorder(self),
            rng=random.Random(f"{sc.seed}:{m.id}"),
            fsync_log=False,
        )
        # plug this board into its parents and its children into it
        for k, port in enumerate(self.structure.module(m.id).parents, 1):
            parent = self.modules[port.module]
            if parent.mock is not None:
                m.wires[str(port)] = connect(m.mock, k, parent.mock, port.leaf)
        for leaf, child_id in self.structure.children(m.id):
            child = self.modules[child_id]
            if child.mock is not None:
                k = self.structure.parent_port_of(child_id, LeafPort(m.id, leaf))
                child.wires[f"{m.id}-{leaf}"] = connect(child.mock, k, m.mock, leaf)
        m.stop = threading.Event()
        m.thread = threading.Thread(target=m.node.run, kwargs={"stop": m.stop}, name=f"node-{m.id}", daemon=True)
        m.thread.start()

    def _halt(self, m: _Module) -> None:
        from ..hardware.mock import disconnect

        if m.node is None:
            return
        m.stop.set()
        if m.thread is not None:
            m.thread.join(timeout=10)
        for key in list(m.wires):
            disconnect(m.wires.pop(key))
        for leaf, child_id in self.structure.children(m.id):
            w = self.modules[child_id].wires.pop(f"{m.id}-{leaf}", None)
            if w:
                disconnect(w)
        m.node.close()
        m.mock.close()
        m.node = m.mock = m.thread = None
        with self.lock:
            self.latest.pop(m.id, None)

    def ranking(self) -> list[Any]:
        with self.lock:
            free: dict[str, float] = {}
            for rec in self.latest.values():
                free.update(rec.free_leaf_R())
        return rank_free_leaves(free)

    # --- events --------------------------------------------------------------------------
    def _close_phase(self) -> None:
        if self._phase is None:
            return
        ph = self._phase
        ph.end = self.now()
        r = self.ranking()
        ph.free_leaf_R = {x.port: x.R for x in r}
        ph.shares = {x.port: x.share for x in r}
        ph.suggestion = r[0].port if r else None
        self.phases.append(ph)

    def apply(self, ev: Event) -> dict[str, Any]:
        self._close_phase()
        a, p = ev.action, ev.params
        result: dict[str, Any] = {}
        if a in WORLD_ACTIONS:
            if a == "tilt" and p["module"] not in self.modules:
                raise self.scenario.error(f"unknown module {p['module']!r}", "module", ev.index)
            apply_world_event(self.world, ev)
        elif a == "add_module":
            parents = list(p["parent"])
            if parents == [SUGGESTED]:
                r = self.ranking()
                if not r:
                    raise self.scenario.error("no free leaf has reported a resource yet: nothing to suggest", "parent", ev.index)
                parents = [r[0].port]
            m = self._place(ModuleDecl(p["id"], p["level"], parents, tuple(p.get("position", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
                                       p.get("lean", 0.0), p.get("lean_azimuth", 180.0), p.get("turn", 0.0)))
            self._start(m)
            result = {"module": p["id"], "port": parents[0]}
        elif a in ("unplug", "replug"):
            from ..hardware.mock import connect, disconnect

            m = self.modules[p["module"]]
            if a == "unplug":
                for key in list(m.wires):
                    if p.get("port") in (None, key):
                        disconnect(m.wires.pop(key))
                        self.structure.detach(m.id, key)
                result = {}
            else:
                port = LeafPort.parse(p["port"])
                k = self.structure.attach(m.id, port)
                m.wires[str(port)] = connect(m.mock, k, self.modules[port.module].mock, port.leaf)
                result = {"port": str(port)}
        elif a == "crash":
            m = self.modules[p["module"]]
            self._halt(m)
            if "down" in p:
                self._pending.append(Event(ev.index, self.now() + p["down"], "restart", {"module": m.id}, ev.label))
        elif a == "restart":
            m = self.modules[p["module"]]
            if m.node is None:
                self._start(m)
            result = {"resumed_iteration": m.node.iteration, "boot": m.node.boot_count}
        self._phase = Phase(ev.index, ev.at, a, ev.label, result)
        return result

    def run(self, until: float, progress: bool = True, stop: threading.Event | None = None) -> None:
        """Run in real time to ``until`` seconds, feeding the sensors every 0.1 s."""
        self._pending: list[Event] = list(self.scenario.events)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(until), unit="s", desc="real time", file=sys.stderr, disable=None)
        try:
            while self.now() < until and not (stop is not None and stop.is_set()):
                self._pending.sort(key=lambda e: e.at)
                while self._pending and self._pending[0].at <= self.now():
                    self.apply(self._pending.pop(0))
                for m in self.modules.values():
                    if m.mock is not None:
                        light, theta = self._environment(m.id)
                        m.mock.environment.light = light
                        m.mock.environment.theta = theta
                if bar is not None:
                    bar.n = min(round(self.now()), round(until))
                    bar.refresh()
                time.sleep(0.1)
        finally:
            if bar is not None:
                bar.close()
        self._close_phase()
        self._phase = None

    def close(self) -> None:
        for m in reversed(list(self.modules.values())):
            if m.node is not None:
                m.stop.set()
        for m in reversed(list(self.modules.values())):
            self._halt(m)
        if self._tmp is not None:
            self._tmp.cleanup()

    def summary(self) -> dict[str, Any]:
        running = {m: mod.node is not None for m, mod in self.modules.items()}
        return run_summary(self.scenario, self.now(), None, self.iterations, self.structure,
                           {m: mod.level for m, mod in self.modules.items()}, running, [], self.phases)


def run_faithful(scenario: Scenario, out_dir: str | Path | None = None, until: float | None = None,
                 progress: bool = True, decoder: str = "edge") -> dict[str, Any]:
    """Run ``scenario`` in faithful mode for ``until`` seconds (default: its duration); return the summary."""
    if scenario.autogrow.enabled:
        raise ConfigError("auto-grow runs in fast wiring only", source=scenario.source, key="autogrow.enabled")
    run = FaithfulRun(scenario, out_dir, decoder)
    try:
        run.run(scenario.duration if until is None else min(until, scenario.duration), progress=progress)
        return run.summary()
    finally:
        run.close()

