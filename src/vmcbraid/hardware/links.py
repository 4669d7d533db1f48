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

import bisect
import math
import threading
import time
from collections import deque
from statistics import fmean, median
from typing import Any, NamedTuple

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


SPREAD_SIGMAS = 5.0
"""A period is an outlier (an early or late edge) when its length lies more than this many σ_T
from the median length, or its duty more than this many σ (or ``min_spread``, if larger) from
the median of its seven neighbours, itself included."""
TICK_RESOLUTION = 1e-6
"""Smallest standard deviation of a period's length the change test assumes (seconds): the
resolution of the coarsest tick source of gpiozero's pin factories (pigpio's microseconds), so
a line without measurable jitter does not make every rounding error a step."""


class Estimate(NamedTuple):
    """What :meth:`EdgeDecoder.estimate` averaged."""

    duty: float
    """Mean duty of the periods averaged."""
    periods: int
    """How many periods it averaged."""
    since: float
    """When the oldest of them started (the decoder's seconds, as its edges were given)."""
    sigma: float | None
    """Standard deviation of one period's duty as the change test takes it (σ_T/T), None
    before enough periods were seen to measure it."""


class EdgeDecoder:
    """Duty of a PWM line from its edges, averaged over a window that adapts to the signal.

    Pure: it is given each edge's time (seconds, any origin, increasing) and new level, and
    keeps no clock of its own; :class:`EdgeReceiver` feeds it from a gpiozero pin.

    * **Periods.** Every rise, fall and next rise make a period of length ``T`` and duty
      ``high/T``. Periods more than ``period_tolerance`` off ``1/frequency`` are rejected (a
      missed or late edge), then those whose length is more than 5·σ_T off the median length
      (an early or late rise spoils both periods it bounds), then duties more than
      ``max(min_spread, 5·σ)`` from the median of seven neighbours, itself included (four
      before, two after: a late falling edge), unless it is one of three successive periods
      within that spread of each other (the start of a new level). A period's verdict is
      final once its two successors came; until then it is judged on the six before it.
    * **Jitter.** σ, the standard deviation of one period's duty, comes from the spread of the
      period lengths: ``σ = σ_T/T`` (σ_T: 1.4826 × the median absolute deviation of the last
      256 lengths, at least :data:`TICK_RESOLUTION`). Every edge displaced by N(0, s) gives
      ``σ_T = √2·s``, and the mean duty of ``n`` successive periods has standard error
      ``σ/√n`` (the rising edges between periods cancel in the sum), whatever the duty.
    * **Window.** The estimate is the mean duty of the periods since the last step, at most
      ``max_window`` seconds of them. A step is found by a two-sample test of the newest ``m``
      periods against the older ones of the window, for ``m`` = 3 (the shortest segment
      accepted as a new level, so a single odd period is not a step), the ``window``'s count
      (10 periods at 0.1 s) and a geometric ladder between and beyond (ratio 1.5):
      ``|mean_new − mean_old| > change_z·σ·√(1/m + 1/(n−m))``. On a step, the window starts
      at the most likely change point (the split of the window with the largest such
      statistic, at least 3 periods after it: the maximum-likelihood change point of a shift
      in the mean) and the test is repeated on what is left. While the window is younger than
      ``RELOCATE`` × ``window``, its start is placed again (within ``window`` of where it is)
      with the periods that came since, and the step is dropped if no longer significant
      (a false alarm).
    * **Silence.** A pause of ``gap_periods`` periods without an edge also starts a new window.

    Hence a step larger than ``change_z`` standard errors of the ``window``'s mean is out of
    the window at the latest once ``window`` seconds of the new level came (much sooner for a
    large step: 3–4 periods); a smaller one cannot be told from noise, and the estimate
    then never differs from the mean of the last ``window`` seconds by more than that bound.
    """

    MIN_SEGMENT = 3
    LADDER = 1.5
    RELOCATE = 4
    SIGMA_PERIODS = 256

    def __init__(
        self,
        frequency: float = DEFAULT_FREQUENCY,
        window: float = 0.1,
        max_window: float = 8.0,
        period_tolerance: float = 0.1,
        min_spread: float = 0.0,
        change_z: float = 5.0,
        gap_periods: float = 5.0,
    ) -> None:
        self.period = 1.0 / frequency
        self.window = window
        self.max_window = max(window, max_window)
        self.period_tolerance = period_tolerance
        self.min_spread = min_spread
        self.change_z = change_z
        self.gap = gap_periods * self.period
        short = max(self.MIN_SEGMENT, round(window / self.period))
        ladder = {self.MIN_SEGMENT, short}
        m = float(self.MIN_SEGMENT)
        while m < self.max_window / self.period:
            ladder.add(round(m))
            m *= self.LADDER
        self._ladder = sorted(ladder)
        self._short = short
        self._lo_T = self.period * (1 - period_tolerance)
        self._hi_T = self.period * (1 + period_tolerance)
        self._last: tuple[float, bool] | None = None
        self._rise: float | None = None
        self._fall: float | None = None
        self._raw: deque[tuple[float, float, float]] = deque(
            maxlen=7
        )  # (start, T, duty)  # (start, duty): the filter's neighbours
        self._pending = 0  # the newest raw periods without a final verdict (at most 2)
        self._lengths: deque[float] = deque(maxlen=self.SIGMA_PERIODS)
        self._fresh_lengths = 0
        self._sigma_T: float | None = None
        self._median_T = self.period
        self._starts: list[float] = []  # accepted periods with a final verdict, oldest first
        self._cum: list[float] = [0.0]  # _cum[i]: sum of the duties of the first i of them
        self._segment = -math.inf  # the window starts no earlier than this
        self._before: float | None = None  # while the window is young: where the one before it began
        self._keep = 2 * round(self.max_window / self.period) + 64

    # -- edges -------------------------------------------------------------------------------
    def add(self, t: float, level: bool) -> None:
        """One edge: at time ``t`` (seconds) the line went to ``level``."""
        last = self._last
        self._last = (t, level)
        if last is not None and t - last[0] > self.gap:
            self._flush()
            self._segment = t  # a silence: a new window from the next period on
            self._before = None
            self._rise = self._fall = None
        if last is not None and last[1] == level:  # an edge was missed
            self._rise = self._fall = None
        if not level:
            if self._rise is not None:
                self._fall = t
            return
        if self._rise is not None and self._fall is not None:
            T = t - self._rise
            if self._lo_T <= T <= self._hi_T:
                self._period(self._rise, T, (self._fall - self._rise) / T)
        self._rise, self._fall = t, None

    def _period(self, start: float, T: float, duty: float) -> None:
        self._lengths.append(T)
        self._fresh_lengths += 1
        if self._fresh_lengths >= 16 or len(self._lengths) < 32:
            self._fresh_lengths = 0
            med = median(self._lengths)
            self._median_T = med
            self._sigma_T = 1.4826 * median(abs(x - med) for x in self._lengths)
        sigma = self._sigma()
        if sigma is not None and abs(T - self._median_T) > SPREAD_SIGMAS * sigma * self.period:
            return  # a rise early or late: both periods it bounds are off the common length
        self._raw.append((start, T, duty))
        self._pending += 1
        if self._pending > 2:
            self._pending = 2
            self._judge(len(self._raw) - 3)
        if len(self._starts) > self._keep:  # forget the periods older than the longest window
            k = bisect.bisect_left(self._starts, start - self.max_window - 2 * self.period)
            del self._starts[:k]
            del self._cum[:k]

    def _flush(self) -> None:
        """Final verdicts on the pending periods, with the neighbours they have."""
        n = len(self._raw)
        for k in range(n - self._pending, n):
            self._judge(k)
        self._pending = 0
        self._raw.clear()

    def _sigma(self) -> float | None:
        if self._sigma_T is None:
            return None
        return max(self._sigma_T, TICK_RESOLUTION) / self.period

    def _accepted(self, k: int, final: bool = True) -> bool:
        """Whether the period ``k`` is no outlier: within the spread of the median of seven
        neighbours, itself included (final: the four before and the two after; before the two
        after came: the six before), or one of three successive periods within the spread of
        each other."""
        raw = self._raw
        lo = k - 4 if final else k - 6
        hood = [raw[i][2] for i in range(max(0, lo), min(len(raw), lo + 7))]
        sigma = self._sigma()
        if sigma is None:
            return True
        spread = max(self.min_spread, SPREAD_SIGMAS * sigma)
        if abs(raw[k][2] - median(hood)) <= spread:
            return True
        # or the start of a new level: three successive periods with it, within the spread
        for a in range(max(0, k - 2), min(k, len(raw) - 3) + 1):
            run = [raw[i][2] for i in range(a, a + 3)]
            if max(run) - min(run) <= spread:
                return True
        return False

    def _judge(self, k: int) -> None:
        """The final verdict on the raw period ``k``: kept for the estimate, or dropped."""
        if self._accepted(k):
            start, _, duty = self._raw[k]
            self._starts.append(start)
            self._cum.append(self._cum[-1] + duty)

    # -- the estimate ------------------------------------------------------------------------
    def estimate(self) -> Estimate | None:
        """The mean duty since the last step (at most ``max_window`` seconds), or None before
        the first accepted period."""
        n_raw = len(self._raw)
        tail = [self._raw[k] for k in range(n_raw - self._pending, n_raw) if self._accepted(k, final=False)]
        provisional = [(start, duty) for start, _, duty in tail]
        if not self._starts and not provisional:
            return None
        # the window's far end: from the newest period seen, judged an outlier or not
        newest = max(self._raw[-1][0] if self._raw else -math.inf, self._starts[-1] if self._starts else -math.inf)
        floor = newest - self.max_window + self.period / 2
        sigma = self._sigma()
        limit = math.inf if sigma is None else self.change_z * sigma
        m_min = self.MIN_SEGMENT
        while True:
            w = _Window(self._starts, self._cum, max(self._segment, floor), provisional)
            n = w.n
            if n < 2 * m_min or not any(w.z(n - m) > limit for m in self._ladder if m <= n - m_min):
                break
            # a step: the window starts at its most likely moment, and the rest is tested again
            self._before = max(self._segment, floor)
            self._segment = w.start(max(range(1, n - m_min + 1), key=w.z))
        if self._before is not None and n < self.RELOCATE * self._short:
            # a young window: place its start again with the periods that came since
            both = _Window(self._starts, self._cum, max(self._before, floor), provisional)
            c = both.index(self._segment)
            candidates = range(max(1, c - self._short), min(both.n - m_min, c + self._short) + 1)
            best = max(candidates, key=both.z) if candidates else c
            if 0 < best < both.n and both.z(best) > limit:
                self._segment = both.start(best)
            else:  # no longer a step with the periods that came since: a false alarm
                self._segment, self._before = self._before, None
            w = _Window(self._starts, self._cum, max(self._segment, floor), provisional)
        elif self._before is not None:
            self._before = None
        if w.n == 0:
            return None
        return Estimate(w.sum(w.n) / w.n, w.n, w.start(0), sigma)


class _Window:
    """The accepted periods that started at or after ``since``, oldest first, without copying
    them: the ones with a final verdict (``starts``, prefix sums ``cum``) and the newest ones
    judged so far (``provisional``)."""

    __slots__ = ("_cum", "_finals", "_lo", "_starts", "_tail", "_tail_sums", "n")

    def __init__(
        self, starts: list[float], cum: list[float], since: float, provisional: list[tuple[float, float]]
    ) -> None:
        self._starts, self._cum = starts, cum
        self._lo = bisect.bisect_left(starts, since)
        self._finals = len(starts) - self._lo
        self._tail = [p for p in provisional if p[0] >= since]
        self._tail_sums = [0.0]
        for _, duty in self._tail:
            self._tail_sums.append(self._tail_sums[-1] + duty)
        self.n = self._finals + len(self._tail)

    def sum(self, j: int) -> float:
        """The sum of the duties of the first ``j`` periods."""
        if j <= self._finals:
            return self._cum[self._lo + j] - self._cum[self._lo]
        return self._cum[-1] - self._cum[self._lo] + self._tail_sums[j - self._finals]

    def start(self, j: int) -> float:
        """When period ``j`` started."""
        return self._starts[self._lo + j] if j < self._finals else self._tail[j - self._finals][0]

    def index(self, t: float) -> int:
        """How many of the periods started before ``t``."""
        k = min(bisect.bisect_left(self._starts, t, self._lo) - self._lo, self._finals)
        return k + sum(1 for start, _ in self._tail if start < t) if k == self._finals else k

    def z(self, j: int) -> float:
        """The two-sample statistic of the split before period ``j``: |mean of the periods from
        ``j`` on − mean of those before| / √(1/n_new + 1/n_old), in units of a period's σ."""
        n, old = self.n, self.sum(j)
        new = self.sum(n) - old
        return abs(new / (n - j) - old / j) / math.sqrt(1.0 / (n - j) + 1.0 / j)


class EdgeReceiver:
    """Edge-timing decoder on a gpiozero pin: an :class:`EdgeDecoder` fed with the timestamps
    of the pin's edges.

    Every edge arrives with gpiozero's ``when_changed`` ticks; the differences between ticks
    (precise, e.g. kernel timestamps with lgpio) give the decoder its times, and the time an
    edge arrived (``monotonic``) tells how long the line has been quiet.

    With no edge for ``timeout_periods`` periods, the line is watched for one period: steady
    high is a neighbour sending duty 1 (value 1), steady low is no neighbour, and a toggling
    line means the edge callbacks are late (a busy CPU), so the last periods seen are used.
    After a second without edges the line is taken to be static and read once.

    Args:
        pin: GPIO pin of the input wire.
        frequency: nominal PWM frequency of the neighbour (Hz).
        window: seconds of periods within which a step is followed at the latest (the
            shortest window the change test looks at).
        max_window: seconds of periods averaged at most while the signal is steady.
        timeout_periods: periods without an edge after which the level decides.
        period_tolerance: accepted relative deviation of a period from ``1/frequency``.
        min_spread: smallest accepted deviation of a duty from the median.
        change_z: standard errors by which the newest periods' mean must differ from the
            older ones' to be a step.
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
        min_spread: float = 0.0,
        threshold: float = CONNECT_THRESHOLD,
        pin_factory: Any = None,
        max_window: float = 8.0,
        change_z: float = 5.0,
    ) -> None:
        self.device = InputDevice(pin, pull_up=False, pin_factory=pin_factory)
        self.factory = self.device.pin_factory
        self.period = 1.0 / frequency
        self.window = window
        self.timeout = timeout_periods * self.period
        self.threshold = threshold
        self.static_after = max(1.0, 4 * self.timeout)
        self.decoder = EdgeDecoder(
            frequency,
            window=window,
            max_window=max_window,
            period_tolerance=period_tolerance,
            min_spread=min_spread,
            change_z=change_z,
            gap_periods=timeout_periods,
        )
        self._lock = threading.Lock()
        self._ticks: Any = None  # the newest edge's ticks, its time in the decoder's seconds, when it came
        self._seconds = 0.0
        self._arrived: float | None = None
        self.device.pin.edges = "both"
        self.device.pin.when_changed = self._on_edge

    def _on_edge(self, ticks: Any, state: Any) -> None:
        with self._lock:
            if self._ticks is not None:
                self._seconds += self.factory.ticks_diff(ticks, self._ticks)
            self._ticks = ticks
            self._arrived = time.monotonic()
            self.decoder.add(self._seconds, bool(state))

    def estimate(self) -> Estimate | None:
        """What the decoder averages now (see :meth:`EdgeDecoder.estimate`)."""
        with self._lock:
            return self.decoder.estimate()

    def mean(self) -> float | None:
        """Measured duty (0..1); None when the neighbour is gone (no edge, line low)."""
        with self._lock:
            arrived = self._arrived
        quiet = None if arrived is None else max(0.0, time.monotonic() - arrived)
        if quiet is None or quiet > self.timeout:
            # No recent edge. Look at the line for a bit more than one period: steady high is
            # duty 1, steady low is no neighbour; a toggling line means the edge callbacks are
            # late (a busy CPU), so use the last periods seen.
            if quiet is None or quiet > self.static_after:
                levels = [bool(self.device.pin.state)]  # long quiet: the line is static
            else:
                levels = self._sample_line()
            if all(levels):
                return 1.0
            if not any(levels):
                return None
        e = self.estimate()
        return None if e is None else e.duty  # None: edges, but no clean period yet (just plugged in)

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
