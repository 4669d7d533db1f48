"""The edge-timing decoder as it was before its window adapted (commit a26d873), kept
unchanged so that benchmarks/link.py can measure it side by side with the current one: the
duty of every period of the last 0.1 s, outlier periods rejected against the window's median.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from statistics import fmean, median
from typing import Any

from gpiozero import InputDevice

from vmcbraid.hardware.links import CONNECT_THRESHOLD, DEFAULT_FREQUENCY, duty_to_value


class FixedWindowEdgeReceiver:
    """Edge-timing decoder: duty per PWM period from the timestamps of the pin's edges.

    Every edge arrives with gpiozero's ``when_changed`` ticks. For each complete period
    (rising edge, falling edge, next rising edge) the duty is ``high time / period``. Periods
    whose length is more than ``period_tolerance`` off the nominal ``1/frequency`` are
    rejected (a missed or late edge), then duties more than ``max(min_spread, 5·MAD)`` from
    the median (a late falling edge); the rest are averaged over the last ``window`` seconds.

    With no edge for ``timeout_periods`` periods, the line is watched for one period: steady
    high is a neighbour sending duty 1 (value 1), steady low is no neighbour, and a toggling
    line means the edge callbacks are late (a busy CPU), so the last periods seen are used.
    After a second without edges the line is taken to be static and read once.

    Args:
        pin: GPIO pin of the input wire.
        frequency: nominal PWM frequency of the neighbour (Hz).
        window: seconds of periods averaged.
        timeout_periods: periods without an edge after which the level decides.
        period_tolerance: accepted relative deviation of a period from ``1/frequency``.
        min_spread: smallest accepted deviation of a duty from the median.
        threshold: mean duty below which the neighbour counts as disconnected.
        pin_factory: gpiozero pin factory.
    """

    def __init__(
        self,
        pin: Any,
        frequency: float = DEFAULT_FREQUENCY,
        window: float = 0.1,
        timeout_periods: float = 5.0,
        period_tolerance: float = 0.1,
        min_spread: float = 0.004,
        threshold: float = CONNECT_THRESHOLD,
        pin_factory: Any = None,
    ) -> None:
        self.device = InputDevice(pin, pull_up=False, pin_factory=pin_factory)
        self.factory = self.device.pin_factory
        self.period = 1.0 / frequency
        self.window = window
        self.timeout = timeout_periods * self.period
        self.period_tolerance = period_tolerance
        self.min_spread = min_spread
        self.threshold = threshold
        self.static_after = max(1.0, 4 * self.timeout)
        n = int(4 * (window + self.timeout) / self.period) + 8
        self._edges: deque[tuple[Any, bool, float]] = deque(maxlen=n)
        self._lock = threading.Lock()
        self.device.pin.edges = "both"
        self.device.pin.when_changed = self._on_edge

    def _on_edge(self, ticks: Any, state: Any) -> None:
        with self._lock:
            self._edges.append((ticks, bool(state), time.monotonic()))

    def _ages(self) -> tuple[list[tuple[float, bool]], float | None]:
        """Edges as (seconds before now, new state), oldest first, and the newest edge's age.

        Durations between edges come from the edge ticks (precise, e.g. kernel timestamps
        with lgpio); the age of the newest edge from the time it arrived (``monotonic``), so
        ticks of any origin work.
        """
        with self._lock:
            edges = list(self._edges)
        if not edges:
            return [], None
        diff = self.factory.ticks_diff
        t_last, _, arrived = edges[-1]
        base = max(0.0, time.monotonic() - arrived)
        return [(base + diff(t_last, t), s) for t, s, _ in edges], base

    def duties(self, window: float | None = None) -> list[float]:
        """Duty of each accepted period inside the last ``window`` seconds (default: the
        decoder's window), oldest first."""
        window = self.window if window is None else window
        ages, _ = self._ages()
        lo, hi = self.period * (1 - self.period_tolerance), self.period * (1 + self.period_tolerance)
        out: list[float] = []
        for k in range(len(ages) - 2):
            (a0, s0), (a1, s1), (a2, s2) = ages[k], ages[k + 1], ages[k + 2]
            if not (s0 and not s1 and s2):
                continue  # not rise, fall, rise (a missed edge)
            if a0 > window + self.period:
                continue  # started before the window
            T = a0 - a2
            if not lo <= T <= hi:
                continue
            out.append((a0 - a1) / T)
        if len(out) >= 3:
            med = median(out)
            mad = median(abs(d - med) for d in out)
            spread = max(self.min_spread, 5.0 * 1.4826 * mad)
            out = [d for d in out if abs(d - med) <= spread]
        return out

    def mean(self) -> float | None:
        """Measured duty (0..1); None when the neighbour is gone (no edge, line low)."""
        _, newest = self._ages()
        if newest is None or newest > self.timeout:
            # No recent edge. Look at the line for a bit more than one period: steady high is
            # duty 1, steady low is no neighbour; a toggling line means the edge callbacks are
            # late (a busy CPU), so use the last periods seen.
            if newest is None or newest > self.static_after:
                levels = [bool(self.device.pin.state)]  # long quiet: the line is static
            else:
                levels = self._sample_line()
            if all(levels):
                return 1.0
            if not any(levels):
                return None
            d = self.duties(window=float("inf"))
            return fmean(d) if d else None
        d = self.duties()
        if not d:
            return None  # edges, but no clean period yet (just plugged in)
        return fmean(d)

    def _sample_line(self) -> list[bool]:
        levels = []
        for _ in range(13):
            levels.append(bool(self.device.pin.state))
            time.sleep(self.period / 10)
        return levels

    def receive(self) -> float | None:
        """Decoded value, or None when no neighbour is connected."""
        m = self.mean()
        if m is None or m < self.threshold:
            return None
        return duty_to_value(m)

    def close(self) -> None:
        self.device.pin.when_changed = None
        self.device.close()
