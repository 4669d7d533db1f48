"""The red LED of a leaf: it blinks faster the more resource R its leaf port gets."""

from __future__ import annotations

import math
from typing import Any

from gpiozero import LED

MIN_RATE_HZ = 0.5
MAX_RATE_HZ = 10.0


def blink_rate(R: float | None) -> float:
    """Blink rate in Hz for resource ``R`` (0..1): ``0.5 + 9.5·√R``; 0 (off) for None.

    The square root spreads the small shares of a large structure: R = 0.01 blinks at
    1.45 Hz, 0.0625 at 2.9 Hz, 0.25 at 5.25 Hz, 1 at 10 Hz. The rate only rises with R, so
    the suggested leaf (highest R) blinks fastest.
    """
    if R is None or R != R:
        return 0.0
    r = min(max(float(R), 0.0), 1.0)
    return MIN_RATE_HZ + (MAX_RATE_HZ - MIN_RATE_HZ) * math.sqrt(r)


class BlinkLed:
    """A gpiozero ``LED`` blinking at :func:`blink_rate` (50 % duty, background thread).

    Args:
        pin: GPIO pin of the LED.
        pin_factory: gpiozero pin factory.
        tolerance: relative change of the rate below which the LED keeps blinking as it is.
    """

    def __init__(self, pin: Any, pin_factory: Any = None, tolerance: float = 0.05) -> None:
        self.device = LED(pin, pin_factory=pin_factory)
        self.tolerance = tolerance
        self._rate = 0.0

    @property
    def rate(self) -> float:
        return self._rate

    def show_resource(self, R: float | None) -> None:
        rate = blink_rate(R)
        if rate == self._rate or (
            rate > 0 and self._rate > 0 and abs(rate - self._rate) <= self.tolerance * self._rate
        ):
            return
        self._rate = rate
        if rate == 0.0:
            self.device.off()
        else:
            half = 0.5 / rate
            self.device.blink(on_time=half, off_time=half, background=True)

    def close(self) -> None:
        self.device.close()
