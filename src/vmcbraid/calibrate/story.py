"""A recording becomes a story: the scenario that re-enacts it (``vmcbraid twin from-run``).

What comes from the recording, and how:

* **genome** — the one the modules ran, found by its checksum among the candidates given
  (``--genome``, the run folder's ``genome.toml``, the environment scenario's genome, the
  paper's); none matching is an error naming the checksum;
* **constants** — ``R0`` from what a root generates, ``sigma`` from a growing tip's success
  over its own light and tilt (``S = σ·clamp(ω_c + ω_φ·φ + ω_λ·λ)``: exact, no link between),
  ``V0`` from a module's first iteration, and the waits from the iterations' spacing
  (:func:`vmcbraid.calibrate.noise.wait_estimate`);
* **modules** — those whose first record comes within a few waits of the start are the
  starting structure; every other one is an ``add_module`` event half a wait before its first
  record, on the leaf its values show it plugged into (:attr:`Recording.plugs`); its level is
  the environment scenario's for that id, else by depth (L0 at the root, L1, then L2);
* **unplugs and replugs** — a parent port's connected stretches within one boot;
* **crashes and restarts** — a new boot id is a ``crash`` half a wait after the last record
  of the boot before, with ``down`` until half a wait before the first record of the new one;
  a module whose records stop before the end of the run crashes there;
* **poses** — each module's lean (and its direction) from its accelerometers, relative to the
  leaf it stands on (:func:`lean_timeline`): the starting value in the module's table, each
  later change of more than :data:`TILT_DEGREES` a ``tilt`` event. The turn about the stem is
  invisible to an accelerometer: it is the environment scenario's for that id, else 0;
* **the room** — the environment scenario's environment, link and sensor tables and its world
  events (lamps, shades, room light, marks), at their own times; without one, an empty room.

The story is written over the environment scenario's own text with tomlkit, so its layout
and comments stay; the recorded parts carry a comment saying where they came from.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Genome, RunConstants
from ..model.geometry import LEVEL_GEOMETRY, arm_rotation, rotation
from ..twin.scenario import Scenario, parse_scenario
from ..views.poses import lean_between, usable
from .noise import mean_wait, wait_estimate
from .recording import GENOME_FILE, Recording

TILT_DEGREES = 2.0
"""A module's lean changing by more than this (degrees) between two stretches is a ``tilt`` event."""
CHANGE_DEGREES = 2.0
"""The least change of a module's "up" (degrees) taken as a change of its pose; more when its
accelerometers are noisier (:data:`CHANGE_SIGMAS` times their spread)."""
CHANGE_SIGMAS = 8.0
PERSIST = 3
"""Records a change of pose must last to count (a knock is not a tilt)."""
ILL_POSED = 3.0
"""A lean more than this many times (plus 1°) the angle its accelerometers' "up" moved off the
design's is one they cannot tell (see :func:`lean_timeline`): none."""
LEAN_DEGREES = 0.5
"""A lean below this (degrees) is taken as none: the accelerometers' mounting and the design's
geometry are not known better."""
WORLD_ACTIONS = ("mark", "ambient", "lamp", "remove_lamp", "shade", "remove_shade")
"""The environment scenario's events that a story keeps: the room's, not the modules'."""
START_WAITS = 3.0
"""A module whose first record comes within this many of its longest waits of the run's
first record was there from the start."""


@dataclass(slots=True)
class LeanStretch:
    """A module's lean relative to its mount over a stretch of time (degrees)."""

    start: float
    lean: float
    azimuth: float
    rotation: np.ndarray


@dataclass(slots=True)
class StoryModule:
    """A module of the story: the starting structure (``start == 0``) or an ``add_module``.

    Attributes:
        id, level: the module and its level.
        parents: the leaf ports it is plugged into when it appears (empty: on the floor).
        start: when it appears (seconds; 0: from the start).
        position, turn: from the environment scenario (the recording cannot tell).
        lean, lean_azimuth: from its accelerometers.
        level_from: where its level came from (for the comment).
    """

    id: str
    level: str
    parents: list[str]
    start: float
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turn: float = 0.0
    lean: float = 0.0
    lean_azimuth: float = 180.0
    level_from: str = ""


@dataclass(slots=True)
class StoryEvent:
    """One event of the story. ``table`` is the environment scenario's own (kept as written)
    for a world event; recorded events have ``params`` and a ``note``."""

    at: float
    action: str
    params: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    note: str = ""
    table: Any = None


@dataclass(slots=True)
class Story:
    """A recording as a scenario (see the module docstring).

    Attributes:
        recording: what it came from.
        environment: the scenario the room came from (None: an empty room).
        genome: the recorded genome; ``genome_ref`` how the file names it (``"paper"``, a file
            name, or None for a ``[genome]`` table).
        constants: the run constants as recorded.
        duration, seed: of the story.
        modules: every module, starting ones first.
        events: every event, in time order.
        poses: per module, its leans over time.
        notes: what the story could not know and how it chose (stated in the file's header).
    """

    recording: Recording
    environment: Scenario | None
    genome: Genome
    genome_ref: str | None
    constants: RunConstants
    duration: float
    seed: int
    modules: list[StoryModule]
    events: list[StoryEvent]
    poses: dict[str, list[LeanStretch]]
    notes: list[str] = field(default_factory=list)

    def to_toml(self, name: str | None = None) -> str:
        """The story as a scenario file (over the environment scenario's text, if any)."""
        return _render(self, name)

    def scenario(self, name: str | None = None) -> Scenario:
        """The story parsed and checked like any scenario file."""
        base = None
        if self.environment is not None and self.environment.source not in ("scenario", ""):
            base = Path(self.environment.source).parent
        return parse_scenario(self.to_toml(name), f"story of {self.recording.source}", base_dir=base)


# --- the genome and constants -------------------------------------------------------------


def recorded_genome(
    rec: Recording, environment: Scenario | None, genome: str | os.PathLike[str] | None = None
) -> tuple[Genome, str | None]:
    """The genome the run was grown with, and how a scenario names it (see the module docstring).

    Raises:
        ConfigError: no candidate has the recorded checksum (a run of another genome).
    """
    from ..files import load_genome

    tried: list[str] = []
    candidates: list[tuple[Genome, str | None, str]] = []
    if genome is not None:
        g = load_genome(genome)
        candidates.append((g, str(Path(genome).resolve()), str(genome)))
    if rec.folder is not None and (rec.folder / GENOME_FILE).is_file():
        g = load_genome(rec.folder / GENOME_FILE)
        candidates.append((g, str((rec.folder / GENOME_FILE).resolve()), str(rec.folder / GENOME_FILE)))
    if environment is not None:
        ref = _genome_ref(environment)
        candidates.append((environment.genome, ref, f"the genome of {environment.source}"))
    candidates.append((Genome.PAPER, "paper", "the paper's genome"))
    for g, ref, what in candidates:
        if g.checksum() == rec.genome_checksum:
            return g, ref
        tried.append(f"{what} ({g.checksum()})")
    first = next(iter(rec.modules.values()))
    raise ConfigError(
        f"the run was grown with the genome of checksum {rec.genome_checksum}, which is none of "
        f"{'; '.join(tried)}: a run of another genome; give its file with --genome",
        source=first.source,
        line=first.lines[0],
        key="genome_checksum",
    )


def _genome_ref(sc: Scenario) -> str | None:
    """How ``sc`` names its genome: ``"paper"``, an absolute file name, or None (a table)."""
    doc = sc.document
    v = doc.root.get("genome", "paper") if doc is not None else "paper"
    if v == "paper":
        return "paper"
    if isinstance(v, str):
        p = Path(v)
        if not p.is_absolute() and sc.source not in ("scenario", ""):
            p = Path(sc.source).parent / p
        return str(p.resolve())
    return None


def recorded_constants(rec: Recording, genome: Genome) -> tuple[RunConstants, list[str]]:
    """``R0``, ``sigma``, ``V0`` and the waits of the run (see the module docstring), and notes."""
    notes: list[str] = []
    generated = [tr.R[[r.generated for r in tr.records]] for tr in rec.modules.values()]
    gen = np.concatenate(generated) if generated else np.zeros(0)
    R0 = float(np.median(gen)) if len(gen) else 1.0
    if not len(gen):
        notes.append("no module generated resource (none was a root): R0 = 1 as by default")
    ratios = []
    for tr in rec.modules.values():
        # a record logs the sensors read after its step: the next iteration's success uses them
        tilt = np.array([r.tilt for r in tr.records], dtype=float)
        same_boot = np.array([a.boot_id == b.boot_id for a, b in zip(tr.records, tr.records[1:])], dtype=bool)
        for leaf in range(2):
            free = ~tr.child_connected[1:, leaf]
            prod = np.clip(
                genome.omega_c + genome.omega_phi * tilt[:-1, leaf] + genome.omega_lambda * tr.light[:-1, leaf], 0, 1
            )
            use = free & same_boot & (prod > 0.05)
            ratios.append(tr.S[1:, leaf][use] / prod[use])
    ratio = np.concatenate(ratios) if ratios else np.zeros(0)
    sigma = float(np.median(ratio)) if len(ratio) else 1.0 / 16
    if not len(ratio):
        notes.append("no growing tip produced success: sigma = 1/16 as by default")
    l_max = 1.0 / sigma
    if abs(l_max - round(l_max)) < 1e-6 * l_max:  # the default rule's 1/l_max, to the float
        sigma = 1.0 / round(l_max)
    v0s = []
    for tr in rec.modules.values():
        r = tr.records[0]
        if any(e.startswith("resume ") for e in r.events) or genome.alpha >= 1.0:
            continue
        for leaf in range(2):
            v0s.append((r.V[leaf] - genome.alpha * r.S[leaf] ** genome.beta) / (1.0 - genome.alpha))
    V0 = float(np.clip(np.median(v0s), 0.0, 1.0)) if v0s else 1.0
    if not v0s:
        notes.append("every module resumed from a state file: V0 = 1 as by default")
    wmin, wmax = wait_estimate(rec)
    if wmin.identifiable:
        assert wmin.value is not None and wmax.value is not None  # identifiable: both estimated
        a, b = float(wmin.value), float(wmax.value)
    else:
        a, b = 1.0, 3.0
        notes.append(f"waits: {wmin.note}; 1..3 s as by default")
    return RunConstants(R0=R0, sigma=sigma, V0=V0, wait_min=round(a, 4), wait_max=round(max(b, a), 4)), notes


# --- poses from the accelerometers -----------------------------------------------------------


def _up_in_module(tr: Any, level: str) -> tuple[np.ndarray, np.ndarray]:
    """Per record, "up" in the module's frame from its usable accelerometers ``(n, 3)``, and
    which records have one."""
    g = LEVEL_GEOMETRY[level]
    A = np.stack([arm_rotation(1, g.splay), arm_rotation(2, g.splay)])  # (2, 3, 3)
    use = usable(tr.accel) & tr.tilt_ok
    with np.errstate(invalid="ignore", divide="ignore"):
        u = tr.accel / np.linalg.norm(tr.accel, axis=2, keepdims=True)
    u = np.where(use[:, :, None], u, 0.0)
    s = np.einsum("lij,nlj->ni", A, u)
    norm = np.linalg.norm(s, axis=1)
    ok = norm > 1e-9
    s[ok] /= norm[ok, None]
    return s, ok


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _changes(t: np.ndarray, g: np.ndarray, ok: np.ndarray) -> list[float]:
    """Times at which a module's "up" moved for good (see :data:`CHANGE_DEGREES`)."""
    idx = np.flatnonzero(ok)
    if len(idx) < 2 * PERSIST:
        return []
    gg = g[idx]
    step = _angle(gg[1:], gg[:-1])
    noise = float(np.median(step)) / 1.665  # the angle between two noisy readings: Rayleigh, scale √2·s
    thr = max(CHANGE_DEGREES, CHANGE_SIGMAS * noise)
    out = []
    ref = gg[:PERSIST].mean(axis=0)
    i = PERSIST
    while i < len(gg) - PERSIST + 1:
        far = _angle(gg[i : i + PERSIST], ref) > thr
        if far.all() and (_angle(gg[i : i + PERSIST], gg[i]) < thr).all():
            out.append(float(0.5 * (t[idx[i - 1]] + t[idx[i]])))
            ref = gg[i : i + PERSIST].mean(axis=0)
            ref /= np.linalg.norm(ref)
            i += PERSIST
        else:
            i += 1
    return out


def _lean_of(L: np.ndarray) -> tuple[float, float]:
    """``(lean, lean_azimuth)`` in degrees of a rotation about an axis across the stem
    (the twin's ``lean_rotation``: about ``(−sin az, cos az, 0)``)."""
    c = (np.trace(L) - 1.0) / 2.0
    theta = math.degrees(math.acos(max(-1.0, min(1.0, c))))
    if theta < 1e-4:
        return 0.0, 180.0
    ax = np.array([L[2, 1] - L[1, 2], L[0, 2] - L[2, 0], L[1, 0] - L[0, 1]])
    n = np.linalg.norm(ax)
    if n < 1e-12:  # 180°: the axis from the symmetric part
        w, v = np.linalg.eigh(L + L.T)
        ax = v[:, int(np.argmax(w))]
    else:
        ax = ax / n
    az = math.degrees(math.atan2(-ax[0], ax[1]))
    return theta, az


def lean_timeline(
    rec: Recording,
    levels: dict[str, str],
    mounts: dict[str, tuple[str, int] | None],
    turns: dict[str, float],
) -> dict[str, list[LeanStretch]]:
    """Each module's lean over time, relative to the leaf it stands on (``mounts``), from its
    accelerometers (see the module docstring); chained from the roots, as
    :mod:`vmcbraid.views.poses` does, with the turns given."""
    ups: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    times: set[float] = set()
    for m, tr in rec.modules.items():
        g, ok = _up_in_module(tr, levels[m])
        ups[m] = (g, ok)
        times.update(_changes(tr.t, g, ok))
    epochs = sorted(times | {min(tr.first for tr in rec.modules.values())})
    order = _mount_order(mounts)
    out: dict[str, list[LeanStretch]] = {m: [] for m in rec.modules}
    for k, t0 in enumerate(epochs):
        t1 = epochs[k + 1] if k + 1 < len(epochs) else math.inf
        frames: dict[str, np.ndarray] = {}
        for m in order:
            tr = rec.modules[m]
            g, ok = ups[m]
            sel = ok & (tr.t > t0) & (tr.t < t1)
            idx = np.flatnonzero(sel)
            mount = mounts.get(m)
            D = rotation((0.0, 0.0, 1.0), turns.get(m, 0.0))
            if mount is not None and mount[0] in frames:
                pl = LEVEL_GEOMETRY[levels[mount[0]]]
                D = frames[mount[0]] @ arm_rotation(mount[1], pl.splay) @ D
            if len(idx) == 0:
                prev = out[m][-1].rotation if out[m] else np.eye(3)
                frames[m] = D @ prev
                continue
            skip = min(2, len(idx) - 1)  # the records right after a change may be mid-move
            gm = g[idx[skip:]].mean(axis=0)
            gm /= np.linalg.norm(gm)
            gd = D.T @ np.array([0.0, 0.0, 1.0])
            L = lean_between(gm[None, :], gd[None, :])[0]
            # a module lying nearly level with its "up" hardly off the design's: the lean's axis
            # (across the stem and across the difference) is then set by the readings' noise and
            # can need a large turn about an axis near "up" itself, which its accelerometers
            # cannot see; no lean is told by them then
            moved = math.degrees(math.acos(max(-1.0, min(1.0, float(gm @ gd)))))
            if _rotation_angle(np.eye(3), L) > ILL_POSED * moved + 1.0:
                L = np.eye(3)
            frames[m] = D @ L
            if out[m] and _rotation_angle(out[m][-1].rotation, L) <= TILT_DEGREES:
                continue
            lean, az = _lean_of(L)
            out[m].append(LeanStretch(t0, lean, az, L))
    return out


def _rotation_angle(A: np.ndarray, B: np.ndarray) -> float:
    c = (np.trace(A.T @ B) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _mount_order(mounts: dict[str, tuple[str, int] | None]) -> list[str]:
    """Modules, each after the one it stands on."""
    done: list[str] = []
    placed: set[str] = set()
    pending = list(mounts)
    while pending:
        rest = []
        for m in pending:
            mt = mounts[m]
            if mt is None or mt[0] not in mounts or mt[0] in placed:
                done.append(m)
                placed.add(m)
            else:
                rest.append(m)
        if len(rest) == len(pending):  # a loop cannot come from plugs, but do not hang
            done += rest
            break
        pending = rest
    return done


# --- the story --------------------------------------------------------------------------------


def _declared(environment: Scenario | None) -> dict[str, dict[str, Any]]:
    """What the environment scenario says of each module id (level, position, turn)."""
    out: dict[str, dict[str, Any]] = {}
    if environment is None:
        return out
    for d in environment.modules:
        out[d.id] = {"level": d.level, "position": d.position, "turn": d.turn}
    for ev in environment.events:
        if ev.action == "add_module":
            p = ev.params
            out.setdefault(
                p["id"],
                {"level": p["level"], "position": tuple(p.get("position", (0, 0, 0))), "turn": p.get("turn", 0.0)},
            )
    return out


def _levels(
    rec: Recording, first_parent: dict[str, str | None], declared: dict[str, dict[str, Any]]
) -> dict[str, tuple[str, str]]:
    """Per module, its level and where that came from."""
    out: dict[str, tuple[str, str]] = {}
    names = ("L0", "L1", "L2")

    def level(m: str, seen: tuple[str, ...] = ()) -> tuple[str, str]:
        if m in out:
            return out[m]
        if m in declared:
            out[m] = (declared[m]["level"], "the environment scenario")
            return out[m]
        p = first_parent.get(m)
        if p is None or p in seen or p not in rec.modules:
            out[m] = ("L0", "by depth: a root")
            return out[m]
        up = level(p, (*seen, m))[0]
        out[m] = (names[min(names.index(up) + 1, 2)], "by depth (one level above its parent's, at most L2)")
        return out[m]

    for m in rec.modules:
        level(m)
    return out


def build_story(
    rec: Recording,
    environment: Scenario | None = None,
    genome: str | os.PathLike[str] | None = None,
    seed: int | None = None,
) -> Story:
    """The story of ``rec`` in the room of ``environment`` (see the module docstring).

    Raises:
        ConfigError: the genome cannot be found, or the recording cannot be told as a story
            (named with its file and line).
    """
    g, ref = recorded_genome(rec, environment, genome)
    constants, notes = recorded_constants(rec, g)
    wait = mean_wait(rec)
    longest = max(
        float(np.percentile(tr.intervals(), 99)) if len(tr.intervals()) else wait for tr in rec.modules.values()
    )
    t_first = min(tr.first for tr in rec.modules.values())
    declared = _declared(environment)
    # each module's first plug(s) and when it appears
    first_parents: dict[str, list[str]] = {}
    appears: dict[str, float] = {}
    for m, tr in rec.modules.items():
        plugs = rec.plugs_of(m)
        boot0_end = float(tr.t[tr.boots[0].last])
        initial = [p for p in plugs if p.start <= tr.first + 10.0 * longest and p.start <= boot0_end]
        first_parents[m] = [p.leaf for p in sorted(initial, key=lambda p: p.parent_port)]
        appears[m] = tr.first
    levels = _levels(rec, {m: (ps[0].rpartition("-")[0] if ps else None) for m, ps in first_parents.items()}, declared)
    mounts: dict[str, tuple[str, int] | None] = {}
    for m, ps in first_parents.items():
        if ps:
            pm, _, leaf = ps[0].rpartition("-")
            mounts[m] = (pm, int(leaf))
        else:
            mounts[m] = None
    turns = {m: float(declared.get(m, {}).get("turn", 0.0)) for m in rec.modules}
    poses = lean_timeline(rec, {m: lv for m, (lv, _) in levels.items()}, mounts, turns)
    modules: list[StoryModule] = []
    events: list[StoryEvent] = []
    roots_seen = 0
    for m, tr in rec.modules.items():
        lv, lv_from = levels[m]
        d = declared.get(m, {})
        if "position" in d:
            x, y, z = (float(v) for v in d["position"])
            position = (x, y, z)
        else:
            position = (float(roots_seen), 0.0, 0.0) if not first_parents[m] else (0.0, 0.0, 0.0)
            if not first_parents[m]:
                notes.append(f"{m} stands on the floor where the recording cannot tell: at {list(position)} m")
        if not first_parents[m]:
            roots_seen += 1
        pose0 = poses[m][0] if poses[m] else LeanStretch(0.0, 0.0, 180.0, np.eye(3))
        if pose0.lean < LEAN_DEGREES:
            pose0 = LeanStretch(pose0.start, 0.0, 180.0, pose0.rotation)
        start = 0.0 if tr.first - t_first <= START_WAITS * longest else max(0.0, tr.first - 0.5 * wait)
        sm = StoryModule(
            m,
            lv,
            first_parents[m],
            start,
            position,
            turns[m],
            round(pose0.lean, 2),
            round(pose0.azimuth, 2),
            lv_from,
        )
        modules.append(sm)
        if start > 0.0:
            if not sm.parents:
                raise ConfigError(
                    f"{m} first reports at {tr.first:.1f} s standing on its own (no parent port connected): a story "
                    "can only braid a module onto a leaf after the start",
                    source=tr.source,
                    line=tr.lines[0],
                )
            events.append(
                StoryEvent(
                    start,
                    "add_module",
                    {
                        "id": m,
                        "level": lv,
                        "parent": sm.parents,
                        "lean": sm.lean,
                        "lean_azimuth": sm.lean_azimuth,
                        "turn": sm.turn,
                    },
                    note=f"first record at {tr.first:.2f} s ({tr.where(0)}); plugged into {', '.join(sm.parents)} by its values; level {lv_from}",
                )
            )
        for pose in poses[m][1:]:
            events.append(
                StoryEvent(
                    round(pose.start, 3),
                    "tilt",
                    {"module": m, "lean": round(pose.lean, 2), "lean_azimuth": round(pose.azimuth, 2)},
                    note=f"its accelerometers changed at {pose.start:.1f} s",
                )
            )
        events += _plug_events(rec, m, wait)
        events += _boot_events(rec, m, wait)
    duration = rec.end + 0.5 * wait
    if environment is not None and rec.end <= environment.duration <= rec.end + 3.0 * longest:
        duration = environment.duration
    duration = math.ceil(duration * 1000.0) / 1000.0
    if environment is not None:
        for ev in environment.events:
            if ev.action in WORLD_ACTIONS and ev.at <= duration:
                table = _event_table(environment, ev.index)
                events.append(StoryEvent(ev.at, ev.action, dict(ev.params), ev.label, table=table))
    else:
        notes.append("no environment scenario: an empty room (no lamps, no room light)")
    # world events first at equal times (as the environment scenario had them), then the recording's
    events.sort(key=lambda e: (e.at, e.table is None))
    return Story(
        rec,
        environment,
        g,
        ref,
        constants,
        duration,
        seed if seed is not None else (environment.seed if environment is not None else 0),
        modules,
        events,
        poses,
        notes,
    )


def _plug_events(rec: Recording, m: str, wait: float) -> list[StoryEvent]:
    tr = rec.modules[m]
    out: list[StoryEvent] = []
    plugs = rec.plugs_of(m)
    by_port: dict[int, list[Any]] = {}
    for p in plugs:
        by_port.setdefault(p.parent_port, []).append(p)
    boot_ends = [float(tr.t[b.last]) for b in tr.boots]
    for port, ps in by_port.items():
        for k, p in enumerate(ps):
            nxt = ps[k + 1] if k + 1 < len(ps) else None
            ends_boot = any(abs(p.end - e) < 1e-9 for e in boot_ends)
            if ends_boot and (nxt is None or _boot_of(tr, nxt.start) != _boot_of(tr, p.end)):
                if nxt is not None and nxt.leaf != p.leaf:
                    out.append(
                        StoryEvent(nxt.start, "unplug", {"module": m}, note="after its restart it reports another leaf")
                    )
                    out.append(StoryEvent(nxt.start, "replug", {"module": m, "port": nxt.leaf}))
                continue
            if _went_down(rec, p.leaf.rpartition("-")[0], p.end, nxt.start if nxt is not None else None, wait):
                continue  # the module it is plugged into crashed: its own story, not an unplug
            i = int(np.searchsorted(tr.t, p.end, side="right"))
            t_out = 0.5 * (p.end + float(tr.t[i])) if i < len(tr.t) else p.end + 0.5 * wait
            out.append(
                StoryEvent(
                    round(t_out, 3),
                    "unplug",
                    {"module": m, "port": p.leaf},
                    note=f"parent port {port} reads nothing after {p.end:.2f} s ({tr.where(min(i, len(tr.t) - 1))})",
                )
            )
            if nxt is not None:
                j = int(np.searchsorted(tr.t, nxt.start, side="left"))
                t_in = 0.5 * (float(tr.t[j - 1]) + nxt.start) if j > 0 else nxt.start
                out.append(
                    StoryEvent(
                        round(t_in, 3),
                        "replug",
                        {"module": m, "port": nxt.leaf},
                        note=f"parent port {port} connected again at {nxt.start:.2f} s ({tr.where(j)}), to {nxt.leaf} by its values",
                    )
                )
    return out


def _went_down(rec: Recording, module: str, end: float, back: float | None, wait: float) -> bool:
    """Whether ``module`` stopped (a boot ended, or its records stopped) between a child's last
    connected record ``end`` and its next connected one ``back`` (None: never again)."""
    tr = rec.modules.get(module)
    if tr is None:
        return False
    margin = 4.0 * wait
    for b in tr.boots:
        t_last = float(tr.t[b.last])
        if end - margin <= t_last <= (back if back is not None else rec.end) and b is not tr.boots[-1]:
            return True
    return back is None and tr.last <= end + margin and tr.last < rec.end - margin


def _boot_of(tr: Any, t: float) -> int:
    for k, b in enumerate(tr.boots):
        if tr.t[b.first] - 1e-9 <= t <= tr.t[b.last] + 1e-9:
            return k
    return -1


def _boot_events(rec: Recording, m: str, wait: float) -> list[StoryEvent]:
    tr = rec.modules[m]
    out: list[StoryEvent] = []
    for k in range(1, len(tr.boots)):
        prev, b = tr.boots[k - 1], tr.boots[k]
        t_last, t_next = float(tr.t[prev.last]), float(tr.t[b.first])
        crash = t_last + min(0.5 * wait, 0.25 * (t_next - t_last))
        back = t_next - min(0.5 * wait, 0.25 * (t_next - t_last))
        out.append(
            StoryEvent(
                round(crash, 3),
                "crash",
                {"module": m, "down": round(max(back - crash, 1e-3), 3)},
                note=f"boot {b.boot_id} starts at {t_next:.2f} s ({tr.where(b.first)}) after boot {prev.boot_id}",
            )
        )
    if tr.last < rec.end - 5.0 * wait:
        out.append(
            StoryEvent(
                round(tr.last + 0.5 * wait, 3),
                "crash",
                {"module": m},
                note=f"its records stop at {tr.last:.2f} s ({tr.where(len(tr.t) - 1)}), {rec.end - tr.last:.0f} s before the run's end",
            )
        )
    return out


def _event_table(sc: Scenario, index: int) -> Any:
    """The environment scenario's ``[[event]]`` table number ``index``, as tomlkit has it."""
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    doc = tomlkit.parse(sc.text or "")
    return doc["event"][index]


# --- writing -----------------------------------------------------------------------------------


def _fmt_list(v: Any) -> Any:
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    a = tomlkit.array()
    for x in v:
        a.append(x)
    return a


def _render(story: Story, name: str | None) -> str:
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    env = story.environment
    rec = story.recording
    if env is not None and env.text:
        doc = tomlkit.parse(env.text)
    else:
        doc = tomlkit.document()
        doc["format"] = "vmcbraid.scenario"
        doc["version"] = 1
    for key in ("module", "event", "autogrow"):
        if key in doc:
            del doc[key]
    title = name or f"story-of-{Path(rec.source).name}"
    header = [
        f"The story of the recorded run {rec.source}: written by `vmcbraid twin from-run`.",
        "Recorded: the genome, the constants, the modules and when and where each was plugged in,",
        "unplugs, replugs, crashes and restarts, and each module's lean from its accelerometers.",
        f"The room (environment, links, sensors, world events): {env.source if env is not None else 'none given (an empty room)'}.",
    ] + [f"Note: {n}" for n in story.notes]
    _set(doc, "name", title)
    _set(doc, "description", f"re-enactment of {rec.source}")
    _set(doc, "duration", story.duration, f"seconds: the recording's last record at {rec.end:.2f} s")
    _set(doc, "seed", story.seed)
    if "wiring" not in doc:
        doc["wiring"] = "fast"
    if story.genome_ref is not None:
        _set(doc, "genome", story.genome_ref, f"recorded: checksum {rec.genome_checksum}")
    else:
        t = tomlkit.table()
        for k, v in story.genome.to_dict().items():
            t[k] = v
        t.comment(f"recorded: checksum {rec.genome_checksum}")
        _replace_table(doc, "genome", t)
    c = story.constants
    ct = tomlkit.table()
    ct["R0"] = round(c.R0, 6)
    ct["R0"].comment("recorded: what a root generated")
    lmax = 1.0 / c.sigma
    if abs(lmax - round(lmax)) < 1e-9:
        ct["l_max"] = round(lmax)
        ct["l_max"].comment("recorded: a growing tip's success over its light and tilt (sigma = 1/l_max)")
    else:
        ct["sigma"] = round(c.sigma, 8)
        ct["sigma"].comment("recorded: a growing tip's success over its light and tilt")
    ct["V0"] = round(c.V0, 6)
    ct["V0"].comment("recorded: the vessels of each module's first iteration")
    ct["wait_min"] = c.wait_min
    ct["wait_max"] = c.wait_max
    ct["wait_max"].comment("recorded: the spacing of the iterations")
    _replace_table(doc, "constants", ct)
    # the header comment goes first
    body = tomlkit.dumps(doc)
    aot = tomlkit.aot()
    for m in story.modules:
        if m.start > 0.0:
            continue
        t = tomlkit.table()
        t["id"] = m.id
        t["level"] = m.level
        if m.parents:
            t["parent"] = m.parents[0] if len(m.parents) == 1 else _fmt_list(m.parents)
        else:
            t["position"] = _fmt_list([float(x) for x in m.position])
        if m.lean:
            t["lean"] = m.lean
            t["lean_azimuth"] = m.lean_azimuth
        if m.turn:
            t["turn"] = m.turn
        t.comment(f"recorded from the start; level {m.level_from}")
        aot.append(t)
    events = tomlkit.aot()
    for ev in story.events:
        if ev.table is not None:
            events.append(ev.table)
            continue
        t = tomlkit.table()
        t["at"] = round(ev.at, 3)
        t["action"] = ev.action
        for k, v in ev.params.items():
            if k == "parent":
                t[k] = v[0] if len(v) == 1 else _fmt_list(v)
            elif (
                k in ("lean", "lean_azimuth", "turn")
                and ev.action == "add_module"
                and v in (0.0, 180.0)
                and (k != "lean_azimuth" or not ev.params.get("lean"))
            ):
                continue
            else:
                t[k] = v
        if ev.label:
            t["label"] = ev.label
        if ev.note:
            t.comment("recorded: " + ev.note)
        events.append(t)
    tail = tomlkit.document()
    tail["module"] = aot
    if len(events):
        tail["event"] = events
    text = "".join(f"# {line}\n" for line in header) + body.rstrip() + "\n\n" + tomlkit.dumps(tail)
    return text


def _replace_table(doc: Any, key: str, table: Any) -> None:
    """Put ``table`` at ``key``: in place of the table there (its position kept), else at the end."""
    old = doc.get(key)
    if old is not None and hasattr(old, "keys") and not isinstance(old, str):
        for k in list(old.keys()):
            del old[k]
        for k, v in table.items():
            old[k] = v
        return
    if key in doc:
        del doc[key]
    doc[key] = table


def _set(doc: Any, key: str, value: Any, comment: str | None = None) -> None:
    doc[key] = value
    if comment:
        doc[key].comment(comment)
