"""Virtual time and the fast in-memory value links of the twin.

A :class:`~vmcbraid.clock.VirtualClock` is the one clock of a fast-mode twin run: the scheduler
moves it from event to event, and every node reads it through the one
:class:`~vmcbraid.clock.Clock` protocol.

A :class:`FastLink` is one end of a 3-wire connection, implementing the runtime's
``ValueLink`` protocol. What one end sends reaches the other end after ``latency`` seconds
(virtual); every reading adds Gaussian noise and is quantised, like the PWM decoder's mean
(±0.01 on hardware). A link whose peer is unplugged, or whose peer module has crashed (its
transmitter is dead), reads ``None``, as the real receiver sees no duty cycle ≥ 0.2.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass

from ..clock import VirtualClock

__all__ = ["FastLink", "LinkModel", "Transmitter", "VirtualClock"]


@dataclass(frozen=True, slots=True)
class LinkModel:
    """How a fast link distorts values.

    Attributes:
        latency: seconds (virtual) from send to arrival at the other end.
        noise: standard deviation of Gaussian noise added to each reading (0..1 units).
        quantisation: readings are rounded to multiples of this (0 = no rounding).
    """

    latency: float = 0.05
    noise: float = 0.003
    quantisation: float = 0.001


class Transmitter:
    """The sending half of one link end: a delay line of (arrival time, value)."""

    __slots__ = ("_current", "_pending", "alive", "clock", "latency")

    def __init__(self, clock: VirtualClock, latency: float) -> None:
        self.clock = clock
        self.latency = latency
        self.alive = True
        self._current = 0.0  # an idle transmitter sends value 0 (duty 0.2)
        self._pending: deque[tuple[float, float]] = deque()

    def send(self, value: float) -> None:
        v = 0.0 if value != value else min(max(float(value), 0.0), 1.0)
        if self.latency <= 0.0:
            self._current = v
            self._pending.clear()
        else:
            self._pending.append((self.clock.now() + self.latency, v))

    def value(self) -> float:
        """What has arrived at the far end by now."""
        now = self.clock.now()
        pending = self._pending
        while pending and pending[0][0] <= now:
            self._current = pending.popleft()[1]
        return self._current

    def reset(self) -> None:
        """Back to the idle value 0 with nothing in flight (a restarted module)."""
        self._current = 0.0
        self._pending.clear()


class FastLink:
    """One end of a simulated connection (implements ``ValueLink``).

    Args:
        clock: the virtual clock.
        model: latency, noise, quantisation.
        rng: randomness of the reading noise.
        name: for messages, e.g. ``RPN2 parent 1``.

    Attributes:
        tx: this end's transmitter.
        peer: the other end (None: nothing plugged in).
    """

    __slots__ = ("clock", "closed", "model", "name", "peer", "rng", "tx")

    def __init__(self, clock: VirtualClock, model: LinkModel, rng: random.Random, name: str) -> None:
        self.clock = clock
        self.model = model
        self.rng = rng
        self.name = name
        self.tx = Transmitter(clock, model.latency)
        self.peer: FastLink | None = None
        self.closed = False

    # --- plugging (done by the twin, never by the node) ----------------------------------
    def plug(self, other: FastLink) -> None:
        """Connect this end and ``other`` (both directions)."""
        if self.peer is not None or other.peer is not None:
            raise ValueError(f"{self.name} or {other.name} is already plugged in")
        self.peer = other
        other.peer = self

    def unplug(self) -> None:
        """Disconnect both directions."""
        if self.peer is not None:
            self.peer.peer = None
            self.peer = None

    # --- ValueLink ------------------------------------------------------------------------
    def send(self, value: float) -> None:
        self.tx.send(value)

    def receive(self) -> float | None:
        peer = self.peer
        if peer is None or not peer.tx.alive:
            return None
        v = peer.tx.value()
        m = self.model
        if m.noise > 0.0:
            v += self.rng.gauss(0.0, m.noise)
        if m.quantisation > 0.0:
            v = round(v / m.quantisation) * m.quantisation
        return 0.0 if v < 0.0 else 1.0 if v > 1.0 else v

    def is_connected(self) -> bool:
        return self.peer is not None and self.peer.tx.alive

    def close(self) -> None:
        self.closed = True
