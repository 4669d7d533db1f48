"""Faithful wiring: real time, real gpiozero PWM links on ``MockFactory`` pins.

Every module gets the runtime's simulated board (:func:`vmcbraid.hardware.mock.open_mock_board`:
gpiozero's ``MockFactory`` beneath the real link, MCP3008 and LIS3DH classes), wires between
boards carry PWM waveforms in real time (:func:`vmcbraid.hardware.mock.connect`), and each
module's :class:`~vmcbraid.node.Node` runs its own loop (``Node.run``) in its own thread,
as ``vmcbraid node run --mock`` does. The world (lamps, shades, tilt) feeds each board's
simulated sensors every 0.1 s: the 4 photoresistor levels as ADC fractions and the arm's
angle for the accelerometer.

This module is only the back end (:class:`FaithfulWiring`); the scenario's story is the
twin's (:class:`vmcbraid.twin.engine.Twin`), the same as in fast wiring. A crash switches
the board off (its transmitters stop); a restart is a fresh board resuming from the state
file, like a replaced Pi.
"""

from __future__ import annotations

import random
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..hardware.wiring import load_wiring
from ..model import ConfigError
from ..model.structure import LeafPort
from ..node import Node, SystemClock
from .backend import NodeFactory, Pace
from .events import CAPABILITIES
from .scenario import Scenario
from .world import World

FEED_PERIOD = 0.1
"""Seconds between two updates of the boards' simulated sensors from the world."""


class RunClock(SystemClock):
    """Real time in seconds since the run started (the clock of faithful runs and of their
    nodes, so their records' ``time`` is on the same axis as the scenario's events); waits as
    the system clock's."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0


@dataclass
class _Board:
    mock: Any
    node: Node
    thread: threading.Thread
    stop: threading.Event


class FaithfulWiring:
    """Faithful wiring (see the module docstring).

    Args:
        scenario: the scenario (seed, sensor noise).
        world: the twin's world (fed to the boards' sensors).
        decoder: ``edge`` (default) or ``paper`` (gpiozero's ``SmoothedInputDevice``; its
            5000-sample queue can take about 11 s to fill on mocked pins, docs/performance.md).

    Raises:
        ConfigError: gpiozero is not installed.
    """

    name = "faithful"
    can = CAPABILITIES
    virtual = False

    def __init__(self, scenario: Scenario, world: World, decoder: str = "edge") -> None:
        try:
            # gpiozero (the optional [pi] extra) is loaded only when a run uses faithful wiring
            from ..hardware import mock
            from ..node import app
        except ImportError as exc:
            raise ConfigError(
                f"faithful wiring needs gpiozero ({exc}); pip install 'vmc-braid[pi]'",
                source=scenario.source,
                key="wiring",
            ) from None
        self._hw = mock
        self._app = app
        self.scenario = scenario
        self.world = world
        self.wiring = load_wiring(None).with_decoder(decoder)
        self.clock = RunClock()
        self._boards: dict[str, _Board] = {}
        self._links: dict[tuple[str, int], LeafPort] = {}  # (child, parent port) -> leaf: what is plugged in
        self._wires: dict[tuple[str, int], Any] = {}  # the live wires of those (both boards up)

    def _environment(self, mid: str) -> tuple[list[list[float]], list[float], list[list[float]]]:
        level = np.clip(self.world.light(mid), 0.0, 1.0)
        sensors = self.scenario.sensors
        for leaf in (1, 2):  # a response other than the calibrated one (the shipped wiring: dark 0, bright 1)
            pr = sensors.photoresistor(f"{mid}-{leaf}")
            if pr is not None:
                level[leaf - 1] = np.clip(np.asarray(pr.offset) + np.asarray(pr.gain) * level[leaf - 1], 0.0, 1.0)
        light = level.tolist()
        theta = [(1.0 - phi) * 180.0 for phi in self.world.tilt(mid)]
        return light, theta, self.world.up(mid).tolist()

    def _connect(self, key: tuple[str, int]) -> None:
        child, k = key
        leaf = self._links[key]
        a, b = self._boards.get(child), self._boards.get(leaf.module)
        if a is not None and b is not None and key not in self._wires:
            self._wires[key] = self._hw.connect(a.mock, k, b.mock, leaf.leaf)

    def _disconnect(self, key: tuple[str, int]) -> None:
        wires = self._wires.pop(key, None)
        if wires is not None:
            self._hw.disconnect(wires)

    def start(self, module: str, make_node: NodeFactory) -> Node:
        sc = self.scenario
        light, theta, up = self._environment(module)
        env = self._hw.MockEnvironment(
            light=light,
            theta=theta,
            noise=sc.sensors.light_noise,
            seed=zlib.crc32(f"{sc.seed}:{module}".encode()),
            up=up,  # the world's "up" in each board's axes, as the fast wiring's accelerometers read it
            accel_noise=sc.sensors.accel_noise,
        )
        mock = self._hw.open_mock_board(self.wiring, env)
        try:
            parents, children = self._app.ports_for_board(mock.board, sc.constants.V0)
            node = make_node(
                module,
                parents,
                children,
                clock=self.clock,
                rng=random.Random(f"{sc.seed}:{module}"),
                extra_events=mock.board.take_button_events,
                startup_events=[f"hardware: {p}" for p in mock.board.problems],
            )
        except BaseException:
            mock.close()
            raise
        stop = threading.Event()
        thread = threading.Thread(target=node.run, kwargs={"stop": stop}, name=f"node-{module}", daemon=True)
        self._boards[module] = _Board(mock, node, thread, stop)
        for key, leaf in self._links.items():  # the wires already plugged into this board
            if key[0] == module or leaf.module == module:
                self._connect(key)
        thread.start()
        return node

    def stop(self, *modules: str) -> None:
        boards = [(m, b) for m in modules if (b := self._boards.pop(m, None)) is not None]
        for _, b in boards:  # every loop ends after its current iteration, before any wire is cut
            b.stop.set()
        for _, b in boards:
            b.thread.join(timeout=30)
        for module, b in boards:
            for key, leaf in list(self._links.items()):
                if key[0] == module or leaf.module == module:
                    self._disconnect(key)
            b.node.close()
            b.mock.close()

    def plug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        key = (child, parent_port)
        self._links[key] = leaf
        self._connect(key)

    def unplug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        key = (child, parent_port)
        self._disconnect(key)
        self._links.pop(key, None)

    def remove(self, module: str) -> None:
        self.stop(module)
        for key, leaf in list(self._links.items()):
            if key[0] == module or leaf.module == module:
                self.unplug(key[0], key[1], leaf)

    def node(self, module: str) -> Node | None:
        b = self._boards.get(module)
        return b.node if b is not None else None

    def advance(
        self,
        t: float,
        inclusive: bool,
        pace: Pace | None,
        stop: threading.Event | None,
        tick: Callable[[], None] | None,
    ) -> None:
        """Wait in real time until ``t``, feeding the boards' sensors every 0.1 s."""
        while True:
            for mid, b in self._boards.items():
                light, theta, up = self._environment(mid)
                b.mock.environment.light = light
                b.mock.environment.theta = theta
                b.mock.environment.up = up
            if tick is not None:
                tick()
            remaining = t - self.clock.now()
            if remaining <= 0 or (stop is not None and stop.is_set()):
                return
            if stop is not None:
                stop.wait(min(FEED_PERIOD, remaining))
            else:
                time.sleep(min(FEED_PERIOD, remaining))

    def close(self) -> None:
        self.stop(*reversed(list(self._boards)))
