"""Synchronous iteration of K states of one structure at once, with cycle detection.

Every module updates at once from what its neighbours sent in the previous iteration
(Jacobi style), exactly as the ``vector`` engine documented in docs/model.md. Here the
arrays carry a leading axis of K *starts* (initial vessel states), so multi-start costs one
set of array operations per iteration, not one per start. A start leaves the batch when it
has settled or when its cycle has been recorded; the others go on.

**Settled**: the largest change of any V, R sent, S of a module or S sent in one iteration
is ≤ ``tolerance``.

**Cycle** (Brent's scheme): the state (V, R sent, S sent) is copied at iterations 1, 2, 4,
8, …; when a later state of a start comes back within ``cycle_tolerance`` of that copy
while it still moves by more than ``100 · cycle_tolerance`` per iteration, the distance in
iterations is its period. The start then runs one more period while the free-leaf R are
recorded (their range, which leaves change rank, which leaves lead), and leaves the batch.

**Not settling**: a start still moving after ``max_iterations`` without a period found runs
``min(256, max_iterations)`` more iterations while the same figures are recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, MAX_PARENTS
from .vmc import tip_success, transfer_factor, vessel_update

L = LEAVES_PER_MODULE
UNSETTLED_WINDOW = 256


@dataclass(slots=True)
class BatchPlan:
    """Index arrays of a compiled structure for the batched iteration (built once).

    Attributes:
        n, E: modules and connections.
        free: ``(n, 2)`` True at free leaf ports. child_edge: connection at each occupied
            port (0 where free, masked by ``free``).
        tip_S: ``(n, 2)`` production of each leaf as a tip. factor: ``(n,)`` transfer factor.
        generated: ``(n,)`` True for modules without a parent (they generate R0).
        in_pad: ``(n, 3)`` the module's connections, padded with ``E`` (a zero column).
        flat_in: per connection, the flat leaf slot ``parent*2 + leaf`` it is plugged into.
        e_child: per connection, the child. par_of_edge: the child's number of parents.
    """

    n: int
    E: int
    free: np.ndarray
    child_edge: np.ndarray
    tip_S: np.ndarray
    factor: np.ndarray
    generated: np.ndarray
    in_pad: np.ndarray
    flat_in: np.ndarray
    e_child: np.ndarray
    par_of_edge: np.ndarray
    R0: float

    @classmethod
    def build(
        cls,
        e_parent: np.ndarray,
        e_leaf: np.ndarray,
        e_child: np.ndarray,
        leaf_edge: np.ndarray,
        in_edges: list[list[int]],
        tilt: np.ndarray,
        light: np.ndarray,
        genome: Genome,
        constants: RunConstants,
    ) -> "BatchPlan":
        n, E = leaf_edge.shape[0], e_child.size
        free = leaf_edge < 0
        t, lt = np.clip(tilt, 0.0, 1.0), np.clip(light, 0.0, 1.0)
        in_pad = np.full((n, MAX_PARENTS), E, dtype=np.intp)
        for m, edges in enumerate(in_edges):
            in_pad[m, : len(edges)] = edges
        n_par = np.bincount(e_child, minlength=n)
        return cls(
            n=n,
            E=E,
            free=free,
            child_edge=np.where(free, 0, leaf_edge),
            tip_S=tip_success(genome, constants.sigma, t, lt),
            factor=transfer_factor(genome, t.mean(axis=1), lt.mean(axis=1)),
            generated=n_par == 0,
            in_pad=in_pad,
            flat_in=(e_parent * L + e_leaf).astype(np.intp),
            e_child=e_child.astype(np.intp),
            par_of_edge=n_par[e_child].astype(float),
            R0=constants.R0,
        )


@dataclass(slots=True)
class StepResult:
    """One synchronous iteration of K states: the new state and what was read."""

    V: np.ndarray  # (K, n, 2)
    R_out: np.ndarray  # (K, n, 2)
    S_out: np.ndarray  # (K, E)
    S_m: np.ndarray  # (K, n)
    R: np.ndarray  # (K, n) resource of each module, read this iteration
    S: np.ndarray  # (K, n, 2) success at each leaf port, read this iteration


def batch_step(p: BatchPlan, genome: Genome, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray) -> StepResult:
    """One synchronous VMC iteration of every module, for K states at once."""
    K = V.shape[0]
    n = p.n
    # 1. R in: what the parents sent last iteration
    R_in = np.empty((K, p.E + 1))
    np.take(R_out.reshape(K, n * L), p.flat_in, axis=1, out=R_in[:, : p.E])
    R_in[:, p.E] = 0.0
    g = R_in[:, p.in_pad]  # (K, n, 3)
    R = g[:, :, 0] + g[:, :, 1] + g[:, :, 2]
    R[:, p.generated] = p.R0
    # 2. S in
    if p.E:
        S = np.where(p.free, p.tip_S, S_out[:, p.child_edge])
    else:
        S = np.broadcast_to(p.tip_S, (K, n, L)).copy()
    # 3. vessels
    V_new = vessel_update(genome, V, S)
    # 4. R out
    total = V_new[:, :, 0] + V_new[:, :, 1]
    pos = total > 0.0
    R_new = V_new * (R / np.where(pos, total, 1.0))[:, :, None]
    if not pos.all():
        R_new = np.where(pos[:, :, None], R_new, (R / L)[:, :, None])
    # 5. S out
    S_m_new = p.factor * (S[:, :, 0] + S[:, :, 1])
    if p.E:
        R_child = R[:, p.e_child]
        S_child_m = S_m_new[:, p.e_child]
        posc = R_child > 0.0
        S_out_new = S_child_m * R_in[:, : p.E] / np.where(posc, R_child, 1.0)
        if not posc.all():
            S_out_new = np.where(posc, S_out_new, S_child_m / p.par_of_edge)
    else:
        S_out_new = np.zeros((K, 0))
    return StepResult(V_new, R_new, S_out_new, S_m_new, R, S)


@dataclass(slots=True)
class CycleRecord:
    """What one start's free-leaf R did over its cycle (or its last iterations).

    Attributes:
        period: iterations per cycle, or None when the start did not settle and no period
            was found within ``max_iterations``.
        iterations: iterations recorded (the period, or the window after max_iterations).
        R_min, R_max: ``(F,)`` range of R at each free leaf over those iterations.
        pos_min, pos_max: ``(F,)`` best and worst rank (0 = first) of each free leaf.
        leaders: free-leaf indices that ranked first at some iteration, in order of
            appearance.
        amplitude: the largest change of the state in one iteration during the record.
    """

    period: int | None
    iterations: int
    R_min: np.ndarray
    R_max: np.ndarray
    pos_min: np.ndarray
    pos_max: np.ndarray
    leaders: list[int]
    amplitude: float


@dataclass(slots=True)
class BatchResult:
    """The end of every start, in start order.

    Attributes:
        V, R_out, S_leaf, S_out, S_m, R: the state when the start settled (or its last
            iteration), with the leading start axis.
        iterations: ``(K,)`` iterations run until settled (or recorded).
        residual: ``(K,)`` the last largest change. converged: ``(K,)`` settled.
        cycles: per start, its :class:`CycleRecord` or None when it settled.
    """

    V: np.ndarray
    R_out: np.ndarray
    S_leaf: np.ndarray
    S_out: np.ndarray
    S_m: np.ndarray
    R: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    cycles: list[CycleRecord | None] = field(default_factory=list)


class _Recorder:
    """Free-leaf R over the iterations of one start's record (its cycle or window)."""

    def __init__(self, period: int | None, length: int, fr: np.ndarray, amplitude: float) -> None:
        self.period = period
        self.left = length - 1  # this first point counts
        self.length = length
        self.R_min = fr.copy()
        self.R_max = fr.copy()
        pos = _positions(fr)
        self.pos_min = pos.copy()
        self.pos_max = pos
        self.leaders: list[int] = [int(np.argmin(pos))] if fr.size else []
        self.amplitude = amplitude

    def add(self, fr: np.ndarray, amplitude: float) -> bool:
        np.minimum(self.R_min, fr, out=self.R_min)
        np.maximum(self.R_max, fr, out=self.R_max)
        pos = _positions(fr)
        np.minimum(self.pos_min, pos, out=self.pos_min)
        np.maximum(self.pos_max, pos, out=self.pos_max)
        if fr.size:
            top = int(np.argmin(pos))
            if top not in self.leaders:
                self.leaders.append(top)
        self.amplitude = max(self.amplitude, amplitude)
        self.left -= 1
        return self.left <= 0

    def record(self) -> CycleRecord:
        return CycleRecord(
            self.period, self.length, self.R_min, self.R_max, self.pos_min, self.pos_max, self.leaders, self.amplitude
        )


def _positions(fr: np.ndarray) -> np.ndarray:
    """Rank position of each free leaf (0 = most R; ties keep index order)."""
    order = np.argsort(-fr, kind="stable")
    pos = np.empty(fr.size, dtype=np.int64)
    pos[order] = np.arange(fr.size)
    return pos


def iterate(
    p: BatchPlan,
    genome: Genome,
    V: np.ndarray,
    R_out: np.ndarray | None = None,
    S_out: np.ndarray | None = None,
    *,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    detect_cycles: bool = True,
    free_slots: np.ndarray | None = None,
    cycle_tolerance: float | None = None,
) -> BatchResult:
    """Iterate K starts synchronously until each settles, cycles or runs out of iterations.

    Args:
        p: the structure's :class:`BatchPlan`.
        V: ``(K, n, 2)`` initial vessels; R_out ``(K, n, 2)`` and S_out ``(K, E)``: what each
            module sent before the first iteration (default: nothing, i.e. 0).
        tolerance: settled when no value changes by more in one iteration.
        max_iterations: the most iterations per start (before the not-settling record).
        detect_cycles: look for periods and record cycles; without it every start simply
            runs until settled or ``max_iterations`` (as the single-start ``vector`` engine).
        free_slots: flat leaf slots (``module*2 + leaf``) of the free leaves, in the order
            the cycle records use (default: all free slots in module order).
        cycle_tolerance: how close a state must come back to count as a period (default
            ``max(1e-9, 1000·tolerance)``).
    """
    K0 = V.shape[0]
    n, E = p.n, p.E
    V = np.array(V, dtype=float, copy=True)
    R_out = np.zeros((K0, n, L)) if R_out is None else np.array(R_out, dtype=float, copy=True)
    S_out = np.zeros((K0, E)) if S_out is None else np.array(S_out, dtype=float, copy=True)
    if free_slots is None:
        free_slots = np.flatnonzero(p.free.ravel())
    eps_c = max(1e-9, 1e3 * tolerance) if cycle_tolerance is None else cycle_tolerance
    move_min = 100.0 * eps_c

    out = BatchResult(
        V=V.copy(),
        R_out=R_out.copy(),
        S_leaf=np.zeros((K0, n, L)),
        S_out=S_out.copy(),
        S_m=np.zeros((K0, n)),
        R=np.zeros((K0, n)),
        iterations=np.zeros(K0, dtype=np.int64),
        residual=np.full(K0, np.inf),
        converged=np.zeros(K0, dtype=bool),
        cycles=[None] * K0,
    )
    rows = np.arange(K0)  # batch row -> start index
    S_m = np.zeros((K0, n))
    resid = np.full(K0, np.inf)
    snap: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    snap_it = 0
    next_snap = 1
    recorders: dict[int, _Recorder] = {}  # start index -> its record in progress
    it = 0
    limit = max_iterations
    extended = False
    last: StepResult | None = None
    while rows.size:
        if it >= limit:
            if not detect_cycles or extended or last is None:
                break
            # not settled within max_iterations: record a window of further iterations
            extended = True
            window = min(UNSETTLED_WINDOW, max_iterations)
            limit = it + window - 1
            for r, k in enumerate(rows.tolist()):
                if k not in recorders:
                    recorders[k] = _Recorder(None, window, last.R_out[r].ravel()[free_slots], float(resid[r]))
            if limit <= it:
                break
        it += 1
        s = batch_step(p, genome, V, R_out, S_out)
        resid = _max_change(s, V, R_out, S_out, S_m)
        V, R_out, S_out, S_m = s.V, s.R_out, s.S_out, s.S_m
        last = s
        done = resid <= tolerance
        leave = done.copy()
        if detect_cycles:
            started: set[int] = set()
            if snap is not None:
                dist = np.maximum.reduce(
                    [_rowmax(np.abs(V - snap[0])), _rowmax(np.abs(R_out - snap[1])), _rowmax(np.abs(S_out - snap[2]))]
                )
                for r in np.flatnonzero((dist <= eps_c) & (resid > move_min) & ~done).tolist():
                    k = int(rows[r])
                    if k not in recorders:
                        period = it - snap_it
                        recorders[k] = rec = _Recorder(period, period, R_out[r].ravel()[free_slots], float(resid[r]))
                        started.add(k)
                        leave[r] = rec.left <= 0
            for r, k in enumerate(rows.tolist()):
                rec = recorders.get(k)
                if rec is not None and not done[r] and k not in started:
                    leave[r] = rec.add(R_out[r].ravel()[free_slots], float(resid[r]))
            if it == next_snap:
                snap = (V.copy(), R_out.copy(), S_out.copy())
                snap_it = it
                next_snap *= 2
        if leave.any():
            idx = np.flatnonzero(leave)
            _store(out, rows[idx], idx, s, resid, done, it, recorders)
            keep = ~leave
            rows = rows[keep]
            V, R_out, S_out, S_m, resid = V[keep], R_out[keep], S_out[keep], S_m[keep], resid[keep]
            if snap is not None:
                snap = (snap[0][keep], snap[1][keep], snap[2][keep])
            last = StepResult(V, R_out, S_out, S_m, s.R[keep], s.S[keep])
    if rows.size and last is not None:
        # ran out of iterations (no cycle detection, or the record window ended)
        _store(out, rows, np.arange(rows.size), last, resid, np.zeros(rows.size, dtype=bool), it, recorders)
    return out


def _store(
    out: BatchResult,
    ks: np.ndarray,
    idx: np.ndarray,
    s: StepResult,
    resid: np.ndarray,
    done: np.ndarray,
    it: int,
    recorders: dict[int, "_Recorder"],
) -> None:
    """Copy the final state of batch rows ``idx`` (starts ``ks``) into ``out``."""
    out.V[ks], out.R_out[ks], out.S_out[ks], out.S_m[ks] = s.V[idx], s.R_out[idx], s.S_out[idx], s.S_m[idx]
    out.S_leaf[ks], out.R[ks] = s.S[idx], s.R[idx]
    out.iterations[ks] = it
    out.residual[ks] = resid[idx]
    out.converged[ks] = done[idx]
    for r, k in zip(idx.tolist(), ks.tolist()):
        rec = recorders.pop(k, None)
        if rec is not None and not done[r]:
            out.cycles[k] = rec.record()


def _rowmax(a: np.ndarray) -> np.ndarray:
    return a.reshape(a.shape[0], -1).max(axis=1, initial=0.0)


def _max_change(s: StepResult, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray, S_m: np.ndarray) -> np.ndarray:
    parts = [_rowmax(np.abs(s.V - V)), _rowmax(np.abs(s.R_out - R_out)), _rowmax(np.abs(s.S_m - S_m))]
    if S_out.shape[1]:
        parts.append(_rowmax(np.abs(s.S_out - S_out)))
    return np.maximum.reduce(parts)
