"""The ports of a module: ``Neighbour`` and its subclasses ``Parent`` and ``Child``.

A port wraps a :class:`~vmcbraid.hardware.interfaces.ValueLink` and notices when a neighbour
is plugged in or pulled out (logged as events ``plug parent 2`` / ``unplug leaf 1``).
"""

from __future__ import annotations

from ..hardware.interfaces import Led, LightReading, LightSensor, SensorError, TiltReading, TiltSensor, ValueLink


class Neighbour:
    """A port towards a neighbouring module.

    Args:
        link: the value link of the port.
        name: ``parent N`` or ``leaf N``, used in events.

    Attributes:
        connected: whether a neighbour was seen at the last :meth:`receive`.
        last_received: what was received last (None: nothing connected).
        last_sent: what was sent last.
    """

    def __init__(self, link: ValueLink, name: str) -> None:
        self.link = link
        self.name = name
        self.connected = False
        self.last_received: float | None = None
        self.last_sent = 0.0

    def receive(self, events: list[str]) -> float | None:
        """Read the neighbour's value (0..1) or None; append plug/unplug events."""
        try:
            value = self.link.receive()
        except Exception as exc:  # a link must never stop the loop
            events.append(f"link {self.name} failed: {exc}")
            value = None
        if value is not None and value != value:
            value = None
        now = value is not None
        if now != self.connected:
            events.append(f"{'plug' if now else 'unplug'} {self.name}")
            self.connected = now
        self.last_received = value
        return value

    def send(self, value: float, events: list[str]) -> None:
        """Send ``value`` (0..1) to the neighbour (or to an empty plug)."""
        try:
            self.link.send(value)
        except Exception as exc:
            events.append(f"link {self.name} failed: {exc}")
        self.last_sent = value

    def close(self) -> None:
        self.link.close()


class Parent(Neighbour):
    """A parent port (1..3): receives R from a parent module, sends S back to it.

    When no parent port is connected, the module is a root and generates R₀ (done by the
    model's step).
    """

    def __init__(self, link: ValueLink, number: int) -> None:
        super().__init__(link, f"parent {number}")
        self.number = number

    def receive_R(self, events: list[str]) -> float | None:
        """R from the parent module, None when no parent is plugged into this port."""
        return self.receive(events)

    def send_S(self, S: float | None, events: list[str]) -> None:
        """Send this port's share of the module's success (0 when not connected)."""
        self.send(0.0 if S is None else S, events)


class Child(Neighbour):
    """A leaf port (1..2) with its leaf node: a link to a child module, sensors, LED, vessel.

    When free, it is a growing tip whose success the model's step produces from the leaf's
    light and tilt; otherwise it relays the child module's S. It holds the vessel V and
    sends R to the child (the tip's share when free).

    Args:
        link: the link to a child module.
        number: leaf number (1 or 2).
        light, tilt: the leaf's sensors.
        led: the leaf's LED (None: none).
        V: initial vessel.

    Attributes:
        V: the vessel of this leaf port.
        light_reading, tilt_reading: last good sensor readings (None before the first).
        R_out: resource last sent.
    """

    def __init__(
        self, link: ValueLink, number: int, light: LightSensor, tilt: TiltSensor, led: Led | None = None, V: float = 1.0
    ) -> None:
        super().__init__(link, f"leaf {number}")
        self.number = number
        self.light = light
        self.tilt = tilt
        self.led = led
        self.V = V
        self.light_reading: LightReading | None = None
        self.tilt_reading: TiltReading | None = None
        self.light_failed = False
        self.tilt_failed = False
        self.R_out = 0.0

    def receive_S(self, events: list[str]) -> float | None:
        """S from the child module, None when the port is free (a growing tip)."""
        return self.receive(events)

    def send_R(self, R: float, events: list[str]) -> None:
        """Send R to the child and show it on the LED (blinking only while the leaf is free)."""
        self.send(R, events)
        self.R_out = R
        if self.led is not None:
            try:
                self.led.show_resource(None if self.connected else R)
            except Exception as exc:
                events.append(f"led leaf {self.number} failed: {exc}")

    def read_sensors(self, events: list[str]) -> None:
        """Read light and tilt; on failure keep the last good value and log the event once."""
        try:
            self.light_reading = self.light.read()
            if self.light_failed:
                events.append(f"sensor light leaf {self.number} recovered")
            self.light_failed = False
        except (SensorError, OSError, ValueError) as exc:
            if not self.light_failed:
                events.append(f"sensor light leaf {self.number} failed: {exc}")
            self.light_failed = True
        try:
            self.tilt_reading = self.tilt.read()
            if self.tilt_failed:
                events.append(f"sensor tilt leaf {self.number} recovered")
            self.tilt_failed = False
        except (SensorError, OSError, ValueError) as exc:
            if not self.tilt_failed:
                events.append(f"sensor tilt leaf {self.number} failed: {exc}")
            self.tilt_failed = True

    @property
    def light_value(self) -> float:
        """λ of the last good reading (0 before any)."""
        return self.light_reading.light if self.light_reading else 0.0

    @property
    def tilt_value(self) -> float:
        """φ of the last good reading (1, upright, before any)."""
        return self.tilt_reading.tilt if self.tilt_reading else 1.0

    def close(self) -> None:
        super().close()
        for part in (self.light, self.tilt, self.led):
            if part is not None:
                part.close()
