"""The self-test of a module's board (``vmcbraid node selftest``): a line per part.

It runs on an opened :class:`~vmcbraid.hardware.board.Board` (the real one, or the simulated
one of :func:`vmcbraid.hardware.mock.open_mock_board`) and checks, with the very classes the
node uses:

* the **MCP3008** answers on its SPI bus, and every photoresistor channel reads within the
  physical range: not stuck at 0 or 1023 (shorted, or its divider open), not floating (an
  open input reads the charge the previous conversion left, and drifts);
* both **LIS3DH** answer ``WHO_AM_I`` (0x33) at their addresses and read about 1 g at rest;
  a missing one is looked for at the other address (a jumper set wrong); with a person at
  hand, tilting leaf 1's arm tells which LIS3DH is on which arm (swapped addresses);
* each **LED** pin drives high and low (read back), and the person confirms it blinks;
* each **PWM transmitter** pin drives high and low (PWM stopped for the moment, read back);
* with a **loop-back cable** between a leaf plug and a parent plug, each receiver on it
  decodes a sweep of values within the decoder's documented accuracy (docs/performance.md:
  the edge decoder within ±0.01, the paper's within ±0.1).

A failing part is a result (``status = "FAIL"`` and a ``fault`` code), never an exception;
:attr:`SelftestResult.passed` says whether every line passed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from .interfaces import SensorError
from .pinout import physical_pin
from .tilt import LIS3DH_ID, WHO_AM_I
from .wiring import LIS3DH_ADDRESSES, Wiring

SELFTEST_FORMAT = "vmcbraid.selftest"
SELFTEST_VERSION = 1
OK, FAIL, SKIP = "ok", "FAIL", "skip"

ADC_ROUNDS = 16
"""Conversions per channel, round robin over all channels."""
SHORT_LOW = 2 / 1023
"""A channel that never reads above this is shorted to GND (or its photoresistor is open)."""
SHORT_HIGH = 1021 / 1023
"""A channel that never reads below this is shorted to VREF (or its resistor to GND is open)."""
FLOAT_SPREAD = 0.08
"""A channel whose readings spread more than this, or move this much with the channel read
before it, is floating (an open input)."""
G_RANGE = (0.85, 1.15)
"""At rest a LIS3DH reads 1 g; outside this range (g) it is not at rest or broken."""
TILT_SEEN_DEG = 15.0
"""An arm tilted by the person moves its LIS3DH's reading by at least this many degrees."""
LOOPBACK_TOLERANCE = {"edge": 0.01, "paper": 0.1}
"""Largest accepted loop-back error per decoder (value units), from docs/performance.md: the
edge decoder settles within ±0.01 in 0.1 s; the paper's decoder, whose precision depends on
how fast its thread samples, was measured with errors up to 0.08."""
LOOPBACK_SETTLE = {"edge": 1.5, "paper": 30.0}
"""Seconds a receiver may take to reach a new value (the paper's decoder refills a queue of
5000 samples: 11 s at the 460 samples/s seen on a Pi)."""
SWEEP = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Values sent over a loop-back cable. Their duties (0.2 + 0.8·v) are whole percents, which
gpiozero's lgpio pins carry exactly (other values arrive rounded to the nearest percent by
the transmitter, within 0.00625)."""
SIGNATURE = {("parent", 1): 0.1, ("parent", 2): 0.3, ("parent", 3): 0.5, ("leaf", 1): 0.7, ("leaf", 2): 0.9}
"""A value per transmitter, far enough apart to tell which one a receiver hears."""

FAULTS = {
    "adc-error": "the MCP3008 cannot be opened or read at all",
    "adc-no-answer": "every conversion reads 0 (or 1023): the MCP3008 does not answer on its SPI bus",
    "channel-shorted-low": "a photoresistor channel reads 0: shorted to GND, or its photoresistor is open",
    "channel-shorted-high": "a photoresistor channel reads 1023: shorted to 3V3, or its resistor to GND is open",
    "channel-floating": "a photoresistor channel is an open input: it drifts, or follows the channel read before it",
    "accel-missing": "no LIS3DH answers at the leaf's address",
    "accel-wrong-address": "the leaf's LIS3DH answers at another address than the wiring file's",
    "accel-wrong-chip": "the device at the address is not a LIS3DH (WHO_AM_I is not 0x33)",
    "accel-read-error": "the LIS3DH answers WHO_AM_I but cannot be set up or read",
    "accel-not-1g": "the LIS3DH does not read about 1 g at rest",
    "accel-swapped": "tilting leaf 1's arm moved leaf 2's LIS3DH: the two addresses are swapped",
    "accel-tilt-not-seen": "tilting leaf 1's arm moved neither LIS3DH",
    "pin-stuck": "an output pin (LED or link transmitter) does not follow when driven high and low",
    "led-not-seen": "the LED pin drives, but the person did not see the LED blink",
    "rx-no-signal": "a receiver hears nothing although the cable's other end hears this plug",
    "rx-unknown-signal": "a receiver decodes a value that no transmitter of this board sends",
    "rx-inaccurate": "a receiver on the loop-back cable decodes the sweep outside the decoder's accuracy",
    "no-loopback": "no receiver hears any transmitter: no loop-back cable is plugged in",
}
"""Every ``fault`` code a check can give, with what it means (docs/build.md explains each)."""


@dataclass
class Check:
    """One line of the self-test.

    Attributes:
        part: what was tested (``MCP3008``, ``light leaf 1 sensor 2``, ``LIS3DH leaf 1``,
            ``LED leaf 1``, ``tx parent 1``, ``rx leaf 2``, ``loop-back cable``).
        where: the bus and address, channel or pin.
        status: ``ok``, ``FAIL`` or ``skip``.
        detail: what was seen, and for a failure what it means and what to do.
        fault: a short code of the failure (``adc-no-answer``, ``channel-floating``,
            ``accel-swapped``, ``pin-stuck``, ``no-loopback`` ...), None when ok.
        values: the measurements.
    """

    part: str
    where: str
    status: str
    detail: str
    fault: str | None = None
    values: dict[str, Any] = field(default_factory=dict)


@dataclass
class SelftestResult:
    """All lines of one self-test run."""

    checks: list[Check]
    board: str
    wiring: str
    mock: bool = False
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return all(c.status != FAIL for c in self.checks)

    def failures(self) -> list[Check]:
        return [c for c in self.checks if c.status == FAIL]

    def to_json(self) -> dict[str, Any]:
        """The result as a JSON-ready dict (``format = "vmcbraid.selftest"``)."""
        return {
            "format": SELFTEST_FORMAT,
            "version": SELFTEST_VERSION,
            "board": self.board,
            "wiring": self.wiring,
            "mock": self.mock,
            "passed": self.passed,
            "seconds": round(self.seconds, 2),
            "failed": [c.part for c in self.failures()],
            "checks": [asdict(c) for c in self.checks],
        }

    def table(self) -> str:
        """The result as a text table, a line per part, then a one-line verdict."""
        pw = max(len(c.part) for c in self.checks)
        ww = max(len(c.where) for c in self.checks)
        lines = [f"{'part':<{pw}}  {'where':<{ww}}  {'result':<6}  detail", "-" * (pw + ww + 24)]
        for c in self.checks:
            lines.append(f"{c.part:<{pw}}  {c.where:<{ww}}  {c.status:<6}  {c.detail}")
        fails = self.failures()
        skipped = sum(c.status == SKIP for c in self.checks)
        verdict = (
            "PASS"
            if not fails
            else f"FAIL: {len(fails)} of {len(self.checks)} lines ({', '.join(c.part for c in fails)})"
        )
        lines += [
            "",
            f"self-test of board {self.board}{' (mock)' if self.mock else ''}: {verdict}"
            + (f"; {skipped} skipped" if skipped else "")
            + f"  [{self.seconds:.1f} s]",
        ]
        return "\n".join(lines) + "\n"


class Person(Protocol):
    """Someone at the module who can tilt an arm and watch an LED (or a simulation of one)."""

    def tilt(self, leaf: int, text: str) -> bool:
        """Ask for leaf ``leaf``'s arm to be tilted and held; False when there is no answer."""
        ...

    def untilt(self, leaf: int, text: str) -> bool:
        """Ask for the arm to be put back."""
        ...

    def sees_blinking(self, leaf: int, text: str) -> bool | None:
        """Ask whether leaf ``leaf``'s LED blinks; None when there is no answer."""
        ...


def _pin(bcm: int) -> str:
    return f"GPIO{bcm} (pin {physical_pin(bcm)})"


def _angle(a: Sequence[float], b: Sequence[float]) -> float:
    na = math.sqrt(sum(x * x for x in a))
    nb = math.sqrt(sum(x * x for x in b))
    if na == 0 or nb == 0:
        return 0.0
    c = sum(x * y for x, y in zip(a, b)) / (na * nb)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


class Selftest:
    """Runs the checks on an opened board.

    Args:
        board: the opened :class:`~vmcbraid.hardware.board.Board`.
        wiring: its wiring.
        person: who answers the questions (None: ``--no-ask``, nothing is asked).
        loopback: False skips the receivers (no loop-back cable at hand).
        mock: the board is simulated (shown in the result).
        notes: problems found while opening the board (``Board.problems`` and the like).
        sleep: the wait function (tests may speed it up).
    """

    def __init__(
        self,
        board: Any,
        wiring: Wiring,
        person: Person | None = None,
        loopback: bool = True,
        mock: bool = False,
        notes: Sequence[str] = (),
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.board = board
        self.wiring = wiring
        self.person = person
        self.loopback = loopback
        self.mock = mock
        self.notes = list(notes)
        self.sleep = sleep
        self.checks: list[Check] = []

    def run(self) -> SelftestResult:
        t0 = time.monotonic()
        self.check_adc()
        accel_ok = self.check_accels()
        if accel_ok:
            self.check_accel_order()
        self.check_leds()
        tx_ok = self.check_transmitters()
        self.check_loopback(tx_ok)
        return SelftestResult(self.checks, self.wiring.board, self.wiring.source, self.mock, time.monotonic() - t0)

    def add(self, part: str, where: str, status: str, detail: str, fault: str | None = None, **values: Any) -> Check:
        assert fault is None or fault in FAULTS, fault
        c = Check(part, where, status, detail, fault, values)
        self.checks.append(c)
        return c

    # -- MCP3008 and photoresistors ------------------------------------------------------
    def check_adc(self) -> None:
        w = self.wiring
        where = f"SPI{w.spi_port} CE{w.spi_device}"
        sensors = [(i, k, c) for i, lf in enumerate(w.leaves) for k, c in enumerate(lf.light_channels)]
        samples: dict[tuple[int, int], list[float]] = {(i, k): [] for i, k, _ in sensors}
        try:
            for _ in range(ADC_ROUNDS):
                for i, k, _c in sensors:  # round robin: each conversion follows another channel's
                    samples[(i, k)].append(self.board.light[i].read_sensor(k))
        except SensorError as exc:
            self.add("MCP3008", where, FAIL, f"cannot read: {exc}", "adc-error")
            for i, k, c in sensors:
                self.add(
                    f"light leaf {i + 1} sensor {k + 1}",
                    f"MCP3008 CH{c}",
                    SKIP,
                    "not tested (the MCP3008 cannot be read)",
                )
            return
        every = [v for vals in samples.values() for v in vals]
        spi_note = "".join(f"; {n}" for n in self.notes if "SPI" in n)
        if max(every) <= 0.0 or min(every) >= 1.0:
            level = "0 (DOUT stays low)" if max(every) <= 0.0 else "1023 (DOUT stays high)"
            self.add(
                "MCP3008",
                where,
                FAIL,
                f"does not answer: every conversion of every channel reads {level}; check its power (VDD, VREF to 3V3, "
                f"AGND, DGND to GND), its four SPI wires (vmcbraid node pinout) and that SPI is enabled (ls /dev/spidev{w.spi_port}.{w.spi_device})"
                + spi_note,
                "adc-no-answer",
            )
            for i, k, c in sensors:
                self.add(
                    f"light leaf {i + 1} sensor {k + 1}",
                    f"MCP3008 CH{c}",
                    SKIP,
                    "not tested (the MCP3008 does not answer)",
                )
            return
        self.add(
            "MCP3008",
            where,
            OK,
            f"answers: {len(sensors)} channels read {min(every) * 1023:.0f}..{max(every) * 1023:.0f} of 1023"
            + spi_note,
            conversions=len(every),
        )
        means = {key: sum(v) / len(v) for key, v in samples.items()}
        for i, k, c in sensors:
            vals = samples[(i, k)]
            part, at = f"light leaf {i + 1} sensor {k + 1}", f"MCP3008 CH{c}"
            lo, hi = min(vals), max(vals)
            stats = {"min": round(lo, 4), "max": round(hi, 4), "mean": round(means[(i, k)], 4)}
            if hi <= SHORT_LOW:
                self.add(
                    part,
                    at,
                    FAIL,
                    f"reads {hi * 1023:.0f}: shorted to GND, or its photoresistor is open or missing",
                    "channel-shorted-low",
                    **stats,
                )
                continue
            if lo >= SHORT_HIGH:
                self.add(
                    part,
                    at,
                    FAIL,
                    f"reads {lo * 1023:.0f}: shorted to 3V3, or its resistor to GND is open or missing",
                    "channel-shorted-high",
                    **stats,
                )
                continue
            follows = self._follows_previous(i, k, means)
            stats["follows_previous"] = round(follows, 4)
            if hi - lo > FLOAT_SPREAD or follows > FLOAT_SPREAD:
                why = (
                    f"moves by {follows:.2f} with the channel read before it"
                    if follows > FLOAT_SPREAD
                    else f"spreads over {lo:.2f}..{hi:.2f} in {len(vals)} conversions"
                )
                self.add(
                    part,
                    at,
                    FAIL,
                    f"floating: {why}; an open input (a broken joint, the divider not connected)",
                    "channel-floating",
                    **stats,
                )
                continue
            self.add(part, at, OK, f"{means[(i, k)]:.3f} ({lo:.3f}..{hi:.3f})", None, **stats)

    def _follows_previous(self, leaf: int, k: int, means: dict[tuple[int, int], float]) -> float:
        """How much sensor (leaf, k) reads higher after the brightest other channel than
        after the darkest one: an open input keeps the charge of the previous conversion."""
        others = sorted((m, key) for key, m in means.items() if key != (leaf, k))
        if len(others) < 2 or others[-1][0] - others[0][0] < 2 * FLOAT_SPREAD:
            return 0.0
        (_, dark), (_, bright) = others[0], others[-1]
        after_dark, after_bright = [], []
        for _ in range(4):
            self.board.light[dark[0]].read_sensor(dark[1])
            after_dark.append(self.board.light[leaf].read_sensor(k))
            self.board.light[bright[0]].read_sensor(bright[1])
            after_bright.append(self.board.light[leaf].read_sensor(k))
        return abs(sum(after_bright) - sum(after_dark)) / 4

    # -- LIS3DH --------------------------------------------------------------------------
    def check_accels(self) -> bool:
        w = self.wiring
        ok = True
        self._rest: list[tuple[float, float, float] | None] = []
        for i, lf in enumerate(w.leaves):
            part, where = f"LIS3DH leaf {i + 1}", f"I2C{w.i2c_bus} 0x{lf.accel_address:02x}"
            tilt = self.board.tilt[i]
            who = self._who_am_i(tilt.bus, lf.accel_address)
            if not isinstance(who, int):
                ok = False
                self._rest.append(None)
                found = []
                for addr in LIS3DH_ADDRESSES:
                    if addr != lf.accel_address and self._who_am_i(tilt.bus, addr) == LIS3DH_ID:
                        found.append(addr)
                if found:
                    others = [j for j, o in enumerate(w.leaves) if o.accel_address == found[0] and j != i]
                    level = "GND" if lf.accel_address == 0x18 else "3V3"
                    fix = f"leaf {i + 1}'s SDO/SA0 goes to {level} (0x{lf.accel_address:02x})"
                    if others:
                        self.add(
                            part,
                            where,
                            FAIL,
                            f"no LIS3DH at 0x{lf.accel_address:02x} ({who}); 0x{found[0]:02x} answers, leaf {others[0] + 1}'s address: "
                            f"leaf {i + 1}'s LIS3DH is missing or its cable (SDA, SCL, VIN, GND) is off, or its address jumper "
                            f"is at 0x{found[0]:02x} like leaf {others[0] + 1}'s ({fix})",
                            "accel-missing",
                            found=[f"0x{a:02x}" for a in found],
                        )
                    else:
                        self.add(
                            part,
                            where,
                            FAIL,
                            f"no LIS3DH at 0x{lf.accel_address:02x} ({who}), but one answers at "
                            f"0x{found[0]:02x}: its address jumper is set wrong ({fix}), or set accel_address in the wiring file",
                            "accel-wrong-address",
                            found=[f"0x{a:02x}" for a in found],
                        )
                else:
                    self.add(
                        part,
                        where,
                        FAIL,
                        f"no LIS3DH answers ({who}); check its cable (SDA, SCL, VIN, GND), that I2C is enabled "
                        f"(ls /dev/i2c-{w.i2c_bus}) and i2cdetect -y {w.i2c_bus}",
                        "accel-missing",
                    )
                continue
            if who != LIS3DH_ID:
                ok = False
                self._rest.append(None)
                self.add(
                    part,
                    where,
                    FAIL,
                    f"the device answers WHO_AM_I = 0x{who:02x}, expected 0x{LIS3DH_ID:02x}: not a LIS3DH",
                    "accel-wrong-chip",
                    who_am_i=who,
                )
                continue
            try:
                tilt.setup()
                accel = tilt.read_accel()
            except SensorError as exc:
                ok = False
                self._rest.append(None)
                self.add(part, where, FAIL, f"answers WHO_AM_I but cannot be read: {exc.message}", "accel-read-error")
                continue
            g = math.sqrt(sum(a * a for a in accel))
            vec = {"x": round(accel[0], 3), "y": round(accel[1], 3), "z": round(accel[2], 3), "g": round(g, 3)}
            if not G_RANGE[0] <= g <= G_RANGE[1]:
                ok = False
                self._rest.append(None)
                self.add(
                    part,
                    where,
                    FAIL,
                    f"WHO_AM_I 0x33, but reads {g:.2f} g, expected about 1 g at rest (keep the module still; "
                    f"else the sensor is broken)",
                    "accel-not-1g",
                    **vec,
                )
                continue
            self._rest.append(accel)
            theta = _angle(accel, lf.axis)
            note = "" if self.person is not None else "; which arm: not checked (--no-ask)"
            self.add(part, where, OK, f"WHO_AM_I 0x33, {g:.2f} g, arm {theta:.0f}° from upright{note}", **vec)
        return ok

    @staticmethod
    def _who_am_i(bus: Any, address: int) -> int | str:
        try:
            return int(bus.read_byte_data(address, WHO_AM_I))
        except OSError as exc:
            return f"no answer: {exc.strerror or exc}"

    def check_accel_order(self) -> None:
        """With a person: tilt leaf 1's arm; the LIS3DH that moves must be leaf 1's."""
        if self.person is None:
            return
        w = self.wiring
        rest = [r for r in self._rest if r is not None]
        if len(rest) != len(w.leaves):  # a leaf without a reading at rest: nothing to compare with
            return
        led = self.board.leds[0]
        led.device.on()  # shows which arm is leaf 1
        try:
            answered = self.person.tilt(
                1, "Tilt the arm of leaf 1 (plug 1, its LED is lit now) by about 45 degrees and hold it there"
            )
            after = [self.board.tilt[i].read_accel() for i in range(len(w.leaves))]
        finally:
            led.device.off()
        moved = [_angle(rest[i], after[i]) for i in range(len(w.leaves))]
        checks = [c for c in self.checks if c.part.startswith("LIS3DH leaf")]
        if answered:
            self.person.untilt(1, "Put the arm of leaf 1 back")
        if not answered:
            for c in checks:
                c.detail += "; which arm: not checked (no answer)"
            return
        for c, m in zip(checks, moved):
            c.values["moved_deg"] = round(m, 1)
        a1, a2 = (f"0x{lf.accel_address:02x}" for lf in w.leaves)
        if moved[0] >= TILT_SEEN_DEG and moved[0] > moved[1]:
            checks[0].detail += f"; on leaf 1's arm (it moved {moved[0]:.0f}° when that arm was tilted)"
            for c, m in zip(checks[1:], moved[1:]):
                c.detail += f"; not on leaf 1's arm (it moved {m:.0f}° when that arm was tilted)"
        elif moved[1] >= TILT_SEEN_DEG:
            for c in checks:
                c.status, c.fault = FAIL, "accel-swapped"
                c.detail = (
                    f"swapped: tilting leaf 1's arm moved the LIS3DH at {a2} (leaf 2's) by {moved[1]:.0f}° and {a1} by "
                    f"{moved[0]:.0f}°; swap the two address jumpers, or the accel_address of the two [[leaf]] tables"
                )
        else:
            for c in checks:
                c.status, c.fault = FAIL, "accel-tilt-not-seen"
                c.detail += f"; tilting leaf 1's arm moved neither LIS3DH by {TILT_SEEN_DEG:.0f}° ({moved[0]:.0f}°, {moved[1]:.0f}°): is it fixed to its arm?"

    # -- LEDs ----------------------------------------------------------------------------
    def check_leds(self) -> None:
        for i, lf in enumerate(self.wiring.leaves):
            part, where = f"LED leaf {i + 1}", _pin(lf.led)
            dev = self.board.leds[i].device
            stuck = self._drive_and_read(dev.pin)
            if stuck is not None:
                dev.off()
                self.add(part, where, FAIL, stuck + " (shorted?); the LED cannot light", "pin-stuck")
                continue
            if self.person is None:
                dev.off()
                self.add(part, where, OK, "the pin drives high and low (blinking not watched: --no-ask)")
                continue
            dev.blink(on_time=0.25, off_time=0.25, background=True)
            try:
                seen = self.person.sees_blinking(
                    i + 1, f"Does the LED of leaf {i + 1} (plug {i + 1}) blink, twice a second?"
                )
            finally:
                dev.off()
            if seen is None:
                self.add(part, where, OK, "the pin drives high and low (blinking: no answer)")
            elif seen:
                self.add(part, where, OK, "the pin drives high and low; blinking seen")
            else:
                self.add(
                    part,
                    where,
                    FAIL,
                    "the pin drives high and low but the LED was not seen blinking: check its polarity "
                    "(anode to the resistor), the resistor and the solder joints",
                    "led-not-seen",
                )

    @staticmethod
    def _drive_and_read(pin: Any) -> str | None:
        """Drive an output pin high, then low, reading it back each time; None if it follows."""
        pin.state = 1
        high = bool(pin.state)
        pin.state = 0
        low = bool(pin.state)
        if high and not low:
            return None
        if not high and not low:
            return "stuck low: driven high it reads low"
        if high and low:
            return "stuck high: driven low it reads high"
        return "inverted: it reads the opposite of what it is driven to"

    # -- transmitters ----------------------------------------------------------------------
    def _ports(self) -> list[tuple[str, int, Any, Any]]:
        w = self.wiring
        out = [("parent", p, port, self.board.parent_links[p - 1]) for p, port in enumerate(w.parents, 1)]
        out += [("leaf", i, lf.port, self.board.leaf_links[i - 1]) for i, lf in enumerate(w.leaves, 1)]
        return out

    def check_transmitters(self) -> dict[tuple[str, int], bool]:
        ok = {}
        for kind, n, port, link in self._ports():
            dev = link.tx.device
            pin = dev.pin
            freq, duty = pin.frequency, dev.value
            pin.frequency = None  # PWM off for a moment: the pin as a plain output, read back
            try:
                stuck = self._drive_and_read(pin)
            finally:
                pin.frequency = freq
                dev.value = duty
            ok[(kind, n)] = stuck is None
            if stuck is None:
                self.add(f"tx {kind} {n}", _pin(port.tx), OK, "the pin drives high and low")
            else:
                self.add(
                    f"tx {kind} {n}",
                    _pin(port.tx),
                    FAIL,
                    stuck + " (shorted to GND or 3V3?); this plug cannot send",
                    "pin-stuck",
                )
        return ok

    # -- receivers over a loop-back cable ------------------------------------------------------
    def check_loopback(self, tx_ok: dict[tuple[str, int], bool]) -> None:
        ports = self._ports()
        if not self.loopback:
            for kind, n, port, _link in ports:
                self.add(f"rx {kind} {n}", _pin(port.rx), SKIP, "not tested (--no-loopback)")
            return
        for kind, n, _port, link in ports:
            link.send(SIGNATURE[(kind, n)])
        heard = self._who_hears_whom(ports)
        pairs = {rx: tx for rx, tx in heard.items() if tx is not None and not isinstance(tx, float)}
        if pairs:
            errors = self._sweep(ports, pairs)
        for kind, n, port, _link in ports:
            part, where = f"rx {kind} {n}", _pin(port.rx)
            got = heard.get((kind, n))
            partner = next((rx for rx, tx in pairs.items() if tx == (kind, n)), None)  # who hears this plug's tx
            if got is None and partner is not None and partner != (kind, n):
                # the cable is in (the other end hears this plug), but nothing comes back
                bad_tx = not tx_ok.get(partner, True)
                self.add(
                    part,
                    where,
                    FAIL,
                    f"hears nothing, although rx {partner[0]} {partner[1]} hears this plug's tx over the cable: "
                    + (
                        f"tx {partner[0]} {partner[1]} cannot send (see its line)"
                        if bad_tx
                        else f"this receiver's pin, or the cable's wire from tx {partner[0]} {partner[1]}, is broken"
                    ),
                    "rx-no-signal",
                )
            elif got is None:
                self.add(part, where, SKIP, "no cable on this plug")
            elif isinstance(got, float):
                self.add(
                    part,
                    where,
                    FAIL,
                    f"receives {got:.3f}, which no transmitter of this board sends: unplug the cable to "
                    "another module; a steady 1.000 is a line shorted to 3V3",
                    "rx-unknown-signal",
                    value=round(got, 4),
                )
            else:
                tol = LOOPBACK_TOLERANCE[port.decoder]
                err, worst = errors[(kind, n)]
                src = f"{got[0]} {got[1]}"
                vals = {
                    "from": f"tx {src}",
                    "max_error": None if err is None else round(err, 5),
                    "tolerance": tol,
                    "decoder": port.decoder,
                }
                if err is None:
                    self.add(
                        part,
                        where,
                        FAIL,
                        f"hears tx {src} over the cable, but never settles to {worst:.2f} within "
                        f"{LOOPBACK_SETTLE[port.decoder]:.0f} s",
                        "rx-inaccurate",
                        **vals,
                    )
                elif err <= tol:
                    self.add(
                        part,
                        where,
                        OK,
                        f"from tx {src} over the cable: {len(SWEEP)} values, largest error {err:.4f} "
                        f"(limit {tol:g}, {port.decoder} decoder)",
                        **vals,
                    )
                else:
                    self.add(
                        part,
                        where,
                        FAIL,
                        f"from tx {src} over the cable: largest error {err:.4f} at {worst:.2f}, above the "
                        f"{port.decoder} decoder's {tol:g}: a bad contact, or a noisy line",
                        "rx-inaccurate",
                        **vals,
                    )
        cables = sorted({tuple(sorted([f"{k} {n}", f"{t[0]} {t[1]}"])) for (k, n), t in pairs.items()})
        if cables:
            self.add(
                "loop-back cable", ", ".join(" <-> ".join(c) for c in cables), OK, f"{len(pairs)} receivers tested"
            )
        else:
            stuck = [f"tx {k} {n}" for (k, n), good in tx_ok.items() if not good]
            self.add(
                "loop-back cable",
                "-",
                FAIL,
                "no loop-back cable found: plug a cable between a leaf plug and a parent plug to test the receivers "
                "(or --no-loopback to skip them)" + (f"; {', '.join(stuck)} cannot send" if stuck else ""),
                "no-loopback",
            )
        for _kind, _n, _port, link in ports:
            link.send(0.0)

    def _who_hears_whom(
        self, ports: list[tuple[str, int, Any, Any]]
    ) -> dict[tuple[str, int], tuple[str, int] | float | None]:
        """Per receiver, the transmitter whose signature value it decodes (or the value, or None).

        Receivers are read for at least a third of the slowest decoder's settling time, and
        on while one of them decodes a value that matches no transmitter (still settling).
        """
        slowest = max(LOOPBACK_SETTLE[p.decoder] for _k, _n, p, _l in ports)
        start = time.monotonic()
        out: dict[tuple[str, int], tuple[str, int] | float | None] = {}
        while True:
            self.sleep(0.1)
            for kind, n, _port, link in ports:
                v = link.receive()
                match: tuple[str, int] | None = None
                if v is not None:
                    match = min(SIGNATURE, key=lambda key: abs(SIGNATURE[key] - v))
                    if abs(SIGNATURE[match] - v) > 0.09:  # half the spacing of the signatures
                        match = None
                out[(kind, n)] = match if match is not None else v
            elapsed = time.monotonic() - start
            if elapsed >= slowest / 3 and not any(isinstance(x, float) for x in out.values()):
                return out
            if elapsed >= slowest:
                return out

    def _sweep(
        self, ports: list[tuple[str, int, Any, Any]], pairs: dict[tuple[str, int], Any]
    ) -> dict[tuple[str, int], tuple[float | None, float]]:
        """Send each sweep value on every transmitter that a receiver hears; per receiver the
        largest error after settling (the median of 5 readings per value; None: it never
        settled) and the value where it was."""
        links = {(k, n): (port, link) for k, n, port, link in ports}
        worst: dict[tuple[str, int], tuple[float | None, float]] = {rx: (0.0, SWEEP[0]) for rx in pairs}
        for value in SWEEP:
            for tx in set(pairs.values()):
                links[tx][1].send(value)
            for rx in pairs:
                port, link = links[rx]
                tol = LOOPBACK_TOLERANCE[port.decoder]
                end = time.monotonic() + LOOPBACK_SETTLE[port.decoder]
                v = link.receive()
                # settled: within half the tolerance (the paper's decoder first averages
                # old samples with new ones), or the time is up and it is measured as it is
                while (v is None or abs(v - value) > tol / 2) and time.monotonic() < end:
                    self.sleep(0.02)
                    v = link.receive()
                if v is None or abs(v - value) > 4 * tol:
                    if worst[rx][0] is not None:
                        worst[rx] = (None, value)
                    continue
                errs = []
                for _ in range(5):
                    self.sleep(0.02)
                    r = link.receive()
                    errs.append(1.0 if r is None else abs(r - value))
                # the median of 5 readings: one stale reading (the decoder's callbacks late on
                # a busy CPU) is not a fault of the wiring, a bad contact shows in most of them
                err = sorted(errs)[len(errs) // 2]
                before = worst[rx][0]
                if before is not None and err > before:
                    worst[rx] = (err, value)
        return worst


def run_selftest(
    board: Any,
    wiring: Wiring,
    person: Person | None = None,
    loopback: bool = True,
    mock: bool = False,
    notes: Sequence[str] = (),
) -> SelftestResult:
    """Run every check on ``board`` (see :class:`Selftest`)."""
    return Selftest(board, wiring, person=person, loopback=loopback, mock=mock, notes=notes).run()
