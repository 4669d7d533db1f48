"""The Pi's 40-pin header with the role of every pin in a wiring file (``vmcbraid node pinout``).

The header's layout (which physical pin is 3V3, GND or which BCM GPIO) comes from gpiozero's
board data; every Raspberry Pi since the B+ has the same 40-pin header J8. The roles come
from a parsed :class:`~vmcbraid.hardware.wiring.Wiring`, or, for a file the wiring parser
refuses (two roles on one pin, a pin of a bus), from :func:`roles_from_text`, which only
collects the pin numbers the file names so that the drawing can show the conflict.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..model.reader import parse_toml
from .wiring import GPIO_PINS, I2C_PINS, RESERVED_PINS, SPI_PINS, Wiring

UART_PINS = {14: "UART TXD", 15: "UART RXD"}
"""The serial console's pins: free for other use only with the console disabled."""
MCP3008_PINS = {"SCLK": "MCP3008 CLK (13)", "MOSI": "MCP3008 DIN (11)", "MISO": "MCP3008 DOUT (12)"}
"""Which MCP3008 pin (chip pin number) each SPI line goes to."""

MARK_BUS = "*"
MARK_RESERVED = "-"
MARK_UART = "~"
MARK_CONFLICT = "!"
LEGEND = (
    f"{MARK_BUS} a bus the board's chips use (SPI: the MCP3008, I2C: both LIS3DH)   {MARK_RESERVED} reserved: leave free\n"
    f"{MARK_UART} UART (serial console)   {MARK_CONFLICT} conflict: two roles on one pin, or a role on a reserved pin"
)


@dataclass
class PinPlan:
    """What each BCM GPIO of the header is used for, from one wiring file.

    Attributes:
        roles: BCM number -> the roles the wiring file gives it, in file order.
        spi_port, spi_device, i2c_bus: the buses of the MCP3008 and the LIS3DHs.
        title: a line naming the board and the file.
        problems: pins named in the file that are not header GPIOs (e.g. 40).
    """

    roles: dict[int, list[str]]
    spi_port: int = 0
    spi_device: int = 0
    i2c_bus: int = 1
    title: str = ""
    problems: list[str] = field(default_factory=list)

    def bus_pins(self) -> dict[int, str]:
        """Pins of the SPI and I2C buses in use, with what they carry."""
        out: dict[int, str] = {}
        names = {"SCLK": None, "MOSI": None, "MISO": None}
        for pin, label in SPI_PINS.get(self.spi_port, {}).items():
            line = label.split()[-1]
            if line in names:
                out[pin] = f"{label} -> {MCP3008_PINS[line]}"
            elif line == f"CE{self.spi_device}":
                out[pin] = f"{label} -> MCP3008 CS (10)"
        for pin, label in I2C_PINS.get(self.i2c_bus, {}).items():
            out[pin] = f"{label} -> both LIS3DH {label.split()[-1]}"
        return out

    def reserved_pins(self) -> dict[int, str]:
        """Pins to leave free: HAT EEPROM, unused lines of the buses, the UART."""
        out: dict[int, str] = dict(RESERVED_PINS)
        used = self.bus_pins()
        for pin, label in SPI_PINS.get(self.spi_port, {}).items():
            if pin not in used:
                out[pin] = f"{label} (reserved)"
        for pins in I2C_PINS.values():
            for pin, label in pins.items():
                if pin not in used:
                    out[pin] = f"{label} (reserved)"
        return out

    def conflicts(self) -> dict[int, str]:
        """Pins with two or more roles, or a role on a bus or reserved pin: pin -> why."""
        bus, reserved = self.bus_pins(), self.reserved_pins()
        out = {}
        for pin, roles in sorted(self.roles.items()):
            if len(roles) > 1:
                out[pin] = f"GPIO{pin} has {len(roles)} roles: {', '.join(roles)}"
            elif pin in bus:
                out[pin] = f"GPIO{pin} ({roles[0]}) is {bus[pin].split(' -> ')[0]}, which the board's chips use"
            elif pin in reserved:
                out[pin] = f"GPIO{pin} ({roles[0]}) is {reserved[pin]}"
        return out

    def uart_warnings(self) -> dict[int, str]:
        """Roles on the UART pins: they work only with the serial console disabled."""
        return {
            pin: f"GPIO{pin} ({self.roles[pin][0]}) is {UART_PINS[pin]}: disable the serial console (raspi-config > Interface Options > Serial Port)"
            for pin in UART_PINS
            if pin in self.roles
        }


def plan_from_wiring(wiring: Wiring) -> PinPlan:
    """The pin plan of a parsed (hence valid) wiring."""
    roles: dict[int, list[str]] = {}
    for p, port in enumerate(wiring.parents, 1):
        roles.setdefault(port.tx, []).append(f"parent {p} tx")
        roles.setdefault(port.rx, []).append(f"parent {p} rx")
    for i, leaf in enumerate(wiring.leaves, 1):
        roles.setdefault(leaf.port.tx, []).append(f"leaf {i} tx")
        roles.setdefault(leaf.port.rx, []).append(f"leaf {i} rx")
        roles.setdefault(leaf.led, []).append(f"leaf {i} LED")
        if leaf.button is not None:
            roles.setdefault(leaf.button, []).append(f"leaf {i} button")
    return PinPlan(
        roles, wiring.spi_port, wiring.spi_device, wiring.i2c_bus, f"board {wiring.board} · wiring {wiring.source}"
    )


def roles_from_text(text: str, source: str) -> PinPlan:
    """The pins a wiring document names, without validating it (to draw a refused file).

    Only the ``tx``, ``rx``, ``led`` and ``button`` integers of the ``[[parent]]`` and
    ``[[leaf]]`` tables and the bus numbers are read; anything else is ignored. A syntax
    error still raises :class:`~vmcbraid.model.ConfigError`.
    """
    doc = parse_toml(text, source)
    roles: dict[int, list[str]] = {}
    problems: list[str] = []

    def tables(key: str) -> list[Mapping[str, Any]]:
        v = doc.get(key)
        return [t for t in v if isinstance(t, Mapping)] if isinstance(v, list) else []

    def add(value: Any, role: str) -> None:
        if isinstance(value, bool) or not isinstance(value, int):
            return
        if value not in GPIO_PINS:
            problems.append(f"{role}: {value} is not a GPIO of the 40-pin header (0..27)")
            return
        roles.setdefault(value, []).append(role)

    for p, t in enumerate(tables("parent"), 1):
        add(t.get("tx"), f"parent {p} tx")
        add(t.get("rx"), f"parent {p} rx")
    for i, t in enumerate(tables("leaf"), 1):
        add(t.get("tx"), f"leaf {i} tx")
        add(t.get("rx"), f"leaf {i} rx")
        add(t.get("led"), f"leaf {i} LED")
        add(t.get("button"), f"leaf {i} button")

    def number(table: str, key: str, default: int) -> int:
        t = doc.get(table)
        v = t.get(key, default) if isinstance(t, Mapping) else default
        return v if isinstance(v, int) and not isinstance(v, bool) else default

    board = doc.get("board", "?")
    return PinPlan(
        roles,
        number("spi", "port", 0),
        number("spi", "device", 0),
        number("i2c", "bus", 1),
        f"board {board} · wiring {source}",
        problems,
    )


@dataclass(frozen=True, slots=True)
class HeaderPin:
    """One physical pin of the 40-pin header: its number, gpiozero's name, its BCM GPIO."""

    physical: int
    name: str
    bcm: int | None


def header_pins() -> list[HeaderPin]:
    """The 40 pins of header J8, physical order (gpiozero's data for a 40-pin Pi)."""
    # gpiozero (the pi extra) only on real or mocked hardware
    from gpiozero.pins.pi import PiBoardInfo

    header = PiBoardInfo.from_revision(0xA02082).headers["J8"]  # any 40-pin Pi: J8 is the same
    out = []
    for number, info in sorted(header.pins.items()):
        bcm = int(info.name[4:]) if info.name.startswith("GPIO") else None
        out.append(HeaderPin(number, info.name, bcm))
    return out


def physical_pin(bcm: int) -> int:
    """The physical header pin of BCM GPIO ``bcm``."""
    for p in header_pins():
        if p.bcm == bcm:
            return p.physical
    raise ValueError(f"GPIO{bcm} is not on the 40-pin header")


def _describe(plan: PinPlan, pin: HeaderPin) -> tuple[str, str]:
    """(marker, text) for one header pin."""
    if pin.bcm is None:
        return "", ""
    roles = plan.roles.get(pin.bcm, [])
    conflicts = plan.conflicts()
    bus, reserved = plan.bus_pins(), plan.reserved_pins()
    if pin.bcm in conflicts:
        extra = bus.get(pin.bcm) or reserved.get(pin.bcm)
        return MARK_CONFLICT, " + ".join(roles + ([extra] if extra and len(roles) == 1 else []))
    if roles:
        return (MARK_UART if pin.bcm in UART_PINS else ""), roles[0]
    if pin.bcm in bus:
        return MARK_BUS, bus[pin.bcm]
    if pin.bcm in reserved:
        return MARK_RESERVED, reserved[pin.bcm]
    if pin.bcm in UART_PINS:
        return MARK_UART, f"{UART_PINS[pin.bcm]} (serial console)"
    return "", ""


def render_header(plan: PinPlan) -> str:
    """The header drawn as text: odd pins on the left, even on the right, roles outside."""
    pins = header_pins()
    rows = [(pins[k], pins[k + 1]) for k in range(0, len(pins), 2)]
    left = [_describe(plan, a) for a, _ in rows]
    right = [_describe(plan, b) for _, b in rows]
    lw = max(len(t) for _, t in left)
    lines = [plan.title, "40-pin header J8 (pin 1 is the square pad; BCM GPIO numbers as in the wiring file)", ""]
    for (a, b), (ma, ta), (mb, tb) in zip(rows, left, right):
        lines.append(
            f"{ta:>{lw}} {ma or ' '} {a.name:>6} ({a.physical:2d}) ({b.physical:2d}) {b.name:<6} {mb or ' '} {tb}".rstrip()
        )
    lines += ["", LEGEND]
    notes = [f"{MARK_CONFLICT} {why}" for why in plan.conflicts().values()]
    notes += [f"{MARK_UART} {why}" for why in plan.uart_warnings().values()]
    notes += [f"{MARK_CONFLICT} {p}" for p in plan.problems]
    if notes:
        lines += [""] + notes
    return "\n".join(lines) + "\n"


def _pin(bcm: int) -> str:
    return f"GPIO{bcm} (pin {physical_pin(bcm)})"


def wiring_rows(wiring: Wiring) -> list[tuple[str, Sequence[str]]]:
    """Per part, its connections: (part, [connection, ...]); the basis of the wiring tables."""
    rows: list[tuple[str, Sequence[str]]] = []
    for p, port in enumerate(wiring.parents, 1):
        rows.append(
            (f"parent plug {p}", [f"tx {_pin(port.tx)}", f"rx {_pin(port.rx)}", "GND", f"decoder {port.decoder}"])
        )
    for i, leaf in enumerate(wiring.leaves, 1):
        conn = [f"tx {_pin(leaf.port.tx)}", f"rx {_pin(leaf.port.rx)}", "GND", f"decoder {leaf.port.decoder}"]
        rows.append((f"leaf plug {i}", conn))
        rows.append((f"leaf {i} LED", [f"{_pin(leaf.led)} to resistor to LED anode; cathode to GND"]))
        if leaf.button is not None:
            rows.append((f"leaf {i} button", [f"{_pin(leaf.button)} to button to GND (internal pull-up)"]))
        chans = ", ".join(f"LDR {k} to CH{c} (pin {c + 1})" for k, c in enumerate(leaf.light_channels, 1))
        rows.append((f"leaf {i} light", [f"MCP3008 {chans}"]))
        level = "GND" if leaf.accel_address == 0x18 else "3V3"
        rows.append(
            (
                f"leaf {i} LIS3DH",
                [
                    f"I2C{wiring.i2c_bus} address 0x{leaf.accel_address:02x} (SDO/SA0 to {level})",
                    f"arm axis {list(leaf.axis)}",
                ],
            )
        )
    plan = plan_from_wiring(wiring)
    bus = sorted(plan.bus_pins().items(), key=lambda kv: physical_pin(kv[0]))

    def chip_pin(label: str) -> str:
        return label.split(" -> ")[1].split(" ", 1)[1]  # "MCP3008 DIN (11)" -> "DIN (11)"

    rows.append(
        (
            "MCP3008",
            [
                f"{chip_pin(b)} to GPIO{pin} (pin {physical_pin(pin)}, {b.split(' -> ')[0]})"
                for pin, b in bus
                if "SPI" in b
            ]
            + ["VDD (16), VREF (15) to 3V3", "AGND (14), DGND (9) to GND"],
        )
    )
    rows.append(
        (
            "LIS3DH (both)",
            [
                f"{b.split()[-1]} to GPIO{pin} (pin {physical_pin(pin)}, {b.split(' -> ')[0]})"
                for pin, b in bus
                if "I2C" in b
            ]
            + ["VIN to 3V3", "GND to GND"],
        )
    )
    return rows


def wiring_table_markdown(wiring: Wiring) -> str:
    """The wiring as a Markdown table (docs/build.md carries this very text; a test compares)."""
    lines = ["| part | connections |", "|---|---|"]
    for part, conns in wiring_rows(wiring):
        lines.append(f"| {part} | {' · '.join(conns)} |")
    return "\n".join(lines) + "\n"


def wiring_table_text(wiring: Wiring) -> str:
    """The wiring as plain text, a line per part (printed under the header drawing)."""
    rows = wiring_rows(wiring)
    w = max(len(p) for p, _ in rows)
    return "\n".join(f"{part:<{w}}  {'   '.join(conns)}" for part, conns in rows) + "\n"
