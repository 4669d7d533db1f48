"""The twin's leaf sensors: the runtime's ``LightSensor`` and ``TiltSensor`` over the world.

:class:`TwinLight` turns the world's noise-free light at each of a leaf's 4 photoresistors
into what an MCP3008 channel would read: ``raw = dark + level·(bright − dark)`` plus Gaussian
noise, quantised to 10 bits; it then calibrates like the real sensor class
(``clamp((raw − dark)/(bright − dark))``) and λ is the mean of the 4.

:class:`TwinTilt` reads the world's "up" direction in the leaf board's axes (1 g) plus noise,
and φ comes from the runtime's own :func:`~vmcbraid.hardware.tilt.tilt_from_accel`.
"""

from __future__ import annotations

import math
import random

from ..hardware.interfaces import LightReading, SensorError, TiltReading
from ..hardware.tilt import tilt_from_accel
from .world import World

ADC_LEVELS = 1023.0
DARK = 0.05
"""The ADC fraction a twin photoresistor reads in the dark (its calibration)."""
BRIGHT = 0.9
"""... and in full light."""


def leaf_noise(light_noise: float, accel_noise: float) -> tuple[float, float]:
    """What the sensors' noise amounts to on a leaf's λ and φ (standard deviations): λ is
    the mean of 4 calibrated readings, each with ``light_noise / (BRIGHT − DARK)``; φ moves
    by the angle the accelerometer's noise turns "up", ``accel_noise`` radians (at 1 g) over π."""
    return light_noise / (BRIGHT - DARK) / 2.0, accel_noise / math.pi


class TwinLight:
    """The 4 photoresistors of one leaf of one module in the twin.

    Args:
        world: the simulated world.
        module, leaf: whose sensors (leaf 1 or 2).
        rng: noise source.
        noise: standard deviation of the noise on each raw ADC fraction.
        dark, bright: per photoresistor, the ADC fraction in the dark and in full light
            (the calibration the module would have).
        gain, offset: per photoresistor, how it really responds against that calibration
            (``raw = dark + offset + gain·level·(bright − dark)``; None: exactly calibrated).

    Attributes:
        failed: make :meth:`read` raise :class:`SensorError` (a broken sensor).
    """

    def __init__(
        self,
        world: World,
        module: str,
        leaf: int,
        rng: random.Random,
        noise: float = 0.004,
        dark: tuple[float, float, float, float] = (DARK, DARK, DARK, DARK),
        bright: tuple[float, float, float, float] = (BRIGHT, BRIGHT, BRIGHT, BRIGHT),
        gain: tuple[float, float, float, float] | None = None,
        offset: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.world = world
        self.module = module
        self.leaf = leaf
        self.rng = rng
        self.noise = noise
        self.dark = dark
        self.bright = bright
        self.gain = gain
        self.offset = offset
        self.failed = False

    def read(self) -> LightReading:
        if self.failed:
            raise SensorError(f"leaf {self.leaf}: simulated light sensor failure", source=f"twin {self.module}")
        levels = self.world.sensor_values(self.module)[0][self.leaf - 1]
        raw = []
        cal = []
        gauss = self.rng.gauss
        gain, offset = self.gain, self.offset
        for k in range(4):
            lv = levels[k]
            lv = 1.0 if lv > 1.0 else lv
            d, b = self.dark[k], self.bright[k]
            if gain is None and offset is None:
                r = d + lv * (b - d)
            else:
                r = d + (offset[k] if offset else 0.0) + (gain[k] if gain else 1.0) * lv * (b - d)
            if self.noise > 0.0:
                r += gauss(0.0, self.noise)
            r = round(min(max(r, 0.0), 1.0) * ADC_LEVELS) / ADC_LEVELS
            raw.append(r)
            c = (r - d) / (b - d)
            cal.append(0.0 if c < 0.0 else 1.0 if c > 1.0 else c)
        return LightReading(raw=tuple(raw), calibrated=tuple(cal), light=sum(cal) / 4.0)  # type: ignore[arg-type]  # 4 channels each

    def close(self) -> None:
        return None


class TwinTilt:
    """The accelerometer of one leaf of one module in the twin.

    Args:
        world: the simulated world.
        module, leaf: whose sensor.
        rng: noise source.
        noise: standard deviation of the noise on each axis (g).
    """

    def __init__(self, world: World, module: str, leaf: int, rng: random.Random, noise: float = 0.01) -> None:
        self.world = world
        self.module = module
        self.leaf = leaf
        self.rng = rng
        self.noise = noise
        self.failed = False

    def read(self) -> TiltReading:
        if self.failed:
            raise SensorError(f"leaf {self.leaf}: simulated accelerometer failure", source=f"twin {self.module}")
        up = self.world.sensor_values(self.module)[1][self.leaf - 1]
        gauss = self.rng.gauss
        n = self.noise
        if n:
            accel = (up[0] + gauss(0.0, n), up[1] + gauss(0.0, n), up[2] + gauss(0.0, n))
        else:
            accel = (up[0], up[1], up[2])
        return TiltReading(accel=accel, tilt=tilt_from_accel(accel, (0.0, 0.0, 1.0)))

    def close(self) -> None:
        return None
