"""Tilt of a leaf: a LIS3DH accelerometer on I2C (smbus2)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from .interfaces import SensorError, TiltReading

WHO_AM_I = 0x0F
LIS3DH_ID = 0x33
CTRL_REG1 = 0x20
CTRL_REG4 = 0x23
OUT_X_L = 0x28
AUTO_INCREMENT = 0x80
ODR_CODES = {1: 0x1, 10: 0x2, 25: 0x3, 50: 0x4, 100: 0x5, 200: 0x6, 400: 0x7}
FS_CODES = {2: 0, 4: 1, 8: 2, 16: 3}
HR_SENSITIVITY_MG = {2: 1.0, 4: 2.0, 8: 4.0, 16: 12.0}
"""mg per digit of the 12-bit high-resolution output (LIS3DH datasheet, table 4)."""
MIN_G, MAX_G = 0.5, 1.5
"""A reading whose magnitude is outside this range (g) is not gravity at rest: a fault."""


def tilt_from_accel(accel: Sequence[float], axis: Sequence[float]) -> float:
    """φ = 1 − θ/180° with θ the angle between the arm's ``axis`` and "up" (``accel``).

    At rest an accelerometer measures +1 g pointing away from the ground, so ``accel`` is
    "up" in the sensor's axes. Upright arm: 1; horizontal: 0.5; hanging down: 0.
    """
    an = math.sqrt(sum(c * c for c in accel))
    xn = math.sqrt(sum(c * c for c in axis))
    if an == 0.0 or xn == 0.0:
        raise ValueError("zero vector")
    cos = sum(a * x for a, x in zip(accel, axis)) / (an * xn)
    theta = math.acos(min(1.0, max(-1.0, cos)))
    return 1.0 - theta / math.pi


class Lis3dhTilt:
    """A LIS3DH on an I2C bus, configured for high resolution, read with auto-increment.

    The constructor checks ``WHO_AM_I`` (0x33) and writes the data rate and range; with
    ``strict=False`` a missing device does not raise there but on every :meth:`read`, which
    retries the set-up (a loose cable may come back).

    Args:
        leaf: leaf number (1 or 2), for messages.
        bus: an object with smbus2 ``SMBus`` methods (``read_byte_data``,
            ``write_byte_data``, ``read_i2c_block_data``).
        bus_number: the bus's number, for messages.
        address: 0x18 or 0x19 (the board's jumper).
        axis: the arm's axis in the sensor's axes.
        samples: readings averaged per :meth:`read`.
        range_g: full scale (2, 4, 8, 16 g).
        rate_hz: output data rate (Hz).
        strict: raise from the constructor if the device is absent.
    """

    def __init__(
        self,
        leaf: int,
        bus: Any,
        bus_number: int,
        address: int,
        axis: Sequence[float] = (0.0, 0.0, 1.0),
        samples: int = 4,
        range_g: int = 2,
        rate_hz: int = 100,
        strict: bool = True,
    ) -> None:
        self.leaf = leaf
        self.bus = bus
        self.address = address
        self.axis = tuple(float(c) for c in axis)
        self.samples = samples
        self.range_g = range_g
        self.rate_hz = rate_hz
        self.source = f"I2C bus {bus_number} address 0x{address:02x}"
        self.ready = False
        self.problem: str | None = None
        try:
            self.setup()
        except SensorError as exc:
            self.problem = str(exc)
            if strict:
                raise

    def _io(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except OSError as exc:
            raise SensorError(
                f"leaf {self.leaf}: no LIS3DH answered ({what}: {exc.strerror or exc}); check the cable, the address "
                f"jumper (0x18/0x19) and that I2C is enabled (`i2cdetect -y N`)",
                source=self.source,
            ) from None

    def setup(self) -> None:
        """Check WHO_AM_I, then set data rate, all axes, range, high resolution, BDU."""
        who = self._io("reading WHO_AM_I", lambda: self.bus.read_byte_data(self.address, WHO_AM_I))
        if who != LIS3DH_ID:
            raise SensorError(
                f"leaf {self.leaf}: the device answered WHO_AM_I = 0x{who:02x}, expected 0x{LIS3DH_ID:02x} (LIS3DH)",
                source=self.source,
            )
        ctrl1 = ODR_CODES[self.rate_hz] << 4 | 0x07
        ctrl4 = 0x80 | FS_CODES[self.range_g] << 4 | 0x08
        self._io("writing CTRL_REG1", lambda: self.bus.write_byte_data(self.address, CTRL_REG1, ctrl1))
        self._io("writing CTRL_REG4", lambda: self.bus.write_byte_data(self.address, CTRL_REG4, ctrl4))
        self.ready = True
        self.problem = None

    def read_accel(self) -> tuple[float, float, float]:
        """Mean of ``samples`` readings, (x, y, z) in g."""
        if not self.ready:
            self.setup()
        sens = HR_SENSITIVITY_MG[self.range_g] / 1000.0
        acc = [0.0, 0.0, 0.0]
        for _ in range(self.samples):
            data = self._io(
                "reading OUT_X_L..OUT_Z_H",
                lambda: self.bus.read_i2c_block_data(self.address, OUT_X_L | AUTO_INCREMENT, 6),
            )
            for i in range(3):
                raw = data[2 * i] | data[2 * i + 1] << 8
                if raw & 0x8000:
                    raw -= 0x10000
                acc[i] += (raw >> 4) * sens
        return (acc[0] / self.samples, acc[1] / self.samples, acc[2] / self.samples)

    def read(self) -> TiltReading:
        """Read the acceleration and φ; raise :class:`SensorError` if absent or out of range."""
        try:
            accel = self.read_accel()
        except SensorError:
            self.ready = False
            raise
        g = math.sqrt(sum(c * c for c in accel))
        if not MIN_G <= g <= MAX_G:
            raise SensorError(
                f"leaf {self.leaf}: acceleration of {g:.2f} g is out of range, expected {MIN_G}..{MAX_G} g at rest "
                f"(x={accel[0]:.2f}, y={accel[1]:.2f}, z={accel[2]:.2f})",
                source=self.source,
            )
        return TiltReading(accel=accel, tilt=tilt_from_accel(accel, self.axis))

    def close(self) -> None:
        return None
