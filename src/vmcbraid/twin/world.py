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

import numpy as np

from .sun import Sun

LEVEL_GEOMETRY: dict[str, "LevelGeometry"] = {}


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
    seg_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    seg_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))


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

    def __init__(self, environment: Environment | None = None, self_shading: bool = True,
                 clock: Callable[[], float] | None = None) -> None:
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
        light = np.clip(self._light, 0.0, 1.0).mean(axis=2) if len(self._light) else np.zeros((0, 2))
        tilt = 1.0 - np.arccos(np.clip(self._up[:, :, 2], -1.0, 1.0)) / math.pi if len(self._up) else np.zeros((0, 2))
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
            self._full = True  # the sun moved: every ray's light changes
        elif self._cache_version == self.version:
            return
        self._py = {}
        if not self._full and self._rays is not None and self._can_append():
            self._append(self._appended)
        else:
            self._poses = self._compute_poses()
            self._rays = None
            self._index = {}
            self._up = np.zeros((0, 2, 3))
            self._append(list(self.placements))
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
        return not any(p.mount is not None and p.mount[0] in added for m, p in self.placements.items() if m not in added)

    def _append(self, ids: list[str]) -> None:
        """Pose ``ids`` (after the modules already posed) and add their sensors and tubes."""
        n = len(ids)
        pos = np.zeros((n, 2, 4, 3))
        nrm = np.zeros((n, 2, 4, 3))
        up = np.zeros((n, 2, 3))
        own = np.zeros((n, 2), dtype=int)
        first_seg = 0 if self._rays is None else len(self._rays.seg_a)
        segs_a, segs_b, radii = [], [], []
        for i, m in enumerate(ids):
            if m not in self._poses:
                self._poses[m] = self._pose_of(self.placements[m])
            pose = self._poses[m]
            g = LEVEL_GEOMETRY[self.placements[m].level]
            fork = pose.origin + pose.R @ np.array([0.0, 0.0, g.stem])
            segs_a.append(pose.origin)
            segs_b.append(fork)
            radii.append(g.radius)
            for leaf in (1, 2):
                Rl = pose.R @ arm_rotation(leaf, g.splay)
                tip = tip_of(pose, g, leaf)
                own[i, leaf - 1] = first_seg + len(segs_a)
                segs_a.append(fork)
                segs_b.append(tip)
                radii.append(g.radius)
                up[i, leaf - 1] = Rl.T @ np.array([0.0, 0.0, 1.0])
                # board x axis points away from the module's centre line (outwards)
                outward = -1.0 if leaf == 1 else 1.0
                for k, az in enumerate(PHOTORESISTOR_AZIMUTHS):
                    a = math.radians(az)
                    e = math.radians(PHOTORESISTOR_ELEVATION)
                    radial = np.array([outward * math.cos(a), math.sin(a), 0.0])
                    local_n = math.cos(e) * radial + np.array([0.0, 0.0, math.sin(e)])
                    nrm[i, leaf - 1, k] = Rl @ local_n
                    pos[i, leaf - 1, k] = tip + Rl @ (radial * g.radius * 1.2)
        base = len(self._index)
        for i, m in enumerate(ids):
            self._index[m] = base + i
        self._up = np.concatenate([self._up, up]) if len(self._up) else up
        seg = (np.array(segs_a).reshape(-1, 3), np.array(segs_b).reshape(-1, 3), np.array(radii, dtype=float))
        new = self._rays_of(pos.reshape(-1, 3), nrm.reshape(-1, 3), np.repeat(own.reshape(-1), 4))
        if self._rays is None:
            rays = new
            rays.seg_a, rays.seg_b, rays.radii = seg
        else:
            rays = self._rays
            if self.self_shading and n:
                # the new tubes' shadows on the sensors there before
                rays.blocked |= _rays_hit_tubes(rays.start, rays.D, np.full(len(rays.start), -1), *seg,
                                                (rays.term > 0.0) & ~rays.blocked)
            rays.seg_a = np.concatenate([rays.seg_a, seg[0]])
            rays.seg_b = np.concatenate([rays.seg_b, seg[1]])
            rays.radii = np.concatenate([rays.radii, seg[2]])
            rays.start = np.concatenate([rays.start, new.start])
            rays.D = np.concatenate([rays.D, new.D])
            rays.term = np.concatenate([rays.term, new.term])
            rays.blocked = np.concatenate([rays.blocked, new.blocked])
            rays.own = np.concatenate([rays.own, new.own])
        if self.self_shading and n and len(rays.seg_a):
            # the new sensors' rays against every tube (their own arm excepted)
            lo = len(rays.start) - len(new.start)
            rays.blocked[lo:] = _rays_hit_tubes(rays.start[lo:], rays.D[lo:], rays.own[lo:], rays.seg_a, rays.seg_b,
                                                rays.radii, rays.term[lo:] > 0.0)
        self._rays = rays
        total = np.where(rays.blocked, 0.0, rays.term).sum(axis=1)
        self._light = np.clip(total, 0.0, None).reshape(-1, 2, 4)

    def _pose_of(self, p: Placement) -> Pose:
        if p.mount is None or p.mount[0] not in self.placements:
            base_R = np.eye(3)
            origin = np.asarray(p.position, dtype=float)
        else:
            parent = self._poses[p.mount[0]]
            pg = LEVEL_GEOMETRY[self.placements[p.mount[0]].level]
            base_R = parent.R @ arm_rotation(p.mount[1], pg.splay)
            origin = tip_of(parent, pg, p.mount[1])
        return Pose(origin, base_R @ rotation((0, 0, 1), p.turn) @ lean_rotation(p.lean, p.lean_azimuth))

    def _rays_of(self, pos: np.ndarray, nrm: np.ndarray, own: np.ndarray) -> "_Rays":
        """Every ray that brings light to the photoresistors at ``pos`` facing ``nrm``: the
        room light's directions (with the sun's sky light), the sun, then the lamps; each with
        its contribution when no tube is in the way (Lambert, beam, distance and shades
        included). Tubes are not tested here. The sun stands at :meth:`sun_time` (the same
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
            D = np.broadcast_to(SKY_DIRECTIONS[None, :, :] * AMBIENT_RAY_LENGTH, (P, len(SKY_DIRECTIONS), 3))
            vis = self._shade_visibility(pos, D)
            starts.append(D)
            terms.append(ambient * (lam * vis * SKY_WEIGHTS[None, :]))
        if direct > 0.0:  # parallel rays from the sun's direction
            lam = np.maximum(0.0, nrm @ np.asarray(sun_dir, dtype=float))[:, None]  # (P, 1)
            D = np.broadcast_to(np.asarray(sun_dir, dtype=float)[None, None, :] * AMBIENT_RAY_LENGTH, (P, 1, 3))
            vis = self._shade_visibility(pos, D)
            starts.append(D)
            terms.append(direct * lam * vis)
        lamps = [lp for lp in env.lamps.values() if lp.on and lp.intensity > 0.0]
        if lamps:
            lp_pos = np.array([lp.position for lp in lamps], dtype=float)  # (L, 3)
            L = lp_pos[None, :, :] - pos[:, None, :]  # (P, L, 3)
            r = np.maximum(np.linalg.norm(L, axis=2), 0.05)
            ldir = L / r[:, :, None]
            lam = np.maximum(0.0, np.einsum("pk,plk->pl", nrm, ldir))
            beam = np.ones_like(lam)
            for j, lp in enumerate(lamps):
                if lp.beam_width >= 360.0:
                    continue
                d = np.asarray(lp.direction, dtype=float)
                dn = np.linalg.norm(d)
                if dn == 0.0:
                    continue
                cosg = np.clip(-(ldir[:, j, :] @ (d / dn)), -1.0, 1.0)
                gamma = np.degrees(np.arccos(cosg))
                beam[:, j] = np.power(2.0, -((2.0 * gamma / max(lp.beam_width, 1e-6)) ** 2))
            intensity = np.array([lp.intensity for lp in lamps])
            vis = self._shade_visibility(pos, L)
            starts.append(L)
            terms.append(intensity[None, :] * beam * lam * vis / (r * r))
        if not terms:
            D = np.zeros((P, 0, 3))
            term = np.zeros((P, 0))
        else:
            D = np.concatenate(starts, axis=1)
            term = np.concatenate(terms, axis=1)
        return _Rays(start=pos, D=np.ascontiguousarray(D), term=term, blocked=np.zeros(term.shape, dtype=bool), own=own)

    def _shade_visibility(self, start: np.ndarray, D: np.ndarray) -> np.ndarray:
        """Fraction (0..1) of light passing the shades along ``start[p] + t·D[p, k]``, ``(P, K)``."""
        P, K = D.shape[0], D.shape[1]
        vis = np.ones((P, K))
        for sh in self.environment.shades.values():
            n = np.asarray(sh.normal, dtype=float)
            n = n / (np.linalg.norm(n) or 1.0)
            c = np.asarray(sh.center, dtype=float)
            denom = D @ n  # (P, K)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((c - start) @ n)[:, None] / denom
            hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t <= 1.0)
            H = start[:, None, :] + D * np.where(hit, t, 0.0)[:, :, None] - c
            v_axis = np.array([0.0, 0.0, 1.0]) - n * n[2]
            if np.linalg.norm(v_axis) < 1e-9:
                v_axis = np.array([0.0, 1.0, 0.0]) - n * n[1]
            v_axis /= np.linalg.norm(v_axis)
            u_axis = np.cross(v_axis, n)
            inside = (np.abs(H @ u_axis) <= sh.size[0] / 2) & (np.abs(H @ v_axis) <= sh.size[1] / 2)
            vis *= np.where(hit & inside, 1.0 - sh.opacity, 1.0)
        return vis


def tip_of(pose: Pose, g: LevelGeometry, leaf: int) -> np.ndarray:
    """World position of a module's leaf tip."""
    fork = pose.origin + pose.R @ np.array([0.0, 0.0, g.stem])
    return fork + pose.R @ arm_rotation(leaf, g.splay) @ np.array([0.0, 0.0, g.arm])


def _rays_hit_tubes(
    start: np.ndarray,
    D: np.ndarray,
    own: np.ndarray,
    seg_a: np.ndarray,
    seg_b: np.ndarray,
    radii: np.ndarray,
    needed: np.ndarray,
    chunk: int = 1_000_000,
) -> np.ndarray:
    """For each ray ``start[p] + t·D[p, k]`` (t in 0..1), whether it passes closer than a
    tube's radius to any tube segment other than the photoresistor's own arm ``own[p]``."""
    P, K = D.shape[:2]
    out = np.zeros((P, K), dtype=bool)
    idx = np.argwhere(needed)
    if len(idx) == 0:
        return out
    S = len(seg_a)
    E = seg_b - seg_a  # (S, 3)
    mid = seg_a + 0.5 * E
    reach2 = (0.5 * np.linalg.norm(E, axis=1) + radii) ** 2  # bounding sphere of each tube
    r2 = radii * radii
    step = max(1, chunk // S)
    for lo in range(0, len(idx), step):
        sel = idx[lo : lo + step]
        p0 = start[sel[:, 0]]  # (M, 3)
        d = D[sel[:, 0], sel[:, 1]]  # (M, 3)
        # cheap pass: distance from each tube's centre to the ray; only near tubes go on
        dd = np.maximum(np.sum(d * d, axis=1), 1e-12)
        rel = mid[None, :, :] - p0[:, None, :]  # (M, S, 3)
        t = np.clip(np.einsum("msk,mk->ms", rel, d) / dd[:, None], 0.0, 1.0)
        off = rel - t[:, :, None] * d[:, None, :]
        near = np.einsum("msk,msk->ms", off, off) < reach2[None, :]
        own_sel = own[sel[:, 0]]
        mine = own_sel >= 0
        near[np.flatnonzero(mine), own_sel[mine]] = False
        mi, si = np.nonzero(near)
        if len(mi) == 0:
            continue
        dist2 = _segment_distance2(p0[mi], d[mi], seg_a[si], E[si])
        hit = dist2 < r2[si]
        if np.any(hit):
            rows = np.unique(mi[hit])
            out[sel[rows, 0], sel[rows, 1]] = True
    return out


def _segment_distance2(p: np.ndarray, d1: np.ndarray, q: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Squared distance between segments ``p + s·d1`` and ``q + t·d2`` (s, t in 0..1), broadcast."""
    r = p - q
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / np.where(e > 1e-12, e, 1.0)
    t_cl = np.clip(t, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(t != t_cl, np.clip((t_cl * b - c) / np.where(a > 1e-12, a, 1.0), 0.0, 1.0), s)
    diff = p + d1 * s[..., None] - (q + d2 * t_cl[..., None])
    return np.sum(diff * diff, axis=-1)
