"""The twin's physical world: geometry of Y modules, light and gravity (pure numpy).

Coordinates are metres in a right-handed world frame: ``x`` to the right (as seen by the
experimenter facing the structure), ``y`` away from the experimenter, ``z`` up.

Each module has a local frame: ``z`` along its stem, ``-x`` towards leaf 1 (``RPN1-1``, the
"left" arm when the module stands untilted) and ``+x`` towards leaf 2. The stem rises from the
module's base to the fork; each arm leaves the fork at ``splay`` degrees from the stem, and its
tip carries the leaf board (4 photoresistors around the tube, accelerometer, LED, child plug).
A child module's base sits at a leaf tip and its stem follows that arm's direction; every
module can also be leaned (tilted or bent over) relative to its mount.

Light at a photoresistor (calibrated units: 1 = the bright calibration level):

* ambient room light: ``ambient`` times a sum over fixed sky directions (more from above
  than from the floor), each direction occluded by shades and by the structure's tubes;
* lamps: point sources with intensity (calibrated units at 1 m, inverse-square), a beam
  direction and a beam width (full width at half maximum, degrees), occluded likewise;
* the sun (optional, :mod:`vmcbraid.twin.sun`): parallel light from its direction at the
  world's clock time, and its sky light added to the room light, occluded likewise;
* every photoresistor weights light by ``max(0, n·l)`` (Lambert), ``n`` its own direction.

The result is cached per world :attr:`World.version`; sensors add noise on each reading.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache, lru_cache

import numpy as np

from .sun import Sun

try:  # the ufunc behind np.clip, without its Python wrapper (a plant's arrays are small: calls cost)
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip  # type: ignore[no-redef]

LEVEL_GEOMETRY: dict[str, LevelGeometry] = {}


@dataclass(frozen=True, slots=True)
class LevelGeometry:
    """Shape of one module level (from the paper's description of the braided modules).

    Attributes:
        level: L0, L1 or L2.
        yarns: number of braided yarns.
        yarn_length: length of each yarn (metres).
        stem: stem length from base to fork (metres).
        arm: arm length from fork to leaf tip (metres).
        splay: angle of each arm from the stem (degrees).
        radius: tube radius (metres), used for self-shading.
        base_radius: radius of the base (metres).
    """

    level: str
    yarns: int
    yarn_length: float
    stem: float
    arm: float
    splay: float
    radius: float
    base_radius: float

    @property
    def height(self) -> float:
        """Height of the untilted module, base to leaf tips (metres)."""
        return self.stem + self.arm * math.cos(math.radians(self.splay))


# L0: 48 yarns, about 45 cm base diameter, 70–100 cm high; L1: 24 yarns of 120 cm; L2: 12 of 80 cm.
for _g in (
    LevelGeometry("L0", 48, 1.6, 0.45, 0.45, 30.0, 0.05, 0.225),
    LevelGeometry("L1", 24, 1.2, 0.35, 0.45, 30.0, 0.035, 0.05),
    LevelGeometry("L2", 12, 0.8, 0.25, 0.30, 30.0, 0.02, 0.035),
):
    LEVEL_GEOMETRY[_g.level] = _g

PHOTORESISTOR_AZIMUTHS = (45.0, 135.0, 225.0, 315.0)
"""Directions (degrees) of a leaf's 4 photoresistors around the tube, in the leaf board's
frame (0 = the board's x axis, which points away from the fork's centre line)."""
PHOTORESISTOR_ELEVATION = 20.0
"""Degrees each photoresistor faces towards the arm's tip (from the tube's surface normal)."""


def rotation(axis: Sequence[float], angle_deg: float) -> np.ndarray:
    """Rotation matrix about ``axis`` by ``angle_deg`` degrees (right hand rule)."""
    a = np.asarray(axis, dtype=float)
    n = np.linalg.norm(a)
    if n == 0.0 or angle_deg == 0.0:
        return np.eye(3)
    x, y, z = a / n
    t = math.radians(angle_deg)
    c, s = math.cos(t), math.sin(t)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def lean_rotation(lean_deg: float, azimuth_deg: float) -> np.ndarray:
    """Rotation that tips a frame's z axis by ``lean_deg`` towards ``azimuth_deg`` in its xy
    plane (0 = +x, the leaf 2 side; 180 = -x, the leaf 1 side; 90 = +y)."""
    az = math.radians(azimuth_deg)
    return rotation((-math.sin(az), math.cos(az), 0.0), lean_deg)


def arm_rotation(leaf: int, splay_deg: float) -> np.ndarray:
    """Rotation from a module's frame to the frame of its arm ``leaf`` (1: -x side, 2: +x side)."""
    return rotation((0.0, 1.0, 0.0), -splay_deg if leaf == 1 else splay_deg)


@dataclass(frozen=True, slots=True)
class _LevelFrames:
    """What :meth:`World._append` needs of a level, computed once: stem and arm lengths,
    tube radius, each arm's rotation ``(2, 3, 3)``, and each photoresistor's direction and
    offset from the tip in its arm's frame ``(2, 4, 3)``."""

    stem: float
    arm: float
    radius: float
    arms: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray


@cache
def _level_frames(level: str) -> _LevelFrames:
    g = LEVEL_GEOMETRY[level]
    normals = np.zeros((2, 4, 3))
    offsets = np.zeros((2, 4, 3))
    e = math.radians(PHOTORESISTOR_ELEVATION)
    for leaf in (1, 2):
        outward = -1.0 if leaf == 1 else 1.0  # the board's x axis points away from the module's centre line
        for k, az in enumerate(PHOTORESISTOR_AZIMUTHS):
            a = math.radians(az)
            radial = np.array([outward * math.cos(a), math.sin(a), 0.0])
            normals[leaf - 1, k] = math.cos(e) * radial + np.array([0.0, 0.0, math.sin(e)])
            offsets[leaf - 1, k] = radial * g.radius * 1.2
    arms = np.stack([arm_rotation(1, g.splay), arm_rotation(2, g.splay)])
    for x in (arms, normals, offsets):
        x.flags.writeable = False
    return _LevelFrames(g.stem, g.arm, g.radius, arms, normals, offsets)


@dataclass(frozen=True, slots=True)
class _ModuleFrames:
    """:class:`_LevelFrames` of ``n`` modules stacked for :meth:`World._append`: stem ``(n, 1)``,
    arm ``(n, 1, 1)``, arms ``(n, 2, 3, 3)``, normals and offsets ``(n, 2, 4, 3)``, each tube's
    radius ``(3n,)`` and each photoresistor pair's own arm relative to the first new tube ``(n, 2)``."""

    stem: np.ndarray
    arm: np.ndarray
    arms: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    radii: np.ndarray
    own: np.ndarray


@lru_cache(maxsize=64)
def _frames_of(levels: tuple[str, ...]) -> _ModuleFrames:
    n = len(levels)
    frames = [_level_frames(level) for level in levels]
    out = _ModuleFrames(
        np.array([f.stem for f in frames]).reshape(n, 1),
        np.array([f.arm for f in frames]).reshape(n, 1, 1),
        np.array([f.arms for f in frames]).reshape(n, 2, 3, 3),
        np.array([f.normals for f in frames]).reshape(n, 2, 4, 3),
        np.array([f.offsets for f in frames]).reshape(n, 2, 4, 3),
        np.repeat(np.array([f.radius for f in frames]), 3),
        3 * np.arange(n)[:, None] + np.array([1, 2]),
    )
    for x in (out.stem, out.arm, out.arms, out.normals, out.offsets, out.radii, out.own):
        x.flags.writeable = False
    return out


@dataclass(slots=True)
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


@dataclass(slots=True)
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


@dataclass(slots=True)
class Placement:
    """How a module is placed: its level, mount and lean.

    Attributes:
        id: module id.
        level: L0, L1 or L2.
        mount: ``(module, leaf)`` of the leaf tip it grows from (None: stands on the floor).
        position: base position on the floor (metres) when it has no mount.
        lean: tilt or bend relative to its mount (degrees).
        lean_azimuth: direction of the lean in its own frame (degrees; 180 = towards leaf 1).
        turn: rotation about its own stem before leaning (degrees).
    """

    id: str
    level: str = "L0"
    mount: tuple[str, int] | None = None
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lean: float = 0.0
    lean_azimuth: float = 180.0
    turn: float = 0.0


@dataclass(slots=True)
class Environment:
    """Room light, lamps, shades and the sun. ``ambient`` is room light in calibrated units
    (0..1); ``sun`` (None: no sun) follows the world's clock."""

    ambient: float = 0.0
    lamps: dict[str, Lamp] = field(default_factory=dict)
    shades: dict[str, Shade] = field(default_factory=dict)
    sun: Sun | None = None


@dataclass(slots=True)
class Pose:
    """Where a module is: origin (its base) and rotation (columns = its axes in the world)."""

    origin: np.ndarray
    R: np.ndarray


def _append_rows(buffers: dict[str, np.ndarray], name: str, view: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``view`` followed by ``rows``: written after ``view`` into its buffer (kept in
    ``buffers[name]``) when that has room, into a new buffer of twice the size when not, so
    that adding a module copies only its own rows."""
    n, m = len(view), len(rows)
    buf = buffers.get(name)
    if buf is None or view.base is not buf or len(buf) < n + m:
        buf = np.empty((max(2 * (n + m), 16), *rows.shape[1:]), dtype=rows.dtype)
        buf[:n] = view
        buffers[name] = buf
    buf[n : n + m] = rows
    return buf[: n + m]


@dataclass(slots=True)
class _Rays:
    """Per photoresistor ``p`` and ray ``k`` (room-light directions, the sun, then lamps): the ray
    ``start[p] + t·D[p, k]`` (t in 0..1), the light it brings when no tube blocks it, and
    whether one does. A photoresistor's light is the sum over its unblocked rays."""

    start: np.ndarray
    D: np.ndarray
    term: np.ndarray
    blocked: np.ndarray
    own: np.ndarray
    dd: np.ndarray
    """``|D[p, k]|²``."""
    nrm: np.ndarray
    """Each photoresistor's direction."""
    sky_base: np.ndarray
    """The room light's rays' light per unit of room light (when there is room light: the
    first columns; a move of the sun changes only their scale and the sun's own column)."""
    has_sun: bool
    tubes: _Tubes
    _buffers: dict[str, np.ndarray] = field(default_factory=dict)

    ROWS = ("start", "D", "term", "blocked", "own", "dd", "nrm", "sky_base")

    def extend(self, new: _Rays) -> None:
        """Add ``new``'s photoresistors after these (in place)."""
        for name in self.ROWS:
            setattr(self, name, _append_rows(self._buffers, name, getattr(self, name), getattr(new, name)))


@dataclass(slots=True)
class _Tubes:
    """The structure's tubes (each module's stem and two arms, consecutive) as segments
    ``a + t·E`` (t in 0..1) of radius ``√r2``, with the bounding sphere of each (centre
    ``mid``, ``|mid|²`` and the squared radius ``lim``, a little generous)."""

    a: np.ndarray
    E: np.ndarray
    ee: np.ndarray
    r2: np.ndarray
    mid: np.ndarray
    mm: np.ndarray
    lim: np.ndarray
    _buffers: dict[str, np.ndarray] = field(default_factory=dict)

    FIELDS = ("a", "E", "ee", "r2", "mid", "mm", "lim")

    @classmethod
    def of(cls, seg_a: np.ndarray, seg_b: np.ndarray, radii: np.ndarray) -> _Tubes:
        E = seg_b - seg_a
        ee = np.einsum("ij,ij->i", E, E)
        mid = seg_a + 0.5 * E
        reach = 0.5 * np.sqrt(ee) + radii
        return cls(
            seg_a, E, ee, radii * radii, mid, np.einsum("ij,ij->i", mid, mid), reach * reach * (1.0 + 1e-9) + 1e-12
        )

    def __len__(self) -> int:
        return len(self.a)

    def extend(self, other: _Tubes) -> None:
        """Add ``other``'s tubes after these (in place)."""
        for name in self.FIELDS:
            setattr(self, name, _append_rows(self._buffers, name, getattr(self, name), getattr(other, name)))


def _sky_directions() -> tuple[np.ndarray, np.ndarray]:
    """Directions of the ambient light and their weights (ceiling brighter than floor)."""
    dirs = []
    weights = []
    for elev, n, w in ((90.0, 1, 1.0), (50.0, 6, 1.0), (15.0, 8, 0.8), (-30.0, 6, 0.25)):
        for k in range(n):
            az = math.radians(360.0 * k / n + (30.0 if elev == 50.0 else 0.0))
            e = math.radians(elev)
            dirs.append((math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)))
            weights.append(w)
    d = np.array(dirs)
    w = np.array(weights)
    # normalise: a photoresistor facing straight up in the open sees exactly `ambient`
    w = w / float(np.sum(w * np.maximum(0.0, d[:, 2])))
    return d, w


SKY_DIRECTIONS, SKY_WEIGHTS = _sky_directions()
AMBIENT_RAY_LENGTH = 20.0
"""Metres along which an ambient (or sun) ray can be blocked."""
_SKY_RAYS = SKY_DIRECTIONS * AMBIENT_RAY_LENGTH
_SKY_RAYS.flags.writeable = False
_OPEN = 1.0
"""The shades' visibility when there are none."""


@lru_cache(maxsize=64)
def _sky_rays(P: int) -> np.ndarray:
    """The room light's rays of ``P`` photoresistors, ``(P, K, 3)`` (one read-only array)."""
    return np.broadcast_to(_SKY_RAYS, (P, *_SKY_RAYS.shape))


@lru_cache(maxsize=64)
def _unit(direction: tuple[float, ...]) -> np.ndarray | None:
    """``direction`` divided by its length (None: of length 0)."""
    d = np.asarray(direction, dtype=float)
    dn = np.linalg.norm(d)
    if dn == 0.0:
        return None
    u = d / dn
    u.flags.writeable = False
    return u


class World:
    """Geometry, environment and the noise-free sensor values derived from them.

    Args:
        environment: light sources and shades (changed in place by events; call
            :meth:`changed` afterwards).
        self_shading: the structure's tubes block light.
        clock: the run's time in seconds (the twin's clock: virtual in fast wiring, real in
            faithful); the sun, if any, stands where it stands at that time (recomputed
            every :meth:`Sun.step` seconds).

    Attributes:
        placements: per module id, its placement (insertion order).
        version: bumped on every change; sensor caches compare it.
    """

    def __init__(
        self,
        environment: Environment | None = None,
        self_shading: bool = True,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.environment = environment or Environment()
        self.self_shading = self_shading
        self.clock = clock
        self._sun_step = 0
        self._cache_sun_step = 0
        self.placements: dict[str, Placement] = {}
        self.version = 0
        self._cache_version = -1
        self._index: dict[str, int] = {}
        self._light = np.zeros((0, 2, 4))
        self._up = np.zeros((0, 2, 3))
        self._poses: dict[str, Pose] = {}
        self._py: dict[str, tuple[list[list[float]], list[list[float]]]] = {}
        # changes since the last refresh: modules only added (the light of the others is
        # then updated for the new tubes' shadows alone), or anything else (recomputed)
        self._appended: list[str] = []
        self._full = True
        self._rays: _Rays | None = None

    # --- changes -----------------------------------------------------------------------
    def changed(self) -> None:
        """Mark the world as changed (after editing the environment or a placement)."""
        self.version += 1
        self._full = True

    def place(self, placement: Placement) -> None:
        """Add or replace a module's placement.

        Adding a module to a world whose light is known updates only what the new module
        changes (its own sensors, and the shadows its tubes cast on the others); the light
        is the same as a full recomputation's (``tests/test_twin.py``)."""
        new = placement.id not in self.placements
        self.placements[placement.id] = placement
        self.version += 1
        if new:
            self._appended.append(placement.id)
        else:
            self._full = True

    def remove(self, module: str) -> None:
        """Take a module away (its children, if any, keep their last pose's mount)."""
        self.placements.pop(module, None)
        self.changed()

    # --- geometry ----------------------------------------------------------------------
    def poses(self) -> dict[str, Pose]:
        """Pose of every module (mounted modules after their mount)."""
        self._refresh()
        return self._poses

    def poses_only(self) -> dict[str, Pose]:
        """The same poses as :meth:`poses`, without bringing the sensors' light up to date
        (:meth:`poses` refreshes both; the light's rays cost far more): for views of the
        structure."""
        if self._cache_version == self.version and not self._full and not self._appended:
            return self._poses
        cached = self._poses
        try:
            return self._compute_poses()
        finally:
            self._poses = cached

    def _compute_poses(self) -> dict[str, Pose]:
        self._poses = poses = {}
        pending = list(self.placements.values())
        while pending:
            progress = False
            rest = []
            for p in pending:
                if p.mount is None or p.mount[0] not in self.placements or p.mount[0] in poses:
                    poses[p.id] = self._pose_of(p)
                    progress = True
                else:
                    rest.append(p)
            if not progress:  # a mount cycle cannot happen through Structure; stand them up
                for p in rest:
                    poses[p.id] = Pose(np.asarray(p.position, dtype=float), np.eye(3))
                break
            pending = rest
        return poses

    def leaf_frame(self, module: str, leaf: int) -> tuple[np.ndarray, np.ndarray]:
        """Position of the leaf board (tip) and its rotation (z = the arm's direction)."""
        pose = self.poses()[module]
        g = LEVEL_GEOMETRY[self.placements[module].level]
        return tip_of(pose, g, leaf), pose.R @ arm_rotation(leaf, g.splay)

    # --- sensors -----------------------------------------------------------------------
    def light(self, module: str) -> np.ndarray:
        """Noise-free calibrated light of the 4 photoresistors of both leaves, ``(2, 4)``."""
        self._refresh()
        return self._light[self._index[module]]

    def up(self, module: str) -> np.ndarray:
        """The "up" direction in each leaf board's axes (what its accelerometer reads, in g), ``(2, 3)``."""
        self._refresh()
        return self._up[self._index[module]]

    def sensor_values(self, module: str) -> tuple[list[list[float]], list[list[float]]]:
        """:meth:`light` and :meth:`up` of a module as plain lists (cached; the fast path of
        the twin's sensors)."""
        self._refresh()
        v = self._py.get(module)
        if v is None:
            i = self._index[module]
            v = self._py[module] = (self._light[i].tolist(), self._up[i].tolist())
        return v

    def tilt(self, module: str) -> tuple[float, float]:
        """φ of each leaf, ``1 − θ/180°`` (θ between the arm and up), noise-free."""
        u = self.up(module)
        return tuple(1.0 - math.acos(max(-1.0, min(1.0, float(z)))) / math.pi for z in u[:, 2])  # type: ignore[return-value]

    def leaf_values(self) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
        """Every module's noise-free λ and φ at once: the row of each module, λ ``(n, 2)``
        (the mean of each leaf's 4 photoresistors, each clamped to 1 as the sensors do) and
        φ ``(n, 2)`` (as :meth:`tilt`)."""
        self._refresh()
        light = (
            np.add.reduce(_clip(self._light, 0.0, 1.0), axis=2) / 4 if len(self._light) else np.zeros((0, 2))
        )  # the mean
        tilt = 1.0 - np.arccos(_clip(self._up[:, :, 2], -1.0, 1.0)) / math.pi if len(self._up) else np.zeros((0, 2))
        return self._index, light, tilt

    def sun_time(self) -> float:
        """The time (seconds) at which the sun of the current light stands: the clock's time
        rounded down to the sun's step (0 without a sun or a clock)."""
        return self._sun_step * self.environment.sun.step() if self.environment.sun is not None else 0.0

    def _refresh(self) -> None:
        sun = self.environment.sun
        if sun is not None and self.clock is not None:
            self._sun_step = int(self.clock() // sun.step())
        if self._cache_sun_step != self._sun_step:
            self._py = {}
            if self._cache_version == self.version and not self._full and self._move_sun():
                self._cache_sun_step = self._sun_step  # the sun alone moved on
                return
            self._full = True  # the sun moved: every ray's light changes
        elif self._cache_version == self.version:
            return
        self._py = {}
        if not self._full and self._rays is not None and self._can_append():
            self._append(self._appended)
        else:
            before = self._rays
            self._poses = self._compute_poses()
            self._rays = None
            self._index = {}
            self._up = np.zeros((0, 2, 3))
            self._append(list(self.placements), before)
        self._appended = []
        self._full = False
        self._cache_version = self.version
        self._cache_sun_step = self._sun_step

    def _can_append(self) -> bool:
        """True when the modules added since the last refresh can be posed on those before:
        each mounts on a module already posed (or stands on the floor), and no module posed
        before was waiting for one of them as its mount."""
        posed = set(self._poses)
        for m in self._appended:
            p = self.placements.get(m)
            if p is None or m in posed:
                return False
            if p.mount is not None and p.mount[0] in self.placements and p.mount[0] not in posed:
                return False
            posed.add(m)
        added = set(self._appended)
        return not any(
            p.mount is not None and p.mount[0] in added for m, p in self.placements.items() if m not in added
        )

    def _append(self, ids: list[str], before: _Rays | None = None) -> None:
        """Pose ``ids`` (after the modules already posed) and add their sensors and tubes.

        ``before``: the rays of the last refresh, when this one recomputes every module (the
        world has no rays now). A ray with the same start, direction, own arm and tubes as
        then is blocked as it was, if it was tested then (it brought light): only the rays
        that changed are tested again (a lamp that moved, a shade, the room light switched
        on), and the light is the same as a recomputation's to the last bit."""
        n = len(ids)
        for m in ids:
            if m not in self._poses:
                self._poses[m] = self._pose_of(self.placements[m])
        first_seg = 0 if self._rays is None else len(self._rays.tubes)
        f = _frames_of(tuple(self.placements[m].level for m in ids))
        origin = np.array([self._poses[m].origin for m in ids], dtype=float).reshape(n, 3)
        R = np.array([self._poses[m].R for m in ids], dtype=float).reshape(n, 3, 3)
        fork = origin + R[:, :, 2] * f.stem
        Rl = R[:, None] @ f.arms  # each arm's frame
        tip = fork[:, None, :] + Rl[..., 2] * f.arm  # (n, 2, 3)
        up = np.ascontiguousarray(Rl[..., 2, :])  # the world's z in each board's axes
        # the photoresistors: facing outwards from the tube, tilted towards the tip
        nrm = np.einsum("nlij,nlkj->nlki", Rl, f.normals)
        pos = tip[:, :, None, :] + np.einsum("nlij,nlkj->nlki", Rl, f.offsets)
        fork1 = fork[:, None, :]
        segs_a = np.concatenate([origin[:, None, :], fork1, fork1], axis=1).reshape(-1, 3)  # stem, arm 1, arm 2
        segs_b = np.concatenate([fork1, tip], axis=1).reshape(-1, 3)
        own = first_seg + f.own
        radii = f.radii
        base = len(self._index)
        for i, m in enumerate(ids):
            self._index[m] = base + i
        self._up = np.concatenate([self._up, up]) if len(self._up) else up
        tubes = _Tubes.of(segs_a, segs_b, radii)
        new = self._rays_of(pos.reshape(-1, 3), nrm.reshape(-1, 3), np.repeat(own.reshape(-1), 4), tubes)
        if self._rays is None:
            rays = new
            known = _known_blocked(before, rays)  # the same geometry as before: only changed rays are tested
            needed = rays.term > 0.0
            if known is not None:
                needed &= ~known[0]
        else:
            known = None
            rays = self._rays
            lo = len(rays.start)
            # the sensors there before: only their lit rays that pass the new tubes' bounding
            # sphere can fall into the new shadows (still unblocked, they missed every older tube)
            passing = (rays.term > 0.0) & ~rays.blocked
            if self.self_shading and n:
                passing &= _rays_near_sphere(rays.start, rays.D, rays.dd, *_enclosing_sphere(tubes))
            rays.tubes.extend(tubes)
            rays.extend(new)
            needed = np.empty(rays.term.shape, dtype=bool)
            needed[:lo] = passing
            needed[lo:] = new.term > 0.0
        if self.self_shading and n and len(rays.tubes):
            # the new sensors' rays and those old ones against every tube (their own arm excepted)
            rays.blocked |= _rays_hit_tubes(rays.start, rays.D, rays.dd, rays.own, rays.tubes, needed)
            if known is not None:
                rays.blocked |= known[1]
        self._rays = rays
        total = np.where(rays.blocked, 0.0, rays.term).sum(axis=1)
        self._light = np.maximum(total, 0.0).reshape(-1, 2, 4)

    def _pose_of(self, p: Placement) -> Pose:
        if p.mount is None or p.mount[0] not in self.placements:
            base_R = np.eye(3)
            origin = np.asarray(p.position, dtype=float)
        else:
            parent = self._poses[p.mount[0]]
            pg = LEVEL_GEOMETRY[self.placements[p.mount[0]].level]
            base_R = parent.R @ _level_frames(pg.level).arms[p.mount[1] - 1]
            origin = tip_of(parent, pg, p.mount[1])
        if p.turn:
            base_R = base_R @ rotation((0, 0, 1), p.turn)
        if p.lean:
            base_R = base_R @ lean_rotation(p.lean, p.lean_azimuth)
        return Pose(origin, base_R)

    def _rays_of(self, pos: np.ndarray, nrm: np.ndarray, own: np.ndarray, tubes: _Tubes) -> _Rays:
        """Every ray that brings light to the photoresistors at ``pos`` facing ``nrm``: the
        room light's directions (with the sun's sky light), the sun, then the lamps; each with
        its contribution when no tube is in the way (Lambert, beam, distance and shades
        included), with ``tubes`` (they are not tested here). The sun stands at :meth:`sun_time` (the same
        for every ray of one refresh: a move of the sun recomputes them all)."""
        env = self.environment
        P = len(pos)
        starts, terms = [], []
        ambient, direct = env.ambient, 0.0
        if env.sun is not None:
            sun_dir, direct, sky = env.sun.light(self.sun_time())
            ambient += sky
        if ambient > 0.0:
            lam = np.maximum(0.0, nrm @ SKY_DIRECTIONS.T)  # (P, K)
            D = _sky_rays(P)
            vis = self._shade_visibility(pos, D)
            if vis is not _OPEN:  # (times 1 changes nothing)
                lam = lam * vis
            starts.append(D)
            sky_base = lam * SKY_WEIGHTS[None, :]
            terms.append(ambient * sky_base)
        else:
            sky_base = np.zeros((P, 0))
        if direct > 0.0:  # parallel rays from the sun's direction
            D, term = self._sun_rays(pos, nrm, sun_dir, direct)
            starts.append(D)
            terms.append(term)
        lamps = [lp for lp in env.lamps.values() if lp.on and lp.intensity > 0.0]
        if lamps:
            lp_pos = np.array([lp.position for lp in lamps], dtype=float)  # (L, 3)
            L = lp_pos[None, :, :] - pos[:, None, :]  # (P, L, 3)
            r = np.maximum(np.sqrt(np.add.reduce(L * L, axis=2)), 0.05)  # np.linalg.norm's own arithmetic
            ldir = L / r[:, :, None]
            lam = np.maximum(0.0, np.einsum("pk,plk->pl", nrm, ldir))
            beam = np.ones(lam.shape)
            for j, lp in enumerate(lamps):
                if lp.beam_width >= 360.0:
                    continue
                axis = _unit(tuple(lp.direction))
                if axis is None:
                    continue
                cosg = _clip(-(ldir[:, j, :] @ axis), -1.0, 1.0)
                gamma = np.degrees(np.arccos(cosg))
                beam[:, j] = np.power(2.0, -((2.0 * gamma / max(lp.beam_width, 1e-6)) ** 2))
            intensity = np.array([lp.intensity for lp in lamps])
            vis = self._shade_visibility(pos, L)
            light = intensity[None, :] * beam * lam
            if vis is not _OPEN:
                light = light * vis
            starts.append(L)
            terms.append(light / (r * r))
        if not terms:
            D = np.zeros((P, 0, 3))
            term = np.zeros((P, 0))
        else:
            D = np.concatenate(starts, axis=1)
            term = np.concatenate(terms, axis=1)
        D = np.ascontiguousarray(D)
        return _Rays(
            start=pos,
            D=D,
            term=term,
            blocked=np.zeros(term.shape, dtype=bool),
            own=own,
            dd=np.einsum("pkc,pkc->pk", D, D),
            nrm=nrm,
            sky_base=sky_base,
            has_sun=direct > 0.0,
            tubes=tubes,
        )

    def _sun_rays(
        self, pos: np.ndarray, nrm: np.ndarray, sun_dir: np.ndarray, direct: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The sun's ray of each photoresistor, ``(P, 1, 3)``, and the light it brings, ``(P, 1)``."""
        lam = np.maximum(0.0, nrm @ np.asarray(sun_dir, dtype=float))[:, None]  # (P, 1)
        D = np.broadcast_to(np.asarray(sun_dir, dtype=float)[None, None, :] * AMBIENT_RAY_LENGTH, (len(pos), 1, 3))
        return D, direct * lam * self._shade_visibility(pos, D)

    def _move_sun(self) -> bool:
        """The light after the sun alone moved on, without recomputing the rest: the room
        light's rays scaled to the new sky light, the sun's own rays anew (Lambert, shades,
        tubes). The same light as a full recomputation (``tests/test_grow.py``). False when
        the rays are not the same kind as before (the sun rose or set): recompute all."""
        rays = self._rays
        env = self.environment
        if rays is None or env.sun is None:
            return False
        sun_dir, direct, sky = env.sun.light(self.sun_time())
        ambient = env.ambient + sky
        ks = rays.sky_base.shape[1]
        if (ambient > 0.0) != (ks > 0) or (direct > 0.0) != rays.has_sun:
            return False
        if ks:
            rays.term[:, :ks] = ambient * rays.sky_base
        if rays.has_sun:
            D, term = self._sun_rays(rays.start, rays.nrm, sun_dir, direct)
            rays.D[:, ks] = D[:, 0]
            rays.dd[:, ks] = np.einsum("pkc,pkc->pk", D, D)[:, 0]
            rays.term[:, ks] = term[:, 0]
            rays.blocked[:, ks] = False
            if self.self_shading and len(rays.tubes):
                rays.blocked[:, ks] = _rays_hit_tubes(
                    rays.start, rays.D[:, ks : ks + 1], rays.dd[:, ks : ks + 1], rays.own, rays.tubes, term > 0.0
                )[:, 0]
        self._light = np.maximum(np.where(rays.blocked, 0.0, rays.term).sum(axis=1), 0.0).reshape(-1, 2, 4)
        return True

    def _shade_visibility(self, start: np.ndarray, D: np.ndarray) -> np.ndarray | float:
        """Fraction (0..1) of light passing the shades along ``start[p] + t·D[p, k]``, ``(P, K)``
        (every shade at once; 1.0 without shades)."""
        shades = self.environment.shades.values()
        if not shades:
            return _OPEN
        n, c, u, v, hu, hv, transmit = _shade_frames(
            tuple((tuple(sh.center), tuple(sh.normal), tuple(sh.size), float(sh.opacity)) for sh in shades)
        )
        denom = D @ n.T  # (P, K, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("psk,sk->ps", c[None, :, :] - start[:, None, :], n)[:, None, :] / denom
        hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t <= 1.0)
        H = start[:, None, None, :] + D[:, :, None, :] * np.where(hit, t, 0.0)[..., None] - c  # (P, K, S, 3)
        inside = (np.abs(np.einsum("pksj,sj->pks", H, u)) <= hu) & (np.abs(np.einsum("pksj,sj->pks", H, v)) <= hv)
        return np.where(hit & inside, transmit, 1.0).prod(axis=2)


def shade_axes(normal: np.typing.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A shade's unit normal and its in-plane axes ``(n, u, v)``: ``v`` the world's up
    projected onto the plane (+y where the shade lies flat), ``u = v × n``."""
    n = np.asarray(normal, dtype=float)
    n = n / (np.linalg.norm(n) or 1.0)
    v_axis = np.array([0.0, 0.0, 1.0]) - n * n[2]
    if np.linalg.norm(v_axis) < 1e-9:
        v_axis = np.array([0.0, 1.0, 0.0]) - n * n[1]
    v_axis /= np.linalg.norm(v_axis)
    return n, np.cross(v_axis, n), v_axis


@lru_cache(maxsize=256)
def _shade_frames(
    shades: tuple[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float], ...],
) -> tuple[np.ndarray, ...]:
    """Per shade (centre, normal, size, opacity): its unit normal, centre, in-plane axes
    (v as near "up" as the plane allows), half sizes and the light it lets through."""
    out: list[list[object]] = [[], [], [], [], [], [], []]
    for center, normal, size, opacity in shades:
        n, u_axis, v_axis = shade_axes(normal)
        for lst, x in zip(
            out, (n, np.asarray(center, dtype=float), u_axis, v_axis, size[0] / 2, size[1] / 2, 1.0 - opacity)
        ):
            lst.append(x)
    return tuple(np.array(x) for x in out)


def tip_of(pose: Pose, g: LevelGeometry, leaf: int) -> np.ndarray:
    """World position of a module's leaf tip."""
    fork = pose.origin + pose.R[:, 2] * g.stem
    arm = _level_frames(g.level).arms[leaf - 1] if LEVEL_GEOMETRY.get(g.level) is g else arm_rotation(leaf, g.splay)
    return fork + (pose.R @ arm)[:, 2] * g.arm


def _enclosing_sphere(tubes: _Tubes) -> tuple[np.ndarray, float]:
    """A sphere around every one of ``tubes``' bounding spheres (centre, squared radius, a
    little generous): a ray that misses it misses all of them."""
    c = np.add.reduce(tubes.mid, axis=0) / len(tubes)
    off = tubes.mid - c
    reach = np.sqrt(_dot(off, off)) + np.sqrt(tubes.lim)
    r = float(np.maximum.reduce(reach)) * (1.0 + 1e-6) + 1e-9
    return c, r * r


def _rays_near_sphere(start: np.ndarray, D: np.ndarray, dd: np.ndarray, centre: np.ndarray, r2: float) -> np.ndarray:
    """Whether each ray ``start[p] + t·D[p, k]`` (t in 0..1, ``dd = |D|²``) passes within
    ``√r2`` of ``centre``, ``(P, K)``."""
    w = centre - start  # (P, 3)
    along = (D @ w[:, :, None])[..., 0]
    dk = np.maximum(dd, 1e-12)
    t = _clip(along / dk, 0.0, 1.0)
    return np.einsum("pc,pc->p", w, w)[:, None] - t * (2.0 * along - t * dk) < r2


def _known_blocked(before: _Rays | None, rays: _Rays) -> tuple[np.ndarray, np.ndarray] | None:
    """Which of ``rays`` were tested against the same tubes in ``before`` (the same
    photoresistor start, own arm and ray, and the ray brought light then) and whether each
    was blocked, ``(P, K)`` each; None when the sensors or the tubes are not the same."""
    if before is None or before.D.shape != rays.D.shape or len(before.tubes) != len(rays.tubes):
        return None
    t0, t1 = before.tubes, rays.tubes
    if not (
        np.array_equal(before.start, rays.start)
        and np.array_equal(before.own, rays.own)
        and np.array_equal(t0.a, t1.a)
        and np.array_equal(t0.E, t1.E)
        and np.array_equal(t0.r2, t1.r2)
    ):
        return None
    tested = (before.D == rays.D).all(axis=2) & (before.term > 0.0)
    return tested, before.blocked & tested


def _nonzero2(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mask.nonzero()`` of a 2-D array, by way of the flat indices (several times faster
    for a few hits in a small array)."""
    cols = max(mask.shape[1], 1)
    flat = mask.ravel().nonzero()[0]
    rows = flat // cols
    return rows, flat - rows * cols


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise dot products of ``(M, 3)`` arrays."""
    return np.einsum("ij,ij->i", u, v)


def _rays_hit_tubes(
    start: np.ndarray,
    D: np.ndarray,
    dd: np.ndarray,
    own: np.ndarray,
    tubes: _Tubes,
    needed: np.ndarray,
    chunk: int = 1_000_000,
) -> np.ndarray:
    """For each ray ``start[p] + t·D[p, k]`` (t in 0..1, ``dd = |D|²``) with ``needed[p, k]``,
    whether it passes closer than a tube's radius to any of ``tubes`` other than the
    photoresistor's own arm ``own[p]`` (an index into ``tubes``, or −1).

    Only the pairs where the ray passes a tube's bounding sphere are measured exactly (the
    segment distance decides). Both passes are a fixed number of array operations,
    whatever the numbers of rays and tubes: for a plant's few hundred rays what costs time
    is the number of numpy calls, not their size."""
    P, K = D.shape[:2]
    out = np.zeros((P, K), dtype=bool)
    S = len(tubes)
    pi, ki = _nonzero2(needed)
    if S == 0 or len(pi) == 0:
        return out
    step = max(1, chunk // S)
    for lo in range(0, len(pi), step):
        p, k = pi[lo : lo + step], ki[lo : lo + step]
        q, d, dk = start[p], D[p, k], np.maximum(dd[p, k], 1e-12)[:, None]
        # distance² from each sphere's centre to the ray segment, (m, S)
        along = d @ tubes.mid.T - _dot(d, q)[:, None]
        t = _clip(along / dk, 0.0, 1.0)
        d2 = (tubes.mm - 2.0 * (q @ tubes.mid.T)) + (_dot(q, q)[:, None] - t * (2.0 * along - t * dk))
        near = d2 < tubes.lim
        mine = (own[p] >= 0).nonzero()[0]
        near[mine, own[p[mine]]] = False
        a, sg = _nonzero2(near)
        if len(a) == 0:
            continue
        hit = _segment_distance2(q[a], d[a], tubes.a[sg], tubes.E[sg], dk[a, 0], tubes.ee[sg]) < tubes.r2[sg]
        out[p[a[hit]], k[a[hit]]] = True
    return out


def _segment_distance2(
    p: np.ndarray,
    d1: np.ndarray,
    q: np.ndarray,
    d2: np.ndarray,
    a: np.ndarray | None = None,
    e: np.ndarray | None = None,
) -> np.ndarray:
    """Squared distance between segments ``p + s·d1`` and ``q + t·d2`` (s, t in 0..1), ``(M, 3)``
    each; ``a`` and ``e`` are ``|d1|²`` and ``|d2|²`` if known."""
    r = p - q
    a = _dot(d1, d1) if a is None else a
    e = _dot(d2, d2) if e is None else e
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    denom = a * e - b * b
    s = _clip(np.divide(b * f - c * e, denom, out=np.zeros(denom.shape), where=denom > 1e-12), 0.0, 1.0)
    bsf = b * s + f
    t = np.divide(bsf, e, out=bsf, where=e > 1e-12)
    t_cl = _clip(t, 0.0, 1.0)
    redo = t != t_cl
    if redo.any():
        tbc = t_cl * b - c
        s = np.where(redo, _clip(np.divide(tbc, a, out=tbc, where=a > 1e-12), 0.0, 1.0), s)
    diff = r + d1 * s[:, None] - d2 * t_cl[:, None]
    return _dot(diff, diff)
