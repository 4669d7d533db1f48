"""Module geometry: the braided Y modules' shape, frames and poses (pure numpy).

Coordinates are metres in a right-handed world frame: ``x`` to the right (as seen by the
experimenter facing the structure), ``y`` away from the experimenter, ``z`` up.

Each module has a local frame: ``z`` along its stem, ``-x`` towards leaf 1 (``RPN1-1``, the
"left" arm when the module stands untilted) and ``+x`` towards leaf 2. The stem rises from the
module's base to the fork; each arm leaves the fork at ``splay`` degrees from the stem, and its
tip carries the leaf board (4 photoresistors around the tube, accelerometer, LED, child plug).
A child module's base sits at a leaf tip and its stem follows that arm's direction; every
module can also be leaned (tilted or bent over) relative to its mount (:class:`Placement`,
:func:`pose_of`).

The twin's world (light, gravity) and the views (the 3D plant, poses from the
accelerometers, meshes) take the geometry from here, so a real plant's views do not depend on
the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
"""Positions, directions and rotations in metres / unit vectors (float arrays)."""


Vec3 = tuple[float, float, float]
"""A point or a direction as three floats (metres, or a direction's components)."""


def vec3(values: Sequence[float]) -> Vec3:
    """``values`` as a :data:`Vec3`; raises ValueError unless there are exactly three."""
    x, y, z = (float(v) for v in values)
    return (x, y, z)


def vec2(values: Sequence[float]) -> tuple[float, float]:
    """``values`` as two floats (a shade's size); raises ValueError unless there are exactly two."""
    w, h = (float(v) for v in values)
    return (w, h)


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


LEVEL_GEOMETRY: dict[str, LevelGeometry] = {}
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


def rotation(axis: Sequence[float], angle_deg: float) -> Array:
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


def lean_rotation(lean_deg: float, azimuth_deg: float) -> Array:
    """Rotation that tips a frame's z axis by ``lean_deg`` towards ``azimuth_deg`` in its xy
    plane (0 = +x, the leaf 2 side; 180 = -x, the leaf 1 side; 90 = +y)."""
    az = math.radians(azimuth_deg)
    return rotation((-math.sin(az), math.cos(az), 0.0), lean_deg)


def arm_rotation(leaf: int, splay_deg: float) -> Array:
    """Rotation from a module's frame to the frame of its arm ``leaf`` (1: -x side, 2: +x side)."""
    return rotation((0.0, 1.0, 0.0), -splay_deg if leaf == 1 else splay_deg)


@dataclass(frozen=True, slots=True)
class LevelFrames:
    """A level's frames, computed once (read-only arrays): stem and arm lengths, tube
    radius, each arm's rotation ``(2, 3, 3)``, and each photoresistor's direction and offset
    from the tip in its arm's frame ``(2, 4, 3)``."""

    stem: float
    arm: float
    radius: float
    arms: Array
    normals: Array
    offsets: Array


def _frames(g: LevelGeometry) -> LevelFrames:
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
    return LevelFrames(g.stem, g.arm, g.radius, arms, normals, offsets)


LEVEL_FRAMES: dict[str, LevelFrames] = {level: _frames(g) for level, g in LEVEL_GEOMETRY.items()}
"""Each level's :class:`LevelFrames`."""


def level_frames(level: str) -> LevelFrames:
    """The frames of ``level`` (L0, L1 or L2)."""
    return LEVEL_FRAMES[level]


@dataclass(frozen=True, slots=True)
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
class Pose:
    """Where a module is: origin (its base) and rotation (columns = its axes in the world)."""

    origin: Array
    R: Array


def pose_of(placement: Placement, mount: Pose | None = None, mount_level: str | None = None) -> Pose:
    """Where a module placed so stands: on the floor at its ``position`` (``mount`` None), or
    with its base at the tip of ``mount``'s leaf ``placement.mount[1]`` (``mount`` the pose of
    the module it grows from, of level ``mount_level``) and its stem along that arm; then
    turned about its stem by ``turn`` and leaned by ``lean`` towards ``lean_azimuth``."""
    p = placement
    if mount is None or p.mount is None:
        base_R = np.eye(3)
        origin = np.asarray(p.position, dtype=float)
    else:
        if mount_level is None:
            raise ValueError("pose_of: a mounted module needs its mount's level")
        pg = LEVEL_GEOMETRY[mount_level]
        base_R = mount.R @ LEVEL_FRAMES[pg.level].arms[p.mount[1] - 1]
        origin = tip_of(mount, pg, p.mount[1])
    if p.turn:
        base_R = base_R @ rotation((0, 0, 1), p.turn)
    if p.lean:
        base_R = base_R @ lean_rotation(p.lean, p.lean_azimuth)
    return Pose(origin, base_R)


def poses_of(placements: Mapping[str, Placement]) -> dict[str, Pose]:
    """Every module's pose (:func:`pose_of`), mounted modules after their mount; a module
    whose mount is not among ``placements`` stands on the floor."""
    poses: dict[str, Pose] = {}
    pending = list(placements.values())
    while pending:
        progress = False
        rest = []
        for p in pending:
            if p.mount is None or p.mount[0] not in placements:
                poses[p.id] = pose_of(p)
                progress = True
            elif p.mount[0] in poses:
                poses[p.id] = pose_of(p, poses[p.mount[0]], placements[p.mount[0]].level)
                progress = True
            else:
                rest.append(p)
        if not progress:  # a mount cycle cannot happen through a Structure; stand them up
            for p in rest:
                poses[p.id] = Pose(np.asarray(p.position, dtype=float), np.eye(3))
            break
        pending = rest
    return poses


def leaf_frame(pose: Pose, g: LevelGeometry, leaf: int) -> tuple[Array, Array]:
    """Position of a module's leaf board (its tip) and the board's rotation (z = the arm's
    direction), for a module at ``pose`` of geometry ``g``."""
    return tip_of(pose, g, leaf), pose.R @ arm_rotation(leaf, g.splay)


def tip_of(pose: Pose, g: LevelGeometry, leaf: int) -> Array:
    """World position of a module's leaf tip."""
    fork = pose.origin + pose.R[:, 2] * g.stem
    arm = LEVEL_FRAMES[g.level].arms[leaf - 1] if LEVEL_GEOMETRY.get(g.level) is g else arm_rotation(leaf, g.splay)
    return fork + (pose.R @ arm)[:, 2] * g.arm


def shade_axes(normal: np.typing.ArrayLike) -> tuple[Array, Array, Array]:
    """A shade's unit normal and its in-plane axes ``(n, u, v)``: ``v`` the world's up
    projected onto the plane (+y where the shade lies flat), ``u = v × n``."""
    n = np.asarray(normal, dtype=float)
    n = n / (np.linalg.norm(n) or 1.0)
    v_axis = np.array([0.0, 0.0, 1.0]) - n * n[2]
    if np.linalg.norm(v_axis) < 1e-9:
        v_axis = np.array([0.0, 1.0, 0.0]) - n * n[1]
    v_axis /= np.linalg.norm(v_axis)
    return n, np.cross(v_axis, n), v_axis
