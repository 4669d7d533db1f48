"""What each scenario event means: its keys, what it needs of the wiring, what it does.

This table is the one place that defines an event type. The scenario reader takes each
action's keys and required keys from it (``vmcbraid.twin.scenario.ACTIONS`` / ``REQUIRED``);
the twin (:class:`vmcbraid.twin.engine.Twin`) checks before a run that its wiring back end
can do what every event :attr:`EventType.needs`, and runs an event by calling its
:attr:`EventType.run` with the twin (an :class:`EventTarget`) — the same story in fast and
in faithful wiring, and in the growth evaluator for the events it applies.

Adding an event type is adding one :class:`EventType` to :data:`EVENTS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from ..model.geometry import vec3
from .environment import Lamp, Shade
from .values import frozen
from .world import World

CAPABILITIES = frozenset({"start", "stop", "plug", "unplug", "remove"})
"""What a wiring back end may be able to do to a module (see :class:`vmcbraid.twin.backend.Backend`):
boot its node, switch it off (crash), plug one of its parent ports into a leaf, pull it out,
take the module away."""


@dataclass(frozen=True, slots=True)
class Event:
    """A timed event of a scenario (a value: nothing changes it, nor its ``params``).

    Attributes:
        index: position in the file (0-based), used in messages as ``event[index]``.
        at: virtual time (seconds from the start).
        action: one of :data:`EVENTS`.
        params: the action's keys (validated; a read-only mapping).
        label: short name shown in summaries (e.g. the paper's state "A").
    """

    index: int
    at: float
    action: str
    params: Mapping[str, Any]
    label: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", frozen(self.params))


class EventTarget(Protocol):
    """What an event does its work on: the twin (:class:`vmcbraid.twin.engine.Twin`), or for
    the events it applies, the growth evaluator's plant. World events need only ``world``
    and ``known``."""

    world: World

    def known(self, module: str) -> str:
        """``module`` if it is there now, else a ConfigError naming the modules there are."""
        ...

    def add_module(
        self,
        module: str,
        level: str,
        parents: list[str],
        position: tuple[float, ...] = ...,
        lean: float = ...,
        lean_azimuth: float = ...,
        turn: float = ...,
    ) -> list[str]:
        """Braid a module on; the leaf ports it went into."""
        ...

    def remove_module(self, module: str) -> None:
        """Take a module away (its children stay, as roots)."""
        ...

    def unplug(self, module: str, port: str | None) -> list[str]:
        """Pull the module's root out of ``port`` (None: all); the ports it left."""
        ...

    def replug(self, module: str, port: str | None) -> str:
        """Plug it back (None: where it was); the port."""
        ...

    def crash(self, module: str, down: float | None, ev: Event) -> int:
        """The module's Pi goes down; the iteration it had reached."""
        ...

    def restart(self, module: str) -> tuple[int, int]:
        """Boot it again; (resumed iteration, boot count)."""
        ...


@dataclass(frozen=True)
class EventType:
    """One action of the scenario format.

    Attributes:
        name: the ``action`` value.
        keys: the event's keys and their kinds, for the reader: ``module`` (an existing
            module), ``newmodule``, ``id`` (a lamp or shade), ``level``, ``parent`` (leaf ports
            or "suggested"), ``port`` (one leaf port), ``nonneg``, ``positive``, ``unit``,
            ``angle``, ``angle360``, ``vector3``, ``pair``, ``bool``.
        required: keys the event must have.
        needs: what the wiring back end must be able to do (:data:`CAPABILITIES`); a
            callable of the event when it depends on its keys.
        run: what the event does to the twin; returns the summary's ``result``.
        doc: one line for the docs and messages.
    """

    name: str
    keys: dict[str, str]
    run: Callable[[EventTarget, Event], dict[str, Any]]
    required: tuple[str, ...] = ()
    needs: frozenset[str] | Callable[[Event], frozenset[str]] = field(default=frozenset())
    doc: str = ""

    def needs_of(self, ev: Event) -> frozenset[str]:
        """What the wiring must do for ``ev``."""
        return self.needs(ev) if callable(self.needs) else self.needs


# --- the world ----------------------------------------------------------------------------
def _changes(p: Mapping[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """The event's values of ``keys`` (lists as tuples), for ``dataclasses.replace``."""
    return {k: tuple(p[k]) if isinstance(p[k], (list, tuple)) else p[k] for k in keys if k in p}


def _ambient(tw: EventTarget, ev: Event) -> dict[str, Any]:
    tw.world.environment = replace(tw.world.environment, ambient=ev.params["value"])
    return {}


def _lamp(tw: EventTarget, ev: Event) -> dict[str, Any]:
    p = ev.params
    env = tw.world.environment
    lamp = env.lamps.get(p["id"]) or Lamp(p["id"], vec3(p["position"]))
    tw.world.environment = env.with_lamp(
        replace(lamp, **_changes(p, ("position", "direction", "intensity", "beam_width", "on")))
    )
    return {}


def _remove_lamp(tw: EventTarget, ev: Event) -> dict[str, Any]:
    tw.world.environment = tw.world.environment.without_lamp(ev.params["id"])
    return {}


def _shade(tw: EventTarget, ev: Event) -> dict[str, Any]:
    p = ev.params
    env = tw.world.environment
    shade = env.shades.get(p["id"]) or Shade(p["id"], vec3(p["center"]))
    tw.world.environment = env.with_shade(replace(shade, **_changes(p, ("center", "normal", "size", "opacity"))))
    return {}


def _remove_shade(tw: EventTarget, ev: Event) -> dict[str, Any]:
    tw.world.environment = tw.world.environment.without_shade(ev.params["id"])
    return {}


def _tilt(tw: EventTarget, ev: Event) -> dict[str, Any]:
    tw.world.move(tw.known(ev.params["module"]), **_changes(ev.params, ("lean", "lean_azimuth", "turn")))
    return {}


# --- the structure and the modules ---------------------------------------------------------
def _add_module(tw: EventTarget, ev: Event) -> dict[str, Any]:
    p = ev.params
    parents = tw.add_module(
        p["id"],
        p["level"],
        list(p["parent"]),
        tuple(p.get("position", (0.0, 0.0, 0.0))),
        p.get("lean", 0.0),
        p.get("lean_azimuth", 180.0),
        p.get("turn", 0.0),
    )
    return {"module": p["id"], "port": parents[0] if len(parents) == 1 else parents}


def _remove_module(tw: EventTarget, ev: Event) -> dict[str, Any]:
    tw.remove_module(tw.known(ev.params["module"]))
    return {}


def _unplug(tw: EventTarget, ev: Event) -> dict[str, Any]:
    return {"ports": tw.unplug(tw.known(ev.params["module"]), ev.params.get("port"))}


def _replug(tw: EventTarget, ev: Event) -> dict[str, Any]:
    return {"port": tw.replug(tw.known(ev.params["module"]), ev.params.get("port"))}


def _crash(tw: EventTarget, ev: Event) -> dict[str, Any]:
    return {"iteration": tw.crash(tw.known(ev.params["module"]), ev.params.get("down"), ev)}


def _restart(tw: EventTarget, ev: Event) -> dict[str, Any]:
    resumed, boot = tw.restart(tw.known(ev.params["module"]))
    return {"resumed_iteration": resumed, "boot": boot}


_PLACEMENT = {"lean": "angle", "lean_azimuth": "angle", "turn": "angle"}

EVENTS: dict[str, EventType] = {
    e.name: e
    for e in (
        EventType("mark", {}, lambda tw, ev: {}, doc="nothing: a point where the summary takes the shares"),
        EventType("ambient", {"value": "nonneg"}, _ambient, ("value",), doc="room light"),
        EventType(
            "lamp",
            {
                "id": "id",
                "position": "vector3",
                "direction": "vector3",
                "intensity": "nonneg",
                "beam_width": "angle360",
                "on": "bool",
            },
            _lamp,
            ("id",),
            doc="move, aim, dim or switch a lamp; a new id with a position adds one",
        ),
        EventType("remove_lamp", {"id": "id"}, _remove_lamp, ("id",), doc="take a lamp away"),
        EventType(
            "shade",
            {"id": "id", "center": "vector3", "normal": "vector3", "size": "pair", "opacity": "unit"},
            _shade,
            ("id",),
            doc="place or move a shade (a new one needs a center)",
        ),
        EventType("remove_shade", {"id": "id"}, _remove_shade, ("id",), doc="take a shade away"),
        EventType(
            "tilt",
            {"module": "module", **_PLACEMENT},
            _tilt,
            ("module",),
            doc="tilt or bend a module (its children follow)",
        ),
        EventType(
            "add_module",
            {"id": "newmodule", "level": "level", "parent": "parent", **_PLACEMENT, "position": "vector3"},
            _add_module,
            ("id", "parent"),
            frozenset({"start", "plug"}),
            doc='braid a module on; parent = "suggested" takes the suggested leaf at that moment',
        ),
        EventType(
            "remove_module",
            {"module": "module"},
            _remove_module,
            ("module",),
            frozenset({"remove", "unplug"}),
            doc="take a module away (its children become roots)",
        ),
        EventType(
            "unplug",
            {"module": "module", "port": "port"},
            _unplug,
            ("module",),
            frozenset({"unplug"}),
            doc="pull the module's root out of port (default: all its parents)",
        ),
        EventType(
            "replug",
            {"module": "module", "port": "port"},
            _replug,
            ("module",),
            frozenset({"plug"}),
            doc="plug it back (default: where it was unplugged from)",
        ),
        EventType(
            "crash",
            {"module": "module", "down": "positive"},
            _crash,
            ("module",),
            lambda ev: frozenset({"stop", "start"}) if "down" in ev.params else frozenset({"stop"}),
            doc="the module's Pi crashes (restarts after down seconds if given)",
        ),
        EventType(
            "restart",
            {"module": "module"},
            _restart,
            ("module",),
            frozenset({"start"}),
            doc="it boots again and resumes from its state file",
        ),
    )
}
"""Every event type, by action name."""

AUTOGROW_NEEDS = frozenset({"start", "plug"})
"""What auto-grow needs of the wiring back end."""
