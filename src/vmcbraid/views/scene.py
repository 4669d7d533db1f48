"""The plant in space at one moment: poses, values, lamps, shades and the sun (pure, no Dash).

A :class:`Scene` is what the 3D view draws and ``vmcbraid export`` writes. It joins

* **values** from a :class:`~vmcbraid.views.view.StationSnapshot` (R, R_out and V per
  module, the suggested leaf, stale and missing modules), and
* **poses**, from one of two sources:

  - ``"world"``: the twin's own world (:class:`~vmcbraid.twin.worldlog.WorldState`), for twin
    runs — live from :attr:`vmcbraid.twin.engine.Twin.world_log`, replayed from the run's
    ``world.jsonl``; exact;
  - ``"sensors"``: estimated from the modules' accelerometers
    (:mod:`vmcbraid.views.poses`), for hardware runs (and twin runs, as a check). Each
    leaf's reading is the mean of its latest readings that agree with the newest one
    within :data:`AVERAGE_WITHIN_DEG` (up to :data:`AVERAGE_READINGS`, same boot), and a
    leaf whose accelerometer reported ``sensor tilt leaf N failed`` (and not ``recovered``
    since, in the same boot) is not used.

Sizes follow the twin's module geometry; a tube's radius shows V on one fixed logarithmic
scale for every moment (:func:`vessel_fraction`), its colour R on the paper's scale.

:class:`Timeline` keeps the moments a dashboard has seen (one per refresh, plus what the
station's history holds from before), so a time slider can go back over the run.
"""

from __future__ import annotations

import bisect
import math
import re
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..model.advisor import LeafRank, natural_key, rank_free_leaves
from ..model.geometry import LEVEL_GEOMETRY, arm_rotation
from ..telemetry.health import ModuleStatus
from ..telemetry.schema import IterationRecord
from ..twin.sun import Sun
from ..twin.world import Lamp, Shade
from ..twin.worldlog import WorldLog, WorldState
from .poses import DESIGN, DISAGREE, MEASURED, ONE_LEAF, estimate_poses
from .view import StationSnapshot, StationView

V_SCALE_MIN = 1e-3
"""The thinnest vessel the tube radius tells apart; V spans orders of magnitude (V → S^β)."""
TUBE_MIN_FRACTION = 0.2
"""A tube's radius at ``V ≤ V_SCALE_MIN``, as a fraction of the module's real tube radius."""
AVERAGE_READINGS = 8
AVERAGE_WITHIN_DEG = 3.0

POSE_SOURCES = ("world", "sensors")

_TILT_EVENT = re.compile(r"^sensor tilt leaf ([12]) (failed|recovered)")

POSE_TEXT: dict[str | int, str] = {
    "world": "the twin's world",
    MEASURED: "from both accelerometers",
    ONE_LEAF: "from one accelerometer (the other failed)",
    DESIGN: "design pose: no usable accelerometer",
    DISAGREE: "the two accelerometers disagree",
}


def vessel_fraction(V: float | None) -> float:
    """V on the tubes' fixed scale: 0 at ``V ≤ 10⁻³``, 1 at ``V = 1``, logarithmic between."""
    if V is None or not math.isfinite(V) or V <= V_SCALE_MIN:
        return 0.0
    return min(1.0, math.log10(V / V_SCALE_MIN) / -math.log10(V_SCALE_MIN))


def tube_radius(level: str, V: float | None) -> float:
    """Drawn radius (metres) of a tube of a ``level`` module carrying vessel ``V``."""
    r = LEVEL_GEOMETRY[level].radius
    return r * (TUBE_MIN_FRACTION + (1.0 - TUBE_MIN_FRACTION) * vessel_fraction(V))


@dataclass(slots=True)
class ModuleView:
    """One module as the scene shows it.

    Attributes:
        id, level: the module.
        R: its resource (None without a record); R_out, V: per leaf.
        stale, missing: as the station says (missing: no record yet).
        pose: how its pose was obtained (a key of :data:`POSE_TEXT`).
        flagged: the pose is a fallback or doubtful (design pose, disagreeing sensors, an
            ill-conditioned estimate).
        uncertainty: metres its leaf tips may be off (estimated poses; None for the twin's
            world, which is exact).
        ill_conditioned: the uncertainty exceeds :data:`~vmcbraid.views.poses.ILL_CONDITIONED_M`.
    """

    id: str
    level: str
    R: float | None
    R_out: list[float | None]
    V: list[float | None]
    stale: bool = False
    missing: bool = False
    pose: str | int = "world"
    flagged: bool = False
    uncertainty: float | None = None
    ill_conditioned: bool = False

    @property
    def pose_text(self) -> str:
        """How the pose was obtained and, for an estimate, how far its tips may be off:
        ``from both accelerometers, tips ± 2 cm`` or ``... ± 52 cm: ill-conditioned``."""
        text = POSE_TEXT.get(self.pose, str(self.pose))
        u = self.uncertainty
        if u is None or not math.isfinite(u) or self.pose == DESIGN:  # a fallback, not an estimate
            return text
        return f"{text}, tips ± {100 * u:.0f} cm" + (": ill-conditioned" if self.ill_conditioned else "")


@dataclass(slots=True)
class Scene:
    """The plant in space at one moment (metres, world frame, z up).

    Attributes:
        time: the moment, in the run's seconds (the records' ``time``).
        start: the run's first moment (for "seconds since the start").
        modules: per module (index order of ``origin``/``R``).
        origin, R: ``(n, 3)`` bases and ``(n, 3, 3)`` rotations.
        parents: per module, the leaf ports its root is plugged into.
        ranking: free leaves by R, most first (``ranking[0]`` is the suggestion).
        lamps, shades, sun: the environment (twin runs with a world; empty otherwise).
        poses_from: ``"world"`` or ``"sensors"``.
    """

    time: float
    start: float
    modules: list[ModuleView]
    origin: np.ndarray
    R: np.ndarray
    parents: dict[str, list[str]] = field(default_factory=dict)
    ranking: list[LeafRank] = field(default_factory=list)
    lamps: tuple[Lamp, ...] = ()
    shades: tuple[Shade, ...] = ()
    sun: Sun | None = None
    poses_from: str = "world"

    @property
    def ids(self) -> list[str]:
        return [m.id for m in self.modules]

    @property
    def suggestion(self) -> LeafRank | None:
        return self.ranking[0] if self.ranking else None

    @property
    def flagged(self) -> list[str]:
        return [m.id for m in self.modules if m.flagged]

    def poses_text(self) -> str:
        """Where the poses come from, in one statement for the 3D view and the export: the
        twin's world; the accelerometers (for how many modules, which are not measured and
        why); or, when no module has a usable reading, a flat design layout."""
        if self.poses_from == "world":
            return "poses from the twin's world"
        mods = self.modules
        design = [m for m in mods if m.pose == DESIGN]
        if mods and len(design) == len(mods):
            return (
                "no usable accelerometer reading: a flat design layout "
                "(roots upright, each module continuing its parent's arm)"
            )
        measured = len(mods) - len(design)
        text = "poses from the accelerometers (heading from the design)"
        if design:
            text += f" for {measured} of {len(mods)} modules"
        doubtful = [m for m in mods if m.flagged]
        if doubtful:
            text += "; " + "; ".join(f"⚠ {m.id}: {m.pose_text}" for m in doubtful)
        return text

    def forks(self) -> np.ndarray:
        """``(n, 3)`` each module's fork."""
        stem = np.array([LEVEL_GEOMETRY[m.level].stem for m in self.modules])
        return self.origin + self.R[:, :, 2] * stem[:, None] if len(self.modules) else np.zeros((0, 3))

    def tips(self) -> np.ndarray:
        """``(n, 2, 3)`` each module's leaf tips."""
        out = np.zeros((len(self.modules), 2, 3))
        forks = self.forks()
        for i, m in enumerate(self.modules):
            g = LEVEL_GEOMETRY[m.level]
            for leaf in (1, 2):
                out[i, leaf - 1] = forks[i] + (self.R[i] @ arm_rotation(leaf, g.splay))[:, 2] * g.arm
        return out

    def segments(self) -> dict[str, np.ndarray]:
        """Every tube: ``a``, ``b`` (ends), ``radius`` (V on the fixed scale), ``module``
        (index), ``part`` (0 stem, 1 arm to leaf 1, 2 arm to leaf 2), ``R`` (the value its
        colour shows: the module's R for the stem, R_out for an arm; NaN without data)."""
        n = len(self.modules)
        forks, tips = self.forks(), self.tips()
        a = np.concatenate([self.origin, forks, forks]) if n else np.zeros((0, 3))
        b = np.concatenate([forks, tips[:, 0], tips[:, 1]]) if n else np.zeros((0, 3))
        radius = np.zeros(3 * n)
        value = np.full(3 * n, np.nan)
        for i, m in enumerate(self.modules):
            v1, v2 = m.V
            stem_V = None if v1 is None or v2 is None else v1 + v2
            radius[i], radius[n + i], radius[2 * n + i] = (
                tube_radius(m.level, stem_V),
                tube_radius(m.level, v1),
                tube_radius(m.level, v2),
            )
            for k, val in ((i, m.R), (n + i, m.R_out[0]), (2 * n + i, m.R_out[1])):
                value[k] = np.nan if val is None else val
        module = np.tile(np.arange(n), 3)
        part = np.repeat(np.arange(3), n)
        return {"a": a, "b": b, "radius": radius, "module": module, "part": part, "R": value}

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest corner of the structure's tubes (metres)."""
        if not self.modules:
            return np.zeros(3), np.zeros(3)
        pts = np.concatenate([self.origin, self.forks(), self.tips().reshape(-1, 3)])
        return pts.min(axis=0), pts.max(axis=0)


# --- sensors: failures and averaged readings -----------------------------------------------
def tilt_failures(records: Sequence[IterationRecord]) -> list[bool]:
    """Per leaf, whether its accelerometer is failed after ``records`` (oldest first): the
    latest ``sensor tilt leaf N failed``/``recovered`` event of the newest boot decides."""
    out = [False, False]
    if not records:
        return out
    boot = records[-1].boot_id
    known = [False, False]
    for rec in reversed(records):
        if rec.boot_id != boot:
            break
        for ev in reversed(rec.events):
            m = _TILT_EVENT.match(ev)
            if m:
                k = int(m.group(1)) - 1
                if not known[k]:
                    known[k] = True
                    out[k] = m.group(2) == "failed"
        if all(known):
            break
    return out


def averaged_accel(
    records: Sequence[IterationRecord], n: int = AVERAGE_READINGS, within_deg: float = AVERAGE_WITHIN_DEG
) -> list[list[float]]:
    """Per leaf, the mean of the latest readings (up to ``n``, same boot) that agree with
    the newest one within ``within_deg``; the newest alone when it is not usable."""
    if not records:
        return [[math.nan] * 3, [math.nan] * 3]
    newest = records[-1]
    out = []
    cos_lim = math.cos(math.radians(within_deg))
    for leaf in range(2):
        ref = np.asarray(newest.accel[leaf], dtype=float)
        nr = float(np.linalg.norm(ref))
        if not math.isfinite(nr) or nr == 0.0:
            out.append(ref.tolist())
            continue
        acc = [ref]
        for rec in reversed(records[:-1]):
            if len(acc) >= n or rec.boot_id != newest.boot_id:
                break
            a = np.asarray(rec.accel[leaf], dtype=float)
            na = float(np.linalg.norm(a))
            if not math.isfinite(na) or na == 0.0 or float(a @ ref) / (na * nr) < cos_lim:
                break
            acc.append(a)
        out.append(np.mean(acc, axis=0).tolist())
    return out


# --- building a scene ----------------------------------------------------------------------
def _module_ids(snapshot: StationSnapshot, world: WorldState | None) -> list[str]:
    ids = set(snapshot.records) | set(snapshot.parents)
    for ports in snapshot.parents.values():
        for p in ports:
            mod, _, leaf = str(p).rpartition("-")
            if mod and leaf in ("1", "2"):
                ids.add(mod)
    if world is not None and not ids:
        ids = {p.id for p in world.placements}
    return sorted(ids, key=natural_key)


def build_scene(
    snapshot: StationSnapshot,
    *,
    world: WorldState | None = None,
    poses: str = "world",
    history: Callable[[str], Sequence[IterationRecord]] | None = None,
    failed: Mapping[str, Sequence[bool]] | None = None,
    accel: Mapping[str, Sequence[Sequence[float]]] | None = None,
    time: float | None = None,
    start: float = 0.0,
) -> Scene:
    """The scene of a snapshot.

    Args:
        snapshot: values and connectivity (the modules shown are the snapshot's).
        world: the twin's world at that moment (lamps, shades, sun; exact poses).
        poses: ``"world"`` (needs ``world``; falls back to ``"sensors"`` without one) or
            ``"sensors"`` (estimated from the accelerometers).
        history: recent records of a module, oldest first (for averaging readings and
            finding failed accelerometers); default: the snapshot's record alone.
        failed: per module, which leaf accelerometers are known to be failed (overrides
            what ``history`` shows).
        accel: per module, the readings to use (overrides the average over ``history``).
        time: the moment (default: the newest record's time).
        start: the run's first moment.
    """
    if poses not in POSE_SOURCES:
        raise ValueError(f"poses must be one of {POSE_SOURCES}, not {poses!r}")
    ids = _module_ids(snapshot, world)
    records = snapshot.records
    if time is None:
        time = max((r.time for r in records.values()), default=world.time if world is not None else 0.0)
    use_world = poses == "world" and world is not None
    placed = {p.id: p for p in world.placements} if world is not None else {}
    parents = {m: list(p) for m, p in snapshot.parents.items() if m in ids}
    if world is not None:
        for m in ids:  # the world knows where a module stands even when the connectivity does not
            p = placed.get(m)
            if p is not None and p.mount is not None and not parents.get(m):
                parents[m] = [f"{p.mount[0]}-{p.mount[1]}"]
    wposes = world.poses() if use_world and world is not None else {}  # poses do not depend on the time, the sun does
    need_estimate = [m for m in ids if m not in wposes]
    est = None
    if need_estimate:
        readings: dict[str, list[list[float]]] = {}
        fails: dict[str, list[bool]] = {}
        for m in ids:
            rec = records.get(m)
            if rec is None:
                continue
            if accel is not None and m in accel:
                readings[m] = [list(map(float, a)) for a in accel[m]]
                continue
            hist = list(history(m)) if history is not None else []
            if not hist or hist[-1].iteration != rec.iteration or hist[-1].boot_id != rec.boot_id:
                hist = [*hist, rec]
            readings[m] = averaged_accel(hist)
            fails[m] = tilt_failures(hist)
        if failed:
            for m, f in failed.items():
                fails[m] = [bool(x) for x in f]
        levels = {p.id: p.level for p in world.placements} if world is not None else None
        positions = {p.id: p.position for p in world.placements if p.mount is None} if world is not None else None
        est = estimate_poses(parents, readings, levels, fails, positions, modules=ids)
    n = len(ids)
    origin = np.zeros((n, 3))
    R = np.tile(np.eye(3), (n, 1, 1))
    eidx = est.index() if est is not None else {}
    ill_all = est.ill_conditioned() if est is not None else np.zeros(0, dtype=bool)
    free_R: dict[str, float] = {}
    for rec in records.values():
        free_R.update(rec.free_leaf_R())
    ranking = rank_free_leaves(free_R) if free_R else []
    mods = []
    for i, m in enumerate(ids):
        rec = records.get(m)
        st: ModuleStatus | None = snapshot.status.get(m)
        if m in wposes:
            origin[i], R[i] = wposes[m].origin, wposes[m].R
            level = placed[m].level
            pose: str | int = "world"
            flagged = ill = False
            unc = None
        else:
            assert est is not None  # every module without a world pose was estimated
            j = eidx[m]
            origin[i], R[i] = est.origin[j], est.R[j]
            level = est.levels[j]
            pose = int(est.status[j])
            ill = bool(ill_all[j])
            flagged = pose in (DESIGN, DISAGREE) or ill
            unc = float(est.uncertainty[j]) if len(est.uncertainty) else None
        mods.append(
            ModuleView(
                id=m,
                level=level,
                R=None if rec is None else rec.R,
                R_out=[None, None] if rec is None else list(rec.R_out),
                V=[None, None] if rec is None else list(rec.V),
                stale=bool(st and st.stale),
                missing=rec is None,
                pose=pose,
                flagged=flagged,
                uncertainty=unc,
                ill_conditioned=ill,
            )
        )
    return Scene(
        time=float(time),
        start=float(start),
        modules=mods,
        origin=origin,
        R=R,
        parents=parents,
        ranking=ranking,
        lamps=world.lamps if world is not None else (),
        shades=world.shades if world is not None else (),
        sun=world.sun if world is not None else None,
        poses_from="world" if use_world and not need_estimate else "sensors",
    )


# --- moments of a run ----------------------------------------------------------------------
@dataclass(slots=True)
class Frame:
    """One moment of a run as a station showed it."""

    time: float
    snapshot: StationSnapshot
    failed: dict[str, list[bool]] = field(default_factory=dict)
    accel: dict[str, list[list[float]]] = field(default_factory=dict)


def snapshot_at(
    records_by_module: Mapping[str, Sequence[tuple[float, IterationRecord, list[str] | None]]],
    t: float,
    parents: Mapping[str, list[str]] | None = None,
) -> StationSnapshot:
    """Per module the latest ``(time, record, parents)`` at or before ``t`` (lists sorted by time)."""
    snap = StationSnapshot(time=t)
    for m, rows in records_by_module.items():
        times = [r[0] for r in rows]
        k = bisect.bisect_right(times, t) - 1
        if k < 0:
            continue
        _, rec, par = rows[k]
        snap.records[m] = rec
        if par is not None:
            snap.parents[m] = list(par)
        elif parents and m in parents:
            snap.parents[m] = list(parents[m])
        snap.status[m] = ModuleStatus(m, rec.time, boot_id=rec.boot_id)
    return snap


class Timeline:
    """The moments of a run a dashboard has seen, for the 3D view's time slider.

    :meth:`update` (each refresh) takes the station's snapshot and keeps it when a record
    changed; the first call also rebuilds up to :data:`BACKFILL` earlier moments from the
    station's history (all it keeps, sampled to 200 moments). Each moment keeps which accelerometers were failed then.

    Args:
        view: the station.
        world_log: the twin's world over the run (None for hardware runs).
        max_frames: the oldest moments are thinned out beyond this many.
    """

    BACKFILL = 100_000

    def __init__(self, view: StationView, world_log: WorldLog | None = None, max_frames: int = 20000) -> None:
        self.view = view
        self.world_log = world_log
        self.max_frames = max_frames
        self._lock = threading.Lock()
        self._frames: list[Frame] = []
        self._times: list[float] = []
        self._key: tuple[object, ...] | None = None
        self._failed: dict[str, list[bool]] = {}
        self._seen: dict[str, tuple[str, int]] = {}
        self._accel: dict[str, list[list[float]]] = {}
        self._started = False

    def _scan(self, module: str, records: Iterable[IterationRecord]) -> None:
        """Follow the tilt failure events of ``module`` through ``records`` (oldest first)."""
        last = self._seen.get(module)
        flags = self._failed.setdefault(module, [False, False])
        for rec in records:
            key = (rec.boot_id, rec.iteration)
            if last is not None and rec.boot_id == last[0] and rec.iteration <= last[1]:
                continue
            if last is not None and rec.boot_id != last[0]:
                flags[:] = [False, False]
            for ev in rec.events:
                m = _TILT_EVENT.match(ev)
                if m:
                    flags[int(m.group(1)) - 1] = m.group(2) == "failed"
            last = key
        if last is not None:
            self._seen[module] = last

    def _backfill(self, snap: StationSnapshot) -> None:
        rows: dict[str, list[tuple[float, IterationRecord, list[str] | None]]] = {}
        for m in snap.records:
            hist = self.view.history(m, self.BACKFILL)
            rows[m] = sorted(((r.time, r, None) for r in hist), key=lambda x: x[0])
        times = sorted({t for rs in rows.values() for t, _, _ in rs})
        if len(times) > 200:
            times = [times[int(k)] for k in np.linspace(0, len(times) - 1, 200)]
        rtimes = {m: [t for t, _, _ in rs] for m, rs in rows.items()}
        recs = {m: [r for _, r, _ in rs] for m, rs in rows.items()}
        for t in times[:-1]:
            s = snapshot_at(rows, t, snap.parents)
            failed, accel = {}, {}
            for m in s.records:
                k = bisect.bisect_right(rtimes[m], t)
                upto = recs[m][:k]
                failed[m] = tilt_failures(upto)
                accel[m] = averaged_accel(upto[-AVERAGE_READINGS:])
            self._append(Frame(t, s, failed, accel))
        for m, rs in rows.items():
            self._scan(m, (r for _, r, _ in rs))

    def _append(self, frame: Frame) -> None:
        if self._times and frame.time < self._times[-1]:
            return
        if self._times and frame.time == self._times[-1]:
            self._frames[-1] = frame
            return
        self._frames.append(frame)
        self._times.append(frame.time)
        if len(self._frames) > self.max_frames:  # thin out the older half
            half = len(self._frames) // 2
            keep = self._frames[:half:2] + self._frames[half:]
            self._frames = keep
            self._times = [f.time for f in keep]

    def update(self) -> Frame | None:
        """Take the station's snapshot now; returns the newest moment (None before any record)."""
        snap = self.view.snapshot()
        with self._lock:
            if not self._started and snap.records:
                self._started = True
                self._backfill(snap)
            key = tuple(sorted((m, r.boot_id, r.iteration) for m, r in snap.records.items())) + (
                tuple(sorted((m, tuple(p)) for m, p in snap.parents.items())),
            )
            if snap.records and key != self._key:
                self._key = key
                accel = {}
                for m, rec in snap.records.items():
                    last = self._seen.get(m)
                    if last is None or last != (rec.boot_id, rec.iteration):
                        hist = self.view.history(m, 200)
                        self._scan(m, hist)
                        self._accel[m] = averaged_accel(hist[-AVERAGE_READINGS:]) if hist else averaged_accel([rec])
                    accel[m] = self._accel.get(m) or averaged_accel([rec])
                t = max(r.time for r in snap.records.values())
                self._append(
                    Frame(t, snap, {m: list(self._failed.get(m, [False, False])) for m in snap.records}, accel)
                )
            return self._frames[-1] if self._frames else None

    def span(self) -> tuple[float, float] | None:
        """First and last moment (the run's seconds), or None before any."""
        with self._lock:
            return (self._times[0], self._times[-1]) if self._times else None

    def at(self, t: float) -> Frame | None:
        """The moment in force at ``t`` (the first for earlier times)."""
        with self._lock:
            if not self._frames:
                return None
            k = bisect.bisect_right(self._times, t) - 1
            return self._frames[max(k, 0)]

    def scene(self, t: float | None = None, poses: str = "world") -> Scene | None:
        """The scene at ``t`` (default: the newest moment)."""
        span = self.span()
        frame = self.at(span[1] if t is None and span else (t if t is not None else 0.0))
        if frame is None or span is None:
            return None
        world = self.world_log.at(frame.time) if self.world_log is not None else None
        return build_scene(
            frame.snapshot,
            world=world,
            poses=poses,
            failed=frame.failed,
            accel=frame.accel,
            time=frame.time,
            start=span[0],
        )
