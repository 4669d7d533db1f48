"""The twin's environment: room light, lamps, shades and the sun.

An :class:`Environment` says what lights the structure; :class:`~vmcbraid.twin.world.World`
turns it and the modules' placements into the light at every photoresistor
(:mod:`vmcbraid.twin.shading`). Scenarios give one, events change the world's one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from .sun import Sun
from .values import FrozenMap, frozen


@dataclass(frozen=True, slots=True)
class Lamp:
    """A lamp: a point source with a beam.

    Attributes:
        id: name used by events.
        position: (x, y, z) metres.
        intensity: calibrated light units at 1 m on the beam axis (inverse-square).
        direction: beam direction (any length; need not be unit).
        beam_width: full width at half maximum of the beam (degrees; 360 = all around).
        on: switched on.
    """

    id: str
    position: tuple[float, float, float]
    intensity: float = 1.0
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    beam_width: float = 90.0
    on: bool = True


@dataclass(frozen=True, slots=True)
class Shade:
    """An opaque (or partly transparent) rectangle.

    Attributes:
        id: name used by events.
        center: (x, y, z) metres.
        normal: direction the rectangle faces (any length).
        size: (width, height) metres; height runs along the world's up direction projected
            onto the rectangle (along +y when the shade lies flat).
        opacity: fraction of light blocked (0..1).
    """

    id: str
    center: tuple[float, float, float]
    normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    size: tuple[float, float] = (1.0, 1.0)
    opacity: float = 1.0


@dataclass(frozen=True, slots=True)
class Environment:
    """Room light, lamps, shades and the sun, as a value: ``ambient`` is room light in
    calibrated units (0..1); ``lamps`` and ``shades`` read-only mappings by id (given as any
    mapping); ``sun`` (None: no sun) follows the world's clock. Change one with
    :meth:`with_lamp`, :meth:`without_lamp`, :meth:`with_shade`, :meth:`without_shade` or
    ``dataclasses.replace(env, ambient=...)``: each gives a new environment."""

    ambient: float = 0.0
    lamps: Mapping[str, Lamp] = field(default_factory=FrozenMap)
    shades: Mapping[str, Shade] = field(default_factory=FrozenMap)
    sun: Sun | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "lamps", frozen(self.lamps))
        object.__setattr__(self, "shades", frozen(self.shades))

    def with_lamp(self, lamp: Lamp) -> Environment:
        """This environment with ``lamp`` added, or in place of the lamp of its id."""
        return replace(self, lamps={**self.lamps, lamp.id: lamp})

    def without_lamp(self, lamp_id: str) -> Environment:
        """This environment without the lamp ``lamp_id`` (no such lamp: the same lamps)."""
        return replace(self, lamps={k: v for k, v in self.lamps.items() if k != lamp_id})

    def with_shade(self, shade: Shade) -> Environment:
        """This environment with ``shade`` added, or in place of the shade of its id."""
        return replace(self, shades={**self.shades, shade.id: shade})

    def without_shade(self, shade_id: str) -> Environment:
        """This environment without the shade ``shade_id``."""
        return replace(self, shades={k: v for k, v in self.shades.items() if k != shade_id})
