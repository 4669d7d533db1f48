"""What the twin's story needs of a wiring back end (:class:`Backend`).

The story (:class:`vmcbraid.twin.engine.Twin`) only does what a person with the hardware
would do to a module — boot it, switch it off, plug one of its parent ports into a leaf,
pull it out, take it away — and lets the modules run until a given time; a back end does it:
:class:`~vmcbraid.twin.wiring.FastWiring` (virtual clock, in-memory links) or
:class:`~vmcbraid.twin.faithful.FaithfulWiring` (real time, gpiozero ``MockFactory`` PWM pins).
(The name ``Wiring`` is the hardware's: a board's wiring file, :mod:`vmcbraid.hardware`.)
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol

from ..clock import Clock
from ..model.structure import LeafPort
from ..node import Node

NodeFactory = Callable[..., Node]
"""``make_node(module, parents, children, *, clock, rng, boot_id=None, extra_events=None,
startup_events=())``: the twin's node for ``module`` over the back end's ports (the twin
supplies genome, constants, state store, CSV log and publisher)."""

Pace = Callable[[float], bool]
"""``pace(t)`` waits until run time ``t`` may be processed (speed limit); False: stop now."""


class Backend(Protocol):
    """What the twin's story needs of a wiring back end.

    Attributes:
        name: ``fast`` or ``faithful`` (the summary's ``wiring``).
        can: the :data:`~vmcbraid.twin.events.CAPABILITIES` it has; the twin refuses, before
            the run, a scenario with an event that needs another.
        virtual: True when time is virtual (a speed limit applies), False for real time.
        clock: the run's time (``now()``, seconds since the start of the run).
    """

    name: str
    can: frozenset[str]
    virtual: bool

    @property
    def clock(self) -> Clock:
        """The run's time (read-only: a back end keeps its own clock)."""
        ...

    def start(self, module: str, make_node: NodeFactory) -> Node:
        """Boot ``module``'s node (a new module, or one resuming after a crash)."""
        ...

    def stop(self, *modules: str) -> None:
        """Switch ``modules`` off together: their nodes are closed (state written, log and
        publisher closed) and their transmitters go quiet, so their neighbours see them
        unplugged. (Together: none of them runs on to see another one go.)"""
        ...

    def plug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        """Plug ``child``'s parent port (1..3) into ``leaf``."""
        ...

    def unplug(self, child: str, parent_port: int, leaf: LeafPort) -> None:
        """Pull ``child``'s parent port out of ``leaf``."""
        ...

    def remove(self, module: str) -> None:
        """Take ``module`` away (stopped first; the twin has unplugged it)."""
        ...

    def node(self, module: str) -> Node | None:
        """The running node of ``module`` (None while it is off)."""
        ...

    def advance(
        self,
        t: float,
        inclusive: bool,
        pace: Pace | None,
        stop: threading.Event | None,
        tick: Callable[[], None] | None,
    ) -> None:
        """Let the modules run until run time ``t`` (with ``inclusive``, also what happens at
        exactly ``t``); ``pace`` (if given) holds virtual time back to a speed; ``tick`` (if
        given) is called now and then (progress); return early when ``stop`` is set."""
        ...

    def close(self) -> None:
        """Stop every module and release the hardware."""
        ...
