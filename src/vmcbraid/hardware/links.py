"""PWM value links between neighbouring modules (docs/pi.md).

A value ``v`` in [0, 1] is sent as a PWM signal at 100 Hz with duty cycle ``0.2 + 0.8·v``,
so a connected neighbour is always seen (duty ≥ 0.2) and an unplugged wire reads as low.
Two receivers decode it:

* :class:`PaperReceiver` — the paper's: a gpiozero ``SmoothedInputDevice`` whose background
  thread samples the pin into a queue (5000 samples, threshold 0.1, arithmetic mean);
  ``v = clamp((mean − 0.2) / 0.8, 0, 1)``.
* :class:`EdgeReceiver` — duty per PWM period from the pin's edge timestamps (gpiozero's
  ``when_changed`` ticks), outlier periods rejected, averaged over a short window.

Both report a neighbour as disconnected when the mean is below the threshold (0.1) or, for the
edge decoder, when no edge came for a few periods while the line is low.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from statistics import fmean, median
from typing import Any

from gpiozero import InputDevice, PWMOutputDevice, SmoothedInputDevice

DUTY_OFFSET = 0.2
"""Duty cycle sent for the value 0 (so that a connected neighbour is always seen)."""
DUTY_SPAN = 0.8
"""Duty cycle range for values 0..1: duty = 0.2 + 0.8·v."""
DEFAULT_FREQUENCY = 100.0
"""PWM frequency in Hz."""
CONNECT_THRESHOLD = 0.1
"""Mean line level (duty) below which the neighbour counts as disconnected."""


def value_to_duty(value: float) -> float:
    """Duty cycle (0.2..1) for a value, clamped into 0..1 first."""
    v = min(max(float(value), 0.0), 1.0) if value == value else 0.0
    return DUTY_OFFSET + DUTY_SPAN * v


def duty_to_value(duty: float) -> float:
    """Value (0..1) for a measured duty cycle: ``clamp((duty − 0.2)/0.8, 0, 1)``."""
    return min(max((duty - DUTY_OFFSET) / DUTY_SPAN, 0.0), 1.0)


WHOLE_PERCENT_FACTORIES = frozenset({"LGPIOFactory", "RGPIOFactory"})
"""gpiozero pin factories whose PWM pins keep the duty in whole percents, cut down
(``int(duty * 100)``): lgpio, the default on Raspberry Pi OS Bookworm, and rgpio."""


def duty_step_of(pin_factory: Any) -> float | None:
    """The duty resolution of a pin factory's PWM pins: 0.01 for gpiozero's lgpio and rgpio
    pins, None where a pin keeps the duty it is given."""
    return 0.01 if type(pin_factory).__name__ in WHOLE_PERCENT_FACTORIES else None


def quantize_duty(duty: float, step: float | None) -> tuple[float, float]:
    """``(handed, sent)``: the duty to hand a pin of resolution ``step`` and the duty it then
    puts on the wire, the multiple of ``step`` nearest to ``duty``. A pin that cuts the duty
    down to its step is handed half a step more, so it lands on the nearest one (an error of at
    most half a step, ±0.00625 in value at whole percents, instead of up to −0.0125)."""
    if not step:
        return duty, duty
    k = round(duty / step)
    sent = min(k * step, 1.0)
    return (sent if sent >= 1.0 - step / 2 else (k + 0.5) * step), sent


class PwmTransmitter:
    """Sends a value as PWM: a gpiozero ``PWMOutputDevice`` at ``frequency`` Hz.

    Args:
        pin: GPIO pin (BCM number or any name gpiozero accepts).
        frequency: PWM frequency in Hz (100 in the paper).
        pin_factory: gpiozero pin factory (None: gpiozero's default, see
            ``GPIOZERO_PIN_FACTORY``).
        duty_step: the pin's duty resolution; "auto" asks :func:`duty_step_of` (whole
            percents on lgpio and rgpio pins), None for a pin that keeps any duty.

    ``value`` is what the wire carries: the value sent, rounded to the pin's resolution.
    """

    def __init__(
        self,
        pin: Any,
        frequency: float = DEFAULT_FREQUENCY,
        pin_factory: Any = None,
        duty_step: float | str | None = "auto",
    ) -> None:
        self.device = PWMOutputDevice(
            pin, frequency=frequency, initial_value=value_to_duty(0.0), pin_factory=pin_factory
        )
        if isinstance(duty_step, str):
            if duty_step != "auto":
                raise ValueError(f"duty_step: expected a number, None or 'auto', found {duty_step!r}")
            self.duty_step = duty_step_of(self.device.pin_factory)
        else:
            self.duty_step = duty_step
        self._handed: float | None = None
        self.value = 0.0
        self.send(0.0)

    def send(self, value: float) -> None:
        """Send ``value`` (clamped into 0..1)."""
        handed, sent = quantize_duty(value_to_duty(value), self.duty_step)
        self.value = duty_to_value(sent)
        if handed != self._handed:
            self.device.value = handed
            self._handed = handed

    def close(self) -> None:
        self.device.close()


class PaperReceiver:
    """The paper's decoder: a ``SmoothedInputDevice`` averaging a queue of pin samples.

    Args:
        pin: GPIO pin of the input wire.
        queue_len: number of samples averaged (5000 in the paper).
        threshold: mean below which the neighbour counts as disconnected (0.1).
        sample_wait: seconds between samples of the background thread (0 = as fast as it can).
        pin_factory: gpiozero pin factory.

    The queue is read with ``partial=True`` so the node never blocks while it fills after a
    start; the first readings then average fewer samples.
    """

    def __init__(
        self,
        pin: Any,
        queue_len: int = 5000,
        threshold: float = CONNECT_THRESHOLD,
        sample_wait: float = 0.0,
        pin_factory: Any = None,
    ) -> None:
        self.device = SmoothedInputDevice(
            pin,
            pull_up=False,
            threshold=threshold,
            queue_len=queue_len,
            sample_wait=sample_wait,
            partial=True,
            average=fmean,
            pin_factory=pin_factory,
        )
        self.device._queue.start()
        self.threshold = threshold
        self.queue_len = queue_len

    @property
    def samples(self) -> int:
        """How many pin samples the mean is over now (up to ``queue_len``: fewer just after
        the start or :meth:`clear`)."""
        return len(self.device._queue.queue)

    def clear(self) -> None:
        """Forget the samples taken so far: the mean is then over samples taken after this
        call (e.g. once the neighbour has changed the value it sends)."""
        self.device._queue.queue.clear()

    def mean(self) -> float:
        """Mean line level over the queue (the measured duty cycle, 0..1)."""
        return float(self.device.value)

    def receive(self) -> float | None:
        """Decoded value, or None when the mean is below the threshold."""
        m = self.mean()
        if m < self.threshold:
            return None
        return duty_to_value(m)

    def close(self) -> None:
        self.device.close()


class EdgeReceiver:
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


class PwmLink:
    """A :class:`~vmcbraid.hardware.interfaces.ValueLink` of a transmitter and a receiver."""

    def __init__(self, tx: PwmTransmitter, rx: PaperReceiver | EdgeReceiver) -> None:
        self.tx = tx
        self.rx = rx
        self._last: float | None = None

    def send(self, value: float) -> None:
        self.tx.send(value)

    def receive(self) -> float | None:
        self._last = self.rx.receive()
        return self._last

    def is_connected(self) -> bool:
        return self.rx.receive() is not None

    def close(self) -> None:
        self.tx.close()
        self.rx.close()
