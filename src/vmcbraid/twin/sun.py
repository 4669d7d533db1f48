"""The sun as a light source of the twin's world: where it stands, and how bright it is.

The sun's position (apparent elevation, with refraction, and azimuth clockwise from
north) comes from the ``astral`` package (NOAA's solar position equations; checked against
pvlib's NREL SPA in the tests). The rest is this module's:

* **the clock**: scenario time ``t`` (seconds) is the local clock time ``time`` on ``date``
  plus ``t · speed`` (``speed`` sun seconds per scenario second: 1 = real time; a
  scenario with ``end_time`` runs the day from ``time`` to ``end_time`` over its duration);
  local clock time is UTC + ``utc_offset`` hours;
* **the site**: ``north`` is the direction of geographic north in the world frame, degrees
  from ``+y`` (away from the experimenter) towards ``+x`` (right): ``north = 0`` puts north
  straight ahead, ``north = 180`` behind the experimenter;
* **direct light** (calibrated units on a surface facing the sun): ``intensity`` times the
  clear-sky attenuation through the air mass, ``0.7^(AM^0.678)`` relative to the sun at the
  zenith (Meinel & Meinel), with Kasten & Young's air mass; none below the horizon;
* **sky light**: ``diffuse`` times ``sin(elevation)`` (none below the horizon), spread over
  the same sky directions as the room light (so shades and the structure block it).

The world asks for the sun at steps of :func:`Sun.step` scenario seconds (the sun moves by
about a quarter of a degree from one to the next), so the light is recomputed a few
hundred times over a day, not at every sensor reading.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

NEEDS = ("astral",)
"""The Python packages the sun's position needs (the ``twin`` extra)."""


@dataclass(frozen=True, slots=True)
class Sun:
    """The sun of a scenario (``[environment.sun]``, docs/twin.md).

    Attributes:
        latitude: degrees north (-90..90).
        longitude: degrees east (-180..180).
        date: the day.
        time: local clock time at scenario time 0 (hours, 0..24).
        utc_offset: hours the local clock is ahead of UTC.
        speed: sun seconds per scenario second (1: real time).
        north: direction of north in the world frame (degrees from +y towards +x).
        intensity: direct light with the sun at the zenith (calibrated units).
        diffuse: sky light with the sun at the zenith (calibrated units).
    """

    latitude: float
    longitude: float
    date: _dt.date
    time: float = 12.0
    utc_offset: float = 0.0
    speed: float = 1.0
    north: float = 0.0
    intensity: float = 1.0
    diffuse: float = 0.2

    def moment(self, t: float) -> _dt.datetime:
        """The moment (UTC, aware) at scenario time ``t`` seconds."""
        local = _dt.datetime.combine(self.date, _dt.time(0, 0)) + _dt.timedelta(hours=self.time, seconds=t * self.speed)
        return (local - _dt.timedelta(hours=self.utc_offset)).replace(tzinfo=_dt.UTC)

    def step(self) -> float:
        """Scenario seconds between two recomputations of the sun (it moves 15° an hour:
        60 sun seconds are a quarter of a degree), at most 60 s."""
        return min(60.0, 60.0 / self.speed)

    def position(self, t: float) -> tuple[float, float]:
        """(apparent elevation, azimuth clockwise from north), degrees, at scenario time ``t``."""
        # astral (the twin extra) only for a scenario with a sun
        from astral import Observer
        from astral.sun import azimuth, elevation

        obs = Observer(self.latitude, self.longitude, 0.0)
        when = self.moment(t)
        return float(elevation(obs, when, with_refraction=True)), float(azimuth(obs, when))

    def direction(self, t: float) -> np.ndarray:
        """Unit vector towards the sun in the world frame at scenario time ``t``."""
        return direction_from(*self.position(t), self.north)

    def light(self, t: float) -> tuple[np.ndarray, float, float]:
        """(direction, direct light, sky light) at scenario time ``t`` (the direction read-only:
        the same sun at the same time is computed once in a process, :data:`SUN_CACHE`)."""
        return _light(self, t)


SUN_CACHE = 4096
"""Moments of the sun kept once computed (every growth in one room asks for the same ones)."""


@lru_cache(maxsize=SUN_CACHE)
def _light(sun: Sun, t: float) -> tuple[np.ndarray, float, float]:
    elev, az = sun.position(t)
    d = direction_from(elev, az, sun.north)
    d.flags.writeable = False
    return d, sun.intensity * direct_factor(elev), sun.diffuse * sky_factor(elev)


def direction_from(elevation_deg: float, azimuth_deg: float, north_deg: float) -> np.ndarray:
    """World vector towards a sun at ``elevation_deg`` and compass ``azimuth_deg`` for a
    site whose north is ``north_deg`` from +y towards +x."""
    n = math.radians(north_deg)
    north = np.array([math.sin(n), math.cos(n), 0.0])
    east = np.array([math.cos(n), -math.sin(n), 0.0])
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return math.cos(e) * (math.sin(a) * east + math.cos(a) * north) + np.array([0.0, 0.0, math.sin(e)])


def air_mass(elevation_deg: float) -> float:
    """Relative optical air mass (Kasten & Young 1989); infinite below the horizon."""
    if elevation_deg <= 0.0:
        return math.inf
    z = 90.0 - elevation_deg
    return 1.0 / (math.cos(math.radians(z)) + 0.50572 * (96.07995 - z) ** -1.6364)


def direct_factor(elevation_deg: float) -> float:
    """Direct light relative to the sun at the zenith: ``0.7^(AM^0.678) / 0.7``; 0 below the horizon."""
    am = air_mass(elevation_deg)
    if not math.isfinite(am):
        return 0.0
    return 0.7 ** (am**0.678) / 0.7 ** (air_mass(90.0) ** 0.678)


def sky_factor(elevation_deg: float) -> float:
    """Sky light relative to the sun at the zenith: ``sin(elevation)``, 0 below the horizon."""
    return max(0.0, math.sin(math.radians(elevation_deg)))
