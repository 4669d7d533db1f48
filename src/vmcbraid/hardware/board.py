"""A module's whole board built from its wiring: 5 links, 2 × (light, tilt, LED, button)."""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field
from typing import Any

from gpiozero import Button

from .interfaces import Led, LightSensor, SensorError, TiltSensor, ValueLink
from .led import BlinkLed
from .light import Mcp3008Light
from .links import EdgeReceiver, PaperReceiver, PwmLink, PwmTransmitter
from .tilt import Lis3dhTilt
from .wiring import PortWiring, Wiring


@dataclass
class Board:
    """The hardware of one module.

    Attributes:
        parent_links: links of parent ports 1..3.
        leaf_links: links of leaf ports 1..2 (to the child modules).
        light, tilt, leds: per leaf.
        buttons: per leaf, the gpiozero ``Button`` or None.
        problems: what could not be set up (e.g. a missing accelerometer); the node logs
            them and uses the sensors' last good values.
    """

    parent_links: list[ValueLink]
    leaf_links: list[ValueLink]
    light: list[LightSensor]
    tilt: list[TiltSensor]
    leds: list[Led]
    buttons: list[Any] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    _pressed: list[str] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def take_button_events(self) -> list[str]:
        """Button presses since the last call, as events ``button leaf N``."""
        with self._lock:
            out, self._pressed[:] = list(self._pressed), []
        return out

    def _press(self, leaf: int) -> None:
        with self._lock:
            self._pressed.append(f"button leaf {leaf}")

    def close(self) -> None:
        for group in (self.parent_links, self.leaf_links, self.light, self.tilt, self.leds):
            for part in group:
                with contextlib.suppress(Exception):
                    part.close()
        for b in self.buttons:
            if b is not None:
                b.close()


def open_link(port: PortWiring, wiring: Wiring, pin_factory: Any = None) -> PwmLink:
    """The transmitter and receiver of one port, with the port's decoder."""
    tx = PwmTransmitter(port.tx, frequency=wiring.frequency, pin_factory=pin_factory)
    try:
        rx: PaperReceiver | EdgeReceiver
        if port.decoder == "paper":
            c = wiring.paper
            rx = PaperReceiver(
                port.rx,
                queue_len=c.queue_len,
                threshold=c.threshold,
                sample_wait=c.sample_wait,
                pin_factory=pin_factory,
            )
        else:
            e = wiring.edge
            rx = EdgeReceiver(
                port.rx,
                frequency=wiring.frequency,
                window=e.window,
                max_window=e.max_window,
                change_z=e.change_z,
                timeout_periods=e.timeout_periods,
                period_tolerance=e.period_tolerance,
                threshold=e.threshold,
                pin_factory=pin_factory,
            )
    except BaseException:
        tx.close()
        raise
    return PwmLink(tx, rx)


def open_board(wiring: Wiring, pin_factory: Any = None, i2c_bus: Any = None) -> Board:
    """Open every device of the board described by ``wiring``.

    Args:
        wiring: the parsed wiring file.
        pin_factory: gpiozero pin factory (None: gpiozero's default, chosen by
            ``GPIOZERO_PIN_FACTORY``; lgpio on Raspberry Pi OS Bookworm).
        i2c_bus: an smbus2-like bus object; None opens ``smbus2.SMBus(wiring.i2c_bus)``.

    A missing accelerometer or I2C bus is not fatal: it is listed in ``Board.problems`` and
    its reads fail until it answers. Pin conflicts or a pin factory that cannot drive the
    pins raise.
    """
    problems: list[str] = []
    if i2c_bus is None:
        try:
            # smbus2 (the pi extra) only on a real I2C bus
            import smbus2

            i2c_bus = smbus2.SMBus(wiring.i2c_bus)
        except (OSError, ImportError) as exc:
            problems.append(
                f"I2C bus {wiring.i2c_bus}: cannot open /dev/i2c-{wiring.i2c_bus} ({exc}); enable I2C with raspi-config"
            )
            i2c_bus = _AbsentBus(wiring.i2c_bus)
    opened: list[Any] = []
    try:
        parent_links: list[ValueLink] = []
        for port in wiring.parents:
            parent_links.append(open_link(port, wiring, pin_factory))
            opened.append(parent_links[-1])
        leaf_links: list[ValueLink] = []
        light: list[LightSensor] = []
        tilt: list[TiltSensor] = []
        leds: list[Led] = []
        buttons: list[Any] = []  # gpiozero Buttons (untyped), None where a leaf has none
        board = Board(parent_links, leaf_links, light, tilt, leds, buttons, problems)
        for i, lw in enumerate(wiring.leaves, 1):
            leaf_links.append(open_link(lw.port, wiring, pin_factory))
            opened.append(leaf_links[-1])
            light.append(
                Mcp3008Light(
                    i,
                    lw.light_channels,
                    lw.dark,
                    lw.bright,
                    wiring.light_samples,
                    wiring.spi_port,
                    wiring.spi_device,
                    pin_factory,
                )
            )
            opened.append(light[-1])
            t = Lis3dhTilt(
                i,
                i2c_bus,
                wiring.i2c_bus,
                lw.accel_address,
                lw.axis,
                wiring.accel_samples,
                wiring.accel_range_g,
                wiring.accel_rate_hz,
                strict=False,
            )
            if t.problem:
                problems.append(t.problem)
            tilt.append(t)
            leds.append(BlinkLed(lw.led, pin_factory=pin_factory))
            opened.append(leds[-1])
            if lw.button is not None:
                b = Button(lw.button, pull_up=True, pin_factory=pin_factory)
                b.when_pressed = (lambda leaf: lambda: board._press(leaf))(i)
                buttons.append(b)
                opened.append(b)
            else:
                buttons.append(None)
        return board
    except BaseException:
        for part in reversed(opened):
            with contextlib.suppress(Exception):
                part.close()
        raise


class _AbsentBus:
    """Stands for an I2C bus that could not be opened: every access fails like a missing device."""

    def __init__(self, bus: int) -> None:
        self.bus = bus

    def _fail(self, *args: Any, **kwargs: Any) -> Any:
        raise OSError(19, f"no I2C bus /dev/i2c-{self.bus}")

    read_byte_data = write_byte_data = read_i2c_block_data = _fail

    def close(self) -> None:
        return None


__all__ = ["Board", "SensorError", "open_board", "open_link"]
