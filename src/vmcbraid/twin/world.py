"""The twin's physical world: where the modules are, the light at every photoresistor and
gravity at every leaf (pure numpy).

The modules' shape, frames and poses are :mod:`vmcbraid.model.geometry`'s (the names stay
importable from here). Coordinates are metres, ``x`` right, ``y`` away from the
experimenter, ``z`` up.

The light is :mod:`vmcbraid.twin.shading`'s (rays from the room light, the lamps and the
sun, shades and the structure's own tubes in the way); the lamps, shades and sun are an
:class:`~vmcbraid.twin.environment.Environment`. A world caches poses and light and
invalidates them itself on every change made through it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ..model.geometry import (
    LEVEL_FRAMES,
    LEVEL_GEOMETRY,
    PHOTORESISTOR_AZIMUTHS,
    PHOTORESISTOR_ELEVATION,
    LevelGeometry,
    Placement,
    Pose,
    arm_rotation,
    leaf_frame,
    lean_rotation,
    pose_of,
    poses_of,
    rotation,
    shade_axes,
    tip_of,
)
from . import shading
from .environment import Environment, Lamp, Shade
from .values import FrozenMap

__all__ = [  # the module geometry lives in model/geometry.py; its names stay here for old imports
    "LEVEL_GEOMETRY",
    "PHOTORESISTOR_AZIMUTHS",
    "PHOTORESISTOR_ELEVATION",
    "Environment",
    "Lamp",
    "LevelGeometry",
    "Placement",
    "Pose",
    "Shade",
    "World",
    "arm_rotation",
    "lean_rotation",
    "rotation",
    "shade_axes",
    "tip_of",
]


@dataclass(frozen=True, slots=True)
class _ModuleFrames:
    """:class:`~vmcbraid.model.geometry.LevelFrames` of ``n`` modules stacked for :meth:`World._append`: stem ``(n, 1)``,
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
    frames = [LEVEL_FRAMES[level] for level in levels]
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


class World:
    """Geometry, environment and the noise-free sensor values derived from them.

    A world changes only through its own methods — :attr:`environment` (set a new one),
    :meth:`place`, :meth:`move`, :meth:`remove` — and each of them invalidates what it
    affects: the poses and the light are recomputed when next asked for (the light only for
    what changed, the same as a full recomputation's to the last bit).

    Args:
        environment: light sources and shades (the world keeps it; a new one is set with
            ``world.environment = env.with_lamp(...)``, never changed in place).
        self_shading: the structure's tubes block light.
        clock: the run's time in seconds (the twin's clock: virtual in fast wiring, real in
            faithful); the sun, if any, stands where it stands at that time (recomputed
            every :meth:`Sun.step` seconds).

    Attributes:
        placements: per module id, its placement (insertion order); a read-only view,
            changed through :meth:`place`, :meth:`move` and :meth:`remove`.
        version: bumped on every change; sensor caches compare it.
    """

    def __init__(
        self,
        environment: Environment | None = None,
        self_shading: bool = True,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._environment = environment or Environment()
        self._self_shading = self_shading
        self.clock = clock
        self._sun_step = 0
        self._cache_sun_step = 0
        self._placements: dict[str, Placement] = {}
        self.placements: Mapping[str, Placement] = FrozenMap.view(self._placements)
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
        self._rays: shading.Rays | None = None

    def copy(self) -> World:
        """A world of its own in the same state (placements, environment, clock, and the light
        known so far with what is still to be refreshed): changing one never changes the other."""
        w = World.__new__(World)
        w.__dict__.update(self.__dict__)
        w._placements = dict(self._placements)
        w.placements = FrozenMap.view(w._placements)
        w._index = dict(self._index)
        w._poses = dict(self._poses)
        w._py = dict(self._py)
        w._appended = list(self._appended)
        w._rays = None if self._rays is None else self._rays.copy()
        return w

    # --- changes -----------------------------------------------------------------------
    @property
    def environment(self) -> Environment:
        """The room light, lamps, shades and sun; set a new one to change them."""
        return self._environment

    @environment.setter
    def environment(self, environment: Environment) -> None:
        self._environment = environment
        self._changed()

    @property
    def self_shading(self) -> bool:
        """Whether the structure's tubes block light; set it to switch."""
        return self._self_shading

    @self_shading.setter
    def self_shading(self, on: bool) -> None:
        self._self_shading = bool(on)
        self._changed()

    def _changed(self) -> None:
        """Everything is to be recomputed when next asked for (the world's own methods call it)."""
        self.version += 1
        self._full = True

    def place(self, placement: Placement) -> None:
        """Add or replace a module's placement.

        Adding a module to a world whose light is known updates only what the new module
        changes (its own sensors, and the shadows its tubes cast on the others); the light
        is the same as a full recomputation's (``tests/test_twin.py``)."""
        new = placement.id not in self._placements
        self._placements[placement.id] = placement
        self.version += 1
        if new:
            self._appended.append(placement.id)
        else:
            self._full = True

    def move(
        self,
        module: str,
        *,
        lean: float | None = None,
        lean_azimuth: float | None = None,
        turn: float | None = None,
    ) -> Placement:
        """Tilt, bend or turn a module (its children follow); the angles not given stay.
        Returns its new placement."""
        p = self._placements[module]
        moved = replace(
            p,
            lean=p.lean if lean is None else float(lean),
            lean_azimuth=p.lean_azimuth if lean_azimuth is None else float(lean_azimuth),
            turn=p.turn if turn is None else float(turn),
        )
        self._placements[module] = moved
        self._changed()
        return moved

    def remove(self, module: str) -> None:
        """Take a module away (its children, if any, keep their last pose's mount)."""
        self._placements.pop(module, None)
        self._changed()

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
        self._poses = poses = poses_of(self._placements)
        return poses

    def leaf_frame(self, module: str, leaf: int) -> tuple[np.ndarray, np.ndarray]:
        """Position of the leaf board (tip) and its rotation (z = the arm's direction)."""
        return leaf_frame(self.poses()[module], LEVEL_GEOMETRY[self._placements[module].level], leaf)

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
        return tuple(1.0 - math.acos(max(-1.0, min(1.0, float(z)))) / math.pi for z in u[:, 2])  # type: ignore[return-value]  # two leaves: two rows

    def leaf_values(self) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
        """Every module's noise-free λ and φ at once: the row of each module, λ ``(n, 2)``
        (the mean of each leaf's 4 photoresistors, each clamped to 1 as the sensors do) and
        φ ``(n, 2)`` (as :meth:`tilt`)."""
        self._refresh()
        light = (
            shading.sum_last(shading.clip(self._light, 0.0, 1.0)) / 4 if len(self._light) else np.zeros((0, 2))
        )  # the mean
        tilt = (
            1.0 - np.arccos(shading.clip(self._up[:, :, 2], -1.0, 1.0)) / math.pi if len(self._up) else np.zeros((0, 2))
        )
        return self._index, light, tilt

    def leaf_values_with_sun_at(self, times: list[float]) -> tuple[dict[str, int], np.ndarray, np.ndarray] | None:
        """:meth:`leaf_values` with the sun where it stands at each of ``times`` (seconds of the
        clock) and nothing else changed: the row of each module, λ ``(T, n, 2)`` and φ ``(n, 2)``.
        The world itself stays as it is (its own sun too). When the sun rises or sets on the
        way, λ only for the times before (fewer rows); None without a sun, or when the first
        time is already past it (ask :meth:`leaf_values` then)."""
        sun = self.environment.sun
        if sun is None or not self.placements:
            return None
        if not (self._cache_version == self.version and not self._full and not self._appended):
            self._refresh()  # a change besides the sun's (the sun's own rays are traced below)
        step = sun.step()
        light = shading.lights_with_sun_at(
            self._rays, self.environment, [int(t // step) * step for t in times], self.self_shading
        )
        if light is None:
            return None
        tilt = 1.0 - np.arccos(shading.clip(self._up[:, :, 2], -1.0, 1.0)) / math.pi
        return self._index, shading.sum_last(shading.clip(light, 0.0, 1.0)) / 4, tilt  # as leaf_values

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
            if not self._full and self._move_sun():  # the sun moved on: its own rays anew
                self._cache_sun_step = self._sun_step
                if self._cache_version == self.version:
                    return  # the sun alone moved on
            else:
                self._full = True  # the sun rose or set: every ray's light changes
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
            self._append(list(self._placements), before)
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
            p = self._placements.get(m)
            if p is None or m in posed:
                return False
            if p.mount is not None and p.mount[0] in self._placements and p.mount[0] not in posed:
                return False
            posed.add(m)
        added = set(self._appended)
        return not any(
            p.mount is not None and p.mount[0] in added for m, p in self._placements.items() if m not in added
        )

    def _append(self, ids: list[str], before: shading.Rays | None = None) -> None:
        """Pose ``ids`` (after the modules already posed) and add their sensors and tubes.

        ``before``: the rays of the last refresh, when this one recomputes every module (the
        world has no rays now). A ray with the same start, direction, own arm and tubes as
        then is blocked as it was, if it was tested then (it brought light): only the rays
        that changed are tested again (a lamp that moved, a shade, the room light switched
        on), and the light is the same as a recomputation's to the last bit."""
        n = len(ids)
        for m in ids:
            if m not in self._poses:
                self._poses[m] = self._pose_of(self._placements[m])
        first_seg = 0 if self._rays is None else len(self._rays.tubes)
        f = _frames_of(tuple(self._placements[m].level for m in ids))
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
        self._rays = shading.add_sensors(
            self._rays,
            pos.reshape(-1, 3),
            nrm.reshape(-1, 3),
            np.repeat(own.reshape(-1), 4),
            (segs_a, segs_b, radii),
            self.environment,
            self.sun_time(),
            self.self_shading,
            before,
        )
        self._light = shading.light_of(self._rays)

    def _pose_of(self, p: Placement) -> Pose:
        """``p``'s pose on the poses known (its mount's first, when it has one here)."""
        if p.mount is None or p.mount[0] not in self._placements:
            return pose_of(p)
        return pose_of(p, self._poses[p.mount[0]], self._placements[p.mount[0]].level)

    def _move_sun(self) -> bool:
        """The light after the sun alone moved on (:func:`~vmcbraid.twin.shading.move_sun`);
        False when everything must be recomputed."""
        if not shading.move_sun(self._rays, self.environment, self.sun_time(), self.self_shading):
            return False
        assert self._rays is not None
        self._light = shading.light_of(self._rays)
        return True
