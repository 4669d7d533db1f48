"""The small interfaces behind which all module hardware sits.

The node runtime only talks to these protocols. The real classes in this package implement
them with gpiozero (PWM links, MCP3008, LED) and smbus2 (LIS3DH); the digital twin implements
them with simulated wires and a simulated environment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable


class HardwareError(Exception):
    """A part of the module's hardware is absent, does not answer, or misbehaves.

    Not a :class:`~vmcbraid.model.ConfigError`: the files were right, the hardware was not.
    The command line prints it as ``vmcbraid: error: hardware: SOURCE: MESSAGE`` (exit 3).

    Args:
        message: what failed and what was expected.
        source: the bus and address, the ADC channel or the pin, if known.
    """

    def __init__(self, message: str, *, source: str | None = None) -> None:
        self.message = message
        self.source = source
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.source}: {self.message}" if self.source else self.message


class SensorError(HardwareError):
    """A sensor is absent, does not answer, or gave a reading out of range.

    The node logs it as an event and keeps the sensor's last good value; it never stops the
    loop. ``source`` names the bus and address or the ADC channel.
    """


@dataclass(frozen=True, slots=True)
class LightReading:
    """One reading of a leaf's light sensors.

    Attributes:
        raw: the 4 photoresistor readings as ADC fractions (0..1).
        calibrated: the 4 readings after dark/bright calibration (0..1).
        light: λ, the mean of the calibrated readings (0..1).
    """

    raw: tuple[float, float, float, float]
    calibrated: tuple[float, float, float, float]
    light: float


@dataclass(frozen=True, slots=True)
class TiltReading:
    """One reading of a leaf's accelerometer.

    Attributes:
        accel: acceleration (x, y, z) in g, in the sensor's axes (at rest it points "up").
        tilt: φ = 1 − θ/180°, θ the angle between the arm's axis and "up" (0..1).
    """

    accel: tuple[float, float, float]
    tilt: float


@runtime_checkable
class ValueLink(Protocol):
    """One 3-wire connection to a neighbour: a value out and a value in, each 0..1."""

    def send(self, value: float) -> None:
        """Send ``value`` (clamped into 0..1) until the next call."""
        ...

    def receive(self) -> float | None:
        """The value the neighbour currently sends (0..1), or None when nobody is connected."""
        ...

    def is_connected(self) -> bool:
        """True when a neighbour's transmitter is seen on the input wire."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class LightSensor(Protocol):
    """The 4 photoresistors of one leaf. ``read`` raises :class:`SensorError` on failure."""

    def read(self) -> LightReading: ...

    def close(self) -> None: ...


@runtime_checkable
class TiltSensor(Protocol):
    """The accelerometer of one leaf. ``read`` raises :class:`SensorError` on failure."""

    def read(self) -> TiltReading: ...

    def close(self) -> None: ...


@runtime_checkable
class Led(Protocol):
    """The red LED of one leaf: it blinks faster the more resource its leaf port gets."""

    def show_resource(self, R: float | None) -> None:
        """Blink at the rate for resource ``R`` (0..1); None switches the LED off."""
        ...

    @property
    def rate(self) -> float:
        """The current blink rate in Hz (0 = off)."""
        ...

    def close(self) -> None: ...
