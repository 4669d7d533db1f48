"""The twin's world over a run: every module's placement, the lamps, shades and sun, per change.

A replayed station CSV knows values, not geometry; this log is how a twin run's geometry
reaches the 3D view and ``vmcbraid export`` afterwards. The twin keeps one
:class:`WorldLog` per run (:attr:`vmcbraid.twin.engine.Twin.world_log`) and, with
``--out DIR``, writes it to ``DIR/world.jsonl`` as it goes: JSON lines, a header

    {"format": "vmcbraid.world", "version": 1, "levels": {"L0": {"stem": 0.45, ...}, ...}}

then one line per change of the world (an event, a module added or removed), with the time
in the run's seconds (the twin's virtual time, the records' ``time``)::

    {"time": 1800.0, "ambient": 0.25, "self_shading": true,
     "modules": [{"id": "RPN3", "level": "L2", "mount": ["RPN2", 1], "position": [0, 0, 0],
                  "lean": 120.0, "lean_azimuth": 90.0, "turn": 0.0}, ...],
     "lamps": [{"id": "left", "position": [...], "direction": [...], "intensity": 0.8,
                "beam_width": 70.0, "on": true}],
     "shades": [{"id": "board", "center": [...], "normal": [...], "size": [1.2, 1.6], "opacity": 1.0}],
     "sun": {"latitude": 48.2, "longitude": 16.4, "date": "2024-06-21", "time": 5.0, "utc_offset": 2.0,
             "speed": 19.2, "north": 180.0, "intensity": 1.0, "diffuse": 0.2} | null}

The sun's motion is not logged: it follows from ``sun`` and the time (:mod:`vmcbraid.twin.sun`).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import threading
from bisect import bisect_right
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

from ..files import read_text
from ..model import ConfigError
from ..model.geometry import LEVEL_GEOMETRY, Placement, Pose, poses_of, vec2, vec3
from ..model.reader import read_json_lines
from .sun import Sun
from .world import Environment, Lamp, Shade, World

WORLD_FORMAT = "vmcbraid.world"
WORLD_VERSION = 1
WORLD_FILE = "world.jsonl"
"""The file name the twin writes into its ``--out`` folder."""


@dataclass(frozen=True, slots=True)
class WorldState:
    """The world at one moment: placements and environment (copies, never changed)."""

    time: float
    placements: tuple[Placement, ...]
    ambient: float = 0.0
    self_shading: bool = True
    lamps: tuple[Lamp, ...] = ()
    shades: tuple[Shade, ...] = ()
    sun: Sun | None = None

    @classmethod
    def of(cls, world: World, time: float) -> WorldState:
        env = world.environment
        return cls(
            time=float(time),
            placements=tuple(world.placements.values()),
            ambient=env.ambient,
            self_shading=world.self_shading,
            lamps=tuple(env.lamps.values()),
            shades=tuple(env.shades.values()),
            sun=env.sun,
        )

    def world(self, time: float | None = None) -> World:
        """A world with this state (its sun at ``time``, default this state's time)."""
        env = Environment(
            self.ambient,
            {lp.id: lp for lp in self.lamps},
            {sh.id: sh for sh in self.shades},
            self.sun,
        )
        t = self.time if time is None else float(time)
        w = World(env, self.self_shading, clock=lambda: t)
        for p in self.placements:
            w.place(p)
        return w

    def poses(self) -> dict[str, Pose]:
        """Every module's pose (:func:`vmcbraid.model.geometry.poses_of`)."""
        return poses_of({p.id: p for p in self.placements})

    def levels(self) -> dict[str, str]:
        return {p.id: p.level for p in self.placements}

    def to_json(self) -> dict[str, Any]:
        return {
            "time": self.time,
            "ambient": self.ambient,
            "self_shading": self.self_shading,
            "modules": [
                {
                    "id": p.id,
                    "level": p.level,
                    "mount": list(p.mount) if p.mount else None,
                    "position": list(p.position),
                    "lean": p.lean,
                    "lean_azimuth": p.lean_azimuth,
                    "turn": p.turn,
                }
                for p in self.placements
            ],
            "lamps": [
                {**asdict(lp), "position": list(lp.position), "direction": list(lp.direction)} for lp in self.lamps
            ],
            "shades": [
                {**asdict(sh), "center": list(sh.center), "normal": list(sh.normal), "size": list(sh.size)}
                for sh in self.shades
            ],
            "sun": None if self.sun is None else {**asdict(self.sun), "date": self.sun.date.isoformat()},
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> WorldState:
        placements = []
        for m in d["modules"]:
            mount = m.get("mount")
            if m["level"] not in LEVEL_GEOMETRY:
                raise ValueError(f"unknown level {m['level']!r}")
            placements.append(
                Placement(
                    str(m["id"]),
                    str(m["level"]),
                    (str(mount[0]), int(mount[1])) if mount else None,
                    vec3(m.get("position", (0, 0, 0))),
                    float(m.get("lean", 0.0)),
                    float(m.get("lean_azimuth", 180.0)),
                    float(m.get("turn", 0.0)),
                )
            )
        lamps = tuple(
            Lamp(
                str(x["id"]),
                vec3(x["position"]),
                float(x.get("intensity", 1.0)),
                vec3(x.get("direction", (0, 0, -1))),
                float(x.get("beam_width", 90.0)),
                bool(x.get("on", True)),
            )
            for x in d.get("lamps", [])
        )
        shades = tuple(
            Shade(
                str(x["id"]),
                vec3(x["center"]),
                vec3(x.get("normal", (1, 0, 0))),
                vec2(x.get("size", (1, 1))),
                float(x.get("opacity", 1.0)),
            )
            for x in d.get("shades", [])
        )
        s = d.get("sun")
        sun = None
        if s is not None:
            sun = Sun(
                float(s["latitude"]),
                float(s["longitude"]),
                _dt.date.fromisoformat(s["date"]),
                float(s.get("time", 12.0)),
                float(s.get("utc_offset", 0.0)),
                float(s.get("speed", 1.0)),
                float(s.get("north", 0.0)),
                float(s.get("intensity", 1.0)),
                float(s.get("diffuse", 0.2)),
            )
        return cls(
            float(d["time"]),
            tuple(placements),
            float(d.get("ambient", 0.0)),
            bool(d.get("self_shading", True)),
            lamps,
            shades,
            sun,
        )


class WorldLog:
    """The world's states over a run, oldest first; thread-safe (the twin writes, a
    dashboard reads).

    Args:
        path: write the log there as it grows (JSON lines, see the module docstring);
            None keeps it in memory only.
    """

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        self._lock = threading.Lock()
        self._states: list[WorldState] = []
        self._times: list[float] = []
        self._version: int | None = None
        self._file: IO[str] | None = None
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", encoding="utf-8")
            self._file.write(json.dumps(header()) + "\n")
            self._file.flush()

    def observe(self, world: World, time: float) -> bool:
        """Record the world at ``time`` if it changed since the last call; True if recorded."""
        if world.version == self._version:
            return False
        self._version = world.version
        self.append(WorldState.of(world, time))
        return True

    def append(self, state: WorldState) -> None:
        with self._lock:
            if self._states and state.time < self._times[-1]:
                raise ValueError("world states must be appended in time order")
            if self._states and state.time == self._times[-1]:
                self._states[-1] = state  # several changes at one moment: keep the last
            else:
                self._states.append(state)
                self._times.append(state.time)
            if self._file is not None:
                self._file.write(json.dumps(state.to_json(), separators=(",", ":")) + "\n")
                self._file.flush()

    def at(self, time: float) -> WorldState | None:
        """The state in force at ``time`` (the first one for earlier times); None if empty."""
        with self._lock:
            if not self._states:
                return None
            k = bisect_right(self._times, time) - 1
            return self._states[max(k, 0)]

    @property
    def states(self) -> list[WorldState]:
        with self._lock:
            return list(self._states)

    def __len__(self) -> int:
        with self._lock:
            return len(self._states)

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> WorldLog:
        """Read a ``world.jsonl``; a foreign or broken file is one :class:`ConfigError`
        naming the file and line."""
        source = str(path)
        text = read_text(path)
        log = cls()
        if not text.strip():
            raise ConfigError(f"empty file; expected a {WORLD_FORMAT} log (JSON lines)", source=source, line=1)
        first = True
        for n, d in read_json_lines(text, source):
            if first:
                first = False
                if d.get("format") != WORLD_FORMAT:
                    raise ConfigError(f"expected a header line with format = {WORLD_FORMAT!r}", source=source, line=n)
                if d.get("version") != WORLD_VERSION:
                    raise ConfigError(
                        f"version {d.get('version')!r} of {WORLD_FORMAT} is not known; expected {WORLD_VERSION}",
                        source=source,
                        line=n,
                    )
                continue
            try:
                log.append(WorldState.from_json(d))
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                what = f"missing key {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
                raise ConfigError(f"not a world state: {what}", source=source, line=n) from None
        return log


def header() -> dict[str, Any]:
    """The first line of a world log: format, version and the levels' geometry (metres, degrees)."""
    return {
        "format": WORLD_FORMAT,
        "version": WORLD_VERSION,
        "levels": {
            k: {"stem": g.stem, "arm": g.arm, "splay": g.splay, "radius": g.radius} for k, g in LEVEL_GEOMETRY.items()
        },
    }
