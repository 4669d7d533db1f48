"""Module hardware behind small interfaces: PWM links, MCP3008 light, LIS3DH tilt, LED.

Importing this package does not import gpiozero; the device modules (``links``, ``light``,
``led``, ``board``, ``mock``) do.
"""

from .interfaces import HardwareError, Led, LightReading, LightSensor, SensorError, TiltReading, TiltSensor, ValueLink

__all__ = [
    "HardwareError",
    "Led",
    "LightReading",
    "LightSensor",
    "SensorError",
    "TiltReading",
    "TiltSensor",
    "ValueLink",
]
