"""Synchronous iteration of K states of one structure at once, with cycle detection.

Every module updates at once from what its neighbours sent in the previous iteration
(Jacobi style), exactly as the ``vector`` engine documented in docs/model.md. Here the
arrays carry a leading axis of K *starts* (initial vessel states), so multi-start costs one
set of array operations per iteration, not one per start. A start leaves the batch when it
has settled or when its cycle has been recorded; the others go on.

**Settled** (:func:`settled`, the one rule the engines share): the largest change of any V,
R sent, S of a module or S sent in one iteration is ≤ ``tolerance``, and with
``share_tolerance`` so is the largest change of any share (each leaf's part
``V_i/(V_1+V_2)`` of its module's R, each parent link's part of its child's R), and no share
is *moving away*: none grows by more than ``share_tolerance`` times itself. A link without
flow may carry a trickle of a few 1e-12 that grows by a third every iteration: its absolute
change is below the tolerance while the start is leaving that state.

**Cycle**: the state (V, R sent, S sent, and with ``share_tolerance`` the shares) is copied
at iterations 1, 2, 4, 8, … (Brent's scheme) and every 64 iterations; when a later state of
a start comes back within ``cycle_tolerance`` of a copy (every value and every share) while
it still moves by more than ``100 · cycle_tolerance`` per iteration (its shares, with
``share_tolerance``), the distance in iterations is its period. The start then runs whole
periods for at least :data:`CONFIRM_ITERATIONS` iterations while the free-leaf R are recorded
(their range, which leaves change rank, which leaves lead), and leaves the batch as a cycle
when it is back within ``cycle_tolerance`` of where the record began and no share moved away
over the last period (:func:`moving_away`, one period apart); otherwise it passed near an
unstable cycle and is leaving it, and it iterates on.

**Not settling**: a start still moving after ``max_iterations`` without a period found runs
``min(256, max_iterations)`` more iterations while the same figures are recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, MAX_PARENTS
from .vmc import resource_split, success_split, tip_success, transfer_factor, vessel_update

L = LEAVES_PER_MODULE
UNSETTLED_WINDOW = 256
SHORT_WINDOW = 64
#: a period found is recorded over whole periods for at least this many iterations, and is a
#: cycle only when the start is then back where the record began (a start passing near an
#: unstable cycle leaves it within that time)
CONFIRM_ITERATIONS = 64
#: shares whose numerator (a vessel, or the R a link brings) is below this are not checked for
#: growth: floating point rounds there in steps of 5e-324, much coarser than any tolerance
SHARE_FLOOR = 1e-300


def leaf_shares(V: np.ndarray) -> np.ndarray:
    """Each leaf's part ``V_i / (V_1 + V_2)`` of its module's R, ``(k, n, 2)`` from ``(k, n, 2)``
    vessels (half each when both are 0). Each part is computed from its own vessel, so a part
    near 0 keeps its precision also when the other is near 1."""
    tot = V[..., 0] + V[..., 1]
    pos = tot > 0.0
    out = np.full(V.shape, 0.5)
    np.divide(V, np.where(pos, tot, 1.0)[..., None], out=out, where=pos[..., None])
    return out


def moving_away(
    V_old: np.ndarray,
    V_new: np.ndarray,
    G_old: np.ndarray,
    G_new: np.ndarray,
    Rc_new: np.ndarray,
    tolerance: float,
) -> np.ndarray:
    """Per start, whether some share grows by more than ``tolerance`` times itself from one
    state to the next (one iteration apart, or one period of a cycle).

    Args:
        V_old, V_new: ``(k, n, 2)`` vessels; their leaf shares (:func:`leaf_shares`).
        G_old, G_new: ``(k, splits)`` each link into a module with several parents: its part
            of the child's R. Rc_new: ``(k, splits)`` that child's R (the part times it is
            what the link brings, checked against :data:`SHARE_FLOOR`).

    A share that shrinks, however fast, is a link closing (the state it goes to is the one it
    is in); one that grows from a trickle is a link opening, whose absolute change can be far
    below any tolerance while the plant is leaving that state.
    """
    s_old, s_new = leaf_shares(V_old), leaf_shares(V_new)
    up = (s_new - s_old > tolerance * s_old) & (V_new >= SHARE_FLOOR)
    away: np.ndarray = up.reshape(up.shape[0], -1).any(axis=1)
    if G_new.shape[1]:
        away |= ((G_new - G_old > tolerance * G_old) & (G_new * Rc_new >= SHARE_FLOOR)).any(axis=1)
    return away


def settled(
    change: np.ndarray,
    tolerance: float,
    V_old: np.ndarray,
    V_new: np.ndarray,
    G_old: np.ndarray,
    G_new: np.ndarray,
    Rc_new: np.ndarray,
    share_tolerance: float | None = None,
) -> np.ndarray:
    """The rule every engine stops on, per start: the largest change of any value (``change``,
    ``(k,)``) is ≤ ``tolerance``, so is the largest change of any share, and no share is
    moving away (:func:`moving_away`); ``share_tolerance`` defaults to ``tolerance``.

    V_old, V_new, G_old, G_new, Rc_new: as for :func:`moving_away` (the state before and after
    the iteration whose ``change`` it is).
    """
    st = tolerance if share_tolerance is None else share_tolerance
    ok: np.ndarray = np.asarray(change) <= tolerance
    s_old, s_new = leaf_shares(V_old), leaf_shares(V_new)
    k = s_new.shape[0]
    ok &= np.abs(s_new - s_old).reshape(k, -1).max(axis=1, initial=0.0) <= st
    if G_new.shape[1]:
        ok &= np.abs(G_new - G_old).max(axis=1) <= st
    ok &= ~moving_away(V_old, V_new, G_old, G_new, Rc_new, st)
    return ok


@dataclass(slots=True)
class BatchPlan:
    """Index arrays of a compiled structure for the batched iteration (built once).

    Leaf ports are flat slots ``module*2 + leaf``; slot ``2n`` of the resource array is a
    constant 0 (what a missing parent sends). A connection whose child has one parent sends
    up the child's whole ``S_m``, so only the connections into modules with several parents
    ("split" connections) carry a separate ``S`` sent.

    Attributes:
        n, E: modules and connections.
        free: ``(n, 2)`` True at free leaf ports.
        tip_S: ``(2n,)`` production of each leaf slot as a tip. factor: ``(n,)`` transfer factor.
        generated: modules without a parent (they generate R0).
        first_slot: ``(n,)`` the leaf slot each module's parent port 1 is plugged into
            (``2n`` when none); extra_in: per further parent port, (modules, slots).
        single_edges, single_slot, single_child: connections into modules with one parent,
            their slot and that child.
        split_edges: connections into modules with several parents; split_slot,
            split_child, split_par: their slot, child and the child's number of parents.
        e_child: per connection, the child.
    """

    n: int
    E: int
    free: np.ndarray
    tip_S: np.ndarray
    factor: np.ndarray
    generated: np.ndarray
    first_slot: np.ndarray
    extra_in: list[tuple[np.ndarray, np.ndarray]]
    single_edges: np.ndarray
    single_slot: np.ndarray
    single_child: np.ndarray
    split_edges: np.ndarray
    split_slot: np.ndarray
    split_child: np.ndarray
    split_par: np.ndarray
    e_child: np.ndarray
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
    ) -> BatchPlan:
        n, E = leaf_edge.shape[0], e_child.size
        t, lt = np.clip(tilt, 0.0, 1.0), np.clip(light, 0.0, 1.0)
        flat_in = (e_parent * L + e_leaf).astype(np.intp)
        first_slot = np.full(n, n * L, dtype=np.intp)
        extra: list[tuple[list[int], list[int]]] = [([], []) for _ in range(MAX_PARENTS - 1)]
        for m, edges in enumerate(in_edges):
            if edges:
                first_slot[m] = flat_in[edges[0]]
            for k, e in enumerate(edges[1:]):
                extra[k][0].append(m)
                extra[k][1].append(int(flat_in[e]))
        n_par = np.bincount(e_child, minlength=n)
        par_e = n_par[e_child]
        single = np.flatnonzero(par_e == 1)
        split = np.flatnonzero(par_e > 1)
        return cls(
            n=n,
            E=E,
            free=leaf_edge < 0,
            tip_S=np.asarray(tip_success(genome, constants.sigma, t, lt), dtype=float).ravel(),
            factor=np.asarray(transfer_factor(genome, t.mean(axis=1), lt.mean(axis=1)), dtype=float),
            generated=np.flatnonzero(n_par == 0),
            first_slot=first_slot,
            extra_in=[(np.asarray(ms, dtype=np.intp), np.asarray(sl, dtype=np.intp)) for ms, sl in extra if ms],
            single_edges=single.astype(np.intp),
            single_slot=flat_in[single],
            single_child=e_child[single].astype(np.intp),
            split_edges=split.astype(np.intp),
            split_slot=flat_in[split],
            split_child=e_child[split].astype(np.intp),
            split_par=par_e[split].astype(float),
            e_child=e_child.astype(np.intp),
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


class _Work:
    """The state of K starts in flat arrays, with buffers to iterate in place.

    ``V``: ``(K, 2n)``; ``R_ext``: ``(K, 2n + 1)``, R sent per slot and a constant 0;
    ``S_m``: ``(K, n)``; ``S_split``: ``(K, len(split_edges))``, S sent on the split
    connections. The S sent on a single-parent connection is its child's ``S_m``.
    """

    def __init__(self, p: BatchPlan, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray, shares: bool = False) -> None:
        K, n = V.shape[0], p.n
        self.p = p
        self.shares = shares
        self.V = np.array(V, dtype=float).reshape(K, n * L)
        self.R_ext = np.zeros((K, n * L + 1))
        self.R_ext[:, : n * L] = np.asarray(R_out, dtype=float).reshape(K, n * L)
        S_out = np.asarray(S_out, dtype=float).reshape(K, p.E)
        self.S_m = np.zeros((K, n))
        # before the first iteration, what a single-parent child sent up stands for its S_m
        self.S_m[:, p.single_child] = S_out[:, p.single_edges]
        self.S_split = S_out[:, p.split_edges].copy()
        self.R = np.zeros((K, n))
        if shares:
            V3 = self.V.reshape(K, n, L)
            tot = V3[:, :, 0] + V3[:, :, 1]
            self.F = np.where(tot > 0, V3[:, :, 0] / np.where(tot > 0, tot, 1.0), 0.5)
            self.G = np.broadcast_to(1.0 / p.split_par, (K, p.split_par.size)).copy()
        self._new()

    def _new(self) -> None:
        K, n = self.V.shape[0], self.p.n
        self.S = np.empty((K, n * L))
        self.S[:] = self.p.tip_S
        self.V2 = np.empty((K, n * L))
        self.R_ext2 = np.zeros((K, n * L + 1))
        self.S_m2 = np.empty((K, n))
        self.S_split2 = np.empty_like(self.S_split)
        self.tot = np.empty((K, n))
        self.bufL = np.empty((K, n * L))
        self.bufn = np.empty((K, n))
        if self.shares:
            self.F2 = np.empty((K, n))
            self.G2 = np.empty((K, self.p.split_par.size))

    @property
    def R_out(self) -> np.ndarray:
        return self.R_ext[:, : self.p.n * L]

    def S_out(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """S sent on every connection ``(k, E)``."""
        p = self.p
        S_m = self.S_m[rows]
        out = np.empty((S_m.shape[0], p.E))
        out[:] = S_m[:, p.e_child]
        out[:, p.split_edges] = self.S_split[rows]
        return out

    def step(self, genome: Genome) -> np.ndarray:
        """One iteration in place; returns each start's largest change (V, R sent, S_m, S sent)."""
        p = self.p
        n = p.n
        K = self.V.shape[0]
        R, S, R_ext = self.R, self.S, self.R_ext
        # 1. R in: what the parents sent last iteration
        np.take(R_ext, p.first_slot, axis=1, out=R)
        for ms, slots in p.extra_in:
            R[:, ms] += R_ext[:, slots]
        R[:, p.generated] = p.R0
        # 2. S in: a child's S (sent last iteration); free ports keep the tip's S
        if p.single_slot.size:
            S[:, p.single_slot] = self.S_m[:, p.single_child]
        if p.split_slot.size:
            S[:, p.split_slot] = self.S_split
        # 3. vessels: V + alpha (S^beta - V)
        V, Vn = self.V, self.V2
        vessel_update(genome, V, S, out=Vn)
        # 4. R out: R V_i / (V_1 + V_2), half each when both are 0
        V3 = Vn.reshape(K, n, L)
        Rn3 = self.R_ext2[:, : n * L].reshape(K, n, L)
        resource_split(R, V3[:, :, 0], V3[:, :, 1], out1=Rn3[:, :, 0], out2=Rn3[:, :, 1])
        if self.shares:  # each module's split V_1 / (V_1 + V_2), half when both are 0
            tot = self.tot
            np.add(V3[:, :, 0], V3[:, :, 1], out=tot)
            zero = tot <= 0.0
            if zero.any():
                tot[zero] = 1.0
                np.divide(V3[:, :, 0], tot, out=self.F2)
                self.F2[zero] = 0.5
            else:
                np.divide(V3[:, :, 0], tot, out=self.F2)
        # 5. S out: S_m = factor (S_1 + S_2), split over several parents by their part of R
        S3 = S.reshape(K, n, L)
        Sm = self.S_m2
        np.add(S3[:, :, 0], S3[:, :, 1], out=Sm)
        Sm *= p.factor
        if p.split_edges.size:
            Rc = R[:, p.split_child]
            R_split = R_ext[:, p.split_slot]
            self.S_split2 = success_split(Sm[:, p.split_child], R_split, Rc, p.split_par)
            if self.shares:  # each split connection's part of its child's R, equal parts when R is 0
                posc = Rc > 0.0
                if posc.all():
                    np.divide(R_split, Rc, out=self.G2)
                else:
                    self.G2[:] = 1.0 / p.split_par
                    np.divide(R_split, Rc, out=self.G2, where=posc)
        # largest change per start (a single-parent connection sends its child's S_m)
        res = _maxabs(Vn, V, self.bufL)
        np.maximum(res, _maxabs(self.R_ext2[:, : n * L], R_ext[:, : n * L], self.bufL), out=res)
        np.maximum(res, _maxabs(Sm, self.S_m, self.bufn), out=res)
        if p.split_edges.size:
            np.maximum(res, np.abs(self.S_split2 - self.S_split).max(axis=1), out=res)
        if self.shares:
            sres = _maxabs(self.F2, self.F, self.bufn)
            if self.G.shape[1]:
                np.maximum(sres, np.abs(self.G2 - self.G).max(axis=1), out=sres)
            self.F, self.F2 = self.F2, self.F
            self.G, self.G2 = self.G2, self.G
            self.share_residual = sres
        # swap the buffers: the new state becomes the current one
        self.V, self.V2 = self.V2, self.V
        self.R_ext, self.R_ext2 = self.R_ext2, self.R_ext
        self.S_m, self.S_m2 = self.S_m2, self.S_m
        self.S_split, self.S_split2 = self.S_split2, self.S_split
        return res

    def state(self) -> tuple[np.ndarray, ...]:
        """Copies of what the next iteration depends on (for cycle snapshots), and with
        shares the shares too."""
        full = (self.V.copy(), self.R_out.copy(), self.S_m.copy(), self.S_split.copy())
        return full + ((self.F.copy(), self.G.copy()) if self.shares else ())

    def distance(self, snap: tuple[np.ndarray, ...], eps: float, candidates: np.ndarray) -> np.ndarray:
        """Per start, whether the state is within ``eps`` of ``snap`` (checked where
        ``candidates``): every value, and with shares every share too (a transient can pass
        through the same shares twice while the values still move)."""
        near = candidates.copy()
        if self.shares and near.any():
            dist = _maxabs(self.F, snap[4], self.bufn)
            if self.G.shape[1]:
                np.maximum(dist, np.abs(self.G - snap[5]).max(axis=1), out=dist)
            near &= dist <= eps
        if near.any():
            dist = _maxabs(self.V, snap[0], self.bufL)
            near &= dist <= eps
        if near.any():
            np.maximum(dist, _maxabs(self.R_out, snap[1], self.bufL), out=dist)
            np.maximum(dist, _maxabs(self.S_m, snap[2], self.bufn), out=dist)
            if self.S_split.shape[1]:
                np.maximum(dist, np.abs(self.S_split - snap[3]).max(axis=1), out=dist)
            near &= dist <= eps
        return near

    def back_at(self, r: int, snap: tuple[np.ndarray, ...], eps: float) -> bool:
        """Whether start ``r`` is within ``eps`` of its own copy ``snap`` (every value and share)."""
        return all(float(np.abs(x - y).max(initial=0.0)) <= eps for x, y in zip(self.row_state(r), snap))

    def row_state(self, r: int) -> tuple[np.ndarray, ...]:
        """Copies of :meth:`state` for start ``r`` alone."""
        full = (self.V[r].copy(), self.R_out[r].copy(), self.S_m[r].copy(), self.S_split[r].copy())
        return full + ((self.F[r].copy(), self.G[r].copy()) if self.shares else ())

    def share_state(self, rows: np.ndarray | int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the shares of some starts follow from, as :func:`moving_away` takes it: their
        vessels ``(k, n, 2)``, each split link's part of its child's R and that child's R
        (copies; the parts are empty without shares)."""
        p = self.p
        idx = np.atleast_1d(np.asarray(rows))
        V = self.V[idx].reshape(idx.size, p.n, L)
        if not self.shares:
            return V, np.zeros((idx.size, 0)), np.zeros((idx.size, 0))
        return V, self.G[idx], self.R[idx][:, p.split_child]

    def settled_rows(self, rows: np.ndarray, resid: np.ndarray, tolerance: float, share_tolerance: float) -> np.ndarray:
        """:func:`settled` for the starts ``rows`` after the iteration just run."""
        V_new, G_new, Rc = self.share_state(rows)
        V_old = self.V2[rows].reshape(V_new.shape)  # the buffers were swapped: V2 is the state before
        G_old = self.G2[rows] if self.shares else G_new
        return settled(resid[rows], tolerance, V_old, V_new, G_old, G_new, Rc, share_tolerance)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the starts in ``rows`` (a boolean mask)."""
        self.V, self.R_ext, self.S_m = self.V[rows], self.R_ext[rows], self.S_m[rows]
        self.S_split, self.R = self.S_split[rows], self.R[rows]
        if self.shares:
            self.F, self.G = self.F[rows], self.G[rows]
        S = self.S[rows]
        self._new()
        self.S[:] = S

    def result(self, idx: np.ndarray | slice = slice(None)) -> StepResult:
        """The current state of some starts, shaped ``(k, n, 2)`` etc. (copies)."""
        n = self.p.n
        k = self.V[idx].shape[0]
        return StepResult(
            V=self.V[idx].reshape(k, n, L).copy(),
            R_out=self.R_out[idx].reshape(k, n, L).copy(),
            S_out=self.S_out(idx),
            S_m=self.S_m[idx].copy(),
            R=self.R[idx].copy(),
            S=self.S[idx].reshape(k, n, L).copy(),
        )


def _maxabs(a: np.ndarray, b: np.ndarray, buf: np.ndarray) -> np.ndarray:
    np.subtract(a, b, out=buf)
    np.abs(buf, out=buf)
    out: np.ndarray = buf.max(axis=1, initial=0.0)
    return out


def batch_step(p: BatchPlan, genome: Genome, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray) -> StepResult:
    """One synchronous VMC iteration of every module, for K states ``(K, n, 2)`` at once."""
    w = _Work(p, V, R_out, S_out)
    w.step(genome)
    return w.result()


def pack_state(p: BatchPlan, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray) -> np.ndarray:
    """K states as the vectors the next iteration depends on, ``(K, 4n + E)`` at most: every V,
    every R sent, the S each single-parent connection sends (its child's S), the S on every
    connection into a module with several parents."""
    K = V.shape[0]
    S_out = np.asarray(S_out, dtype=float).reshape(K, p.E)
    return np.concatenate(
        [
            np.asarray(V, dtype=float).reshape(K, -1),
            np.asarray(R_out, dtype=float).reshape(K, -1),
            S_out[:, p.single_edges],
            S_out[:, p.split_edges],
        ],
        axis=1,
    )


def step_packed(p: BatchPlan, genome: Genome, X: np.ndarray) -> np.ndarray:
    """One synchronous iteration of K packed states (:func:`pack_state`), packed again."""
    K, n = X.shape[0], p.n
    a, b, c = n * L, 2 * n * L, 2 * n * L + p.single_edges.size
    S_out = np.zeros((K, p.E))
    S_out[:, p.single_edges] = X[:, b:c]
    S_out[:, p.split_edges] = X[:, c:]
    w = _Work(p, X[:, :a].reshape(K, n, L), X[:, a:b].reshape(K, n, L), S_out)
    w.step(genome)
    return np.concatenate([w.V, w.R_out, w.S_m[:, p.single_child], w.S_split], axis=1)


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
        shares: with ``share_tolerance``, ``(K, n + splits)``: each module's split
            ``V_1/(V_1+V_2)``, then each split connection's part of its child's R.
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
    shares: np.ndarray | None = None


class _Recorder:
    """Free-leaf R over the iterations of one start's record (its cycle or window)."""

    def __init__(
        self,
        period: int | None,
        length: int,
        fr: np.ndarray,
        amplitude: float,
        at: tuple[np.ndarray, ...] = (),
        before: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.period = period
        self.at = at  # the start's state where the record began (a cycle must come back to it)
        # this first point counts; a period found is recorded one point more, where it is back
        # at the first (whole periods later) and that return is checked
        self.left = length - 1 if period is None else length
        self.length = length
        self.R_min = fr.copy()
        self.R_max = fr.copy()
        self.order = _ranking(fr)
        pos = _positions(self.order)
        self.pos_min = pos.copy()
        self.pos_max = pos
        self.leaders: list[int] = [int(self.order[0])] if fr.size else []
        self.amplitude = amplitude
        # the shares' state one period before the end of the record (at first, its beginning)
        self.before = before

    def add(self, fr: np.ndarray, amplitude: float) -> bool:
        np.minimum(self.R_min, fr, out=self.R_min)
        np.maximum(self.R_max, fr, out=self.R_max)
        order = _ranking(fr, self.order)
        if not np.array_equal(order, self.order):  # the same order: the same positions
            pos = _positions(order)
            np.minimum(self.pos_min, pos, out=self.pos_min)
            np.maximum(self.pos_max, pos, out=self.pos_max)
            self.order = order
        if fr.size:
            top = int(order[0])
            if top not in self.leaders:
                self.leaders.append(top)
        self.amplitude = max(self.amplitude, amplitude)
        self.left -= 1
        return self.left <= 0

    def record(self) -> CycleRecord:
        return CycleRecord(
            self.period, self.length, self.R_min, self.R_max, self.pos_min, self.pos_max, self.leaders, self.amplitude
        )


def _moved_away(
    before: tuple[np.ndarray, np.ndarray, np.ndarray] | None, now: tuple[np.ndarray, np.ndarray, np.ndarray], tol: float
) -> bool:
    """:func:`moving_away` from ``before`` to ``now`` (one start's :meth:`_Work.share_state`)."""
    if before is None:
        return False
    return bool(moving_away(before[0], now[0], before[1], now[1], now[2], tol)[0])


def _ranking(fr: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
    """The free leaves from most to least R, ties in index order. ``last``: the order one
    iteration before; in that order most R are in place already, which a stable sort
    (timsort) uses (at 10⁴ free leaves of a cycling plant, 0.26 ms instead of 0.6–0.8 ms from
    scratch). Where that leaves a tie out of index order, it sorts from scratch."""
    if last is None:
        return np.argsort(-fr, kind="stable")
    order = last[np.argsort(-fr[last], kind="stable")]
    v = fr[order]
    if ((v[1:] == v[:-1]) & (order[1:] < order[:-1])).any():
        return np.argsort(-fr, kind="stable")
    return order


def _positions(order: np.ndarray) -> np.ndarray:
    """Rank position of each free leaf (0 = most R) from :func:`_ranking`."""
    pos = np.empty(order.size, dtype=np.int64)
    pos[order] = np.arange(order.size)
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
    share_tolerance: float | None = None,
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
        share_tolerance: also require that no *share* changes by more in one iteration:
            the split ``V_1/(V_1+V_2)`` of every module and the part ``R_{p→m}/R_m`` of every
            connection into a module with several parents. Shares are scale-free: deep in a
            large structure R and V are tiny and their absolute changes fall below
            ``tolerance`` long before the shares have settled. With it, a cycle must also
            come back in the shares, and move in them.
    """
    K0 = V.shape[0]
    n, E = p.n, p.E
    R_out = np.zeros((K0, n, L)) if R_out is None else R_out
    S_out = np.zeros((K0, E)) if S_out is None else S_out
    if free_slots is None:
        free_slots = np.flatnonzero(p.free.ravel())
    eps_c = max(1e-9, 1e3 * tolerance) if cycle_tolerance is None else cycle_tolerance
    move_min = 100.0 * eps_c
    use_shares = share_tolerance is not None
    share_tol = tolerance if share_tolerance is None else share_tolerance
    w = _Work(p, V, R_out, S_out, shares=use_shares)
    n_split = p.split_edges.size
    out = BatchResult(
        V=np.array(V, dtype=float, copy=True).reshape(K0, n, L),
        R_out=np.array(R_out, dtype=float, copy=True).reshape(K0, n, L),
        S_leaf=np.zeros((K0, n, L)),
        S_out=np.array(S_out, dtype=float, copy=True).reshape(K0, E),
        S_m=np.zeros((K0, n)),
        R=np.zeros((K0, n)),
        iterations=np.zeros(K0, dtype=np.int64),
        residual=np.full(K0, np.inf),
        converged=np.zeros(K0, dtype=bool),
        cycles=[None] * K0,
        shares=np.zeros((K0, n + n_split)) if use_shares else None,
    )
    rows = np.arange(K0)  # batch row -> start index
    resid = np.full(K0, np.inf)
    # two copies of the state: one taken at iterations 1, 2, 4, 8, ... (Brent: any period,
    # found within twice the time the start needs to reach its cycle), one every
    # SHORT_WINDOW iterations (short periods, found within SHORT_WINDOW iterations)
    snaps: dict[str, tuple[int, tuple[np.ndarray, ...]]] = {}
    next_snap = 1
    recorders: dict[int, _Recorder] = {}  # start index -> its record in progress
    it = 0
    limit = max_iterations
    extended = False
    while rows.size:
        if it >= limit:
            if not detect_cycles or extended or it == 0:
                break
            # not settled within max_iterations: record a window of further iterations
            extended = True
            window = min(UNSETTLED_WINDOW, max_iterations)
            limit = it + window - 1
            for r, k in enumerate(rows.tolist()):
                if k not in recorders:
                    recorders[k] = _Recorder(None, window, w.R_out[r, free_slots], float(resid[r]))
            if limit <= it:
                break
        it += 1
        resid = w.step(genome)
        done = resid <= tolerance
        if use_shares:
            moving = w.share_residual
            done &= moving <= share_tolerance
            cand = np.flatnonzero(done)
            if cand.size:  # the whole rule (no share moving away) where the quick part holds
                done[cand] = w.settled_rows(cand, resid, tolerance, share_tol)
        else:
            moving = resid
        leave = done.copy()
        if detect_cycles:
            started: set[int] = set()
            for snap_it, snap in sorted(snaps.values(), key=lambda x: -x[0]):  # the latest first
                near = w.distance(snap, eps_c, (moving > move_min) & ~done)
                for r in np.flatnonzero(near).tolist():
                    k = int(rows[r])
                    if k not in recorders:
                        period = it - snap_it
                        length = period * -(-CONFIRM_ITERATIONS // period)  # whole periods
                        at = w.row_state(r)
                        recorders[k] = _Recorder(
                            period, length, w.R_out[r, free_slots], float(resid[r]), at, w.share_state(r)
                        )
                        started.add(k)
            if recorders:
                for r, k in enumerate(rows.tolist()):
                    running = recorders.get(k)
                    if running is not None and not done[r] and k not in started:
                        leave[r] = running.add(w.R_out[r, free_slots], float(resid[r]))
                        if running.period is None:
                            continue
                        if leave[r] and (
                            not w.back_at(r, running.at, eps_c)
                            or _moved_away(running.before, w.share_state(r), share_tol)
                        ):
                            # it passed near a cycle and is leaving it (an unstable cycle): iterate on
                            del recorders[k]
                            leave[r] = False
                        elif running.left == running.period:  # one period before the end
                            running.before = w.share_state(r)
            if it == next_snap:
                snaps["brent"] = (it, w.state())
                next_snap *= 2
            elif it % SHORT_WINDOW == 0:
                snaps["short"] = (it, w.state())
        if leave.any():
            idx = np.flatnonzero(leave)
            _store(out, rows[idx], w.result(idx), resid[idx], done[idx], it, recorders)
            if out.shares is not None:
                out.shares[rows[idx]] = np.concatenate([w.F[idx], w.G[idx]], axis=1)
            keep = ~leave
            rows = rows[keep]
            resid = resid[keep]
            if rows.size:
                w.keep(keep)
                snaps = {name: (t, tuple(x[keep] for x in sn)) for name, (t, sn) in snaps.items()}
    if rows.size:
        # ran out of iterations (no cycle detection, or the record window ended)
        _store(out, rows, w.result(), resid, np.zeros(rows.size, dtype=bool), it, recorders)
        if out.shares is not None:
            out.shares[rows] = np.concatenate([w.F, w.G], axis=1)
    return out


def _store(
    out: BatchResult,
    ks: np.ndarray,
    s: StepResult,
    resid: np.ndarray,
    done: np.ndarray,
    it: int,
    recorders: dict[int, _Recorder],
) -> None:
    """Copy the final state ``s`` of starts ``ks`` into ``out``."""
    out.V[ks], out.R_out[ks], out.S_out[ks], out.S_m[ks] = s.V, s.R_out, s.S_out, s.S_m
    out.S_leaf[ks], out.R[ks] = s.S, s.R
    out.iterations[ks] = it
    out.residual[ks] = resid
    out.converged[ks] = done
    for j, k in enumerate(ks.tolist()):
        rec = recorders.pop(k, None)
        if rec is not None and not done[j]:
            out.cycles[k] = rec.record()


#: starts iterated together in one batch: as many as keep K·n at most this many modules.
#: Batching removes per-operation overhead on small structures (about 17 times less time
#: per start at 20 modules and 32 starts); on large ones every operation is memory-bound
#: already and a batch larger than the cache is slower than several smaller ones
#: (benchmarks/solver.py, section multi).
CHUNK_MODULES = 65_536


def iterate_chunked(
    p: BatchPlan,
    genome: Genome,
    V: np.ndarray,
    R_out: np.ndarray | None = None,
    S_out: np.ndarray | None = None,
    *,
    chunk_modules: int = CHUNK_MODULES,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    detect_cycles: bool = True,
    free_slots: np.ndarray | None = None,
    cycle_tolerance: float | None = None,
    share_tolerance: float | None = None,
) -> BatchResult:
    """:func:`iterate` (the same options) over batches of at most ``max(1, chunk_modules // n)`` starts."""
    K = V.shape[0]
    size = max(1, chunk_modules // max(1, p.n))

    def run(V: np.ndarray, R_out: np.ndarray | None, S_out: np.ndarray | None) -> BatchResult:
        return iterate(
            p,
            genome,
            V,
            R_out,
            S_out,
            tolerance=tolerance,
            max_iterations=max_iterations,
            detect_cycles=detect_cycles,
            free_slots=free_slots,
            cycle_tolerance=cycle_tolerance,
            share_tolerance=share_tolerance,
        )

    if size >= K:
        return run(V, R_out, S_out)
    parts = [
        run(
            V[a : a + size],
            None if R_out is None else R_out[a : a + size],
            None if S_out is None else S_out[a : a + size],
        )
        for a in range(0, K, size)
    ]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(x, name) for x in parts])

    return BatchResult(
        V=cat("V"),
        R_out=cat("R_out"),
        S_leaf=cat("S_leaf"),
        S_out=cat("S_out"),
        S_m=cat("S_m"),
        R=cat("R"),
        iterations=cat("iterations"),
        residual=cat("residual"),
        converged=cat("converged"),
        cycles=[c for x in parts for c in x.cycles],
        shares=None if parts[0].shares is None else cat("shares"),
    )
