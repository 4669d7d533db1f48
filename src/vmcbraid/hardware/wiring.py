"""The wiring file: which GPIO pins, ADC channels and I2C addresses a module's board uses.

A TOML file with ``format = "vmcbraid.wiring"``, ``version = 1`` (see docs/pi.md and the
default ``vmcbraid/data/wiring-rn.toml``). Pins are BCM GPIO numbers of the 40-pin header.
Pure: parses text, never touches hardware.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from ..model import ConfigError
from ..model.tomldoc import check_format, line_of, parse_toml, require_number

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
        window: seconds of PWM periods averaged.
        timeout_periods: periods without an edge after which the line level decides.
        period_tolerance: accepted relative deviation of a period from 1/frequency.
        threshold: mean duty below which no neighbour is connected (0.1).
    """

    window: float = 0.1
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

    def with_decoder(self, decoder: str) -> "Wiring":
        """A copy with every port using ``decoder``."""
        if decoder not in DECODERS:
            raise ConfigError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}", key="decoder")
        parents = tuple(PortWiring(p.tx, p.rx, decoder) for p in self.parents)
        leaves = tuple(
            LeafWiring(PortWiring(lf.port.tx, lf.port.rx, decoder), lf.led, lf.button, lf.light_channels, lf.dark, lf.bright, lf.accel_address, lf.axis)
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


def parse_wiring(text: str, source: str = "wiring") -> Wiring:
    """Parse and validate a wiring document; raise one :class:`ConfigError` naming the key."""
    doc = parse_toml(text, source)
    check_format(doc, "wiring", (WIRING_FORMAT_VERSION,), source)
    r = _Reader(text, source)
    allowed = {"format", "version", "board", "description", "link", "decoder", "spi", "i2c", "accel", "light", "parent", "leaf"}
    r.no_unknown(doc, allowed, None)

    board = doc.get("board", "board")
    if not isinstance(board, str):
        r.fail("expected a string", "board")
    link = r.table(doc, "link")
    r.no_unknown(link, {"frequency", "decoder"}, "link")
    frequency = r.number(link, "frequency", "link", default=100.0, low=1.0, high=10_000.0)
    default_decoder = r.choice(link, "decoder", "link", DECODERS, default="edge")

    dec = r.table(doc, "decoder")
    r.no_unknown(dec, {"paper", "edge"}, "decoder")
    pt = r.table(dec, "paper", "decoder")
    r.no_unknown(pt, {"queue_len", "threshold", "sample_wait"}, "decoder.paper")
    paper = PaperDecoderConfig(
        queue_len=r.integer(pt, "queue_len", "decoder.paper", default=5000, low=1),
        threshold=r.number(pt, "threshold", "decoder.paper", default=0.1, low=0.0, high=1.0),
        sample_wait=r.number(pt, "sample_wait", "decoder.paper", default=0.0, low=0.0, high=1.0),
    )
    et = r.table(dec, "edge", "decoder")
    r.no_unknown(et, {"window", "timeout_periods", "period_tolerance", "threshold"}, "decoder.edge")
    edge = EdgeDecoderConfig(
        window=r.number(et, "window", "decoder.edge", default=0.1, low=0.0, high=10.0, low_open=True),
        timeout_periods=r.number(et, "timeout_periods", "decoder.edge", default=5.0, low=1.0, high=1000.0),
        period_tolerance=r.number(et, "period_tolerance", "decoder.edge", default=0.1, low=0.0, high=1.0, low_open=True),
        threshold=r.number(et, "threshold", "decoder.edge", default=0.1, low=0.0, high=1.0),
    )

    spi = r.table(doc, "spi")
    r.no_unknown(spi, {"port", "device"}, "spi")
    spi_port = r.integer(spi, "port", "spi", default=0, low=0, high=1)
    spi_device = r.integer(spi, "device", "spi", default=0, low=0, high=2 if spi_port == 1 else 1)
    i2c = r.table(doc, "i2c")
    r.no_unknown(i2c, {"bus"}, "i2c")
    i2c_bus = r.integer(i2c, "bus", "i2c", default=1, low=0, high=255)
    accel = r.table(doc, "accel")
    r.no_unknown(accel, {"samples", "range_g", "rate_hz"}, "accel")
    accel_samples = r.integer(accel, "samples", "accel", default=4, low=1, high=100)
    accel_range = r.integer(accel, "range_g", "accel", default=2)
    if accel_range not in ACCEL_RANGES:
        r.fail(f"expected one of {', '.join(map(str, ACCEL_RANGES))} (g), found {accel_range}", "range_g", "accel")
    accel_rate = r.integer(accel, "rate_hz", "accel", default=100)
    if accel_rate not in ACCEL_RATES:
        r.fail(f"expected one of {', '.join(map(str, ACCEL_RATES))} (Hz), found {accel_rate}", "rate_hz", "accel")
    light = r.table(doc, "light")
    r.no_unknown(light, {"samples"}, "light")
    light_samples = r.integer(light, "samples", "light", default=2, low=1, high=100)

    parents_raw = r.array_of_tables(doc, "parent", N_PARENT_PORTS)
    parents = []
    for p, t in enumerate(parents_raw):
        where = f"parent[{p + 1}]"
        r.no_unknown(t, {"tx", "rx", "decoder"}, where, table="parent", index=p)
        parents.append(
            PortWiring(
                tx=r.pin(t, "tx", where, "parent", p),
                rx=r.pin(t, "rx", where, "parent", p),
                decoder=r.choice(t, "decoder", where, DECODERS, default=default_decoder, table="parent", index=p),
            )
        )
    leaves_raw = r.array_of_tables(doc, "leaf", N_LEAF_PORTS)
    leaves = []
    for i, t in enumerate(leaves_raw):
        where = f"leaf[{i + 1}]"
        r.no_unknown(
            t,
            {"tx", "rx", "decoder", "led", "button", "light_channels", "dark", "bright", "accel_address", "axis"},
            where,
            table="leaf",
            index=i,
        )
        channels = r.int_list(t, "light_channels", where, N_LIGHT_SENSORS, 0, 7, "leaf", i)
        dark = r.float_list(t, "dark", where, N_LIGHT_SENSORS, (0.0,) * N_LIGHT_SENSORS, "leaf", i)
        bright = r.float_list(t, "bright", where, N_LIGHT_SENSORS, (1.0,) * N_LIGHT_SENSORS, "leaf", i)
        for k in range(N_LIGHT_SENSORS):
            if not bright[k] > dark[k]:
                r.fail(
                    f"sensor {k + 1}: bright ({bright[k]:g}) must be above dark ({dark[k]:g}); recalibrate with 'vmcbraid node calibrate'",
                    "bright",
                    where,
                    table="leaf",
                    index=i,
                )
        address = t.get("accel_address", LIS3DH_ADDRESSES[i % 2])
        if isinstance(address, bool) or address not in LIS3DH_ADDRESSES:
            r.fail(f"expected 0x18 or 0x19 (the LIS3DH address jumper), found {address!r}", "accel_address", where, table="leaf", index=i)
        axis = r.float_list(t, "axis", where, 3, (0.0, 0.0, 1.0), "leaf", i, low=-1.0, high=1.0)
        if sum(c * c for c in axis) < 1e-6:
            r.fail("expected a non-zero vector (the arm's axis in the accelerometer's axes)", "axis", where, table="leaf", index=i)
        button = None
        if "button" in t:
            button = r.pin(t, "button", where, "leaf", i)
        leaves.append(
            LeafWiring(
                port=PortWiring(
                    tx=r.pin(t, "tx", where, "leaf", i),
                    rx=r.pin(t, "rx", where, "leaf", i),
                    decoder=r.choice(t, "decoder", where, DECODERS, default=default_decoder, table="leaf", index=i),
                ),
                led=r.pin(t, "led", where, "leaf", i),
                button=button,
                light_channels=tuple(channels),  # type: ignore[arg-type]
                dark=tuple(dark),  # type: ignore[arg-type]
                bright=tuple(bright),  # type: ignore[arg-type]
                accel_address=int(address),
                axis=tuple(axis),  # type: ignore[arg-type]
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
    _check_conflicts(w, r)
    return w


def _check_conflicts(w: Wiring, r: "_Reader") -> None:
    # no pin used twice (walk in file order so the error names the second use)
    seen: dict[int, str] = {}
    blocked = dict(RESERVED_PINS)
    blocked.update(SPI_PINS[w.spi_port])
    blocked.update(I2C_PINS.get(w.i2c_bus, {}))

    def claim(pin: int, what: str, key: str, table: str, index: int) -> None:
        if pin in seen:
            r.fail(f"GPIO{pin} is already used by {seen[pin]}; every pin may be used once", key, f"{table}[{index + 1}]", table=table, index=index)
        if pin in blocked:
            r.fail(f"GPIO{pin} is {blocked[pin]}; choose another pin", key, f"{table}[{index + 1}]", table=table, index=index)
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
                r.fail(f"MCP3008 channel {c} is already used by {channels[c]}", "light_channels", f"leaf[{i + 1}]", table="leaf", index=i)
            channels[c] = f"leaf {i + 1} sensor {k + 1}"
    if w.leaves[0].accel_address == w.leaves[1].accel_address:
        r.fail(
            f"both leaves use I2C address 0x{w.leaves[1].accel_address:02x}; set the jumper of one LIS3DH to the other address",
            "accel_address",
            "leaf[2]",
            table="leaf",
            index=1,
        )


class _Reader:
    """Typed access to a parsed document with errors naming file, key and line."""

    def __init__(self, text: str, source: str) -> None:
        self.text = text
        self.source = source

    def fail(self, message: str, key: str | None, where: str | None = None, table: str | None = None, index: int | None = None) -> None:
        full = key if where is None else f"{where}.{key}" if key else where
        line = line_of(self.text, key, table=table, index=index) if table else line_of(self.text, key)
        raise ConfigError(message, source=self.source, key=full, line=line)

    def no_unknown(self, t: dict[str, Any], allowed: set[str], where: str | None, table: str | None = None, index: int | None = None) -> None:
        unknown = sorted(set(t) - allowed)
        if unknown:
            self.fail(f"unknown key; expected one of {', '.join(sorted(allowed))}", unknown[0], where, table, index)

    def table(self, doc: dict[str, Any], key: str, where: str | None = None) -> dict[str, Any]:
        t = doc.get(key, {})
        if not isinstance(t, dict):
            self.fail(f"expected a [{key}] table", key, where)
        return t

    def array_of_tables(self, doc: dict[str, Any], key: str, n: int) -> list[dict[str, Any]]:
        arr = doc.get(key)
        if not isinstance(arr, list) or not all(isinstance(t, dict) for t in arr):
            self.fail(f"expected {n} [[{key}]] tables", key)
        if len(arr) != n:
            self.fail(f"expected exactly {n} [[{key}]] tables, found {len(arr)}", key)
        return arr

    def number(self, t: dict[str, Any], key: str, where: str, default: float, **rng: Any) -> float:
        if key not in t:
            return default
        return require_number(t[key], key=f"{where}.{key}", source=self.source, line=line_of(self.text, key), **rng)

    def integer(self, t: dict[str, Any], key: str, where: str, default: int, low: int | None = None, high: int | None = None) -> int:
        if key not in t:
            return default
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, int) or (low is not None and v < low) or (high is not None and v > high):
            lo = "" if low is None else f" >= {low}"
            hi = "" if high is None else f" <= {high}"
            self.fail(f"expected an integer{lo}{' and' if lo and hi else ''}{hi}, found {v!r}", key, where)
        return int(v)

    def choice(self, t: dict[str, Any], key: str, where: str, options: tuple[str, ...], default: str, table: str | None = None, index: int | None = None) -> str:
        v = t.get(key, default)
        if v not in options:
            self.fail(f"expected one of {', '.join(repr(o) for o in options)}, found {v!r}", key, where, table, index)
        return str(v)

    def pin(self, t: dict[str, Any], key: str, where: str, table: str, index: int) -> int:
        if key not in t:
            self.fail("missing key; expected a BCM GPIO number 2..27", key, where, table, index)
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, int) or v not in GPIO_PINS:
            self.fail(f"expected a BCM GPIO number 0..27 of the 40-pin header, found {v!r} (no such pin)", key, where, table, index)
        return int(v)

    def int_list(self, t: dict[str, Any], key: str, where: str, n: int, low: int, high: int, table: str, index: int) -> list[int]:
        v = t.get(key)
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, int) and not isinstance(x, bool) and low <= x <= high for x in v)
        ):
            self.fail(f"expected a list of {n} integers {low}..{high}, found {v!r}", key, where, table, index)
        return list(v)  # type: ignore[arg-type]

    def float_list(
        self, t: dict[str, Any], key: str, where: str, n: int, default: tuple[float, ...], table: str, index: int, low: float = 0.0, high: float = 1.0
    ) -> list[float]:
        if key not in t:
            return list(default)
        v = t[key]
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and low <= x <= high for x in v)
        ):
            self.fail(f"expected a list of {n} numbers in [{low:g}, {high:g}], found {v!r}", key, where, table, index)
        return [float(x) for x in v]


def set_leaf_values(text: str, leaf_index: int, key: str, values: list[float], source: str = "wiring") -> str:
    """Return ``text`` with ``key = [values]`` set in the ``leaf_index``-th ``[[leaf]]`` table.

    The file is edited as TOML (tomlkit), never by pattern matching: comments, blank lines,
    the order of keys and the layout of every other value stay as they are; an array that
    spanned several lines still does (comments inside the old array's values go with them). The file is checked before (errors name its own lines)
    and the result is parsed again and validated, so a file that would become invalid
    raises :class:`ConfigError`.
    """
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
