"""Fast wiring, the twin's first back end: modules on a virtual clock.

The twin's story (:class:`vmcbraid.twin.engine.Twin`: the scenario's events, the structure,
the suggestion, auto-grow, the summary) is told once; a back end only does what a person with
the hardware would do to a module — boot it, switch it off, plug one of its parent ports into
a leaf, pull it out, take it away — and lets the modules run until a given time. Two back ends
implement :class:`~vmcbraid.twin.backend.Backend`:

* :class:`FastWiring` — one virtual clock; in-memory :class:`~vmcbraid.twin.links.FastLink`
  wires; node iterations ordered on a heap (far faster than real time);
* :class:`vmcbraid.twin.faithful.FaithfulWiring` — real time; gpiozero ``MockFactory`` boards
  joined by PWM wires; every node runs its own loop in a thread.
"""

from __future__ import annotations

import heapq
import random
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..model.structure import LeafPort
from ..node import Child, Node, Parent
from .backend import NodeFactory, Pace
from .events import CAPABILITIES
from .links import FastLink, VirtualClock
from .scenario import Scenario
from .sensors import TwinLight, TwinTilt
from .world import World


@dataclass(slots=True)
class _FastModule:
    """The simulated hardware of one module in fast wiring."""

    parent_links: list[FastLink]
    leaf_links: list[FastLink]
    lights: list[TwinLight]
    tilts: list[TwinTilt]
    rng: random.Random
    node: Node | None = None
    generation: int = 0  # bumped when the node stops, so its scheduled iterations are dropped


def _response(sc: Scenario, port: str) -> dict[str, Any]:
    """The keyword arguments of :class:`TwinLight` for the scenario's response of ``port``'s
    photoresistors (none: calibrated exactly)."""
    pr = sc.sensors.photoresistor(port)
    return {} if pr is None else {"gain": pr.gain, "offset": pr.offset}


class FastWiring:
    """Fast wiring: one :class:`VirtualClock`, :class:`FastLink` wires, a heap of iterations.

    Each module's node iterates at its own random waits (drawn by the node from its seeded
    rng), so modules run asynchronously; its first iteration comes within one ``wait_max`` of
    its boot. Everything random comes from the scenario's seed (per-module streams), so a
    run is reproducible.

    Args:
        scenario: the scenario (seed, link and sensor models, wait bounds).
        world: the twin's world (the sensors read it).
    """

    name = "fast"
    can = CAPABILITIES
    virtual = True

    def __init__(self, scenario: Scenario, world: World) -> None:
        self.scenario = scenario
        self.world = world
        self.clock = VirtualClock(0.0)
        self._modules: dict[str, _FastModule] = {}
        self._heap: list[tuple[float, int, str, int]] = []
        self._seq = 0

    def _module(self, mid: str) -> _FastModule:
        m = self._modules.get(mid)
        if m is None:
            sc = self.scenario
            rng = random.Random(f"{sc.seed}:{mid}")
            links_rng = random.Random(f"{sc.seed}:{mid}:links")
            parent_links = [FastLink(self.clock, sc.link, links_rng, f"{mid} parent {k}") for k in (1, 2, 3)]
            leaf_links = [FastLink(self.clock, sc.link, links_rng, f"{mid} leaf {k}") for k in (1, 2)]
            sens_rng = random.Random(f"{sc.seed}:{mid}:sensors")
            lights = [
                TwinLight(self.world, mid, k, sens_rng, sc.sensors.light_noise, **_response(sc, f"{mid}-{k}"))
                for k in (1, 2)
            ]
            tilts = [TwinTilt(self.world, mid, k, sens_rng, sc.sensors.accel_noise) for k in (1, 2)]
            m = self._modules[mid] = _FastModule(parent_links, leaf_links, lights, tilts, rng)
        return m

    def start(self, module: str, make_node: NodeFactory) -> Node:
        m = self._module(module)
        for link in [*m.parent_links, *m.leaf_links]:
            link.tx.reset()
            link.tx.alive = True
        boot_id = f"{m.rng.getrandbits(48):012x}"
        m.node = make_node(
            module,
            [Parent(link, k + 1) for k, link in enumerate(m.parent_links)],
            [Child(m.leaf_links[k], k + 1, m.lights[k], m.tilts[k]) for k in (0, 1)],
            clock=self.clock,
            rng=m.rng,
            boot_id=boot_id,
        )
        m.generation += 1
        # the first iteration comes within one wait: modules start out of step
        self._push(self.clock.now() + m.rng.uniform(0.0, self.scenario.constants.wait_max), module, m.generation)
        return m.node

    def stop(self, *modules: str) -> None:
        for module in modules:
            m = self._modules.get(module)
            if m is None:
                continue
            node, m.node = m.node, None
            m.generation += 1
            for link in [*m.parent_links, *m.leaf_links]:
                link.tx.alive = False
            if node is not None:
                node.close()

    def plug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        self._module(child).parent_links[parent_port - 1].plug(self._module(leaf.module).leaf_links[leaf.leaf - 1])

    def unplug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        self._module(child).parent_links[parent_port - 1].unplug()

    def remove(self, module: str) -> None:
        self.stop(module)
        self._modules.pop(module, None)

    def node(self, module: str) -> Node | None:
        m = self._modules.get(module)
        return m.node if m is not None else None

    def _push(self, t: float, module: str, generation: int) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (t, self._seq, module, generation))

    def advance(
        self,
        t: float,
        inclusive: bool,
        pace: Pace | None,
        stop: threading.Event | None,
        tick: Callable[[], None] | None,
    ) -> None:
        heap = self._heap
        clock = self.clock
        modules = self._modules
        while heap and (heap[0][0] < t or (inclusive and heap[0][0] <= t)):
            if stop is not None and stop.is_set():
                return
            ti = heap[0][0]
            if pace is not None and not pace(ti):
                return
            _, _, module, generation = heapq.heappop(heap)
            clock.advance_to(ti)
            m = modules.get(module)
            if m is None or m.node is None or m.generation != generation:
                continue
            m.node.iterate()
            self._push(clock.now() + m.node.next_wait(), module, generation)
            if tick is not None:
                tick()
        clock.advance_to(t)

    def close(self) -> None:
        self.stop(*self._modules)
