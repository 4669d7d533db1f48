"""Simulated module hardware beneath gpiozero's ``MockFactory``.

Used by ``vmcbraid node run --mock``, the tests and the benchmarks; the real classes in
:mod:`vmcbraid.hardware` run unchanged on top of it:

* :class:`BraidMockFactory` — gpiozero's ``MockFactory`` (pins are ``MockPWMPin`` so the
  link transmitters can do PWM), which hands out a pin created beforehand with a special
  class (wire, SPI) instead of refusing it.
* :class:`WirePin` and :class:`MockWire` — the input pin of a link and the wire feeding it:
  the wire turns the transmitter pin's duty and frequency into a PWM waveform in real time
  (``time.monotonic``) under a :class:`JitterModel`, and delivers its edges with their
  timestamps through gpiozero's ``when_changed``; the pin's ``state`` is the waveform at the
  moment it is read, so a ``SmoothedInputDevice`` samples the same signal.
* Every pin records what happened to it as gpiozero's mock pins do (``states``, the last
  :data:`HISTORY` changes); a :class:`WirePin` also keeps the edges it delivered at their own
  times (:meth:`WirePin.edge_history`), so a test asserts on the edge history a decoder was given
  instead of sampling the line at moments of its choosing.
* :class:`FakeMCP3008` — the MCP3008 ADC at the SPI bit level (start bit, single-ended
  channel select, null bit, 10 data bits), answering gpiozero's software SPI.
* :class:`FakeLIS3DH` / :class:`FakeI2CBus` — the LIS3DH accelerometer at register level
  (WHO_AM_I, CTRL_REG1/4, STATUS_REG, OUT_X_L.. with auto-increment) behind an object with
  smbus2's ``SMBus`` methods.
* :class:`MockFaults` — building faults (no ADC, a floating or shorted channel, a LIS3DH at
  the wrong address or missing, a pin stuck low or high) for ``vmcbraid node selftest``.
"""

from __future__ import annotations

import bisect
import errno
import functools
import math
import random
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from gpiozero import Device, OutputDevice
from gpiozero.exc import SPISoftwareFallback
from gpiozero.mixins import SharedMixin
from gpiozero.pins import SPI
from gpiozero.pins.mock import MockFactory, MockPin, MockPWMPin, MockSPIDevice, PinState
from gpiozero.pins.spi import SPISoftware, SPISoftwareBus


class _ClosedStaysClosed:
    """For gpiozero's shared devices (``SharedMixin``): a closed one is not closed again when
    the garbage collector takes it.

    gpiozero keeps one shared instance per key and closes an instance from ``__del__``; that
    close also removes the key. Each instance is in a reference cycle (through its own
    ``close`` wrapper), so the collector takes a closed one at some later moment — by then a
    newer instance may hold the same key (the same pins), and closing the old one again
    would unregister the newer one: the next device would build a second bus on pins the
    first still holds ("GPIO11 is already in use")."""

    closed: bool

    def __del__(self) -> None:
        if not self.closed:
            super().__del__()  # type: ignore[misc]  # a mixin: the __del__ is SharedMixin's, next in the MRO


class _FactorySPIBus(_ClosedStaysClosed, SPISoftwareBus):
    """gpiozero's software SPI bus, shared per pin factory (gpiozero shares it per pin
    numbers only, so two mock boards in one process would end up on one bus)."""

    @classmethod
    def _shared_key(cls, clock_pin: Any, mosi_pin: Any, miso_pin: Any, *, pin_factory: Any = None) -> Any:
        return ("vmcbraid-spi-bus", id(pin_factory), clock_pin, mosi_pin, miso_pin)


class _FactorySPI(SPISoftware):
    """gpiozero's software SPI interface on a :class:`_FactorySPIBus`."""

    def __init__(self, clock_pin: Any, mosi_pin: Any, miso_pin: Any, select_pin: Any, *, pin_factory: Any) -> None:
        self._bus = None
        self._select = None
        SPI.__init__(self, pin_factory=pin_factory)
        try:
            self._clock_phase = False
            self._lsb_first = False
            self._bits_per_word = 8
            self._bus = _FactorySPIBus(clock_pin, mosi_pin, miso_pin, pin_factory=pin_factory)
            self._select = OutputDevice(select_pin, active_high=False, pin_factory=pin_factory)
        except BaseException:
            self.close()
            raise


class _FactorySPIShared(_ClosedStaysClosed, SharedMixin, _FactorySPI):
    @classmethod
    def _shared_key(cls, clock_pin: Any, mosi_pin: Any, miso_pin: Any, select_pin: Any, pin_factory: Any) -> Any:
        return ("vmcbraid-spi", id(pin_factory), clock_pin, select_pin)


class BraidMockFactory(MockFactory):
    """gpiozero's ``MockFactory`` with PWM-capable pins that keeps pre-made special pins.

    ``MockFactory.pin`` refuses a pin that exists with another class than asked for; here a
    device asking with the default class gets the existing pin (a :class:`WirePin` or an SPI
    pin made beforehand by the simulation).
    """

    def __init__(self, revision: str | None = None) -> None:
        super().__init__(revision=revision, pin_class=RecordingPWMPin)

    def pin(self, name: Any, pin_class: Any = None, **kwargs: Any) -> Any:
        if pin_class is None:
            for _header, info in self.board_info.find_pin(name):
                existing = self.pins.get(info)
                if existing is not None:
                    return existing
                break
        return super().pin(name, pin_class=pin_class, **kwargs)

    def _get_spi_class(self, shared: bool, hardware: bool) -> Any:
        return _FactorySPIShared if shared else _FactorySPI


@dataclass(frozen=True, slots=True)
class JitterModel:
    """Timing errors of the simulated PWM edges (documented in docs/performance.md).

    Attributes:
        edge_sd: standard deviation of the Gaussian displacement of every edge (seconds).
        late_probability: probability that an edge is additionally late (a scheduling hiccup
            of the sender's software PWM).
        late_max: such a late edge comes up to this many seconds late (uniform).
    """

    edge_sd: float = 20e-6
    late_probability: float = 0.01
    late_max: float = 2e-3

    def offset(self, rng: random.Random) -> float:
        dt = rng.gauss(0.0, self.edge_sd) if self.edge_sd > 0 else 0.0
        if self.late_probability > 0 and rng.random() < self.late_probability:
            dt += rng.uniform(0.0, self.late_max)
        return dt


IDEAL = JitterModel(0.0, 0.0, 0.0)
JITTER_MODELS = {
    "typical": JitterModel(edge_sd=5e-6, late_probability=0.01, late_max=2e-3),
    "rough": JitterModel(edge_sd=20e-6, late_probability=0.01, late_max=2e-3),
}
"""The jitter models of docs/performance.md: every edge displaced by N(0, 5 µs) (typical) or
N(0, 20 µs) (rough, the default :class:`JitterModel`), 1 % of edges late by up to 2 ms (a
hiccup of the sender's software PWM)."""


def period_edges(
    start: float, duty: float, period: float, level: bool, jitter: JitterModel, rng: random.Random
) -> list[tuple[float, bool]]:
    """The edges ``(time, new level)`` of one PWM period of ``duty`` that starts at ``start`` on
    a line now at ``level``: a rise at the start (unless the line is high) and a fall after
    ``duty·period``, each displaced by ``jitter``; a duty of 0 or 1 is a steady level (one edge
    at most). The caller keeps the times increasing (:class:`MockWire` moves an edge to 1 µs
    after the one before)."""
    if duty <= 0.0 or duty >= 1.0:
        high = duty >= 1.0
        return [] if high == level else [(start + jitter.offset(rng), high)]
    rise = start + jitter.offset(rng)
    fall = start + duty * period + jitter.offset(rng)
    return [(fall, False)] if level else [(rise, True), (fall, False)]


def pwm_edge_history(
    duties: Sequence[tuple[float, float]],
    until: float,
    frequency: float = 100.0,
    jitter: JitterModel = JitterModel(),
    seed: int = 0,
) -> list[tuple[float, bool]]:
    """The edges ``(time, new level)`` of a PWM line as a :class:`WirePin` records them, laid
    out at once instead of in real time: the same periods and jitter as :class:`MockWire`.

    Args:
        duties: ``(from_time, duty)`` in time order: each period starting at or after
            ``from_time`` carries ``duty`` (until the next entry); the line starts low at the
            first ``from_time``.
        until: periods are laid out while they start before this time (seconds).
        frequency: PWM frequency (Hz).
        jitter: timing errors of the edges.
        seed: seed of the jitter's random numbers.
    """
    if not duties:
        return []
    rng = random.Random(seed)
    period = 1.0 / frequency
    out: list[tuple[float, bool]] = []
    level = False
    j, k = 0, 0
    while (start := duties[0][0] + j / frequency) < until:
        while k + 1 < len(duties) and duties[k + 1][0] <= start:
            k += 1
        for t, new in period_edges(start, duties[k][1], period, level, jitter, rng):
            if out and t <= out[-1][0]:
                t = out[-1][0] + 1e-6
            out.append((t, new))
            level = new
        j += 1
    return out


class _Decoder(Protocol):
    def add(self, t: float, level: bool) -> None: ...

    def estimate(self) -> Any: ...


def replay(
    decoder: _Decoder, edges: Sequence[tuple[float, bool]], until: float, every: float = 0.005
) -> list[tuple[float, Any]]:
    """Feed a recorded edge history to an edge decoder (``add(t, level)``, ``estimate()``) as a
    :class:`MockWire` delivers it: every ``every`` seconds (its tick) the edges due by then; after
    each delivery the decoder's ``estimate()``. Returns ``(time, estimate)`` of each delivery
    up to ``until``: a run in virtual time, with no thread and no clock."""
    out: list[tuple[float, Any]] = []
    i, k = 0, 1
    while (t := k * every) <= until:
        while i < len(edges) and edges[i][0] <= t:
            decoder.add(*edges[i])
            i += 1
        out.append((t, decoder.estimate()))
        k += 1
    return out


HISTORY = 20_000
"""Level changes a mock pin keeps (about 100 s of a 100 Hz PWM line): a simulated board runs
for hours (``node run --mock``, a faithful twin), its pins' records must not grow without end."""


class _BoundedStates:
    """gpiozero's ``MockPin.states`` (each change with the seconds since the one before), keeping
    the last :data:`HISTORY` changes, so ``assert_states`` and ``assert_states_and_times`` work."""

    _state: Any
    _last_change: float
    states: Any

    def clear_states(self) -> None:
        self._last_change = time.monotonic()
        self.states = deque([PinState(0.0, self._state)], maxlen=HISTORY)


class RecordingPWMPin(_BoundedStates, MockPWMPin):
    """gpiozero's ``MockPWMPin`` (the pins of :class:`BraidMockFactory`): it records each duty or
    level it is set to in ``states``, the last :data:`HISTORY` of them."""


class Edge(NamedTuple):
    """One edge a :class:`WirePin` delivered."""

    timestamp: float
    """When the level changed (monotonic seconds: the ticks handed to ``when_changed``)."""
    state: bool
    """The new level."""
    delivered: float
    """When its ``when_changed`` callback had returned (monotonic seconds; later than
    ``timestamp`` by the wire's delivery lag): a decoder on the pin had it by then."""


class WirePin(_BoundedStates, MockPin):
    """The input pin of a link. Unplugged it reads its pull (low); plugged, the wire's level.

    It records the edges it delivers, as gpiozero's mock pins record their changes: ``states``
    (seconds since the change before, as ``MockPin.states``) and :meth:`edge_history` (each
    :class:`Edge` at its own time): the edge history a decoder on this pin was given through
    ``when_changed``, and when.
    """

    def __init__(self, factory: Any, info: Any) -> None:
        self._edge_lock = threading.Lock()
        self._edge_log: deque[Edge] = deque(maxlen=HISTORY)
        super().__init__(factory, info)
        self.wire: MockWire | None = None

    def _get_state(self) -> Any:
        wire = self.wire
        if wire is not None:
            return wire.level_at(time.monotonic())
        return self._state

    def clear_states(self) -> None:
        with self._edge_lock:
            super().clear_states()
            self._edge_log.clear()
            self._cleared = time.monotonic()

    def quiet_since(self) -> float:
        """Since when (monotonic seconds) no edge came: the last edge's ``delivered`` time, or
        the last ``clear_states()`` if none came since."""
        with self._edge_lock:
            return self._edge_log[-1].delivered if self._edge_log else self._cleared

    def edge_history(self, since: float | None = None) -> list[Edge]:
        """The edges delivered since the last ``clear_states()`` (the last :data:`HISTORY`),
        oldest first; ``since``: only those with a timestamp at or after it."""
        with self._edge_lock:
            out = list(self._edge_log)
        return out if since is None else [e for e in out if e.timestamp >= since]

    def deliver(self, ticks: float, state: bool) -> None:
        """Change the pin's level as of ``ticks`` (monotonic seconds), fire ``when_changed``
        and record the edge."""
        if self._state == state:
            return
        with self._edge_lock:
            self.states.append(PinState(ticks - self._last_change, state))
            self._state = state
            self._last_change = ticks
        if self._when_changed is not None and self._edges in ("both", "rising" if state else "falling"):
            self._call_when_changed()
        with self._edge_lock:
            self._edge_log.append(Edge(ticks, state, time.monotonic()))


class StuckPin(RecordingPWMPin):
    """An output pin shorted to GND (``stuck=False``) or 3V3 (``stuck=True``): driving it
    changes nothing, reading it gives the stuck level, and a wire from it carries that level."""

    stuck: bool = False

    def _get_state(self) -> Any:
        return self.stuck

    def _change_state(self, value: Any) -> bool:
        return False


class MockWire:
    """A plugged-in wire from a transmitter's PWM pin to a :class:`WirePin`.

    A background thread wakes every ``tick`` seconds, lays out the waveform one PWM period
    ahead from the transmitter's current duty and frequency, and delivers the edges that are
    due with their exact (jittered) timestamps.

    Args:
        tx_pin: the transmitter's ``MockPWMPin`` (any factory).
        rx_pin: the receiver's :class:`WirePin` (any factory).
        jitter: timing errors of the edges.
        seed: seed of the jitter's random numbers.
        tick: seconds between wake-ups of the thread.
    """

    def __init__(
        self, tx_pin: Any, rx_pin: WirePin, jitter: JitterModel = JitterModel(), seed: int = 0, tick: float = 0.005
    ) -> None:
        if not isinstance(rx_pin, WirePin):
            raise TypeError(f"receiver pin {rx_pin!r} is not a WirePin")
        self.tx_pin = tx_pin
        self.rx_pin = rx_pin
        self.jitter = jitter
        self.tick = tick
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._times: list[float] = []
        self._levels: list[bool] = []
        self._delivered = 0
        now = time.monotonic()
        self._next_period = now
        self._laid_until = now
        self._level0 = False
        self._stop = threading.Event()
        rx_pin.wire = self
        self._thread = threading.Thread(target=self._run, name=f"wire->{rx_pin.info.name}", daemon=True)
        self._thread.start()

    # -- waveform ----------------------------------------------------------------------
    def _tx(self) -> tuple[float, float | None]:
        """Transmitter's (duty or level, frequency or None)."""
        pin = self.tx_pin
        if isinstance(pin, StuckPin):
            return float(pin.stuck), None
        if pin.function != "output":
            return 0.0, None
        return float(pin._state), pin._frequency

    def _lay_out(self, until: float) -> None:
        """Append the edges of the waveform up to ``until`` (called with the lock held)."""
        while self._next_period <= until:
            start = self._next_period
            duty, freq = self._tx()
            last = self._levels[-1] if self._levels else self._level0
            if freq is None or freq <= 0:
                level = duty >= 0.5
                if level != last:
                    self._append(start, level)
                self._next_period = start + self.tick
                continue
            period = 1.0 / freq
            for t, level in period_edges(start, duty, period, last, self.jitter, self._rng):
                self._append(t, level)
            self._next_period = start + period
        self._laid_until = until

    def _append(self, t: float, level: bool) -> None:
        if self._times and t <= self._times[-1]:
            t = self._times[-1] + 1e-6
        self._times.append(t)
        self._levels.append(level)

    def level_at(self, t: float) -> bool:
        """The line level at monotonic time ``t``."""
        with self._lock:
            if t + self.tick > self._laid_until:
                # a tick ahead, as the thread lays it out: the period starting just after t
                # may have its first edge, jittered early, before t
                self._lay_out(t + self.tick)
            i = bisect.bisect_right(self._times, t)
            return self._levels[i - 1] if i else self._level0

    def _run(self) -> None:
        while not self._stop.wait(self.tick):
            now = time.monotonic()
            with self._lock:
                self._lay_out(now + self.tick)
                due = bisect.bisect_right(self._times, now)
                batch = list(zip(self._times[self._delivered : due], self._levels[self._delivered : due]))
                self._delivered = due
                # forget edges older than a second
                old = bisect.bisect_left(self._times, now - 1.0)
                if old > 0 and old <= self._delivered:
                    self._level0 = self._levels[old - 1]
                    del self._times[:old]
                    del self._levels[:old]
                    self._delivered -= old
            for t, level in batch:
                self.rx_pin.deliver(t, level)

    def unplug(self) -> None:
        """Pull the wire out: the receiver pin falls back to its pull (low)."""
        self._stop.set()
        self._thread.join()
        if self.rx_pin.wire is self:
            self.rx_pin.wire = None
        self.rx_pin.deliver(time.monotonic(), False)


# --- MCP3008 -------------------------------------------------------------------------------
class FakeMCP3008(MockSPIDevice):
    """An MCP3008 at the SPI bit level: 8 single-ended channels, 10-bit results.

    ``voltages`` is a callable (or list) giving each channel's input as a fraction of the
    reference voltage (0..1); values outside are clipped like the real chip.
    """

    def __init__(
        self,
        channels: Callable[[int], float] | Sequence[float],
        clock_pin: int = 11,
        mosi_pin: int = 10,
        miso_pin: int = 9,
        select_pin: int = 8,
        pin_factory: Any = None,
    ) -> None:
        # the master drives MOSI as a plain output: give it a non-PWM pin (boolean state)
        pin_factory.pin(mosi_pin, pin_class=MockPin)
        super().__init__(clock_pin, mosi_pin, miso_pin, select_pin, pin_factory=pin_factory)
        self.channels = channels
        self.conversions = 0
        self.floating: set[int] = set()
        """Channels with an open input: each conversion reads the charge left on the sample
        capacitor by the previous one, drifting (a broken joint, a missing divider)."""
        self.shorted: dict[int, float] = {}
        """Channel -> 0.0 (shorted to GND) or 1.0 (shorted to VREF)."""
        self._last = 0.0
        self._rng = random.Random(0)
        self._started = False
        self._command: list[int] = []

    def level(self, channel: int) -> float:
        if channel in self.shorted:
            return self.shorted[channel]
        if channel in self.floating:
            return min(max(self._last + self._rng.gauss(0.0, 0.03), 0.0), 1.0)
        ch = self.channels
        v = ch(channel) if callable(ch) else ch[channel]
        return float(v)

    def on_start(self) -> None:
        super().on_start()
        self._started = False
        self._command = []

    def on_bit(self) -> None:
        bit = int(bool(self.rx_buf[-1]))
        if not self._started:
            self._started = bit == 1  # leading zeros until the start bit
            return
        if len(self._command) < 4:
            self._command.append(bit)
            if len(self._command) == 4:
                single, d2, d1, d0 = self._command
                channel = d2 << 2 | d1 << 1 | d0
                level = min(max(self.level(channel), 0.0), 1.0) if single else 0.0
                self._last = level
                code = min(1023, round(level * 1023))
                self.conversions += 1
                # one sample clock, the null bit, then B9..B0
                self.tx_word(code, 12)


# --- LIS3DH --------------------------------------------------------------------------------
WHO_AM_I = 0x0F
LIS3DH_ID = 0x33
CTRL_REG1 = 0x20
CTRL_REG4 = 0x23
STATUS_REG = 0x27
OUT_X_L = 0x28
SENSITIVITY_MG = {0: 1.0, 1: 2.0, 2: 4.0, 3: 12.0}
"""mg per digit of the 12-bit high-resolution output by FS bits of CTRL_REG4 (datasheet)."""
FULL_SCALE_G = {0: 2.0, 1: 4.0, 2: 8.0, 3: 16.0}


class FakeLIS3DH:
    """A LIS3DH's registers; its acceleration (x, y, z in g) comes from ``accel()``.

    Output registers hold 16-bit left-justified two's complement values; in high-resolution
    mode (HR bit of CTRL_REG4) 12 significant bits scaled by the FS range, else 10 bits.
    Until CTRL_REG1 enables a data rate and the axes, the outputs read 0.
    """

    def __init__(self, accel: Callable[[], Sequence[float]], who_am_i: int = LIS3DH_ID) -> None:
        self.accel = accel
        self.regs = bytearray(0x40)
        self.regs[WHO_AM_I] = who_am_i
        self.regs[CTRL_REG1] = 0x07  # power-down, axes enabled (datasheet default)
        self.writes: list[tuple[int, int]] = []

    def write(self, reg: int, value: int) -> None:
        self.writes.append((reg, value))
        if reg in (CTRL_REG1, CTRL_REG4, 0x21, 0x22, 0x24, 0x25, 0x1F, 0x2E):
            self.regs[reg] = value & 0xFF
        else:
            raise OSError(errno.EIO, f"LIS3DH register 0x{reg:02x} is read-only")

    def read(self, reg: int) -> int:
        if OUT_X_L <= reg <= OUT_X_L + 5 or reg == STATUS_REG:
            self._sample()
        return self.regs[reg & 0x3F]

    def _sample(self) -> None:
        ctrl1, ctrl4 = self.regs[CTRL_REG1], self.regs[CTRL_REG4]
        running = (ctrl1 >> 4) != 0
        fs = (ctrl4 >> 4) & 0x3
        hr = bool(ctrl4 & 0x08)
        ax = list(self.accel()) if running else [0.0, 0.0, 0.0]
        for i, g in enumerate(ax):
            if not running or not ctrl1 & (1 << i):
                g = 0.0
            g = max(-FULL_SCALE_G[fs], min(FULL_SCALE_G[fs], g))
            if hr:
                digits = round(g * 1000.0 / SENSITIVITY_MG[fs])
                digits = max(-2048, min(2047, digits))
                raw = (digits << 4) & 0xFFFF
            else:
                digits = round(g * 1000.0 / (4 * SENSITIVITY_MG[fs]))
                digits = max(-512, min(511, digits))
                raw = (digits << 6) & 0xFFFF
            self.regs[OUT_X_L + 2 * i] = raw & 0xFF
            self.regs[OUT_X_L + 2 * i + 1] = raw >> 8
        self.regs[STATUS_REG] = 0x0F if running else 0x00


class FakeI2CBus:
    """An I2C bus with smbus2's ``SMBus`` methods and :class:`FakeLIS3DH` devices on it.

    An address with no device raises ``OSError(EREMOTEIO)`` like smbus2 on a real bus.
    Register auto-increment follows the LIS3DH: bit 7 of the sub-address set.
    """

    def __init__(self, bus: int = 1, devices: dict[int, FakeLIS3DH] | None = None) -> None:
        self.bus = bus
        self.devices = dict(devices or {})
        self.closed = False

    def _dev(self, addr: int) -> FakeLIS3DH:
        dev = self.devices.get(addr)
        if dev is None or self.closed:
            raise OSError(errno.EREMOTEIO, "Remote I/O error")
        return dev

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._dev(i2c_addr).read(register & 0x7F)

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._dev(i2c_addr).write(register & 0x7F, value)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]:
        dev = self._dev(i2c_addr)
        reg = register & 0x7F
        if register & 0x80:
            dev._sample()
            return [dev.regs[(reg + k) & 0x3F] for k in range(length)]
        return [dev.read(reg) for _ in range(length)]

    def close(self) -> None:
        self.closed = True


def accel_for_tilt(theta_deg: float, axis: Sequence[float] = (0.0, 0.0, 1.0)) -> tuple[float, float, float]:
    """An accelerometer reading (g) for an arm tilted ``theta_deg`` from "up".

    The arm's axis is ``axis`` in sensor coordinates; the tilt is a rotation about an axis
    perpendicular to it, so the measured "up" vector makes the angle θ with the arm's axis.
    """
    ax = [float(c) for c in axis]
    n = math.sqrt(sum(c * c for c in ax))
    a = [c / n for c in ax]
    # a unit vector perpendicular to the axis
    helper = [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0]
    dot = sum(h * c for h, c in zip(helper, a))
    p = [h - dot * c for h, c in zip(helper, a)]
    pn = math.sqrt(sum(c * c for c in p))
    p = [c / pn for c in p]
    th = math.radians(theta_deg)
    up = [math.cos(th) * c + math.sin(th) * q for c, q in zip(a, p)]
    return (up[0], up[1], up[2])


# --- a whole simulated board ---------------------------------------------------------------
SPI_BUS_PINS = {0: (11, 10, 9, (8, 7)), 1: (21, 20, 19, (18, 17, 16))}
"""SPI port -> (SCLK, MOSI, MISO, chip selects) in BCM numbers."""


class MockEnvironment:
    """What the simulated sensors of one module see; change the attributes at any time.

    Attributes:
        light: per leaf, the 4 photoresistor levels as ADC fractions (0..1).
        theta: per leaf, the angle (degrees) between the arm and "up".
        up: per leaf, "up" in the leaf board's axes (z along the arm; what its accelerometer
            reads, in g), or None: the reading is made from ``theta`` alone (a tilt in the
            sensor's x-z plane). The twin's faithful wiring gives the world's own.
        noise: standard deviation of Gaussian noise added to each light level.
        accel_noise: standard deviation of Gaussian noise added to each accelerometer axis (g).
        seed: seed of that noise.
    """

    def __init__(
        self,
        light: Sequence[Sequence[float]] = ((0.62, 0.6, 0.58, 0.6), (0.3, 0.32, 0.28, 0.3)),
        theta: Sequence[float] = (30.0, 30.0),
        noise: float = 0.0,
        seed: int = 0,
        up: Sequence[Sequence[float]] | None = None,
        accel_noise: float = 0.0,
    ) -> None:
        self.light = [list(x) for x in light]
        self.theta = list(theta)
        self.up = None if up is None else [list(x) for x in up]
        self.noise = noise
        self.accel_noise = accel_noise
        self._rng = random.Random(seed)
        self._accel_rng = random.Random(f"{seed}:accel")

    def accel(self, leaf: int, axis: Sequence[float] = (0.0, 0.0, 1.0)) -> tuple[float, float, float]:
        """What leaf ``leaf``'s (0 or 1) accelerometer reads (g), its arm along ``axis`` in the
        sensor's coordinates: :attr:`up` when given and the arm is along the sensor's z, else
        the reading for :attr:`theta`; plus :attr:`accel_noise`."""
        a = (0.0, 0.0, 1.0)
        if self.up is not None and tuple(float(c) for c in axis) == a:
            x, y, z = self.up[leaf]
        else:
            x, y, z = accel_for_tilt(self.theta[leaf], axis)
        n = self.accel_noise
        if n:
            g = self._accel_rng.gauss
            return (x + g(0.0, n), y + g(0.0, n), z + g(0.0, n))
        return (x, y, z)

    def channel_levels(self, channel_map: Sequence[Sequence[int]]) -> Callable[[int], float]:
        """A function channel -> level for :class:`FakeMCP3008`, given each leaf's channels."""
        where = {c: (i, k) for i, chans in enumerate(channel_map) for k, c in enumerate(chans)}

        def level(channel: int) -> float:
            if channel not in where:
                return 0.0
            i, k = where[channel]
            v = self.light[i][k]
            if self.noise:
                v += self._rng.gauss(0.0, self.noise)
            return v

        return level


@dataclass
class MockFaults:
    """Faults built into a simulated board (``open_mock_board(..., faults=)``).

    Attributes:
        adc: False: no MCP3008 on the SPI bus (every conversion reads 0, DOUT stays low).
        floating_channels: MCP3008 channels with an open input.
        shorted_channels: MCP3008 channel -> 0.0 (shorted to GND) or 1.0 (to VREF).
        accel_at: per leaf, the I2C address its LIS3DH really answers at (None: not
            fitted); None: as the wiring says. Two leaves at one address: the first answers.
        stuck_pins: BCM pin -> the level an output pin is stuck at (False: shorted to GND).
    """

    adc: bool = True
    floating_channels: frozenset[int] = frozenset()
    shorted_channels: Mapping[int, float] = field(default_factory=dict)
    accel_at: Sequence[int | None] | None = None
    stuck_pins: Mapping[int, bool] = field(default_factory=dict)


@dataclass
class MockBoard:
    """A :class:`~vmcbraid.hardware.board.Board` on simulated hardware, with the simulation.

    Attributes:
        board: the real hardware classes on top of the mock pins.
        factory: the board's own :class:`BraidMockFactory` (each board has its own pins).
        adc: the fake MCP3008.
        bus: the fake I2C bus (remove a device from ``bus.devices`` to unplug it).
        accels: per leaf, the fake LIS3DH.
        environment: what the sensors see.
        wiring: the wiring used.
    """

    board: Any
    factory: BraidMockFactory
    adc: FakeMCP3008 | None
    bus: FakeI2CBus
    accels: list[FakeLIS3DH]
    environment: MockEnvironment
    wiring: Any
    wires: list[MockWire]

    def rx_pin(self, kind: str, index: int) -> WirePin:
        """The receiver pin of ``kind`` ("parent" 1..3 or "leaf" 1..2) port ``index``."""
        ports = self.wiring.parents if kind == "parent" else [lf.port for lf in self.wiring.leaves]
        return self.factory.pin(ports[index - 1].rx)

    def tx_pin(self, kind: str, index: int) -> Any:
        """The transmitter pin of ``kind`` port ``index``."""
        ports = self.wiring.parents if kind == "parent" else [lf.port for lf in self.wiring.leaves]
        return self.factory.pin(ports[index - 1].tx)

    def close(self) -> None:
        for w in list(self.wires):
            w.unplug()
        self.wires.clear()
        self.board.close()
        if self.adc is not None:
            self.adc.close()


def open_mock_board(
    wiring: Any,
    environment: MockEnvironment | None = None,
    accelerometers: bool = True,
    faults: MockFaults | None = None,
) -> MockBoard:
    """Build the simulated hardware for ``wiring`` and open the real board classes on it.

    Args:
        wiring: a :class:`~vmcbraid.hardware.wiring.Wiring`.
        environment: what the sensors see (default: :class:`MockEnvironment`).
        accelerometers: False leaves the I2C bus empty (a board with no LIS3DH answering).
        faults: building faults to simulate (default: none).
    """
    faults = faults or MockFaults()
    from .board import open_board

    env = environment or MockEnvironment()
    factory = BraidMockFactory()
    # gpiozero 2.0.1's software SPI bus (used beneath MockFactory) asks for gpiozero's
    # *default* pin factory on creation even when given its own; make that a mock one too.
    if Device.pin_factory is None:
        Device.pin_factory = BraidMockFactory()
    for port in list(wiring.parents) + [lf.port for lf in wiring.leaves]:
        factory.pin(port.rx, pin_class=WirePin)
    for pin, level in faults.stuck_pins.items():
        stuck = factory.pin(pin, pin_class=StuckPin)
        stuck.stuck = bool(level)
    sclk, mosi, miso, selects = SPI_BUS_PINS[wiring.spi_port]
    adc = None
    if faults.adc:
        adc = FakeMCP3008(
            env.channel_levels([lf.light_channels for lf in wiring.leaves]),
            clock_pin=sclk,
            mosi_pin=mosi,
            miso_pin=miso,
            select_pin=selects[wiring.spi_device],
            pin_factory=factory,
        )
        adc.floating = set(faults.floating_channels)
        adc.shorted = dict(faults.shorted_channels)
    accels = []
    devices: dict[int, FakeLIS3DH] = {}
    where = list(faults.accel_at) if faults.accel_at is not None else [lf.accel_address for lf in wiring.leaves]
    for i, lf in enumerate(wiring.leaves):
        dev = FakeLIS3DH(functools.partial(env.accel, i, lf.axis))
        accels.append(dev)
        address = where[i]
        if accelerometers and address is not None and address not in devices:
            devices[address] = dev
    bus = FakeI2CBus(wiring.i2c_bus, devices)
    with warnings.catch_warnings():
        # "failed to initialize hardware SPI, falling back to software": expected on mock pins
        warnings.simplefilter("ignore", SPISoftwareFallback)
        board = open_board(wiring, pin_factory=factory, i2c_bus=bus)
    return MockBoard(board, factory, adc, bus, accels, env, wiring, [])


def plug(
    sender: MockBoard,
    sender_port: tuple[str, int],
    receiver: MockBoard,
    receiver_port: tuple[str, int],
    jitter: JitterModel = JitterModel(),
    seed: int = 0,
) -> MockWire:
    """One wire from ``sender``'s transmitter of a port to ``receiver``'s receiver of a port."""
    w = MockWire(sender.tx_pin(*sender_port), receiver.rx_pin(*receiver_port), jitter=jitter, seed=seed)
    sender.wires.append(w)
    return w


def connect(
    child: MockBoard, parent_port: int, parent: MockBoard, leaf: int, jitter: JitterModel = JitterModel(), seed: int = 0
) -> tuple[MockWire, MockWire]:
    """Plug ``child``'s parent port into ``parent``'s leaf port: two wires, one each way."""
    up = plug(child, ("parent", parent_port), parent, ("leaf", leaf), jitter, seed)
    down = plug(parent, ("leaf", leaf), child, ("parent", parent_port), jitter, seed + 1)
    return up, down


def disconnect(wires: Sequence[MockWire]) -> None:
    """Unplug wires made by :func:`plug` or :func:`connect`."""
    for w in wires:
        w.unplug()


class MockPerson:
    """A simulated person at a simulated board, for ``vmcbraid node selftest --mock``.

    Tilting an arm turns the mock environment's ``theta`` of that leaf by ``degrees``;
    watching an LED counts the changes of the LED pin over ``watch`` seconds, as an eye
    would. ``log`` receives what is asked and done (e.g. ``print`` to stderr).
    """

    def __init__(
        self, mock: MockBoard, log: Callable[[str], None] | None = None, degrees: float = 50.0, watch: float = 0.8
    ) -> None:
        self.mock = mock
        self.log = log or (lambda text: None)
        self.degrees = degrees
        self.watch = watch
        self._saved: dict[int, float] = {}

    def tilt(self, leaf: int, text: str) -> bool:
        env = self.mock.environment
        self._saved[leaf] = env.theta[leaf - 1]
        env.theta[leaf - 1] = min(180.0, env.theta[leaf - 1] + self.degrees)
        self.log(f"{text}\n  (mock: the simulated arm of leaf {leaf} tilts by {self.degrees:.0f} degrees)")
        return True

    def untilt(self, leaf: int, text: str) -> bool:
        if leaf in self._saved:
            self.mock.environment.theta[leaf - 1] = self._saved.pop(leaf)
        self.log(f"{text}\n  (mock: it is put back)")
        return True

    def sees_blinking(self, leaf: int, text: str) -> bool | None:
        pin = self.mock.factory.pin(self.mock.wiring.leaves[leaf - 1].led)
        pin.clear_states()
        time.sleep(self.watch)
        changes = len(pin.states) - 1
        seen = changes >= 2
        self.log(
            f"{text}\n  (mock: the LED pin changed {changes} times in {self.watch:g} s: {'yes' if seen else 'no'})"
        )
        return seen
