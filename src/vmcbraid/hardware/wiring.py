"""The wiring file: which GPIO pins, ADC channels and I2C addresses a module's board uses.

A TOML file with ``format = "vmcbraid.wiring"``, ``version = 1`` (see docs/pi.md and the
default ``vmcbraid/data/wiring-rn.toml``). Pins are BCM GPIO numbers of the 40-pin header.
Pure: parses text, never touches hardware.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, TypeVar

from ..model import ConfigError
from ..model.reader import Table, found, read_toml

WIRING_FORMAT_VERSION = 1
N_PARENT_PORTS = 3
N_LEAF_PORTS = 2
N_LIGHT_SENSORS = 4
GPIO_PINS = range(0, 28)
"""BCM GPIO numbers on the 40-pin header of every Raspberry Pi since the B+."""
RESERVED_PINS = {0: "the HAT ID EEPROM (ID_SD)", 1: "the HAT ID EEPROM (ID_SC)"}
SPI_PINS = {
    0: {9: "SPI0 MISO", 10: "SPI0 MOSI", 11: "SPI0 SCLK", 8: "SPI0 CE0", 7: "SPI0 CE1"},
    1: {19: "SPI1 MISO", 20: "SPI1 MOSI", 21: "SPI1 SCLK", 18: "SPI1 CE0", 17: "SPI1 CE1", 16: "SPI1 CE2"},
}
I2C_PINS = {1: {2: "I2C1 SDA", 3: "I2C1 SCL"}}
DECODERS = ("edge", "paper")
LIS3DH_ADDRESSES = (0x18, 0x19)


@dataclass(frozen=True, slots=True)
class PaperDecoderConfig:
    """Settings of the paper's decoder (``SmoothedInputDevice``).

    Attributes:
        queue_len: samples averaged (5000 in the paper).
        threshold: mean below which no neighbour is connected (0.1).
        sample_wait: seconds between samples (0: as fast as the thread can).
    """

    queue_len: int = 5000
    threshold: float = 0.1
    sample_wait: float = 0.0


@dataclass(frozen=True, slots=True)
class EdgeDecoderConfig:
    """Settings of the edge-timing decoder.

    Attributes:
        window: seconds within which a step of the value is followed at the latest (the
            shortest window of the change test).
        max_window: seconds of PWM periods averaged at most while the value is steady.
        change_z: standard errors by which the newest periods' mean must differ from the
            older ones' to be a step.
        timeout_periods: periods without an edge after which the line level decides.
        period_tolerance: accepted relative deviation of a period from 1/frequency.
        threshold: mean duty below which no neighbour is connected (0.1).
    """

    window: float = 0.1
    max_window: float = 8.0
    change_z: float = 5.0
    timeout_periods: float = 5.0
    period_tolerance: float = 0.1
    threshold: float = 0.1


@dataclass(frozen=True, slots=True)
class PortWiring:
    """One link port: transmitter and receiver pins and the decoder of the receiver."""

    tx: int
    rx: int
    decoder: str


@dataclass(frozen=True, slots=True)
class LeafWiring:
    """One leaf node: its link to a child, LED, button, light channels, accelerometer.

    Attributes:
        port: the link to a child module.
        led: GPIO pin of the red LED.
        button: GPIO pin of the push button (None: none fitted).
        light_channels: the MCP3008 channel of each of the 4 photoresistors.
        dark, bright: per photoresistor, the ADC fraction (0..1) in the dark and in full
            light (written by ``vmcbraid node calibrate``).
        accel_address: I2C address of the LIS3DH (0x18 or 0x19 by the board jumper).
        axis: the arm's axis (pointing out along the arm) in the accelerometer's axes.
    """

    port: PortWiring
    led: int
    button: int | None
    light_channels: tuple[int, int, int, int]
    dark: tuple[float, float, float, float]
    bright: tuple[float, float, float, float]
    accel_address: int
    axis: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Wiring:
    """A whole board's wiring.

    Attributes:
        board: a name for the board (e.g. ``RN``).
        frequency: PWM frequency of the transmitters (Hz).
        parents: the 3 parent ports (index 0 = parent port 1).
        leaves: the 2 leaf nodes (index 0 = leaf 1).
        spi_port, spi_device: the MCP3008's SPI bus and chip select.
        i2c_bus: the I2C bus number of the accelerometers.
        accel_samples: accelerometer readings averaged per tilt reading.
        accel_range_g: LIS3DH full scale (2, 4, 8 or 16 g).
        accel_rate_hz: LIS3DH output data rate (1, 10, 25, 50, 100, 200 or 400 Hz).
        light_samples: ADC readings averaged per photoresistor.
        paper, edge: decoder settings.
        source: the file it came from.
    """

    board: str
    frequency: float
    parents: tuple[PortWiring, ...]
    leaves: tuple[LeafWiring, ...]
    spi_port: int = 0
    spi_device: int = 0
    i2c_bus: int = 1
    accel_samples: int = 4
    accel_range_g: int = 2
    accel_rate_hz: int = 100
    light_samples: int = 2
    paper: PaperDecoderConfig = field(default_factory=PaperDecoderConfig)
    edge: EdgeDecoderConfig = field(default_factory=EdgeDecoderConfig)
    source: str = "wiring"

    def all_pins(self) -> dict[int, str]:
        """Every GPIO pin the links, LEDs and buttons use, with what uses it."""
        used: dict[int, str] = {}
        for p, port in enumerate(self.parents, 1):
            used[port.tx] = f"parent {p} tx"
            used[port.rx] = f"parent {p} rx"
        for i, leaf in enumerate(self.leaves, 1):
            used[leaf.port.tx] = f"leaf {i} tx"
            used[leaf.port.rx] = f"leaf {i} rx"
            used[leaf.led] = f"leaf {i} led"
            if leaf.button is not None:
                used[leaf.button] = f"leaf {i} button"
        return used

    def with_decoder(self, decoder: str) -> Wiring:
        """A copy with every port using ``decoder``."""
        if decoder not in DECODERS:
            raise ConfigError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}", key="decoder")
        parents = tuple(PortWiring(p.tx, p.rx, decoder) for p in self.parents)
        leaves = tuple(
            LeafWiring(
                PortWiring(lf.port.tx, lf.port.rx, decoder),
                lf.led,
                lf.button,
                lf.light_channels,
                lf.dark,
                lf.bright,
                lf.accel_address,
                lf.axis,
            )
            for lf in self.leaves
        )
        return _replace(self, parents=parents, leaves=leaves)


def _replace(w: Wiring, **kw: Any) -> Wiring:
    data = {k: getattr(w, k) for k in w.__dataclass_fields__}
    data.update(kw)
    return Wiring(**data)


ACCEL_RATES = (1, 10, 25, 50, 100, 200, 400)
ACCEL_RANGES = (2, 4, 8, 16)


def default_wiring_text() -> str:
    """The text of the shipped RN board wiring (``vmcbraid/data/wiring-rn.toml``)."""
    return resources.files("vmcbraid").joinpath("data/wiring-rn.toml").read_text(encoding="utf-8")


QUEUE_LEN_LIMIT = 1_000_000
"""The most samples the paper's decoder may average (5000 in the paper)."""


def load_wiring(path: str | os.PathLike[str] | None = None) -> Wiring:
    """Read and check the wiring file at ``path`` (None: the shipped RN board wiring)."""
    if path is None:
        return parse_wiring(default_wiring_text(), "vmcbraid/data/wiring-rn.toml")
    from ..files import read_text

    return parse_wiring(read_text(path), str(path))


T = TypeVar("T")


def _four(values: tuple[T, ...]) -> tuple[T, T, T, T]:
    """A value per photoresistor (the reader checked there are 4)."""
    a, b, c, d = values
    return a, b, c, d


def parse_wiring(text: str, source: str = "wiring") -> Wiring:
    """Parse and validate a wiring document; raise one :class:`ConfigError` naming the key."""
    doc = read_toml(text, source, "wiring", (WIRING_FORMAT_VERSION,))
    root = doc.root
    root.only(
        {
            "format",
            "version",
            "board",
            "description",
            "link",
            "decoder",
            "spi",
            "i2c",
            "accel",
            "light",
            "parent",
            "leaf",
        }
    )
    board = root.text("board", "board", max_len=100)
    root.text("description", None)
    link = root.table("link")
    link.only({"frequency", "decoder"})
    frequency = link.number("frequency", 100.0, low=1.0, high=10_000.0, unit=" Hz")
    default_decoder = link.choice("decoder", DECODERS, "edge")

    dec = root.table("decoder")
    dec.only({"paper", "edge"})
    pt = dec.table("paper")
    pt.only({"queue_len", "threshold", "sample_wait"})
    paper = PaperDecoderConfig(
        queue_len=pt.integer("queue_len", 5000, low=1, high=QUEUE_LEN_LIMIT),
        threshold=pt.number("threshold", 0.1, low=0.0, high=1.0),
        sample_wait=pt.number("sample_wait", 0.0, low=0.0, high=1.0, unit=" s"),
    )
    et = dec.table("edge")
    et.only({"window", "max_window", "change_z", "timeout_periods", "period_tolerance", "threshold"})
    window = et.number("window", 0.1, low=0.0, high=10.0, low_open=True, unit=" s")
    max_window = et.number("max_window", max(8.0, window), low=0.0, high=600.0, low_open=True, unit=" s")
    if max_window < window:
        raise et.error(
            f"{max_window:g} s is shorter than window ({window:g} s); expected at least window", "max_window"
        )
    edge = EdgeDecoderConfig(
        window=window,
        max_window=max_window,
        change_z=et.number("change_z", 5.0, low=1.0, high=100.0),
        timeout_periods=et.number("timeout_periods", 5.0, low=1.0, high=1000.0),
        period_tolerance=et.number("period_tolerance", 0.1, low=0.0, high=1.0, low_open=True),
        threshold=et.number("threshold", 0.1, low=0.0, high=1.0),
    )

    spi = root.table("spi")
    spi.only({"port", "device"})
    spi_port = spi.integer("port", 0, low=0, high=1)
    spi_device = spi.integer("device", 0, low=0, high=2 if spi_port == 1 else 1)
    i2c = root.table("i2c")
    i2c.only({"bus"})
    i2c_bus = i2c.integer("bus", 1, low=0, high=255)
    accel = root.table("accel")
    accel.only({"samples", "range_g", "rate_hz"})
    accel_samples = accel.integer("samples", 4, low=1, high=100)
    accel_range = accel.choice("range_g", ACCEL_RANGES, 2)
    accel_rate = accel.choice("rate_hz", ACCEL_RATES, 100)
    light = root.table("light")
    light.only({"samples"})
    light_samples = light.integer("samples", 2, low=1, high=100)

    parents = []
    for t in root.tables("parent", low=N_PARENT_PORTS, high=N_PARENT_PORTS, base=1):
        t.only({"tx", "rx", "decoder"})
        parents.append(
            PortWiring(tx=_pin(t, "tx"), rx=_pin(t, "rx"), decoder=t.choice("decoder", DECODERS, default_decoder))
        )
    leaves = []
    for i, t in enumerate(root.tables("leaf", low=N_LEAF_PORTS, high=N_LEAF_PORTS, base=1)):
        t.only({"tx", "rx", "decoder", "led", "button", "light_channels", "dark", "bright", "accel_address", "axis"})
        channels = _four(t.integers("light_channels", N_LIGHT_SENSORS, low=0, high=7))
        dark = _four(t.numbers("dark", N_LIGHT_SENSORS, (0.0,) * N_LIGHT_SENSORS, low=0.0, high=1.0))
        bright = _four(t.numbers("bright", N_LIGHT_SENSORS, (1.0,) * N_LIGHT_SENSORS, low=0.0, high=1.0))
        for k in range(N_LIGHT_SENSORS):
            if not bright[k] > dark[k]:
                raise t.error(
                    f"sensor {k + 1}: bright ({bright[k]:g}) must be above dark ({dark[k]:g}); recalibrate with 'vmcbraid node calibrate'",
                    "bright",
                )
        address = t.get("accel_address", LIS3DH_ADDRESSES[i % 2])
        if isinstance(address, bool) or address not in LIS3DH_ADDRESSES:
            raise t.error(f"expected 0x18 or 0x19 (the LIS3DH address jumper), found {found(address)}", "accel_address")
        ax, ay, az = t.numbers("axis", 3, (0.0, 0.0, 1.0), low=-1.0, high=1.0)
        axis = (ax, ay, az)
        if sum(c * c for c in axis) < 1e-6:
            raise t.error("expected a non-zero vector (the arm's axis in the accelerometer's axes)", "axis")
        button = _pin(t, "button") if "button" in t else None
        leaves.append(
            LeafWiring(
                port=PortWiring(
                    tx=_pin(t, "tx"), rx=_pin(t, "rx"), decoder=t.choice("decoder", DECODERS, default_decoder)
                ),
                led=_pin(t, "led"),
                button=button,
                light_channels=channels,
                dark=dark,
                bright=bright,
                accel_address=int(address),
                axis=axis,
            )
        )

    w = Wiring(
        board=board,
        frequency=frequency,
        parents=tuple(parents),
        leaves=tuple(leaves),
        spi_port=spi_port,
        spi_device=spi_device,
        i2c_bus=i2c_bus,
        accel_samples=accel_samples,
        accel_range_g=accel_range,
        accel_rate_hz=accel_rate,
        light_samples=light_samples,
        paper=paper,
        edge=edge,
        source=source,
    )
    _check_conflicts(w, root)
    return w


def _pin(t: Table, key: str) -> int:
    if key not in t:
        raise t.error(f"missing key; expected a BCM GPIO number {min(GPIO_PINS)}..{max(GPIO_PINS)}", key)
    v = t.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v not in GPIO_PINS:
        raise t.error(
            f"expected a BCM GPIO number {min(GPIO_PINS)}..{max(GPIO_PINS)} of the 40-pin header, found {found(v)} (no such pin)",
            key,
        )
    return int(v)


def _check_conflicts(w: Wiring, root: Table) -> None:
    # no pin used twice (walk in file order so the error names the second use)
    seen: dict[int, str] = {}
    blocked = dict(RESERVED_PINS)
    blocked.update(SPI_PINS[w.spi_port])
    blocked.update(I2C_PINS.get(w.i2c_bus, {}))
    tables = {"parent": root.tables("parent", base=1), "leaf": root.tables("leaf", base=1)}

    def claim(pin: int, what: str, key: str, table: str, index: int) -> None:
        t = tables[table][index]
        if pin in seen:
            raise t.error(f"GPIO{pin} is already used by {seen[pin]}; every pin may be used once", key)
        if pin in blocked:
            raise t.error(f"GPIO{pin} is {blocked[pin]}; choose another pin", key)
        seen[pin] = what

    for p, port in enumerate(w.parents):
        claim(port.tx, f"parent {p + 1} tx", "tx", "parent", p)
        claim(port.rx, f"parent {p + 1} rx", "rx", "parent", p)
    for i, leaf in enumerate(w.leaves):
        claim(leaf.port.tx, f"leaf {i + 1} tx", "tx", "leaf", i)
        claim(leaf.port.rx, f"leaf {i + 1} rx", "rx", "leaf", i)
        claim(leaf.led, f"leaf {i + 1} led", "led", "leaf", i)
        if leaf.button is not None:
            claim(leaf.button, f"leaf {i + 1} button", "button", "leaf", i)
    channels: dict[int, str] = {}
    for i, leaf in enumerate(w.leaves):
        for k, c in enumerate(leaf.light_channels):
            if c in channels:
                raise tables["leaf"][i].error(f"MCP3008 channel {c} is already used by {channels[c]}", "light_channels")
            channels[c] = f"leaf {i + 1} sensor {k + 1}"
    if w.leaves[0].accel_address == w.leaves[1].accel_address:
        raise tables["leaf"][1].error(
            f"both leaves use I2C address 0x{w.leaves[1].accel_address:02x}; set the jumper of one LIS3DH to the other address",
            "accel_address",
        )


def set_leaf_values(text: str, leaf_index: int, key: str, values: list[float], source: str = "wiring") -> str:
    """Return ``text`` with ``key = [values]`` set in the ``leaf_index``-th ``[[leaf]]`` table.

    The file is edited as TOML (tomlkit), never by pattern matching: comments, blank lines,
    the order of keys and the layout of every other value stay as they are; an array that
    spanned several lines still does (comments inside the old array's values go with them). The file is checked before (errors name its own lines)
    and the result is parsed again and validated, so a file that would become invalid
    raises :class:`ConfigError`.
    """
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit
    from tomlkit.exceptions import TOMLKitError
    from tomlkit.items import AoT, Array, Table

    parse_wiring(text, source)  # a bad file is reported with its own line numbers
    try:
        doc = tomlkit.parse(text)
    except TOMLKitError as exc:  # pragma: no cover - parse_wiring refused it first
        raise ConfigError(f"not valid TOML: {exc}", source=source, line=getattr(exc, "line", None)) from None
    leaves = doc.get("leaf")
    if not isinstance(leaves, AoT) or leaf_index >= len(leaves) or not isinstance(leaves[leaf_index], Table):
        raise ConfigError(f"no [[leaf]] table number {leaf_index + 1}", source=source, key="leaf")
    table = leaves[leaf_index]
    new = tomlkit.array()
    new.extend(round(float(v), 4) for v in values)
    old = table.get(key)
    if isinstance(old, Array) and "\n" in old.as_string():
        new.multiline(True)
    table[key] = new  # tomlkit keeps the comment after the value
    out = tomlkit.dumps(doc)
    parse_wiring(out, source)
    return out
