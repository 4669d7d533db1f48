"""Scenario files of the twin (``format = "vmcbraid.scenario"``, ``version = 1``).

A scenario gives the structure at the start, the environment (room light, lamps, shades),
timed events, the duration, the seed, the wiring mode and optionally auto-grow. The whole
file is checked when it is loaded — unknown keys, bad values, unknown modules, lamps or
shades, events in the past or after the end — and every problem is one
:class:`~vmcbraid.model.ConfigError` naming the file, the key (``event[3].module``) and the
line, before anything runs. The format is documented in ``docs/twin.md``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..model import ConfigError, Genome, RunConstants
from ..model.structure import LEVELS, LeafPort
from ..model.errors import StructureError
from ..model.tomldoc import check_format, line_of, parse_toml, require_number
from .events import EVENTS
from .links import LinkModel
from .sun import Sun
from .world import Environment, Lamp, Shade

SCENARIO_FORMAT_VERSION = 1
DEFAULT_WAIT = (1.0, 3.0)  # seconds between iterations when the scenario gives no wait bounds
WIRING_MODES = ("fast", "faithful")
SUGGESTED = "suggested"

# the keys of each action come from the one table of event types (twin/events.py)
ACTIONS: dict[str, dict[str, str]] = {name: dict(e.keys) for name, e in EVENTS.items()}
REQUIRED: dict[str, tuple[str, ...]] = {name: e.required for name, e in EVENTS.items() if e.required}


@dataclass(slots=True)
class ModuleDecl:
    """A module of the starting structure or of an ``add_module`` event.

    Attributes:
        id: module id.
        level: L0, L1 or L2.
        parents: leaf ports its root plugs into (empty: stands on the floor), or
            ``["suggested"]`` for the suggested leaf at the time it is added.
        position: base position (metres) when it stands on the floor.
        lean, lean_azimuth, turn: placement angles (degrees, see :class:`~vmcbraid.twin.world.Placement`).
    """

    id: str
    level: str = "L0"
    parents: list[str] = field(default_factory=list)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lean: float = 0.0
    lean_azimuth: float = 180.0
    turn: float = 0.0


@dataclass(slots=True)
class Event:
    """A timed event.

    Attributes:
        index: position in the file (0-based), used in messages as ``event[index]``.
        at: virtual time (seconds from the start).
        action: one of :data:`ACTIONS`.
        params: the action's keys (validated).
        label: short name shown in summaries (e.g. the paper's state "A").
    """

    index: int
    at: float
    action: str
    params: dict[str, Any]
    label: str = ""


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
class SensorModel:
    """Sensor noise: ``light_noise`` on each raw ADC fraction, ``accel_noise`` in g per axis."""

    light_noise: float = 0.004
    accel_noise: float = 0.01


@dataclass(slots=True)
class Scenario:
    """A parsed, checked scenario. See the module docstring and ``docs/twin.md``."""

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
    modules: list[ModuleDecl]
    events: list[Event]
    autogrow: AutoGrow
    source: str = "scenario"
    text: str | None = None

    def error(self, message: str, key: str | None = None, event: int | None = None) -> ConfigError:
        """A :class:`ConfigError` located in this scenario (``event`` = event index)."""
        line = None
        if event is not None:
            line = line_of(self.text, key, table="event", index=event)
            key = f"event[{event}].{key}" if key else f"event[{event}]"
        elif key:
            line = line_of(self.text, key.split(".")[-1])
        return ConfigError(message, source=self.source, key=key, line=line)


# --- loading -----------------------------------------------------------------------------
def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and check a scenario file; raise :class:`ConfigError` naming file and key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found; expected a scenario TOML file", source=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the file ({exc})", source=str(p)) from None
    return parse_scenario(text, str(p), base_dir=p.parent)


def builtin_scenario_text(name: str = "interactive-growth") -> str:
    """The text of a scenario shipped inside the package (``vmcbraid/data/scenarios/NAME.toml``;
    :mod:`vmcbraid.twin.builtin` lists them)."""
    return resources.files("vmcbraid").joinpath("data", "scenarios", f"{name}.toml").read_text(encoding="utf-8")


def parse_scenario(text: str, source: str = "scenario", base_dir: str | os.PathLike[str] | None = None) -> Scenario:
    """Parse and check scenario text (see :func:`load_scenario`)."""
    doc = parse_toml(text, source)
    check_format(doc, "scenario", (SCENARIO_FORMAT_VERSION,), source)
    r = _Reader(doc, source, text)
    r.only(doc, None, {"format", "version", "name", "description", "duration", "seed", "wiring", "genome",
                       "constants", "link", "sensors", "environment", "module", "event", "autogrow"})
    name = r.text(doc, "name", default=Path(source).stem)
    description = r.text(doc, "description", default="")
    duration = r.number(doc, "duration", low=0.0, low_open=True)
    seed = r.integer(doc, "seed", default=0)
    wiring = r.text(doc, "wiring", default="fast")
    if wiring not in WIRING_MODES:
        raise r.err(f"expected one of {', '.join(WIRING_MODES)}, found {wiring!r}", "wiring")
    genome = _genome(doc.get("genome", "paper"), r, base_dir)
    constants_doc = doc.get("constants", {})
    if not isinstance(constants_doc, Mapping):
        raise r.err("expected a table [constants]", "constants")
    if "wait_min" not in constants_doc and "wait_max" not in constants_doc:
        # as a node started without wait options: a random wait of 1..3 s between iterations
        constants_doc = {**constants_doc, "wait_min": DEFAULT_WAIT[0], "wait_max": DEFAULT_WAIT[1]}
    constants = RunConstants.from_mapping(constants_doc, source, text)
    if constants.wait_max <= 0.0:
        raise r.err("the twin needs a wait between iterations: set wait_max > 0 (seconds)", "constants.wait_max")
    link = _link(r.table(doc, "link"), r)
    sensors = _sensors(r.table(doc, "sensors"), r)
    env, self_shading = _environment(r.table(doc, "environment"), r, duration)
    modules = _modules(doc.get("module", []), r)
    events = _events(doc.get("event", []), r, duration)
    autogrow = _autogrow(r.table(doc, "autogrow"), r)
    sc = Scenario(name, description, duration, seed, wiring, genome, constants, link, sensors, env, self_shading,
                  modules, events, autogrow, source, text)
    _check_story(sc)
    return sc


class _Reader:
    def __init__(self, doc: Mapping[str, Any], source: str, text: str) -> None:
        self.doc = doc
        self.source = source
        self.text_ = text

    def err(self, message: str, key: str, table: str | None = None, index: int | None = None) -> ConfigError:
        leaf = key.split(".")[-1]
        line = line_of(self.text_, leaf, table=table, index=index) if table else line_of(self.text_, leaf)
        return ConfigError(message, source=self.source, key=key, line=line)

    def only(self, d: Mapping[str, Any], prefix: str | None, allowed: set[str], table: str | None = None, index: int | None = None) -> None:
        for k in d:
            if k not in allowed:
                full = f"{prefix}.{k}" if prefix else k
                raise self.err(f"unknown key; expected one of {', '.join(sorted(allowed))}", full, table, index)

    def table(self, d: Mapping[str, Any], key: str) -> Mapping[str, Any]:
        v = d.get(key, {})
        if not isinstance(v, Mapping):
            raise self.err(f"expected a table [{key}], found {type(v).__name__}", key)
        return v

    def number(self, d: Mapping[str, Any], key: str, full: str | None = None, default: float | None = None,
               table: str | None = None, index: int | None = None, **rng: Any) -> float:
        full = full or key
        if key not in d:
            if default is None:
                raise self.err("missing key; expected a number", full, table, index)
            return default
        line = line_of(self.text_, key, table=table, index=index) if table else line_of(self.text_, key)
        return require_number(d[key], key=full, source=self.source, line=line, **rng)

    def integer(self, d: Mapping[str, Any], key: str, full: str | None = None, default: int | None = None, low: int | None = None,
                table: str | None = None, index: int | None = None) -> int:
        full = full or key
        if key not in d:
            if default is None:
                raise self.err("missing key; expected an integer", full, table, index)
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(f"expected an integer, found {v!r}", full, table, index)
        if low is not None and v < low:
            raise self.err(f"expected an integer >= {low}, found {v}", full, table, index)
        return v

    def text(self, d: Mapping[str, Any], key: str, full: str | None = None, default: str | None = None,
             table: str | None = None, index: int | None = None) -> str:
        full = full or key
        if key not in d:
            if default is None:
                raise self.err("missing key; expected a string", full, table, index)
            return default
        v = d[key]
        if not isinstance(v, str):
            raise self.err(f"expected a string, found {v!r}", full, table, index)
        return v

    def boolean(self, d: Mapping[str, Any], key: str, full: str | None = None, default: bool = False,
                table: str | None = None, index: int | None = None) -> bool:
        full = full or key
        if key not in d:
            return default
        v = d[key]
        if not isinstance(v, bool):
            raise self.err(f"expected true or false, found {v!r}", full, table, index)
        return v

    def vector(self, d: Mapping[str, Any], key: str, n: int, full: str | None = None, default: tuple[float, ...] | None = None,
               table: str | None = None, index: int | None = None, low: float | None = None, nonzero: bool = False) -> tuple[float, ...]:
        full = full or key
        if key not in d:
            if default is None:
                raise self.err(f"missing key; expected a list of {n} numbers", full, table, index)
            return default
        v = d[key]
        if not isinstance(v, list) or len(v) != n or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise self.err(f"expected a list of {n} numbers, found {v!r}", full, table, index)
        out = tuple(float(x) for x in v)
        if any(not math.isfinite(x) for x in out) or (low is not None and any(x < low for x in out)):
            raise self.err(f"expected {n} finite numbers{'' if low is None else f' >= {low:g}'}, found {v!r}", full, table, index)
        if nonzero and all(x == 0.0 for x in out):
            raise self.err("expected a direction, found the zero vector", full, table, index)
        return out


def _genome(v: Any, r: _Reader, base_dir: str | os.PathLike[str] | None) -> Genome:
    if isinstance(v, Mapping):
        return Genome.from_mapping(dict(v), r.source, r.text_)
    if v == "paper":
        return Genome.PAPER
    if isinstance(v, str):
        p = Path(v)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        from ..files import load_genome

        return load_genome(p)
    raise r.err(f'expected "paper", a genome file name or a [genome] table, found {v!r}', "genome")


def _link(d: Mapping[str, Any], r: _Reader) -> LinkModel:
    r.only(d, "link", {"latency", "noise", "quantisation"})
    return LinkModel(
        latency=r.number(d, "latency", "link.latency", default=0.05, low=0.0),
        noise=r.number(d, "noise", "link.noise", default=0.003, low=0.0, high=0.2),
        quantisation=r.number(d, "quantisation", "link.quantisation", default=0.001, low=0.0, high=0.2),
    )


def _sensors(d: Mapping[str, Any], r: _Reader) -> SensorModel:
    r.only(d, "sensors", {"light_noise", "accel_noise"})
    return SensorModel(
        light_noise=r.number(d, "light_noise", "sensors.light_noise", default=0.004, low=0.0, high=0.5),
        accel_noise=r.number(d, "accel_noise", "sensors.accel_noise", default=0.01, low=0.0, high=0.5),
    )


def _lamp(d: Any, r: _Reader, key: str, table: str | None, index: int | None, existing: Lamp | None = None) -> Lamp:
    if not isinstance(d, Mapping):
        raise r.err("expected a table", key, table, index)
    base = existing or Lamp(id="", position=(0.0, 0.0, 0.0))
    lamp_id = r.text(d, "id", f"{key}.id", table=table, index=index)
    if existing is None and "position" not in d:
        raise r.err(f"missing key; a new lamp {lamp_id!r} needs a position [x, y, z] (metres)", f"{key}.position", table, index)
    return Lamp(
        id=lamp_id,
        position=r.vector(d, "position", 3, f"{key}.position", base.position, table, index),  # type: ignore[arg-type]
        intensity=r.number(d, "intensity", f"{key}.intensity", base.intensity, table, index, low=0.0),
        direction=r.vector(d, "direction", 3, f"{key}.direction", base.direction, table, index, nonzero=True),  # type: ignore[arg-type]
        beam_width=r.number(d, "beam_width", f"{key}.beam_width", base.beam_width, table, index, low=0.0, high=360.0, low_open=True),
        on=r.boolean(d, "on", f"{key}.on", base.on, table, index),
    )


def _shade(d: Any, r: _Reader, key: str, table: str | None, index: int | None, existing: Shade | None = None) -> Shade:
    if not isinstance(d, Mapping):
        raise r.err("expected a table", key, table, index)
    base = existing or Shade(id="", center=(0.0, 0.0, 0.0))
    shade_id = r.text(d, "id", f"{key}.id", table=table, index=index)
    if existing is None and "center" not in d:
        raise r.err(f"missing key; a new shade {shade_id!r} needs a center [x, y, z] (metres)", f"{key}.center", table, index)
    return Shade(
        id=shade_id,
        center=r.vector(d, "center", 3, f"{key}.center", base.center, table, index),  # type: ignore[arg-type]
        normal=r.vector(d, "normal", 3, f"{key}.normal", base.normal, table, index, nonzero=True),  # type: ignore[arg-type]
        size=r.vector(d, "size", 2, f"{key}.size", base.size, table, index, low=0.0),  # type: ignore[arg-type]
        opacity=r.number(d, "opacity", f"{key}.opacity", base.opacity, table, index, low=0.0, high=1.0),
    )


_SUN_KEYS = {"latitude", "longitude", "date", "time", "end_time", "speed", "utc_offset", "north", "intensity", "diffuse"}


def _clock_hours(v: Any, r: _Reader, key: str) -> float:
    """A local time of day (TOML time ``06:30:00`` or a string ``"06:30"``) as hours 0..24."""
    import datetime as dt

    if isinstance(v, str):
        try:
            v = dt.time.fromisoformat(v)
        except ValueError:
            raise r.err(f'expected a time of day such as "06:30" or 06:30:00, found {v!r}', key) from None
    if not isinstance(v, dt.time) or isinstance(v, dt.datetime):
        raise r.err(f'expected a time of day such as "06:30" or 06:30:00, found {v!r}', key)
    if v.tzinfo is not None:
        raise r.err("expected a local time of day without a time zone (give utc_offset instead)", key)
    return v.hour + v.minute / 60.0 + (v.second + v.microsecond / 1e6) / 3600.0


def _sun(d: Any, r: _Reader, duration: float) -> Sun:
    import datetime as dt

    if not isinstance(d, Mapping):
        raise r.err("expected a table [environment.sun]", "environment.sun")
    r.only(d, "environment.sun", _SUN_KEYS)
    lat = r.number(d, "latitude", "environment.sun.latitude", low=-90.0, high=90.0)
    lon = r.number(d, "longitude", "environment.sun.longitude", low=-180.0, high=180.0)
    if "date" not in d:
        raise r.err('missing key; expected a date such as 2024-06-21', "environment.sun.date")
    date = d["date"]
    if isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError:
            raise r.err(f"expected a date such as 2024-06-21, found {date!r}", "environment.sun.date") from None
    if isinstance(date, dt.datetime) or not isinstance(date, dt.date):
        raise r.err(f"expected a date such as 2024-06-21 (no time of day: that is `time`), found {date!r}", "environment.sun.date")
    start = _clock_hours(d.get("time", "12:00"), r, "environment.sun.time")
    if "end_time" in d and "speed" in d:
        raise r.err("give either end_time (the day's course over the scenario) or speed, not both", "environment.sun.speed")
    speed = r.number(d, "speed", "environment.sun.speed", default=1.0, low=0.0, low_open=True, high=1e6)
    if "end_time" in d:
        end = _clock_hours(d["end_time"], r, "environment.sun.end_time")
        if end <= start:
            raise r.err(f"end_time must be after time ({start:g} h); the sun's course stays within one day", "environment.sun.end_time")
        speed = (end - start) * 3600.0 / duration
    return Sun(
        latitude=lat,
        longitude=lon,
        date=date,
        time=start,
        utc_offset=r.number(d, "utc_offset", "environment.sun.utc_offset", default=float(round(lon / 15.0)), low=-14.0, high=14.0),
        speed=speed,
        north=r.number(d, "north", "environment.sun.north", default=0.0, low=-360.0, high=360.0),
        intensity=r.number(d, "intensity", "environment.sun.intensity", default=1.0, low=0.0),
        diffuse=r.number(d, "diffuse", "environment.sun.diffuse", default=0.2, low=0.0),
    )


def _environment(d: Mapping[str, Any], r: _Reader, duration: float = 1.0) -> tuple[Environment, bool]:
    r.only(d, "environment", {"ambient", "self_shading", "lamp", "shade", "sun"})
    env = Environment(ambient=r.number(d, "ambient", "environment.ambient", default=0.0, low=0.0))
    if "sun" in d:
        env.sun = _sun(d["sun"], r, duration)
    self_shading = r.boolean(d, "self_shading", "environment.self_shading", default=True)
    lamps = d.get("lamp", [])
    if not isinstance(lamps, list):
        raise r.err("expected [[environment.lamp]] tables", "environment.lamp")
    for i, ld in enumerate(lamps):
        if isinstance(ld, Mapping):
            r.only(ld, f"environment.lamp[{i}]", {"id", "position", "direction", "intensity", "beam_width", "on"}, "environment.lamp", i)
        lamp = _lamp(ld, r, f"environment.lamp[{i}]", "environment.lamp", i)
        if lamp.id in env.lamps:
            raise r.err(f"lamp {lamp.id!r} is defined twice", f"environment.lamp[{i}].id", "environment.lamp", i)
        env.lamps[lamp.id] = lamp
    shades = d.get("shade", [])
    if not isinstance(shades, list):
        raise r.err("expected [[environment.shade]] tables", "environment.shade")
    for i, sd in enumerate(shades):
        if isinstance(sd, Mapping):
            r.only(sd, f"environment.shade[{i}]", {"id", "center", "normal", "size", "opacity"}, "environment.shade", i)
        shade = _shade(sd, r, f"environment.shade[{i}]", "environment.shade", i)
        if shade.id in env.shades:
            raise r.err(f"shade {shade.id!r} is defined twice", f"environment.shade[{i}].id", "environment.shade", i)
        env.shades[shade.id] = shade
    return env, self_shading


def _placement_keys(d: Mapping[str, Any], r: _Reader, key: str, table: str, index: int) -> dict[str, Any]:
    return {
        "lean": r.number(d, "lean", f"{key}.lean", 0.0, table, index, low=-180.0, high=180.0),
        "lean_azimuth": r.number(d, "lean_azimuth", f"{key}.lean_azimuth", 180.0, table, index, low=-360.0, high=360.0),
        "turn": r.number(d, "turn", f"{key}.turn", 0.0, table, index, low=-360.0, high=360.0),
        "position": r.vector(d, "position", 3, f"{key}.position", (0.0, 0.0, 0.0), table, index),
    }


def _parents(v: Any, r: _Reader, key: str, table: str, index: int, allow_suggested: bool) -> list[str]:
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
        alt = ' or "suggested"' if allow_suggested else ""
        raise r.err(f"expected a leaf port such as 'RPN1-1' (or a list of up to 3){alt}, found {v!r}", key, table, index)
    if len(items) > 3:
        raise r.err(f"a module has at most 3 parent ports, found {len(items)}", key, table, index)
    if SUGGESTED in items:
        if not allow_suggested or len(items) != 1:
            raise r.err('"suggested" stands alone and only in add_module events', key, table, index)
        return [SUGGESTED]
    for x in items:
        try:
            LeafPort.parse(x)
        except StructureError as exc:
            raise r.err(exc.message, key, table, index) from None
    return list(items)


def _modules(v: Any, r: _Reader) -> list[ModuleDecl]:
    if not isinstance(v, list):
        raise r.err("expected [[module]] tables", "module")
    out = []
    for i, d in enumerate(v):
        key = f"module[{i}]"
        if not isinstance(d, Mapping):
            raise r.err("expected a table", key, "module", i)
        r.only(d, key, {"id", "level", "parent", "lean", "lean_azimuth", "turn", "position"}, "module", i)
        mid = r.text(d, "id", f"{key}.id", table="module", index=i)
        level = r.text(d, "level", f"{key}.level", "L0", "module", i)
        if level not in LEVELS:
            raise r.err(f"expected one of {', '.join(LEVELS)}, found {level!r}", f"{key}.level", "module", i)
        parents = _parents(d.get("parent", []), r, f"{key}.parent", "module", i, allow_suggested=False)
        out.append(ModuleDecl(mid, level, parents, **_placement_keys(d, r, key, "module", i)))
    return out


def _events(v: Any, r: _Reader, duration: float) -> list[Event]:
    if not isinstance(v, list):
        raise r.err("expected [[event]] tables", "event")
    out: list[Event] = []
    last = 0.0
    for i, d in enumerate(v):
        key = f"event[{i}]"
        if not isinstance(d, Mapping):
            raise r.err("expected a table", key, "event", i)
        at = r.number(d, "at", f"{key}.at", table="event", index=i)
        if at < 0.0:
            raise r.err(f"{at:g} s is in the past: events happen at 0 s or later", f"{key}.at", "event", i)
        if at < last:
            raise r.err(f"{at:g} s is in the past: the event before it is at {last:g} s (list events in time order)", f"{key}.at", "event", i)
        if at > duration:
            raise r.err(f"{at:g} s is after the end of the scenario (duration = {duration:g} s)", f"{key}.at", "event", i)
        last = at
        action = r.text(d, "action", f"{key}.action", table="event", index=i)
        if action not in ACTIONS:
            raise r.err(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}", f"{key}.action", "event", i)
        spec = ACTIONS[action]
        r.only(d, key, {"at", "action", "label", *spec}, "event", i)
        for req in REQUIRED.get(action, ()):
            if req not in d:
                raise r.err(f"missing key; a {action} event needs {req!r}", f"{key}.{req}", "event", i)
        label = r.text(d, "label", f"{key}.label", "", "event", i)
        params: dict[str, Any] = {}
        for k, kind in spec.items():
            if k not in d:
                continue
            full = f"{key}.{k}"
            val = d[k]
            if kind in ("module", "newmodule", "id"):
                params[k] = r.text(d, k, full, table="event", index=i)
            elif kind == "level":
                params[k] = r.text(d, k, full, table="event", index=i)
                if params[k] not in LEVELS:
                    raise r.err(f"expected one of {', '.join(LEVELS)}, found {val!r}", full, "event", i)
            elif kind == "parent":
                params[k] = _parents(val, r, full, "event", i, allow_suggested=True)
            elif kind == "port":
                params[k] = _parents(val, r, full, "event", i, allow_suggested=False)[0] if isinstance(val, str) else None
                if params[k] is None:
                    raise r.err(f"expected one leaf port such as 'RPN1-1', found {val!r}", full, "event", i)
            elif kind == "nonneg":
                params[k] = r.number(d, k, full, table="event", index=i, low=0.0)
            elif kind == "positive":
                params[k] = r.number(d, k, full, table="event", index=i, low=0.0, low_open=True)
            elif kind == "unit":
                params[k] = r.number(d, k, full, table="event", index=i, low=0.0, high=1.0)
            elif kind == "angle":
                params[k] = r.number(d, k, full, table="event", index=i, low=-360.0, high=360.0)
            elif kind == "angle360":
                params[k] = r.number(d, k, full, table="event", index=i, low=0.0, high=360.0, low_open=True)
            elif kind == "vector3":
                params[k] = r.vector(d, k, 3, full, table="event", index=i, nonzero=(k in ("direction", "normal")))
            elif kind == "pair":
                params[k] = r.vector(d, k, 2, full, table="event", index=i, low=0.0)
            elif kind == "bool":
                params[k] = r.boolean(d, k, full, table="event", index=i)
        if action == "add_module":
            params.setdefault("level", "L2")
        out.append(Event(i, at, action, params, label))
    return out


def _autogrow(d: Mapping[str, Any], r: _Reader) -> AutoGrow:
    r.only(d, "autogrow", {"enabled", "stable_for", "max_modules", "max_level", "max_depth", "check_every", "start_after", "margin"})
    max_level = r.text(d, "max_level", "autogrow.max_level", "L2")
    if max_level not in LEVELS:
        raise r.err(f"expected one of {', '.join(LEVELS)}, found {max_level!r}", "autogrow.max_level")
    return AutoGrow(
        enabled=r.boolean(d, "enabled", "autogrow.enabled", default=bool(d)),
        stable_for=r.number(d, "stable_for", "autogrow.stable_for", 60.0, low=0.0, low_open=True),
        max_modules=r.integer(d, "max_modules", "autogrow.max_modules", 5, low=1),
        max_level=max_level,
        check_every=r.number(d, "check_every", "autogrow.check_every", 1.0, low=0.0, low_open=True),
        start_after=r.number(d, "start_after", "autogrow.start_after", 0.0, low=0.0),
        margin=r.number(d, "margin", "autogrow.margin", 0.01, low=0.0, high=1.0),
        max_depth=r.integer(d, "max_depth", "autogrow.max_depth", low=1) if "max_depth" in d else None,
    )


def _check_story(sc: Scenario) -> None:
    """Walk the events in order against the structure they act on; raise on the first that
    names an unknown module, lamp or shade, or does something impossible."""
    from ..model import Structure

    st = Structure()
    for i, m in enumerate(sc.modules):
        try:
            st.add_module(m.id, m.level)
        except StructureError as exc:
            raise ConfigError(exc.message, source=sc.source, key=f"module[{i}].id", line=line_of(sc.text, "id", table="module", index=i)) from None
    for i, m in enumerate(sc.modules):
        for p in m.parents:
            try:
                st.attach(m.id, p)
            except StructureError as exc:
                raise ConfigError(exc.message, source=sc.source, key=f"module[{i}].parent", line=line_of(sc.text, "parent", table="module", index=i)) from None
    if not sc.modules:
        raise sc.error("the scenario needs at least one [[module]] to start with", "module")
    lamps = set(sc.environment.lamps)
    shades = set(sc.environment.shades)
    uncertain = False  # after an add at the suggested leaf, ports are only known at run time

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
                raise sc.error(f"unknown lamp {p['id']!r}; a new lamp needs a position [x, y, z] (metres)", "id", ev.index)
            lamps.add(p["id"])
        elif a == "remove_lamp":
            if p["id"] not in lamps:
                raise sc.error(f"unknown lamp {p['id']!r} (lamps then: {', '.join(sorted(lamps)) or 'none'})", "id", ev.index)
            lamps.discard(p["id"])
        elif a == "shade":
            if p["id"] not in shades and "center" not in p:
                raise sc.error(f"unknown shade {p['id']!r}; a new shade needs a center [x, y, z] (metres)", "id", ev.index)
            shades.add(p["id"])
        elif a == "remove_shade":
            if p["id"] not in shades:
                raise sc.error(f"unknown shade {p['id']!r} (shades then: {', '.join(sorted(shades)) or 'none'})", "id", ev.index)
            shades.discard(p["id"])
        elif a == "add_module":
            try:
                st.add_module(p["id"], p["level"])
            except StructureError as exc:
                raise sc.error(exc.message, "id", ev.index) from None
            if p["parent"] == [SUGGESTED]:
                uncertain = True
            else:
                for port in p["parent"]:
                    pm = LeafPort.parse(port).module
                    if pm not in st:
                        raise sc.error(f"unknown module {pm!r} in leaf port {port!r} at {ev.at:g} s", "parent", ev.index)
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
                raise sc.error(f"unknown module {LeafPort.parse(port).module!r} in leaf port {port!r}", "port", ev.index)
            if a == "unplug" and port is not None and not uncertain and LeafPort.parse(port) not in st.module(mid).parents:
                raise sc.error(f"module {mid!r} is not plugged into {port!r} at {ev.at:g} s", "port", ev.index)
        elif ACTIONS[a].get("module") == "module":  # any other event acting on a module (tilt, crash, ...)
            need_module(ev)
