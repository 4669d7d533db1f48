"""Module poses from the modules' own accelerometers (pure numpy, no I/O).

Every leaf board carries an accelerometer that, at rest, reads "up" (+1 g away from the
ground) in the board's axes, whose ``z`` runs along the arm (see
:mod:`vmcbraid.model.geometry` for the frames). A module is rigid, so each of its two leaves
tells the same thing: the world's "up" seen in the module's own frame,
``g = A_leaf · u_leaf`` (``A_leaf`` the arm's fixed rotation in the module, ``u_leaf`` the
unit reading). Gravity fixes two of a module's three rotational degrees of freedom; the
rotation *about* gravity (the heading) is invisible to an accelerometer.

The estimate chains from the roots, module by module along the connectivity:

* a module's **design pose** continues its parent's (estimated) arm: its base at that arm's
  tip, its stem along the arm, no turn, no lean — a root stands upright on the floor;
* its **estimated pose** is the design pose **leaned**: ``R = R_design · Λ``, with ``Λ`` a
  rotation about an axis *across the module's stem* (the way a braided module bends over at
  its plug, and the twin's ``lean``), chosen so the module's "up" agrees with the
  accelerometers. A lean has two degrees of freedom, as many as gravity shows, so it is
  fixed by the readings (:func:`lean_between`). The rotation about gravity that the
  accelerometers cannot see is therefore the design's: the child continues its parent's
  arm and does not twist about its own stem. A twist (the twin's ``turn``) is not seen as
  such and shows as an error of the estimate.

A leaf's reading is used when its magnitude is finite and within
:data:`~vmcbraid.hardware.tilt.MIN_G`..:data:`~vmcbraid.hardware.tilt.MAX_G` and the caller
did not mark its sensor failed; both usable leaves are averaged. A module with no usable
leaf keeps its design pose and is flagged (:data:`DESIGN`), and so is a module whose two
leaves disagree by more than :data:`DISAGREE_DEG` (flag :data:`DISAGREE`, the average is
still used). Roots stand at given floor positions (default: side by side along ``x``).

Every estimated pose carries its **uncertainty**: how far each module's leaf tips may be
from where they are drawn, given the accelerometers' noise and how well the geometry
conditions the estimate. The estimate is repeated :data:`UNCERTAINTY_SAMPLES` times with the
readings disturbed by the noise (:data:`ACCEL_NOISE_G` per axis, or as much as the two
leaves disagree, whichever is more; a fixed seed, so the same readings give the same
figure), all at once as one forest; a tip's uncertainty is the root mean square of its
displacement, in metres, including what the modules below it contribute. A pose that a
reading's noise turns far (near a lean where the axis is ill-defined: a module measured
upside down against its design, or a long chain of steep leans) is **ill-conditioned**:
flagged when its uncertainty exceeds :data:`ILL_CONDITIONED_M`, even when its two leaves
agree.

The cost is a handful of numpy operations per depth of the tree (all modules at one depth
at once); the uncertainty repeats them for up to :data:`UNCERTAINTY_SAMPLES` forests of the
modules (at most :data:`UNCERTAINTY_MODULES` modules in all).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..hardware.tilt import MAX_G, MIN_G
from ..model.geometry import LEVEL_GEOMETRY, arm_rotation

#: Status of a module's estimate.
MEASURED = 0
"""Both leaves' accelerometers used."""
ONE_LEAF = 1
"""One leaf's accelerometer used (the other failed or read nonsense)."""
DESIGN = 2
"""No usable accelerometer: the design pose (flagged in the view)."""
DISAGREE = 3
"""Both used, but they disagree by more than :data:`DISAGREE_DEG` (flagged)."""

STATUS_TEXT = {
    MEASURED: "from both accelerometers",
    ONE_LEAF: "from one accelerometer",
    DESIGN: "design pose: no usable accelerometer",
    DISAGREE: "the two accelerometers disagree",
}

DISAGREE_DEG = 10.0
"""Angle between the two leaves' "up" (in the module frame) above which a module is flagged."""

ACCEL_NOISE_G = 0.01
"""Noise of an accelerometer reading at rest, per axis (g): the LIS3DH's at the modules'
averaging, and the twin's default (``sensors.accel_noise``)."""

UNCERTAINTY_SAMPLES = 16
"""Disturbed estimates per pose uncertainty (each one a whole forest of the modules) up to
:data:`UNCERTAINTY_MODULES` / 16 modules; fewer for larger plants, at least 4."""

UNCERTAINTY_MODULES = 3200
"""Modules estimated in all for one uncertainty (samples × modules), which bounds its cost."""

ILL_CONDITIONED_M = 0.10
"""A module whose leaf tips' uncertainty exceeds this (metres) has an ill-conditioned pose (flagged)."""

ROOT_SPACING = 1.0
"""Metres between roots placed side by side along ``x`` when no positions are given."""


@dataclass(slots=True)
class PoseArrays:
    """Poses of ``n`` modules.

    Attributes:
        ids: module ids (index order of the arrays).
        levels: level of each module.
        origin: ``(n, 3)`` base position of each module (metres, world frame).
        R: ``(n, 3, 3)`` rotation of each module (columns: its axes in the world).
        status: ``(n,)`` one of :data:`MEASURED`, :data:`ONE_LEAF`, :data:`DESIGN`, :data:`DISAGREE`.
        disagreement: ``(n,)`` degrees between the two leaves' estimates (NaN unless both used).
        parent: ``(n,)`` index of the module each one stands on (-1 for a root).
        mount_leaf: ``(n,)`` the parent's leaf it stands on (0 for a root).
        uncertainty: ``(n,)`` metres its leaf tips may be off (see the module docstring; NaN
            when not estimated; a design pose moves only with the modules it stands on).
    """

    ids: list[str]
    levels: list[str]
    origin: np.ndarray
    R: np.ndarray
    status: np.ndarray
    disagreement: np.ndarray
    parent: np.ndarray
    mount_leaf: np.ndarray
    uncertainty: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def index(self) -> dict[str, int]:
        return {m: i for i, m in enumerate(self.ids)}

    def ill_conditioned(self) -> np.ndarray:
        """``(n,)`` whether each module's pose uncertainty exceeds :data:`ILL_CONDITIONED_M`."""
        u = self.uncertainty if len(self.uncertainty) == len(self.ids) else np.full(len(self.ids), np.nan)
        with np.errstate(invalid="ignore"):
            return np.asarray(u > ILL_CONDITIONED_M)

    def flagged(self) -> list[str]:
        """Modules whose pose is the design pose, whose accelerometers disagree, or whose
        estimate is ill-conditioned."""
        ill = self.ill_conditioned()
        return [m for m, s, b in zip(self.ids, self.status, ill) if s in (DESIGN, DISAGREE) or b]

    def tips(self) -> np.ndarray:
        """``(n, 2, 3)`` world position of each module's two leaf tips."""
        return _tips(self.origin, self.R, self.levels)


def _geometry_arrays(levels: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per module: stem and arm lengths, and the two arm rotations ``(n, 2, 3, 3)``."""
    cache: dict[str, tuple[float, float, np.ndarray]] = {}
    stem = np.empty(len(levels))
    arm = np.empty(len(levels))
    A = np.empty((len(levels), 2, 3, 3))
    for i, lv in enumerate(levels):
        c = cache.get(lv)
        if c is None:
            g = LEVEL_GEOMETRY[lv]
            c = cache[lv] = (g.stem, g.arm, np.stack([arm_rotation(1, g.splay), arm_rotation(2, g.splay)]))
        stem[i], arm[i], A[i] = c
    return stem, arm, A


def _tips(origin: np.ndarray, R: np.ndarray, levels: Sequence[str]) -> np.ndarray:
    stem, arm, A = _geometry_arrays(levels)
    fork = origin + R[:, :, 2] * stem[:, None]
    RA = np.einsum("nij,nljk->nlik", R, A)  # (n, 2, 3, 3) the arms' frames
    return fork[:, None, :] + RA[:, :, :, 2] * arm[:, None, None]


def _axis_angle(a: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` rotations by ``theta`` (radians) about unit axes ``a`` (m, 3)."""
    m = len(a)
    K = np.zeros((m, 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -a[:, 2], a[:, 1]
    K[:, 1, 0], K[:, 1, 2] = a[:, 2], -a[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -a[:, 1], a[:, 0]
    s = np.sin(theta)[:, None, None]
    c = (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3)[None] + s * K + c * (K @ K)


def lean_between(g_m: np.ndarray, g_d: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` the lean ``Λ`` (a rotation about an axis across the stem, i.e. in the
    module's ``xy`` plane) with ``Λ · g_m = g_d``, for unit vectors ``g_m`` (the measured
    "up" in the module frame) and ``g_d`` (the design's "up" in the module frame).

    A rotation about a horizontal axis ``a`` keeps the component along ``a``, so ``a`` is
    across both ``z`` and ``g_d − g_m``; the angle follows from the parts of ``g_m`` and
    ``g_d`` across ``a``. When ``g_d − g_m`` runs along the stem, every axis across the stem
    fits; the one across their common part ``h`` (across the stem) gives the smallest lean.
    """
    m = len(g_m)
    if m == 0:
        return np.zeros((0, 3, 3))
    diff = g_d - g_m
    exact = np.stack([-diff[:, 1], diff[:, 0], np.zeros(m)], axis=1)  # z × diff
    n_exact = np.linalg.norm(exact, axis=1)
    # the axis across the common part of g_m and g_d: the smallest lean when g_d − g_m runs
    # along the stem, where every axis across the stem fits
    across = np.stack([-(g_m[:, 1] + g_d[:, 1]), g_m[:, 0] + g_d[:, 0], np.zeros(m)], axis=1)
    n_across = np.linalg.norm(across, axis=1)
    across = np.where(
        (n_across > 1e-9)[:, None],
        across / np.where(n_across > 1e-9, n_across, 1.0)[:, None],
        np.array([1.0, 0.0, 0.0]),
    )
    exact = np.where((n_exact > 1e-12)[:, None], exact / np.where(n_exact > 1e-12, n_exact, 1.0)[:, None], across)
    a = exact
    pm = g_m - np.sum(a * g_m, axis=1)[:, None] * a
    pd = g_d - np.sum(a * g_d, axis=1)[:, None] * a
    theta = np.arctan2(np.sum(a * np.cross(pm, pd), axis=1), np.sum(pm * pd, axis=1))
    return _axis_angle(a, theta)


def usable(accel: np.ndarray) -> np.ndarray:
    """``(..., )`` whether each reading (``(..., 3)`` in g) can be gravity at rest:
    finite, magnitude within ``MIN_G``..``MAX_G`` (zero and NaN readings are not)."""
    a = np.asarray(accel, dtype=float)
    with np.errstate(invalid="ignore"):
        mag = np.sqrt(np.sum(a * a, axis=-1))
        return np.isfinite(mag) & (mag >= MIN_G) & (mag <= MAX_G)


def depth_order(parent: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Indices in waves, roots first, each module after the module it stands on, and the
    parent array actually used: a module whose chain of parents loops (a malformed
    connectivity) stands on the floor instead.

    Args:
        parent: ``(n,)`` index of the module each one stands on (-1: on the floor).
    """
    par = np.asarray(parent, dtype=int).copy()
    done = par < 0
    groups: list[np.ndarray] = []
    frontier = np.flatnonzero(done)
    while True:
        while len(frontier):
            groups.append(frontier)
            child = np.flatnonzero(~done & np.isin(par, frontier))
            done[child] = True
            frontier = child
        rest = np.flatnonzero(~done)
        if not len(rest):
            return groups, par
        frontier = rest[:1]  # a loop: its first module stands on the floor
        par[frontier] = -1
        done[frontier] = True


def estimate_arrays(
    ids: Sequence[str],
    levels: Sequence[str],
    parent: np.ndarray,
    mount_leaf: np.ndarray,
    accel: np.ndarray,
    ok: np.ndarray | None = None,
    root_positions: np.ndarray | None = None,
    measure: bool = True,
    uncertainty: bool = True,
) -> PoseArrays:
    """Estimate every module's pose (see the module docstring).

    Args:
        ids, levels: module ids and levels (``L0``..``L2``).
        parent: ``(n,)`` index of the module each stands on (-1: on the floor).
        mount_leaf: ``(n,)`` which leaf (1 or 2) of its parent.
        accel: ``(n, 2, 3)`` each leaf's accelerometer reading (g, leaf-board axes).
        ok: ``(n, 2)`` False where the sensor is known to have failed (default: all True).
        root_positions: ``(n, 3)`` floor positions, read for roots (default: side by side).
        measure: False gives the design poses (every module continues its parent's arm).
        uncertainty: also estimate each pose's uncertainty (:attr:`PoseArrays.uncertainty`).

    Returns:
        The poses and, per module, how they were obtained.
    """
    n = len(ids)
    parent = np.asarray(parent, dtype=int)
    groups, parent = depth_order(parent)
    mount_leaf = np.asarray(mount_leaf, dtype=int)
    accel = np.asarray(accel, dtype=float).reshape(n, 2, 3)
    use = usable(accel)
    if ok is not None:
        use &= np.asarray(ok, dtype=bool).reshape(n, 2)
    if not measure:
        use[:] = False
    stem, arm, A = _geometry_arrays(levels)
    # "up" in the module frame from each leaf: g = A_leaf · u / |u|
    with np.errstate(invalid="ignore", divide="ignore"):
        u = accel / np.linalg.norm(accel, axis=2, keepdims=True)
    u = np.where(use[:, :, None], u, 0.0)
    g_leaf = np.einsum("nlij,nlj->nli", A, u)
    g_sum = g_leaf.sum(axis=1)
    g_norm = np.linalg.norm(g_sum, axis=1)
    n_used = use.sum(axis=1)
    status = np.where(n_used == 2, MEASURED, np.where(n_used == 1, ONE_LEAF, DESIGN))
    status = np.where((n_used > 0) & (g_norm < 1e-9), DESIGN, status)  # the two leaves cancel out
    both = n_used == 2
    cosd = np.clip(np.sum(g_leaf[:, 0] * g_leaf[:, 1], axis=1), -1.0, 1.0)
    disagreement = np.where(both, np.degrees(np.arccos(cosd)), np.nan)
    status = np.where(both & (disagreement > DISAGREE_DEG) & (status != DESIGN), DISAGREE, status)
    g = g_sum / np.where(g_norm > 1e-12, g_norm, 1.0)[:, None]

    origin = np.zeros((n, 3))
    R = np.tile(np.eye(3), (n, 1, 1))
    if root_positions is None:
        rp = np.zeros((n, 3))
        roots = np.flatnonzero(parent < 0)
        rp[roots, 0] = np.arange(len(roots)) * ROOT_SPACING
    else:
        rp = np.asarray(root_positions, dtype=float).reshape(n, 3)
    measured = status != DESIGN
    for group in groups:
        p = parent[group]
        is_root = p < 0
        Rd = np.tile(np.eye(3), (len(group), 1, 1))
        org = rp[group].copy()
        kids = ~is_root
        if np.any(kids):
            pk = p[kids]
            leaf = mount_leaf[group[kids]] - 1
            Rarm = R[pk] @ A[pk, leaf]  # the parent's arm frame
            Rd[kids] = Rarm
            fork = origin[pk] + R[pk, :, 2] * stem[pk, None]
            org[kids] = fork + Rarm[:, :, 2] * arm[pk, None]
        m = measured[group]
        if np.any(m):
            g_design = Rd[m, 2, :]  # R_design^T · z: the design's "up" in the module frame
            Rd[m] = Rd[m] @ lean_between(g[group[m]], g_design)
        R[group] = Rd
        origin[group] = org
    out = PoseArrays(list(ids), list(levels), origin, R, status, disagreement, parent, mount_leaf)
    out.uncertainty = np.full(n, np.nan)
    if uncertainty and n:
        out.uncertainty = _uncertainty(out, accel, use, rp)
    return out


def _uncertainty(est: PoseArrays, accel: np.ndarray, use: np.ndarray, rp: np.ndarray) -> np.ndarray:
    """Per module, the RMS displacement of its leaf tips over estimates from disturbed readings
    (all :data:`UNCERTAINTY_SAMPLES` of them as one forest of ``k · n`` modules)."""
    n = len(est.ids)
    k = max(4, min(UNCERTAINTY_SAMPLES, UNCERTAINTY_MODULES // n))
    rng = np.random.default_rng(0)
    # the noise per module: the sensors' own, or what the two leaves' disagreement shows
    spread = np.where(np.isfinite(est.disagreement), np.radians(np.nan_to_num(est.disagreement)) / 2.0, 0.0)
    sigma = np.maximum(ACCEL_NOISE_G, spread)
    norm = np.linalg.norm(np.where(use[:, :, None], accel, 0.0), axis=2, keepdims=True)
    noisy = accel[None] + rng.normal(size=(k, n, 2, 3)) * (sigma[None, :, None, None] * np.where(norm > 0, norm, 1.0))
    offset = (np.arange(k) * n)[:, None]
    parent = np.where(est.parent[None] >= 0, est.parent[None] + offset, -1).reshape(-1)
    many = estimate_arrays(
        est.ids * k,
        est.levels * k,
        parent,
        np.tile(est.mount_leaf, k),
        noisy.reshape(k * n, 2, 3),
        np.tile(use, (k, 1)),
        np.tile(rp, (k, 1)),
        uncertainty=False,
    )
    d = many.tips().reshape(k, n, 2, 3) - est.tips()[None]
    rms = np.sqrt(np.mean(np.sum(d * d, axis=3), axis=0))  # (n, 2)
    return np.asarray(rms.max(axis=1))


def levels_by_depth(parent: np.ndarray) -> list[str]:
    """Levels when nobody says: a root is L0, its children L1, everything above L2 (as the
    twin's auto-grow climbs them)."""
    groups, par = depth_order(parent)
    depth = np.zeros(len(par), dtype=int)
    for group in groups:
        p = par[group]
        depth[group] = np.where(p < 0, 0, depth[np.maximum(p, 0)] + 1)
    names = ("L0", "L1", "L2")
    return [names[min(int(d), 2)] for d in depth]


def estimate_poses(
    parents: Mapping[str, Sequence[str]],
    accel: Mapping[str, Sequence[Sequence[float]]],
    levels: Mapping[str, str] | None = None,
    failed: Mapping[str, Sequence[bool]] | None = None,
    positions: Mapping[str, Sequence[float]] | None = None,
    modules: Sequence[str] | None = None,
    measure: bool = True,
    uncertainty: bool = True,
) -> PoseArrays:
    """:func:`estimate_arrays` for modules named by id.

    Args:
        parents: per module, the leaf ports its root is plugged into (``["RPN1-1"]``); the
            first one carries it. A module without an entry (or whose carrier is unknown)
            stands on the floor.
        accel: per module, the two leaves' readings ``[[x, y, z], [x, y, z]]`` in g; a
            module without one keeps its design pose.
        levels: per module, its level (default: :func:`levels_by_depth`).
        failed: per module, ``(leaf 1 failed, leaf 2 failed)``.
        positions: floor positions of roots (default: side by side along ``x``).
        modules: the ids, in order (default: every id named in ``parents`` and ``accel``).
        measure: False gives the design poses.
        uncertainty: also estimate each pose's uncertainty.
    """
    if modules is None:
        seen: dict[str, None] = {}
        for m in list(parents) + list(accel):
            seen.setdefault(m, None)
        ids = list(seen)
    else:
        ids = list(modules)
    index = {m: i for i, m in enumerate(ids)}
    n = len(ids)
    parent = np.full(n, -1, dtype=int)
    mount = np.zeros(n, dtype=int)
    for m, ports in parents.items():
        if m not in index or not ports:
            continue
        port = str(ports[0])
        pm, _, leaf = port.rpartition("-")
        if pm in index and pm != m and leaf in ("1", "2"):
            parent[index[m]] = index[pm]
            mount[index[m]] = int(leaf)
    acc = np.full((n, 2, 3), np.nan)
    for m, a in accel.items():
        if m in index:
            acc[index[m]] = np.asarray(a, dtype=float).reshape(2, 3)
    ok = np.ones((n, 2), dtype=bool)
    for m, f in (failed or {}).items():
        if m in index:
            ok[index[m]] = [not bool(x) for x in f]
    if levels is None:
        lv = levels_by_depth(parent)
    else:
        by_depth = levels_by_depth(parent)
        lv = [levels.get(m, by_depth[i]) for i, m in enumerate(ids)]
    rp = None
    if positions:
        rp = np.zeros((n, 3))
        roots = [i for i in range(n) if parent[i] < 0]
        for k, i in enumerate(roots):
            rp[i] = positions.get(ids[i], (k * ROOT_SPACING, 0.0, 0.0))
    return estimate_arrays(ids, lv, parent, mount, acc, ok, rp, measure, uncertainty)
