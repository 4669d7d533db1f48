"""The exhaustive method: every steady state of a small structure with loops, with a proof.

A steady state is given by the *shares* ``t_e = R_{p→m} / R_m`` of the connections into the
modules with several parents (:mod:`vmcbraid.model.loops`): the two passes of
:func:`~vmcbraid.model.loops.flows_from_shares` turn shares into a state, and the state gives
the shares back, ``Φ(t)``; a steady state is a fixed point ``Φ(t) = t``. The parent links of
such a module that carry flow in a steady state are its *face*: a non-empty set of open links
per module (the others closed, ``t_e = 0``). Every steady state lies in the interior of
exactly one face (every open share above 0), so the steady states are found face by face:

* **one open link per module** (a pattern): the shares are all 0 or 1 and the state is the
  passes' result, computed exactly (:func:`~vmcbraid.model.multistart.steady_states` solves
  every pattern);
* **a module with two open links or more**: its shares are unknowns (``k − 1`` of them for
  ``k`` open links, the last is 1 minus the others; the two links from both leaves of one
  parent are one unknown where other links are open too, :func:`_classes`). A branch and bound over boxes of them,
  with interval arithmetic (every value an interval bounding it over the whole box, rounded
  outwards, and its derivatives), proves where the fixed points are. A box is dropped when
  ``Φ(t) − t`` cannot be 0 in one component; when it touches the face's boundary ``t_e = 0``
  and ``Φ_e / t_e`` stays below 1 (or above) in all of it (no fixed point with ``t_e > 0``
  there: with β > 1 a link with a small share gets a smaller share still); when a module
  whose leaves both feed modules with several parents would have to send more R than it can
  get (:func:`_dying`); when a link's share is so small that its vessel must shrink
  (:func:`_shrinking`); or when the Krawczyk operator maps it outside itself. A box is kept,
  with exactly one fixed point, when the Krawczyk operator maps it into its own interior.
  Other boxes are shrunk to their intersection with the operator's image (a side shrunk to
  nearly a point widened again by :data:`THIN`, inside the box) and cut in two.

:func:`interior_states` returns the fixed point of every kept box, or says it could not
decide (a box too small to halve, or too many boxes): the list is then not complete. Faces
where a module fed through several links can carry no success at all (both of its leaves
closed, or tips that produce nothing) are skipped: their steady states are those of the
module fed through one link (a module without flow is no difference).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .genome import Genome
from .loops import LoopPlan, flows_from_shares
from .structure import LEAVES_PER_MODULE

L = LEAVES_PER_MODULE
#: structures up to this many modules are solved exhaustively
EXHAUSTIVE_MODULES = 6
#: the most boxes the branch and bound looks at, over every face of a structure
BOX_BUDGET = 25_000
#: a box narrower than this in every unknown, still undecided, ends the proof
MIN_WIDTH = 1e-11
#: a side of a box that X ∩ K (Krawczyk) narrows below this is widened to this each way
THIN = 1e-9
#: where a box is cut (a share of its width): not a simple fraction, since a steady state at
#: a simple share (the half-half split of a symmetric loop) on a cut could be in no box's interior
SPLIT = 0.4142135623730951
#: what :func:`_evaluate` returns: interval lists by name ("t", "S_m", "S_leaf", "V", "R", "R_out")
_Eval = dict[str, Any]
_EPS = 4.5e-16  # two units in the last place: outward rounding of every interval operation
_TINY = 1e-300


def _down(x: np.ndarray) -> np.ndarray:
    """A bound below ``x`` despite rounding (an exact 0 stays 0: a link closed by its face)."""
    return np.where(x == 0.0, 0.0, x - np.abs(x) * _EPS - _TINY)


def _up(x: np.ndarray) -> np.ndarray:
    """A bound above ``x`` despite rounding (an exact 0 stays 0)."""
    return np.where(x == 0.0, 0.0, x + np.abs(x) * _EPS + _TINY)


class _I:
    """Intervals with interval derivatives, for B boxes at once: ``lo, hi (B,)``, ``dlo,
    dhi (B, D)`` (values of the passes are never negative)."""

    __slots__ = ("dhi", "dlo", "hi", "lo")

    def __init__(self, lo: np.ndarray, hi: np.ndarray, dlo: np.ndarray, dhi: np.ndarray) -> None:
        self.lo, self.hi, self.dlo, self.dhi = lo, hi, dlo, dhi

    @classmethod
    def const(cls, B: int, D: int, c: float | np.ndarray) -> _I:
        v = np.broadcast_to(np.asarray(c, dtype=float), (B,)).copy()
        z = np.zeros((B, D))
        return cls(v, v.copy(), z, z.copy())

    def __add__(self, o: _I) -> _I:
        return _I(
            np.maximum(_down(self.lo + o.lo), 0.0), _up(self.hi + o.hi), _down(self.dlo + o.dlo), _up(self.dhi + o.dhi)
        )

    def scale(self, c: float) -> _I:
        """Times a constant ``c ≥ 0``."""
        return _I(np.maximum(_down(c * self.lo), 0.0), _up(c * self.hi), _down(c * self.dlo), _up(c * self.dhi))

    def __mul__(self, o: _I) -> _I:
        dlo1, dhi1 = _times(self.lo, self.hi, o.dlo, o.dhi)
        dlo2, dhi2 = _times(o.lo, o.hi, self.dlo, self.dhi)
        return _I(np.maximum(_down(self.lo * o.lo), 0.0), _up(self.hi * o.hi), _down(dlo1 + dlo2), _up(dhi1 + dhi2))

    def power(self, beta: float) -> _I:
        lo, hi = np.maximum(_down(self.lo**beta), 0.0), _up(self.hi**beta)
        d = beta * np.array([self.lo ** (beta - 1.0), self.hi ** (beta - 1.0)])
        dlo, dhi = _times(_down(d[0]), _up(d[1]), self.dlo, self.dhi)
        return _I(lo, hi, _down(dlo), _up(dhi))


def _times(xlo: np.ndarray, xhi: np.ndarray, dlo: np.ndarray, dhi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[xlo, xhi] · [dlo, dhi]`` with ``x ≥ 0`` (x per box, d per box and unknown)."""
    a, b = xlo[:, None], xhi[:, None]
    with np.errstate(invalid="ignore"):  # 0 · ∞: the end point 0 is exact, the other end is ±∞
        p = [a * dlo, b * dlo, a * dhi, b * dhi]
    for x in p:
        x[np.isnan(x)] = 0.0
    return np.minimum(p[0], p[1]), np.maximum(p[2], p[3])


def _share(x: _I, y: _I) -> _I:
    """``x / (x + y)`` of non-negative intervals, inside a face (where an open link's vessel
    is above 0): 1 where ``y`` is 0 all over the box, 0 where ``x`` is, the equal split (½)
    where both are; where both can be 0 at once it is only known to lie in [0, 1]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = x.lo / (x.lo + y.hi)
        hi = x.hi / (x.hi + y.lo)
        n1lo, n1hi = _times(y.lo, y.hi, x.dlo, x.dhi)
        n2lo, n2hi = _times(x.lo, x.hi, y.dlo, y.dhi)
        nlo, nhi = n1lo - n2hi, n1hi - n2lo  # y dx - x dy
        s_lo, s_hi = (x.lo + y.lo)[:, None] ** 2, (x.hi + y.hi)[:, None] ** 2
        dlo = np.minimum(nlo / s_lo, nlo / s_hi)
        dhi = np.maximum(nhi / s_lo, nhi / s_hi)
    out = _I(np.maximum(_down(lo), 0.0), np.minimum(_up(hi), 1.0), _down(dlo), _up(dhi))
    none_x, none_y = x.hi <= 0.0, y.hi <= 0.0
    unknown = ((x.lo + y.lo) <= 0.0) & ~none_x & ~none_y
    if unknown.any():  # both can be 0 at once (a corner of the face): only [0, 1] is known
        out.lo[unknown], out.hi[unknown] = 0.0, 1.0
        out.dlo[unknown], out.dhi[unknown] = -np.inf, np.inf
    # one side never carries anything: all of it (where the other carries something, as
    # every open link does inside its face), none of it, or the equal split when neither does
    for rows, value in ((none_y & ~none_x, 1.0), (none_x & ~none_y, 0.0), (none_x & none_y, 0.5)):
        if rows.any():
            out.lo[rows] = out.hi[rows] = value
            out.dlo[rows] = out.dhi[rows] = 0.0
    return out


@dataclass(slots=True)
class Face:
    """One face: per module with several parents, its open parent links.

    Attributes:
        open_links: per module with several parents (in ``LoopPlan.multi`` order), its open
            connections.
        unknowns: the connections whose share is an unknown: one per class of open links
            (:func:`_classes`) of a module with two or more but the last, whose share is 1
            minus theirs.
    """

    open_links: tuple[tuple[int, ...], ...]
    unknowns: tuple[int, ...]


def interior_faces(plan: LoopPlan) -> list[Face]:
    """Every face with at least one module fed through two links or more, but those where
    such a module can carry no success at all (skipped: see the module docstring)."""
    per = []
    for edges in plan.multi_edges:
        k = len(edges)
        per.append([tuple(e for b, e in enumerate(edges) if mask >> b & 1) for mask in range(1, 2**k)])
    out = []
    for combo in _product(per):
        if all(len(o) == 1 for o in combo):
            continue
        if _dead_feeding(plan, combo):
            continue
        unknowns = tuple(c[0] for o in combo if len(o) > 1 for c in _classes(plan, o)[:-1])
        out.append(Face(tuple(combo), unknowns))
    return out


def _classes(plan: LoopPlan, open_links: tuple[int, ...]) -> list[tuple[int, ...]]:
    """A module's open links in classes whose shares are equal at every fixed point inside the
    face: the two links from both leaves of one parent p form one class, the others are one
    each (singletons first, the pairs last).

    Why: both of p's leaves hold the module m, so ``Φ_a / Φ_b = V_a / V_b = (t_a / t_b)^β``
    while ``S_m > 0`` (and 1 when ``S_m = 0``: both vessels empty, the equal split); at a fixed
    point with ``t_a, t_b > 0``, ``t_a / t_b = (t_a / t_b)^β`` with ``β > 1`` gives ``t_a = t_b``.
    A module fed through that pair alone keeps the pair apart (one unknown, the other 1 minus
    it): its half-half fixed point is found as before."""
    pairs: dict[int, list[int]] = {}
    for e in open_links:
        pairs.setdefault(int(plan.e_parent[e]), []).append(e)
    single = [(e,) for e in open_links if len(pairs[int(plan.e_parent[e])]) == 1]
    twins = [tuple(v) for v in pairs.values() if len(v) == L]
    if len(single) + len(twins) < 2:
        return [(e,) for e in open_links]
    return single + twins


def _product(per: list[list[tuple[int, ...]]]) -> list[list[tuple[int, ...]]]:
    out: list[list[tuple[int, ...]]] = [[]]
    for options in per:
        out = [x + [o] for x in out for o in options]
    return out


def _dead_feeding(plan: LoopPlan, combo: list[tuple[int, ...]]) -> bool:
    """A module fed through two links or more that sends no success whatever the shares:
    both its leaves closed, holding modules that send none, or tips that produce nothing."""
    closed = np.ones(plan.E, dtype=bool)
    for o in combo:
        closed[list(o)] = False
    for m in range(plan.n):
        if plan.parents[m] == 1:
            closed[plan.in_edges[m][0]] = False
    zero = np.zeros(plan.n, dtype=bool)
    edge_at = {(int(plan.e_parent[e]), int(plan.e_leaf[e])): e for e in range(plan.E)}
    for ms, _ in plan.up:
        for m in ms.tolist():
            leaves_zero = True
            for i in range(L):
                e = edge_at.get((m, i))
                if e is None:
                    z = plan.tip_S[m, i] <= 0.0
                else:
                    z = bool(closed[e]) or bool(zero[int(plan.e_child[e])])
                leaves_zero &= z
            zero[m] = leaves_zero or plan.factor[m] <= 0.0
    return any(len(o) > 1 and zero[plan.multi[j]] for j, o in enumerate(combo))


@dataclass(slots=True)
class _Batch:
    """Boxes of several faces at once, unknowns padded to ``D``: ``A (B, E, D), b (B, E)``
    give each connection's share ``t = b + A x``; ``active (B, D)``: the unknowns of a box's
    face; ``var_edge (B, D)``: each unknown's connection (``-1`` where padded); ``norm (B, D,
    D)``: row ``j`` of the equations is ``Φ − t`` of its connection, or, where ``norm[j]`` is
    not all 0, the sum of those unknowns minus 1 (the last open link of a module)."""

    lo: np.ndarray
    hi: np.ndarray
    A: np.ndarray
    b: np.ndarray
    active: np.ndarray
    var_edge: np.ndarray
    group: np.ndarray
    face: np.ndarray

    def take(self, rows: np.ndarray) -> _Batch:
        return _Batch(*(getattr(self, f)[rows] for f in ("lo", "hi", "A", "b", "active", "var_edge", "group", "face")))


def _face_maps(plan: LoopPlan, face: Face, D: int) -> tuple[np.ndarray, ...]:
    """``A (E, D)``, ``b (E,)``, active unknowns, each unknown's connection and each
    unknown's module (its column group) of one face."""
    A = np.zeros((plan.E, D))
    b = np.ones(plan.E)
    for j, edges in enumerate(plan.multi_edges):
        b[list(edges)] = 0.0
        o = face.open_links[j]
        if len(o) == 1:
            b[o[0]] = 1.0
    var_edge = np.full(D, -1, dtype=np.intp)
    group = np.full(D, -1, dtype=np.intp)
    col = 0
    for j, o in enumerate(face.open_links):
        if len(o) < 2:
            continue
        classes = _classes(plan, o)
        cols = list(range(col, col + len(classes) - 1))
        for cl, c in zip(classes[:-1], cols):
            A[list(cl), c] = 1.0
            var_edge[c] = cl[0]
            group[c] = j
        # the last class: 1 minus the others, split equally between its links
        last = classes[-1]
        for e in last:
            b[e] = 1.0 / len(last)
            for cl, c in zip(classes[:-1], cols):
                A[e, c] = -len(cl) / len(last)
        col += len(classes) - 1
    return A, b, var_edge >= 0, var_edge, group


def _evaluate(plan: LoopPlan, genome: Genome, lo: np.ndarray, hi: np.ndarray, A: np.ndarray, b: np.ndarray) -> _Eval:
    """The passes over boxes ``[lo, hi] (B, D)`` in interval arithmetic: every share ``t``,
    success, vessel and resource, and ``Φ`` (each connection's part of its child's R)."""
    B, D = lo.shape
    Ap, An = np.maximum(A, 0.0), np.minimum(A, 0.0)
    t_lo = b + np.einsum("bed,bd->be", Ap, lo) + np.einsum("bed,bd->be", An, hi)
    t_hi = b + np.einsum("bed,bd->be", Ap, hi) + np.einsum("bed,bd->be", An, lo)
    t_lo, t_hi = np.clip(_down(t_lo), 0.0, 1.0), np.clip(_up(t_hi), 0.0, 1.0)
    t = [_I(t_lo[:, e], t_hi[:, e], A[:, e, :].copy(), A[:, e, :].copy()) for e in range(plan.E)]
    n = plan.n
    S_leaf = [[_I.const(B, D, plan.tip_S[m, i]) for i in range(L)] for m in range(n)]
    S_m: list[_I | None] = [None] * n
    for ms, edges in plan.up:
        for m in ms.tolist():
            s = (S_leaf[m][0] + S_leaf[m][1]).scale(float(plan.factor[m]))
            S_m[m] = s
        for e in edges.tolist():
            c = int(plan.e_child[e])
            child = S_m[c]
            assert child is not None  # a child's height is below its parent's
            S_leaf[int(plan.e_parent[e])][int(plan.e_leaf[e])] = child * t[e]
    V = [[S_leaf[m][i].power(genome.beta) for i in range(L)] for m in range(n)]
    twin_edges, twin_child = _twin_leaves(plan)
    R: list[_I | None] = [None] * n
    R_out: list[list[_I | None]] = [[None, None] for _ in range(n)]
    splits: list[list[_I] | None] = [None] * n
    for ms, _ in plan.down:
        for m in ms.tolist():
            r = _I.const(B, D, plan.R0)
            for k, e in enumerate(plan.in_edges[m]):
                sent = R_out[int(plan.e_parent[e])][int(plan.e_leaf[e])]
                assert sent is not None  # parents come at a lower depth
                r = sent if k == 0 else r + sent
            R[m] = r
            split = [_share(V[m][i], V[m][1 - i]) for i in range(L)]
            kid = twin_child.get(m)
            if kid is not None:
                # both leaves hold the same child c: V_i = (S_c t_i)^β, so while S_c > 0 the
                # split is t_i^β / (t_1^β + t_2^β) exactly, without S_c's width counted twice
                pw = [t[e].power(genome.beta) for e in twin_edges[m]]
                sc = S_m[kid]
                assert sc is not None  # every S_m is set by the pass up
                fed = sc.lo > 0.0
                split = [_meet(split[i], _share(pw[i], pw[1 - i]), fed) for i in range(L)]
            splits[m] = split
            for i in range(L):
                R_out[m][i] = r * split[i]
    return {"t": t, "S_m": S_m, "S_leaf": S_leaf, "V": V, "R": R, "R_out": R_out, "split": splits}


def _twin_leaves(plan: LoopPlan) -> tuple[dict[int, tuple[int, int]], dict[int, int]]:
    """The modules whose two leaves hold the same child: their two connections (leaf order)
    and that child."""
    edge_at = {(int(plan.e_parent[e]), int(plan.e_leaf[e])): e for e in range(plan.E)}
    edges: dict[int, tuple[int, int]] = {}
    child: dict[int, int] = {}
    for m in range(plan.n):
        a, b = edge_at.get((m, 0)), edge_at.get((m, 1))
        if a is not None and b is not None and int(plan.e_child[a]) == int(plan.e_child[b]):
            edges[m], child[m] = (a, b), int(plan.e_child[a])
    return edges, child


def _meet(x: _I, y: _I, rows: np.ndarray) -> _I:
    """``x`` narrowed to ``x ∩ y`` where ``rows``: both enclose the same value (and
    derivative) there. Where the two do not meet (rounding only), ``x`` as it is."""
    lo, hi = np.maximum(x.lo, y.lo), np.minimum(x.hi, y.hi)
    dlo, dhi = np.maximum(x.dlo, y.dlo), np.minimum(x.dhi, y.dhi)
    ok = rows & (lo <= hi)
    d_ok = ok[:, None] & (dlo <= dhi)
    return _I(np.where(ok, lo, x.lo), np.where(ok, hi, x.hi), np.where(d_ok, dlo, x.dlo), np.where(d_ok, dhi, x.dhi))


def _phi(plan: LoopPlan, ev: _Eval, e: int) -> _I:
    """``Φ_e``: connection ``e``'s part of its child's R."""
    m, p = int(plan.e_child[e]), int(plan.e_parent[e])
    R_out = ev["R_out"]
    mine = R_out[p][int(plan.e_leaf[e])]
    both = sum(int(plan.e_parent[f]) == p for f in plan.in_edges[m]) == L
    others: _I | None = None
    for f in plan.in_edges[m]:
        if f != e and not (both and int(plan.e_parent[f]) == p):
            x = R_out[int(plan.e_parent[f])][int(plan.e_leaf[f])]
            others = x if others is None else others + x
    if both:
        # both of p's leaves hold m: they bring all of R_p, so Φ_e = split_i · R_p / (R_p + the
        # rest), with R_p's width counted once, not in both parts of the share
        split: _I = ev["split"][p][int(plan.e_leaf[e])]
        if others is None:
            return split
        shared: _I = split * _share(ev["R"][p], others)
        return shared
    assert others is not None  # e goes into a module with several parents
    out: _I = _share(mine, others)
    return out


def _conserved(plan: LoopPlan, ev: _Eval) -> np.ndarray:
    """Per box, whether ``R_p = Σ_i R_{p→i}`` can hold at a fixed point, with ``R_{p→i} =
    t_e · R_c`` on a leaf holding a module with several parents (its share of that module's
    R): where a module's two vessels can both vanish, its split is unknown, but what it
    sends is not."""
    B = ev["R"][0].lo.shape[0]
    ok = np.ones(B, dtype=bool)
    edge_at = {(int(plan.e_parent[e]), int(plan.e_leaf[e])): e for e in range(plan.E)}
    for p in range(plan.n):
        lo = np.zeros(B)
        hi = np.zeros(B)
        useful = False
        for i in range(L):
            e = edge_at.get((p, i))
            if e is not None and plan.parents[int(plan.e_child[e])] > 1:
                c = int(plan.e_child[e])
                t, Rc = ev["t"][e], ev["R"][c]
                lo += _down(t.lo * Rc.lo)
                hi += _up(t.hi * Rc.hi)
                useful = True
            else:
                lo += ev["R_out"][p][i].lo
                hi += ev["R_out"][p][i].hi
        if useful:
            Rp = ev["R"][p]
            ok &= (_down(lo) <= Rp.hi) & (_up(hi) >= Rp.lo)
    return ok


def _dying(plan: LoopPlan, genome: Genome, ev: _Eval) -> np.ndarray:
    """Per box, whether it holds no fixed point because a module p loses all its flow there.

    Take p with both leaves holding modules with several parents, through links of shares
    ``t_1, t_2``; write ``u = t_1 + t_2``. All of p's success comes through those links,
    ``S_p ≤ f_p · S_max · u``, and p sends each parent q at most that, so its vessel at q is at
    most ``(f_p S_max u)^β`` and q sends p at most ``R_q (f_p S_max u)^β / V_{q,other}``:
    ``R_p ≤ K u^β`` with ``K = (f_p S_max)^β · Σ_q R_q / V_{q,other}``. At a fixed point p sends
    out what it gets, ``R_p = t_1 R_{c1} + t_2 R_{c2} ≥ u · R_min``. Both hold with ``u > 0`` only
    where ``u^(β−1) ≥ R_min / K``: a box whose largest ``u`` is below holds no fixed point inside
    the face (where every open share is above 0). A face that closes both links has ``u = 0``
    all over: p without flow is a fixed point there, so such a box is never dropped by this;
    nor is one where some parent's other vessel can be 0 (no bound on what it sends p), but
    for a parent q whose two leaves both hold p: q sends p all of R_q, and all of q's success
    comes from p, ``S_q ≤ f_q S_p``, so ``R_q ≤ (f_q S_p)^β Σ_r R_r / V_{r,other}`` over q's
    parents r, and q adds ``f_q^β Σ_r R_r / V_{r,other}`` to that sum (once)."""
    B = ev["R"][0].lo.shape[0]
    drop = np.zeros(B, dtype=bool)
    if genome.beta <= 1.0:
        return drop
    edge_at = {(int(plan.e_parent[e]), int(plan.e_leaf[e])): e for e in range(plan.E)}
    for p in range(plan.n):
        if plan.parents[p] == 0:
            continue  # a root generates its R
        found = [edge_at.get((p, i)) for i in range(L)]
        out = [e for e in found if e is not None and plan.parents[int(plan.e_child[e])] >= 2]
        if len(out) < L:
            continue
        t = [ev["t"][e] for e in out]
        kids = [int(plan.e_child[e]) for e in out]
        u_hi = _up(t[0].hi + t[1].hi)
        s_max = np.maximum(ev["S_m"][kids[0]].hi, ev["S_m"][kids[1]].hi)
        r_min = np.minimum(ev["R"][kids[0]].lo, ev["R"][kids[1]].lo)
        ratio = np.zeros(B)  # Σ_q R_q / V_{q,other}, bounded above
        ok = np.ones(B, dtype=bool)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            twins_done: set[int] = set()
            for up in plan.in_edges[p]:
                q, j = int(plan.e_parent[up]), int(plan.e_leaf[up])
                if edge_at.get((q, 1 - j)) is not None and int(plan.e_child[edge_at[(q, 1 - j)]]) == p:
                    # both of q's leaves hold p: q sends p all of R_q, and all of q's success
                    # comes from p, S_q ≤ f_q S_p, so R_q ≤ (f_q S_p)^β Σ_r R_r / V_{r,other}
                    if q in twins_done:
                        continue
                    twins_done.add(q)
                    if plan.parents[q] == 0:
                        ok &= False
                        continue
                    inner = np.zeros(B)
                    for up_q in plan.in_edges[q]:
                        r, k = int(plan.e_parent[up_q]), int(plan.e_leaf[up_q])
                        v_r = ev["V"][r][1 - k].lo
                        ok &= v_r > 0.0
                        inner = _up(inner + _up(ev["R"][r].hi / v_r))
                    ratio = _up(ratio + _up(inner * float(plan.factor[q]) ** genome.beta))
                    continue
                v_other = ev["V"][q][1 - j].lo
                ok &= v_other > 0.0
                ratio = _up(ratio + _up(ev["R"][q].hi / v_other))
            K = _up(ratio * _up((float(plan.factor[p]) * s_max) ** genome.beta))
            bound = _up(K * u_hi ** (genome.beta - 1.0))
        drop |= ok & (u_hi > 0.0) & (r_min > 0.0) & np.isfinite(bound) & (bound < r_min)
    return drop


def _shrinking(plan: LoopPlan, genome: Genome, ev: _Eval, bt: _Batch) -> np.ndarray:
    """Per box, whether it holds no fixed point because a link's share is below the level at
    which its vessel must shrink.

    Take an unknown share ``t_e`` of the link from leaf ``i`` of ``p`` into ``m`` (p's other
    leaf holding something else). Its vessel is ``V_{p,i} = (S_m t_e)^β``, so ``Φ_e = R_p
    V_{p,i} / ((V_{p,i} + V_{p,other}) R_m) ≤ R_p S_m^β t_e^β / (V_{p,other} R_m)`` and
    ``Φ_e / t_e ≤ R_p S_m^β t_e^(β−1) / (V_{p,other} R_m)``, each factor bounded over the box.
    Where that bound, at the box's largest ``t_e``, is below 1, every point of the box with
    ``t_e > 0`` has ``Φ_e < t_e``: no fixed point inside the face (``t_e = 0`` is another face)."""
    B, D = bt.lo.shape
    drop = np.zeros(B, dtype=bool)
    if genome.beta <= 1.0:
        return drop
    for j in range(D):
        edges = bt.var_edge[:, j]
        for e in np.unique(edges[edges >= 0]).tolist():
            p, i, m = int(plan.e_parent[e]), int(plan.e_leaf[e]), int(plan.e_child[e])
            rows = (edges == e) & bt.active[:, j]
            t_hi = ev["t"][e].hi
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                if sum(int(plan.e_parent[f]) == p for f in plan.in_edges[m]) == L:
                    # both of p's leaves hold m: while S_m > 0, Φ_e ≤ split_i = t_e^β / (t_e^β +
                    # t_o^β), so Φ_e / t_e ≤ t_e^(β−1) / t_o^β
                    o = next(f for f in plan.in_edges[m] if f != e and int(plan.e_parent[f]) == p)
                    below = np.maximum(_down(ev["t"][o].lo ** genome.beta), 0.0)
                    bound = _up(_up(t_hi ** (genome.beta - 1.0)) / below)
                    ok = (below > 0.0) & (ev["S_m"][m].lo > 0.0)
                else:
                    below = np.maximum(_down(ev["V"][p][1 - i].lo * ev["R"][m].lo), 0.0)
                    top = _up(
                        _up(ev["R"][p].hi * _up(ev["S_m"][m].hi ** genome.beta)) * _up(t_hi ** (genome.beta - 1.0))
                    )
                    bound = _up(top / below)
                    ok = below > 0.0
            drop |= rows & ok & np.isfinite(bound) & (bound < 1.0)
    return drop


@dataclass(slots=True)
class Interior:
    """What the branch and bound found: the shares ``(k, E)`` of every fixed point inside a
    face with a module fed through several links, and whether it decided every box."""

    shares: np.ndarray
    decided: bool
    boxes: int
    faces: int


def interior_states(plan: LoopPlan, genome: Genome, budget: int = BOX_BUDGET) -> Interior:
    """Every steady state inside the faces where a module is fed through several links
    (module docstring); ``decided`` is False when a box could not be decided within the budget
    (the list is then not proved complete). Needs β > 1."""
    faces = interior_faces(plan)
    if not faces:
        return Interior(np.zeros((0, plan.E)), True, 0, 0)
    if genome.beta <= 1.0:
        return Interior(np.zeros((0, plan.E)), False, 0, len(faces))
    D = max(len(f.unknowns) for f in faces)
    maps = [_face_maps(plan, f, D) for f in faces]
    F = len(faces)
    batch = _Batch(
        np.zeros((F, D)),
        np.array([[1.0 if a else 0.0 for a in m[2]] for m in maps]),
        np.stack([m[0] for m in maps]),
        np.stack([m[1] for m in maps]),
        np.stack([m[2] for m in maps]),
        np.stack([m[3] for m in maps]),
        np.stack([m[4] for m in maps]),
        np.arange(F),
    )
    found: list[np.ndarray] = []
    seen = 0
    decided = True
    while batch.lo.shape[0]:
        seen += batch.lo.shape[0]
        if seen > budget:
            decided = False
            break
        batch, kept, undecidable = _round(plan, genome, batch)
        found += kept
        if undecidable:
            decided = False
            break
    shares = np.array(found).reshape(-1, plan.E) if found else np.zeros((0, plan.E))
    return Interior(shares, decided, seen, F)


def _equations(plan: LoopPlan, ev: _Eval, bt: _Batch) -> tuple[np.ndarray, ...]:
    """``g = Φ − t (B, D)`` of every unknown's connection and its Jacobian ``J (B, D, D)``, as
    intervals (twice, as the callers use both names)."""
    B, D = bt.lo.shape
    g_lo, g_hi = np.zeros((B, D)), np.zeros((B, D))
    J_lo, J_hi = np.zeros((B, D, D)), np.zeros((B, D, D))
    f_lo, f_hi = np.zeros((B, D)), np.zeros((B, D))
    for j in range(D):
        edges = bt.var_edge[:, j]
        for e in np.unique(edges[edges >= 0]).tolist():
            rows = edges == e
            phi, t = _phi(plan, ev, e), ev["t"][e]
            f_lo[rows, j] = (phi.lo - t.hi)[rows]
            f_hi[rows, j] = (phi.hi - t.lo)[rows]
            J_lo[rows, j] = (phi.dlo - t.dhi)[rows]
            J_hi[rows, j] = (phi.dhi - t.dlo)[rows]
    g_lo[:], g_hi[:] = f_lo, f_hi
    # padded unknowns: the equation x = 0
    pad = ~bt.active
    eye = np.eye(D)
    J_lo = np.where(pad[:, :, None] | pad[:, None, :], -eye, J_lo)
    J_hi = np.where(pad[:, :, None] | pad[:, None, :], -eye, J_hi)
    return g_lo, g_hi, J_lo, J_hi, f_lo, f_hi


def _round(plan: LoopPlan, genome: Genome, bt: _Batch) -> tuple[_Batch, list[np.ndarray], bool]:
    """One round of the branch and bound: drop, keep or halve every box."""
    D = bt.lo.shape[1]
    _relabel(plan, bt)
    act = bt.active
    ev = _evaluate(plan, genome, bt.lo, bt.hi, bt.A, bt.b)
    g_lo, g_hi, J_lo, J_hi, f_lo, f_hi = _equations(plan, ev, bt)
    # 1. an equation that cannot hold (and Φ_e = t_e for every open link)
    keep = ~((((g_lo > 0.0) | (g_hi < 0.0)) | ((f_lo > 0.0) | (f_hi < 0.0))) & act).any(axis=1)
    # 2. conservation at a fixed point: a module's R is what its leaves send, and a leaf
    # holding a module with several parents sends it its share of that module's R
    keep &= _conserved(plan, ev)
    # 2b. a corner where a module loses all its flow: no fixed point with its shares above 0
    keep &= ~_dying(plan, genome, ev)
    # 2c. a box where a link's share is so small that its vessel must shrink: no fixed point
    keep &= ~_shrinking(plan, genome, ev, bt)
    # 3. a box on the face's boundary t_e = 0: Φ_e − t_e keeps one sign for t_e > 0 (from Φ_e
    # at t_e = 0 and its derivative: the mean value theorem along t_e)
    for j in range(D):
        touch = keep & act[:, j] & (bt.lo[:, j] <= 0.0)
        if not touch.any():
            continue
        rows = np.flatnonzero(touch)
        sub = bt.take(rows)
        edge_lo, edge_hi = sub.lo.copy(), sub.hi.copy()
        edge_hi[:, j] = 0.0
        ev0 = _evaluate(plan, genome, edge_lo, edge_hi, sub.A, sub.b)
        drop = np.zeros(rows.size, dtype=bool)
        for e in np.unique(sub.var_edge[:, j]).tolist():
            mine = sub.var_edge[:, j] == e
            phi0 = _phi(plan, ev0, e)
            t_hi = sub.hi[:, j]
            d_lo, d_hi = _phi_rows(plan, ev, e, rows, j)
            zero_at_edge = phi0.hi <= 0.0
            below = zero_at_edge & (d_hi < 1.0)  # Φ_e < t_e for every t_e > 0 in the box
            above = (zero_at_edge & (d_lo > 1.0)) | (phi0.lo + np.minimum(d_lo, 0.0) * t_hi > t_hi)
            drop |= mine & (below | above)
        keep[rows[drop]] = False
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return _empty(bt), [], False
    sb = bt.take(idx)
    lo, hi, a = sb.lo, sb.hi, sb.active
    Jl, Jh = J_lo[idx], J_hi[idx]
    # 4. Krawczyk: K = c - Y g(c) + (I - Y J) (X - c)
    c = 0.5 * (lo + hi)
    r = 0.5 * (hi - lo)
    evc = _evaluate(plan, genome, c, c, sb.A, sb.b)
    cb = _Batch(c, c, sb.A, sb.b, sb.active, sb.var_edge, sb.group, sb.face)
    gc_lo, gc_hi, _, _, _, _ = _equations(plan, evc, cb)
    eye = np.eye(D)
    finite = np.isfinite(Jl).all(axis=(1, 2)) & np.isfinite(Jh).all(axis=(1, 2))
    both = np.isfinite(Jl) & np.isfinite(Jh)
    Jm = 0.5 * (np.where(both, Jl, 0.0) + np.where(both, Jh, 0.0))
    det = np.linalg.det(Jm)
    ok = finite & (np.abs(det) > 1e-300)
    Y = np.zeros_like(Jm)
    if ok.any():
        Y[ok] = np.linalg.inv(Jm[ok])
    Yp, Yn = np.maximum(Y, 0.0), np.minimum(Y, 0.0)
    Yg_lo = np.einsum("bij,bj->bi", Yp, gc_lo) + np.einsum("bij,bj->bi", Yn, gc_hi)
    Yg_hi = np.einsum("bij,bj->bi", Yp, gc_hi) + np.einsum("bij,bj->bi", Yn, gc_lo)
    Jl0, Jh0 = np.where(both, Jl, 0.0), np.where(both, Jh, 0.0)
    YJ_lo = np.einsum("bij,bjk->bik", Yp, Jl0) + np.einsum("bij,bjk->bik", Yn, Jh0)
    YJ_hi = np.einsum("bij,bjk->bik", Yp, Jh0) + np.einsum("bij,bjk->bik", Yn, Jl0)
    M = np.maximum(np.abs(eye - YJ_lo), np.abs(eye - YJ_hi))
    s = _up(np.einsum("bik,bk->bi", M, r))
    K_lo = _down(c - Yg_hi - s)
    K_hi = _up(c - Yg_lo + s)
    ok &= np.isfinite(K_lo).all(axis=1) & np.isfinite(K_hi).all(axis=1)
    outside = ok & (((K_hi < lo) | (K_lo > hi)) & a).any(axis=1)
    inside = ok & ~outside & (((K_lo > lo) & (K_hi < hi)) | ~a).all(axis=1)
    kept = [
        _polish(plan, genome, c[k], lo[k], hi[k], sb.A[k], sb.b[k], sb.var_edge[k])
        for k in np.flatnonzero(inside).tolist()
    ]
    rest = ~outside & ~inside
    # shrink to X ∩ K where Krawczyk applied, then cut the widest unknown
    lo2 = np.where(ok[:, None] & a, np.maximum(lo, K_lo), lo)[rest]
    hi2 = np.where(ok[:, None] & a, np.minimum(hi, K_hi), hi)[rest]
    # a side X ∩ K shrank to (nearly) a point: there K can never lie strictly inside, and the
    # box is cut forever around a fixed point it holds (where one equation of a symmetric plant
    # is solved exactly, as the half-half split of a module on both leaves of another). Widen it
    # again by THIN each way, inside X: sound, every fixed point in X is in X ∩ K and the wider
    # box is still part of X
    a_r, lo_r, hi_r = a[rest], lo[rest], hi[rest]
    thin = a_r & (hi2 - lo2 < THIN) & (hi2 >= lo2)
    if thin.any():
        centre = 0.5 * (lo2 + hi2)
        lo2 = np.where(thin, np.maximum(lo_r, centre - THIN), lo2)
        hi2 = np.where(thin, np.minimum(hi_r, centre + THIN), hi2)
    empty = (lo2 > hi2).any(axis=1)
    lo2, hi2 = lo2[~empty], hi2[~empty]
    nxt = sb.take(np.flatnonzero(rest)[~empty])
    width = np.where(nxt.active, hi2 - lo2, -1.0)
    if width.size and (width.max(axis=1) < MIN_WIDTH).any():
        return _empty(bt), kept, True
    j = width.argmax(axis=1)
    rows = np.arange(j.size)
    mid = lo2[rows, j] + SPLIT * (hi2[rows, j] - lo2[rows, j])
    lo_a, hi_a = lo2.copy(), hi2.copy()
    hi_a[rows, j] = mid
    lo_b, hi_b = lo2.copy(), hi2.copy()
    lo_b[rows, j] = mid
    twice = np.concatenate([np.arange(j.size), np.arange(j.size)])
    new = nxt.take(twice)
    new.lo, new.hi = np.concatenate([lo_a, lo_b]), np.concatenate([hi_a, hi_b])
    return new, kept, False


def _relabel(plan: LoopPlan, bt: _Batch) -> None:
    """In place: in every box where a module's last open link could have a share below that
    of one of its unknowns all over the box, that link becomes the unknown and the other the
    last (its box side ``[1 − Σ hi, 1 − Σ lo]``). So a last share is never the one near 0,
    and every boundary ``t_e = 0`` a box can touch is a side ``x_j = 0`` of it."""
    B = bt.lo.shape[0]
    for g in np.unique(bt.group[bt.group >= 0]).tolist():
        cols = bt.group == g  # (B, D)
        if not cols.any():
            continue
        sum_lo = np.where(cols, bt.lo, 0.0).sum(axis=1)
        sum_hi = np.where(cols, bt.hi, 0.0).sum(axis=1)
        last_hi = 1.0 - sum_lo
        best = np.where(cols, bt.lo, -1.0)
        j = best.argmax(axis=1)
        rows = np.flatnonzero(cols.any(axis=1) & (best[np.arange(B), j] > last_hi))
        for r in rows.tolist():
            jr = int(j[r])
            e_old = int(bt.var_edge[r, jr])
            mine = np.flatnonzero(bt.group[r] == g)
            last = [e for e in np.flatnonzero((bt.A[r, :, mine] < 0).all(axis=0)).tolist()]
            if len(last) != 1:
                continue
            e_last = last[0]
            new_lo, new_hi = max(0.0, 1.0 - sum_hi[r]), min(1.0, 1.0 - sum_lo[r])
            bt.A[r, e_last, :] = 0.0
            bt.A[r, e_last, jr] = 1.0
            bt.b[r, e_last] = 0.0
            bt.A[r, e_old, :] = 0.0
            bt.A[r, e_old, mine] = -1.0
            bt.b[r, e_old] = 1.0
            bt.var_edge[r, jr] = e_last
            bt.lo[r, jr], bt.hi[r, jr] = new_lo, new_hi


def _phi_rows(plan: LoopPlan, ev: _Eval, e: int, rows: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """The derivative of ``Φ_e`` along unknown ``j`` over the boxes ``rows``, as an interval."""
    phi = _phi(plan, ev, e)
    return phi.dlo[rows, j], phi.dhi[rows, j]


def _empty(bt: _Batch) -> _Batch:
    return bt.take(np.zeros(0, dtype=np.intp))


def _polish(
    plan: LoopPlan,
    genome: Genome,
    x: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    var_edge: np.ndarray,
) -> np.ndarray:
    """The fixed point in a box proved to hold one: Newton's method on the equations from its
    centre (finite-difference Jacobian), kept in the box; returns the shares ``(E,)``."""
    from .loops import shares_of

    cols = np.flatnonzero(var_edge >= 0)

    def g(v: np.ndarray) -> np.ndarray:
        T = b + A @ v
        f = flows_from_shares(plan, genome, T[None])
        phi = shares_of(plan, f)[0]
        out: np.ndarray = phi[var_edge[cols]] - T[var_edge[cols]]
        return out

    v = x.copy()
    for _ in range(30):
        r = g(v)
        if np.abs(r).max(initial=0.0) < 1e-15:
            break
        h = 1e-8
        J = np.empty((cols.size, cols.size))
        for k, j in enumerate(cols.tolist()):
            w = v.copy()
            w[j] += h
            J[:, k] = (g(w) - r) / h
        try:
            step = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            break
        v[cols] = np.clip(v[cols] + step, lo[cols], hi[cols])
    shares: np.ndarray = b + A @ v
    return shares


__all__ = ["BOX_BUDGET", "EXHAUSTIVE_MODULES", "Face", "Interior", "interior_faces", "interior_states"]
