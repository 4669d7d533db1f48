"""Scenario files of the twin (``format = "vmcbraid.scenario"``, ``version = 1``).

A scenario gives the structure at the start, the environment (room light, lamps, shades),
timed events, the duration, the seed, the wiring mode and optionally auto-grow. The whole
file is checked when it is loaded — unknown keys, bad values, unknown modules, lamps or
shades, events in the past or after the end — and every problem is one
:class:`~vmcbraid.model.ConfigError` naming the file, the key (``event[3].module``) and the
line, before anything runs. The format is documented in ``docs/twin.md``.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..files import load_genome, read_text
from ..model import ConfigError, Genome, RunConstants, Structure
from ..model.errors import StructureError
from ..model.genome import DEFAULT_WAIT_MAX, DEFAULT_WAIT_MIN, leaves_warning
from ..model.geometry import vec2, vec3
from ..model.ids import check_module_id
from ..model.limits import MAX_SPEED, MIN_PERIOD, MIN_SPEED
from ..model.reader import REQUIRED as NO_DEFAULT
from ..model.reader import Document, Table, found, path_of, read_toml, short
from ..model.structure import LEVELS, LeafPort
from .environment import Environment, Lamp, Shade
from .events import EVENTS, Event
from .links import LinkModel
from .sun import Sun
from .values import FrozenMap, frozen

SCENARIO_FORMAT_VERSION = 1
DEFAULT_WAIT = (DEFAULT_WAIT_MIN, DEFAULT_WAIT_MAX)  # seconds between iterations when the scenario gives no wait bounds
WIRING_MODES = ("fast", "faithful")
SUGGESTED = "suggested"

# the keys of each action come from the one table of event types (twin/events.py)
ACTIONS: dict[str, dict[str, str]] = {name: dict(e.keys) for name, e in EVENTS.items()}
REQUIRED: dict[str, tuple[str, ...]] = {name: e.required for name, e in EVENTS.items() if e.required}


@dataclass(frozen=True, slots=True)
class ModuleDecl:
    """A module of the starting structure or of an ``add_module`` event (a value).

    Attributes:
        id: module id.
        level: L0, L1 or L2.
        parents: leaf ports its root plugs into (empty: stands on the floor); given as any
            sequence, kept as a tuple.
        position: base position (metres) when it stands on the floor.
        lean, lean_azimuth, turn: placement angles (degrees, see :class:`~vmcbraid.model.geometry.Placement`).
    """

    id: str
    level: str = "L0"
    parents: tuple[str, ...] = ()
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lean: float = 0.0
    lean_azimuth: float = 180.0
    turn: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "parents", tuple(self.parents))
        object.__setattr__(self, "position", tuple(self.position))


@dataclass(frozen=True, slots=True)
class AutoGrow:
    """Auto-grow: add a module at the suggested leaf once the suggestion is stable.

    Attributes:
        enabled: grow at all.
        stable_for: seconds (virtual) the suggestion must stay the same leaf.
        max_modules: stop growing at this many modules.
        max_level: levels climb L0 → L1 → L2 along a branch and stop at this level;
            a leaf of a module at ``max_level`` grows a module of ``max_level``.
        check_every: seconds between checks of the suggestion.
        start_after: no growth before this time (seconds).
        max_depth: at most this many modules from the root to a tip (None: no limit).
        margin: another leaf replaces the current suggestion only when its share is larger
            by more than this (0..1); keeps near ties from resetting the stable time.
    """

    enabled: bool = False
    stable_for: float = 60.0
    max_modules: int = 5
    max_level: str = "L2"
    check_every: float = 1.0
    start_after: float = 0.0
    margin: float = 0.01
    max_depth: int | None = None


@dataclass(frozen=True, slots=True)
class Photoresistor:
    """How a leaf's 4 photoresistors really respond, against the calibration the node uses:
    ``raw = dark + offset + gain·level·(bright − dark)`` per sensor (the node still calibrates
    with its ``dark`` and ``bright``, so a gain of 0.8 reads 80 % of the light). The default,
    gain 1 and offset 0, is a perfectly calibrated sensor."""

    gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    offset: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Sensor noise: ``light_noise`` on each raw ADC fraction, ``accel_noise`` in g per axis;
    ``photoresistors``: per leaf port (``RPN1-2``), a response other than the calibrated one."""

    light_noise: float = 0.004
    accel_noise: float = 0.01
    photoresistors: Mapping[str, Photoresistor] = field(default_factory=FrozenMap)

    def __post_init__(self) -> None:
        object.__setattr__(self, "photoresistors", frozen(self.photoresistors))

    def photoresistor(self, port: str) -> Photoresistor | None:
        """The response of the leaf port's sensors (None: calibrated exactly)."""
        return self.photoresistors.get(port)


@dataclass(frozen=True, slots=True)
class Scenario:
    """A parsed, checked scenario, as a value: running it (a twin, a growth) never changes
    it, and a variant is ``dataclasses.replace(scenario, genome=...)``. ``modules``,
    ``events`` and ``warnings`` are kept as tuples (given as any sequence). See the module
    docstring and ``docs/twin.md``."""

    name: str
    description: str
    duration: float
    seed: int
    wiring: str
    genome: Genome
    constants: RunConstants
    link: LinkModel
    sensors: SensorModel
    environment: Environment
    self_shading: bool
    modules: tuple[ModuleDecl, ...]
    events: tuple[Event, ...]
    autogrow: AutoGrow
    source: str = "scenario"
    text: str | None = field(default=None, compare=False)
    document: Document | None = field(default=None, compare=False)
    warnings: tuple[str, ...] = ()  # printed before a run (e.g. more free leaves than 1/sigma)
    event_ports: frozenset[str] = frozenset()  # leaf ports add_module events plug into by name

    def __post_init__(self) -> None:
        object.__setattr__(self, "modules", tuple(self.modules))
        object.__setattr__(self, "events", tuple(self.events))
        object.__setattr__(self, "warnings", tuple(self.warnings))
        object.__setattr__(self, "event_ports", frozenset(self.event_ports))

    def error(self, message: str, key: str | None = None, event: int | None = None) -> ConfigError:
        """A :class:`ConfigError` located in this scenario (``event`` = event index; ``key``
        relative to that event, else a full key such as ``constants.wait_max``)."""
        if event is not None:
            key = f"event[{event}].{key}" if key else f"event[{event}]"
        doc = self.document
        if doc is None and self.text:
            try:
                doc = read_toml(self.text, self.source)
            except ConfigError:
                doc = None
        line = doc.line(path_of(key)) if doc is not None and key else None
        return ConfigError(message, source=self.source, key=key, line=line)


# --- loading -----------------------------------------------------------------------------
TOP_KEYS = (
    "format",
    "version",
    "name",
    "description",
    "duration",
    "seed",
    "wiring",
    "genome",
    "constants",
    "link",
    "sensors",
    "environment",
    "module",
    "event",
    "autogrow",
)
DURATION_LIMIT = 365 * 86400.0
"""The longest scenario (seconds of virtual time): one year."""
SEED_LIMIT = 2**63 - 1
MAX_MODULES = 10_000
"""The most modules a scenario may start with, add, or auto-grow to."""
MAX_EVENTS = 100_000
LAMP_LIMIT = 1000.0
"""The largest lamp intensity or room light accepted."""
SPACE_LIMIT = 1000.0
"""The largest coordinate or size accepted (metres)."""


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and check a scenario file; raise :class:`ConfigError` naming file and key."""
    p = Path(path)
    try:
        text = read_text(p)
    except ConfigError as exc:
        if exc.message == "file not found":
            raise ConfigError("file not found; expected a scenario TOML file", source=str(p)) from None
        raise
    return parse_scenario(text, str(p), base_dir=p.parent)


def parse_scenario(text: str, source: str = "scenario", base_dir: str | os.PathLike[str] | None = None) -> Scenario:
    """Parse and check scenario text (see :func:`load_scenario`)."""
    doc = read_toml(text, source, "scenario", (SCENARIO_FORMAT_VERSION,))
    root = doc.root
    root.only(TOP_KEYS)
    name = root.text("name", Path(source).stem, max_len=200)
    description = root.text("description", "")
    duration = root.number("duration", low=0.0, high=DURATION_LIMIT, low_open=True, unit=" s")
    seed = root.integer("seed", 0, low=0, high=SEED_LIMIT)
    wiring = root.choice("wiring", WIRING_MODES, "fast")
    genome = _genome(root, base_dir)
    constants = RunConstants.from_table(root.table("constants"))
    if constants.wait_max < MIN_PERIOD:
        raise root.table("constants").error(
            f"the twin needs a wait between iterations: set wait_max >= {MIN_PERIOD:g} (seconds)", "wait_max"
        )
    link = _link(root.table("link"))
    sensors = _sensors(root.table("sensors"))
    env, self_shading = _environment(root.table("environment"), duration)
    modules = _modules(root)
    events = _events(root, duration)
    autogrow = _autogrow(root.table("autogrow"))
    sc = Scenario(
        name,
        description,
        duration,
        seed,
        wiring,
        genome,
        constants,
        link,
        sensors,
        env,
        self_shading,
        tuple(modules),
        tuple(events),
        autogrow,
        source,
        text,
        doc,
    )
    event_ports, warnings = _check_story(sc)
    return replace(sc, event_ports=event_ports, warnings=warnings)


def _genome(root: Table, base_dir: str | os.PathLike[str] | None) -> Genome:
    v = root.get("genome", "paper")
    if isinstance(v, Mapping):
        return Genome.from_table(root.table("genome"), allow=())
    if v == "paper":
        return Genome.PAPER
    if isinstance(v, str) and 0 < len(v) <= 4096:
        p = Path(v)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        try:
            return load_genome(p)
        except ConfigError as exc:
            if exc.line is None and exc.key is None:  # the file itself: not found, unreadable
                raise root.error(f"genome file {short(str(p), 80)}: {exc.message}", "genome") from None
            raise
    raise root.error(f'expected "paper", a genome file name or a [genome] table, found {found(v)}', "genome")


def _link(t: Table) -> LinkModel:
    t.only({"latency", "noise", "quantisation"})
    return LinkModel(
        latency=t.number("latency", 0.05, low=0.0, high=60.0, unit=" s"),
        noise=t.number("noise", 0.003, low=0.0, high=0.2),
        quantisation=t.number("quantisation", 0.001, low=0.0, high=0.2),
    )


GAIN_LIMIT = 10.0
"""The largest photoresistor gain a scenario may give (``sensors.photoresistor.PORT.gain``)."""


def _sensors(t: Table) -> SensorModel:
    t.only({"light_noise", "accel_noise", "photoresistor"})
    responses: dict[str, Photoresistor] = {}
    if "photoresistor" in t:
        pt = t.table("photoresistor")
        for port in pt:
            try:
                LeafPort.parse(port)
            except StructureError as exc:
                raise pt.error(f"the key must be a leaf port: {exc.message}", port) from None
            lt = pt.table(port)
            lt.only({"gain", "offset"})
            responses[port] = Photoresistor(
                gain=lt.numbers("gain", 4, (1.0,) * 4, low=0.0, high=GAIN_LIMIT, low_open=True),  # type: ignore[arg-type]  # numbers(k, 4): 4 items
                offset=lt.numbers("offset", 4, (0.0,) * 4, low=-1.0, high=1.0),  # type: ignore[arg-type]  # 4 items
            )
    return SensorModel(
        light_noise=t.number("light_noise", 0.004, low=0.0, high=0.5),
        accel_noise=t.number("accel_noise", 0.01, low=0.0, high=0.5),
        photoresistors=responses,
    )


def _vector(
    t: Table, key: str, n: int, default: Any = None, *, low: float = -SPACE_LIMIT, nonzero: bool = False
) -> tuple[float, ...]:
    v = t.numbers(
        key,
        n,
        NO_DEFAULT if default is None else default,
        low=low,
        high=SPACE_LIMIT,
        what=f"a list of {n} numbers in [{low:g}, {SPACE_LIMIT:g}]",
    )
    if nonzero and all(x == 0.0 for x in v):
        raise t.error("expected a direction, found the zero vector", key)
    return v


def _lamp(t: Table, existing: Lamp | None = None) -> Lamp:
    base = existing or Lamp(id="", position=(0.0, 0.0, 0.0))
    lamp_id = t.text("id", max_len=100, nonempty=True)
    if existing is None and "position" not in t:
        raise t.error(f"missing key; a new lamp {lamp_id!r} needs a position [x, y, z] (metres)", "position")
    return Lamp(
        id=lamp_id,
        position=vec3(_vector(t, "position", 3, base.position)),
        intensity=t.number("intensity", base.intensity, low=0.0, high=LAMP_LIMIT),
        direction=vec3(_vector(t, "direction", 3, base.direction, nonzero=True)),
        beam_width=t.number("beam_width", base.beam_width, low=0.0, high=360.0, low_open=True, unit=" degrees"),
        on=t.boolean("on", base.on),
    )


def _shade(t: Table, existing: Shade | None = None) -> Shade:
    base = existing or Shade(id="", center=(0.0, 0.0, 0.0))
    shade_id = t.text("id", max_len=100, nonempty=True)
    if existing is None and "center" not in t:
        raise t.error(f"missing key; a new shade {shade_id!r} needs a center [x, y, z] (metres)", "center")
    return Shade(
        id=shade_id,
        center=vec3(_vector(t, "center", 3, base.center)),
        normal=vec3(_vector(t, "normal", 3, base.normal, nonzero=True)),
        size=vec2(_vector(t, "size", 2, base.size, low=0.0)),
        opacity=t.number("opacity", base.opacity, low=0.0, high=1.0),
    )


_SUN_KEYS = {
    "latitude",
    "longitude",
    "date",
    "time",
    "end_time",
    "speed",
    "utc_offset",
    "north",
    "intensity",
    "diffuse",
}


def _clock_hours(t: Table, key: str, default: str) -> float:
    """A local time of day (TOML time ``06:30:00`` or a string ``"06:30"``) as hours 0..24."""
    v = t.get(key, default)
    if isinstance(v, str):
        try:
            v = dt.time.fromisoformat(v)
        except ValueError:
            raise t.error(f'expected a time of day such as "06:30" or 06:30:00, found {found(v)}', key) from None
    if not isinstance(v, dt.time) or isinstance(v, dt.datetime):
        raise t.error(f'expected a time of day such as "06:30" or 06:30:00, found {found(v)}', key)
    if v.tzinfo is not None:
        raise t.error("expected a local time of day without a time zone (give utc_offset instead)", key)
    return v.hour + v.minute / 60.0 + (v.second + v.microsecond / 1e6) / 3600.0


def _sun(t: Table, duration: float) -> Sun:
    t.only(_SUN_KEYS)
    lat = t.number("latitude", low=-90.0, high=90.0, unit=" degrees")
    lon = t.number("longitude", low=-180.0, high=180.0, unit=" degrees")
    if "date" not in t:
        raise t.error("missing key; expected a date such as 2024-06-21", "date")
    date = t.get("date")
    if isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError:
            raise t.error(f"expected a date such as 2024-06-21, found {found(date)}", "date") from None
    if isinstance(date, dt.datetime) or not isinstance(date, dt.date):
        raise t.error(
            f"expected a date such as 2024-06-21 (no time of day: that is `time`), found {found(date)}", "date"
        )
    start = _clock_hours(t, "time", "12:00")
    if "end_time" in t and "speed" in t:
        raise t.error("give either end_time (the day's course over the scenario) or speed, not both", "speed")
    speed = t.number("speed", 1.0, low=MIN_SPEED, high=MAX_SPEED)
    if "end_time" in t:
        end = _clock_hours(t, "end_time", "12:00")
        if end <= start:
            raise t.error(
                f"end_time must be after time ({start:g} h); the sun's course stays within one day", "end_time"
            )
        speed = (end - start) * 3600.0 / duration
    return Sun(
        latitude=lat,
        longitude=lon,
        date=date,
        time=start,
        utc_offset=t.number("utc_offset", float(round(lon / 15.0)), low=-14.0, high=14.0, unit=" h"),
        speed=speed,
        north=t.number("north", 0.0, low=-360.0, high=360.0, unit=" degrees"),
        intensity=t.number("intensity", 1.0, low=0.0, high=LAMP_LIMIT),
        diffuse=t.number("diffuse", 0.2, low=0.0, high=LAMP_LIMIT),
    )


def _environment(t: Table, duration: float = 1.0) -> tuple[Environment, bool]:
    t.only({"ambient", "self_shading", "lamp", "shade", "sun"})
    ambient = t.number("ambient", 0.0, low=0.0, high=LAMP_LIMIT)
    sun = _sun(t.table("sun"), duration) if "sun" in t else None
    self_shading = t.boolean("self_shading", True)
    lamps: dict[str, Lamp] = {}
    for lt in t.tables("lamp", high=1000):
        lt.only({"id", "position", "direction", "intensity", "beam_width", "on"})
        lamp = _lamp(lt)
        if lamp.id in lamps:
            raise lt.error(f"lamp {lamp.id!r} is defined twice", "id")
        lamps[lamp.id] = lamp
    shades: dict[str, Shade] = {}
    for st in t.tables("shade", high=1000):
        st.only({"id", "center", "normal", "size", "opacity"})
        shade = _shade(st)
        if shade.id in shades:
            raise st.error(f"shade {shade.id!r} is defined twice", "id")
        shades[shade.id] = shade
    return Environment(ambient, lamps, shades, sun), self_shading


def _placement_keys(t: Table) -> dict[str, Any]:
    return {
        "lean": t.number("lean", 0.0, low=-180.0, high=180.0, unit=" degrees"),
        "lean_azimuth": t.number("lean_azimuth", 180.0, low=-360.0, high=360.0, unit=" degrees"),
        "turn": t.number("turn", 0.0, low=-360.0, high=360.0, unit=" degrees"),
        "position": _vector(t, "position", 3, (0.0, 0.0, 0.0)),
    }


def _module_id(t: Table, key: str) -> str:
    if key not in t:
        raise t.error('missing key; expected a module id such as "RPN1"', key)
    return check_module_id(t.get(key), source=t.source, key=t.key(key), line=t.line(key))


def _parents(t: Table, key: str, allow_suggested: bool) -> list[str]:
    v = t.get(key, [])
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
        alt = ' or "suggested"' if allow_suggested else ""
        raise t.error(f"expected a leaf port such as 'RPN1-1' (or a list of up to 3){alt}, found {found(v)}", key)
    if len(items) > 3:
        raise t.error(f"a module has at most 3 parent ports, found {len(items)}", key)
    if SUGGESTED in items:
        if not allow_suggested or len(items) != 1:
            raise t.error('"suggested" stands alone and only in add_module events', key)
        return [SUGGESTED]
    for x in items:
        try:
            LeafPort.parse(x)
        except StructureError as exc:
            raise t.error(exc.message, key) from None
    return list(items)


def _modules(root: Table) -> list[ModuleDecl]:
    out = []
    for t in root.tables("module", high=MAX_MODULES):
        t.only({"id", "level", "parent", "lean", "lean_azimuth", "turn", "position"})
        mid = _module_id(t, "id")
        level = t.choice("level", LEVELS, "L0")
        parents = _parents(t, "parent", allow_suggested=False)
        out.append(ModuleDecl(mid, level, tuple(parents), **_placement_keys(t)))
    return out


def _events(root: Table, duration: float) -> list[Event]:
    out: list[Event] = []
    last = 0.0
    for i, t in enumerate(root.tables("event", high=MAX_EVENTS)):
        at = t.number("at", low=-DURATION_LIMIT, high=DURATION_LIMIT, unit=" s")
        if at < 0.0:
            raise t.error(f"{at:g} s is in the past: events happen at 0 s or later", "at")
        if at < last:
            raise t.error(
                f"{at:g} s is in the past: the event before it is at {last:g} s (list events in time order)", "at"
            )
        if at > duration:
            raise t.error(f"{at:g} s is after the end of the scenario (duration = {duration:g} s)", "at")
        last = at
        action = t.text("action", max_len=100)
        if action not in ACTIONS:
            raise t.error(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}", "action")
        spec = ACTIONS[action]
        t.only({"at", "action", "label", *spec})
        for req in REQUIRED.get(action, ()):
            if req not in t:
                raise t.error(f"missing key; a {action} event needs {req!r}", req)
        label = t.text("label", "", max_len=200)
        params: dict[str, Any] = {}
        for k, kind in spec.items():
            if k not in t:
                continue
            if kind in ("module", "newmodule"):
                params[k] = _module_id(t, k)
            elif kind == "id":
                params[k] = t.text(k, max_len=100, nonempty=True)
            elif kind == "level":
                params[k] = t.choice(k, LEVELS)
            elif kind == "parent":
                params[k] = _parents(t, k, allow_suggested=True)
            elif kind == "port":
                val = t.get(k)
                if not isinstance(val, str):
                    raise t.error(f"expected one leaf port such as 'RPN1-1', found {found(val)}", k)
                params[k] = _parents(t, k, allow_suggested=False)[0]
            elif kind == "nonneg":
                params[k] = t.number(k, low=0.0, high=LAMP_LIMIT)
            elif kind == "positive":
                params[k] = t.number(k, low=0.0, high=DURATION_LIMIT, low_open=True, unit=" s")
            elif kind == "unit":
                params[k] = t.number(k, low=0.0, high=1.0)
            elif kind == "angle":
                params[k] = t.number(k, low=-360.0, high=360.0, unit=" degrees")
            elif kind == "angle360":
                params[k] = t.number(k, low=0.0, high=360.0, low_open=True, unit=" degrees")
            elif kind == "vector3":
                params[k] = _vector(t, k, 3, nonzero=(k in ("direction", "normal")))
            elif kind == "pair":
                params[k] = _vector(t, k, 2, low=0.0)
            elif kind == "bool":
                params[k] = t.boolean(k)
        if action == "add_module":
            params.setdefault("level", "L2")
        out.append(Event(i, at, action, params, label))
    return out


def _autogrow(t: Table) -> AutoGrow:
    t.only({"enabled", "stable_for", "max_modules", "max_level", "max_depth", "check_every", "start_after", "margin"})
    return AutoGrow(
        enabled=t.boolean("enabled", bool(t.data)),
        stable_for=t.number("stable_for", 60.0, low=0.0, high=DURATION_LIMIT, low_open=True, unit=" s"),
        max_modules=t.integer("max_modules", 5, low=1, high=MAX_MODULES),
        max_level=t.choice("max_level", LEVELS, "L2"),
        check_every=t.number("check_every", 1.0, low=MIN_PERIOD, high=DURATION_LIMIT, unit=" s"),
        start_after=t.number("start_after", 0.0, low=0.0, high=DURATION_LIMIT, unit=" s"),
        margin=t.number("margin", 0.01, low=0.0, high=1.0),
        max_depth=t.integer("max_depth", None, low=1, high=MAX_MODULES),
    )


def _check_story(sc: Scenario) -> tuple[frozenset[str], tuple[str, ...]]:
    """Walk the events in order against the structure they act on; raise on the first that
    names an unknown module, lamp or shade, or does something impossible. Returns the leaf
    ports ``add_module`` events plug into by name, and the warnings to print before a run."""
    event_ports: set[str] = set()
    st = Structure()
    for i, m in enumerate(sc.modules):
        try:
            st.add_module(m.id, m.level)
        except StructureError as exc:
            raise sc.error(exc.message, f"module[{i}].id") from None
    for i, m in enumerate(sc.modules):
        for parent in m.parents:
            try:
                st.attach(m.id, parent)
            except StructureError as exc:
                raise sc.error(exc.message, f"module[{i}].parent") from None
    if not sc.modules:
        raise sc.error("the scenario needs at least one [[module]] to start with", "module")
    lamps = set(sc.environment.lamps)
    shades = set(sc.environment.shades)
    uncertain = False  # after an add at the suggested leaf, ports are only known at run time
    most_free = 0  # the most free leaves the story can reach (auto-grow adds at most one per module)

    def count_free() -> None:
        nonlocal most_free
        grow = max(0, sc.autogrow.max_modules - len(st)) if sc.autogrow.enabled else 0
        most_free = max(most_free, st.free_leaf_count() + grow)

    count_free()

    def need_module(ev: Event, key: str = "module") -> str:
        mid = ev.params[key]
        if mid not in st:
            known = ", ".join(st.ids) or "none"
            raise sc.error(f"unknown module {mid!r} at {ev.at:g} s (modules then: {known})", key, ev.index)
        return mid

    for ev in sc.events:
        a, p = ev.action, ev.params
        if a == "lamp":
            if p["id"] not in lamps and "position" not in p:
                raise sc.error(
                    f"unknown lamp {p['id']!r}; a new lamp needs a position [x, y, z] (metres)", "id", ev.index
                )
            lamps.add(p["id"])
        elif a == "remove_lamp":
            if p["id"] not in lamps:
                raise sc.error(
                    f"unknown lamp {p['id']!r} (lamps then: {', '.join(sorted(lamps)) or 'none'})", "id", ev.index
                )
            lamps.discard(p["id"])
        elif a == "shade":
            if p["id"] not in shades and "center" not in p:
                raise sc.error(
                    f"unknown shade {p['id']!r}; a new shade needs a center [x, y, z] (metres)", "id", ev.index
                )
            shades.add(p["id"])
        elif a == "remove_shade":
            if p["id"] not in shades:
                raise sc.error(
                    f"unknown shade {p['id']!r} (shades then: {', '.join(sorted(shades)) or 'none'})", "id", ev.index
                )
            shades.discard(p["id"])
        elif a == "add_module":
            try:
                st.add_module(p["id"], p["level"])
            except StructureError as exc:
                raise sc.error(exc.message, "id", ev.index) from None
            if p["parent"] == [SUGGESTED]:
                uncertain = True
            else:
                event_ports.update(p["parent"])
                for port in p["parent"]:
                    pm = LeafPort.parse(port).module
                    if pm not in st:
                        raise sc.error(
                            f"unknown module {pm!r} in leaf port {port!r} at {ev.at:g} s", "parent", ev.index
                        )
                    try:
                        st.attach(p["id"], port)
                    except StructureError as exc:
                        if not uncertain:
                            raise sc.error(exc.message, "parent", ev.index) from None
        elif a == "remove_module":
            mid = need_module(ev)
            for leaf, child in st.children(mid):  # its children stay, as roots
                st.detach(child, LeafPort(mid, leaf))
            st.remove_module(mid)
        elif a in ("unplug", "replug"):
            mid = need_module(ev)
            port = p.get("port")
            if port is not None and LeafPort.parse(port).module not in st:
                raise sc.error(
                    f"unknown module {LeafPort.parse(port).module!r} in leaf port {port!r}", "port", ev.index
                )
            if (
                a == "unplug"
                and port is not None
                and not uncertain
                and LeafPort.parse(port) not in st.module(mid).parents
            ):
                raise sc.error(f"module {mid!r} is not plugged into {port!r} at {ev.at:g} s", "port", ev.index)
        elif ACTIONS[a].get("module") == "module":  # any other event acting on a module (tilt, crash, ...)
            need_module(ev)
        count_free()
    warning = leaves_warning(most_free, sc.constants.sigma)
    if warning:
        grown = " (counting auto-grow up to max_modules)" if sc.autogrow.enabled else ""
        return frozenset(event_ports), (f"{sc.source}: the structure can reach {warning}{grown}",)
    return frozenset(event_ports), ()
