"""Light of a leaf: 4 photoresistors read through gpiozero's ``MCP3008`` (SPI ADC)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from gpiozero import MCP3008

from .interfaces import LightReading, SensorError

OUT_OF_RANGE_MARGIN = 0.25
"""A calibrated reading further than this outside [0, 1] is a fault, not light (the sensor
or its calibration is broken); closer ones are clamped."""


def calibrate(raw: float, dark: float, bright: float) -> float:
    """Calibrated light of one photoresistor: ``(raw − dark)/(bright − dark)``, unclamped."""
    return (raw - dark) / (bright - dark)


class Mcp3008Light:
    """The 4 photoresistors of one leaf on 4 channels of an MCP3008.

    λ is the mean of the 4 calibrated readings, each ``clamp((raw − dark)/(bright − dark))``.

    Args:
        leaf: leaf number (1 or 2), for messages.
        channels: the MCP3008 channel of each photoresistor.
        dark, bright: per photoresistor, the ADC fraction in the dark and in full light.
        samples: ADC readings averaged per photoresistor.
        spi_port, spi_device: SPI bus and chip select of the MCP3008.
        pin_factory: gpiozero pin factory (None: gpiozero's default).
    """

    def __init__(
        self,
        leaf: int,
        channels: Sequence[int],
        dark: Sequence[float],
        bright: Sequence[float],
        samples: int = 2,
        spi_port: int = 0,
        spi_device: int = 0,
        pin_factory: Any = None,
    ) -> None:
        self.leaf = leaf
        self.channels = tuple(channels)
        if len(self.channels) != 4 or len(dark) != 4 or len(bright) != 4:
            raise SensorError(
                f"leaf {leaf}: 4 ADC channels, 4 dark and 4 bright levels expected (one per photoresistor), "
                f"got {len(self.channels)}, {len(dark)} and {len(bright)}",
                source=f"MCP3008 on SPI{spi_port}.{spi_device}",
            )
        self.dark = tuple(float(x) for x in dark)
        self.bright = tuple(float(x) for x in bright)
        self.samples = samples
        self._source = f"MCP3008 on SPI{spi_port}.{spi_device}"
        self._adcs: list[MCP3008] = []
        try:
            for c in self.channels:
                self._adcs.append(MCP3008(channel=c, port=spi_port, device=spi_device, pin_factory=pin_factory))
        except Exception as exc:
            self.close()
            raise SensorError(f"cannot open the ADC for leaf {leaf}: {exc}", source=self._source) from None

    def read_raw(self) -> tuple[float, float, float, float]:
        """The 4 readings as ADC fractions 0..1 (mean of ``samples`` conversions each)."""
        out = []
        for k, adc in enumerate(self._adcs):
            try:
                vals = [adc.raw_value / 1023.0 for _ in range(self.samples)]
            except Exception as exc:
                raise SensorError(
                    f"leaf {self.leaf} sensor {k + 1} (channel {self.channels[k]}): read failed: {exc}",
                    source=self._source,
                ) from None
            out.append(sum(vals) / len(vals))
        a, b, c, d = out  # one per photoresistor
        return a, b, c, d

    def read_sensor(self, k: int) -> float:
        """One conversion of photoresistor ``k`` (0..3) as an ADC fraction (no averaging)."""
        try:
            return self._adcs[k].raw_value / 1023.0
        except Exception as exc:
            raise SensorError(
                f"leaf {self.leaf} sensor {k + 1} (channel {self.channels[k]}): read failed: {exc}", source=self._source
            ) from None

    def read(self) -> LightReading:
        """Read and calibrate; raise :class:`SensorError` for a reading out of range."""
        raw = self.read_raw()
        cal = []
        for k, r in enumerate(raw):
            if not math.isfinite(r) or not 0.0 <= r <= 1.0:
                raise SensorError(
                    f"leaf {self.leaf} sensor {k + 1} (channel {self.channels[k]}): reading {r!r} is out of range, expected 0..1",
                    source=self._source,
                )
            c = calibrate(r, self.dark[k], self.bright[k])
            if not -OUT_OF_RANGE_MARGIN <= c <= 1 + OUT_OF_RANGE_MARGIN:
                raise SensorError(
                    f"leaf {self.leaf} sensor {k + 1} (channel {self.channels[k]}): reading {r:.3f} is out of range of its "
                    f"calibration dark {self.dark[k]:.3f} .. bright {self.bright[k]:.3f} (broken sensor or stale calibration)",
                    source=self._source,
                )
            cal.append(min(max(c, 0.0), 1.0))
        a, b, c, d = cal
        return LightReading(raw=raw, calibrated=(a, b, c, d), light=(a + b + c + d) / 4)

    def close(self) -> None:
        for adc in self._adcs:
            adc.close()
        self._adcs = []
