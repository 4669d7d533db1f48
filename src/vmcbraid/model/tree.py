"""The exact steady state of a forest (no module with several parents), in two passes.

On a tree the success a module sends up does not depend on R or V: each module has one
parent, so ``S_{m→p} = S_m``. The steady state is therefore fixed without iterating:

1. **S, bottom-up.** ``S_m = transfer_m · (S_1 + S_2)`` with ``S_i`` the child's ``S`` or the
   tip's production, from the deepest modules to the roots.
2. **V = S^β** at every leaf port (the fixed point of ``V ← V + α(S^β − V)`` for any α).
3. **R, top-down.** Roots generate ``R₀``; ``R_{m→i} = R_m · V_i / (V_1 + V_2)`` (half each
   when both are 0), from the roots to the deepest modules.

This is the unique steady state of a forest, and every synchronous or asynchronous
iteration converges to it. The passes are vectorised level by level over a breadth-first
numbering (:class:`TreePlan`, built once per compiled structure and cached on it): the
Python work is one loop step per *level*, never per module.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE
from .vmc import tip_success, transfer_factor

L = LEAVES_PER_MODULE


class NotAForestError(ValueError):
    """The exact engine was asked to solve a structure with a module that has several parents."""


@dataclass(frozen=True, slots=True)
class TreePlan:
    """A forest renumbered breadth-first, with what the two passes need.

    Attributes:
        perm: new number → module number of the compiled structure (roots first, then
            level by level).
        inv: module number → new number.
        bounds: ``(start, end)`` of each level in the new numbering, roots first.
        slot: per module (new numbering), the flat leaf slot ``parent*2 + leaf`` of its
            parent that it is plugged into; roots point at the extra slot ``2n``.
        free: ``(n, 2)`` True at free leaf ports (new numbering).
        e_new: per connection of the compiled structure, the child's new number (so
            ``S_out[e] = S_m[e_new[e]]``).
        levels: number of levels (the depth + 1).
        identity: the modules are numbered breadth-first already (``perm`` is the identity),
            so the passes read and write the arrays in place, without renumbering.
        order, parent_slot: for small forests, the breadth-first order and each module's
            parent slot (``-1`` for a root) as Python lists, in the compiled numbering.
    """

    perm: np.ndarray
    inv: np.ndarray
    bounds: tuple[tuple[int, int], ...]
    slot: np.ndarray
    free: np.ndarray
    e_new: np.ndarray
    levels: int
    identity: bool = False
    order: tuple[int, ...] = ()
    parent_slot: tuple[int, ...] = ()

    @classmethod
    def build(cls, e_parent: np.ndarray, e_leaf: np.ndarray, e_child: np.ndarray, n: int) -> TreePlan:
        """Plan the passes for a forest given by its connections (parent, leaf 0/1, child)."""
        if e_child.size and int(np.bincount(e_child, minlength=n).max()) > 1:
            raise NotAForestError("a module has several parents: the exact engine solves forests only")
        child = np.full((n, L), -1, dtype=np.int64)
        child[e_parent, e_leaf] = e_child
        has_parent = np.zeros(n, dtype=bool)
        has_parent[e_child] = True
        frontier = np.flatnonzero(~has_parent)
        levels = []
        while frontier.size:
            levels.append(frontier)
            kids = child[frontier].ravel()
            frontier = kids[kids >= 0]
        perm = np.concatenate(levels) if levels else np.zeros(0, dtype=np.int64)
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        bounds = []
        start = 0
        for lv in levels:
            bounds.append((start, start + lv.size))
            start += lv.size
        slot = np.full(n, n * L, dtype=np.intp)
        slot[inv[e_child]] = inv[e_parent] * L + e_leaf
        free = child[perm] < 0
        identity = bool(np.array_equal(perm, np.arange(n)))
        pslot = np.full(n, -1, dtype=np.int64)
        pslot[e_child] = e_parent * L + e_leaf
        return cls(
            perm,
            inv,
            tuple(bounds),
            slot,
            free,
            inv[e_child],
            len(levels),
            identity,
            tuple(perm.tolist()),
            tuple(pslot.tolist()),
        )


@dataclass(slots=True)
class TreeArrays:
    """The exact steady state as arrays in the compiled structure's module order.

    Attributes:
        V, R_out, S_leaf: ``(n, 2)`` vessel, resource sent and success per leaf port.
        R, S_m: ``(n,)`` resource and success of each module.
        S_out: per connection, the success sent up (``S_m`` of the child).
    """

    V: np.ndarray
    R_out: np.ndarray
    S_leaf: np.ndarray
    R: np.ndarray
    S_m: np.ndarray
    S_out: np.ndarray


#: up to this many modules the passes run as a plain loop over the modules (fewer
#: operations than one numpy call per level; about 4 times faster at 20 modules)
SMALL = 128


def exact_tree(
    plan: TreePlan,
    genome: Genome,
    constants: RunConstants,
    tilt: np.ndarray,
    light: np.ndarray,
) -> TreeArrays:
    """The two passes on a planned forest; ``tilt``, ``light``: ``(n, 2)`` leaf sensors in
    the compiled structure's module order (clamped into [0, 1] here)."""
    if plan.perm.size <= SMALL:
        return _exact_small(plan, genome, constants, tilt, light)
    perm = plan.perm
    n = perm.size
    t = np.clip(tilt, 0.0, 1.0)
    lt = np.clip(light, 0.0, 1.0)
    tip = tip_success(genome, constants.sigma, t, lt)
    factor = transfer_factor(genome, 0.5 * (t[:, 0] + t[:, 1]), 0.5 * (lt[:, 0] + lt[:, 1]))
    if not plan.identity:  # renumber breadth-first (a gather of the n modules' values)
        tip, factor = tip[perm], factor[perm]
    # S at leaf slots: the tip's production, overwritten by the child's S where occupied;
    # slot 2n is a sink for the roots
    S_flat = np.empty(n * L + 1)
    S_flat[: n * L] = tip.ravel()
    S_leaf = S_flat[: n * L].reshape(n, L)
    S_m = np.empty(n)
    slot = plan.slot
    # 1. bottom-up: the deepest level first
    for a, b in reversed(plan.bounds):
        np.add(S_leaf[a:b, 0], S_leaf[a:b, 1], out=S_m[a:b])
        S_m[a:b] *= factor[a:b]
        S_flat[slot[a:b]] = S_m[a:b]
    # 2. vessels at steady state
    beta = genome.beta
    V = S_leaf * S_leaf if beta == 2.0 else np.power(S_leaf, beta)
    total = V[:, 0] + V[:, 1]
    pos = total > 0.0
    if pos.all():
        frac = V / total[:, None]
    else:
        frac = np.full((n, L), 1.0 / L)
        frac[pos] = V[pos] / total[pos, None]
    # 3. top-down: the roots generate R0
    R_flat = np.empty(n * L + 1)
    R_flat[n * L] = constants.R0
    R_out = R_flat[: n * L].reshape(n, L)
    R = np.empty(n)
    for a, b in plan.bounds:
        np.take(R_flat, slot[a:b], out=R[a:b])
        np.multiply(frac[a:b], R[a:b, None], out=R_out[a:b])
    if plan.identity:
        return TreeArrays(V=V, R_out=R_out, S_leaf=S_leaf, R=R, S_m=S_m, S_out=S_m[plan.e_new])
    inv = plan.inv
    return TreeArrays(
        V=V[inv],
        R_out=R_out[inv],
        S_leaf=S_leaf[inv],
        R=R[inv],
        S_m=S_m[inv],
        S_out=S_m[plan.e_new],
    )


def _exact_small(
    plan: TreePlan, genome: Genome, constants: RunConstants, tilt: np.ndarray, light: np.ndarray
) -> TreeArrays:
    """The two passes as a loop over the modules (the same equation functions, on floats)."""
    n = len(plan.order)
    T = np.clip(tilt, 0.0, 1.0).tolist()
    Lt = np.clip(light, 0.0, 1.0).tolist()
    sigma, beta = constants.sigma, genome.beta
    S = [0.0] * (n * L)
    S_m = [0.0] * n
    for m in range(n):
        (t1, t2), (l1, l2) = T[m], Lt[m]
        S[2 * m] = tip_success(genome, sigma, t1, l1)
        S[2 * m + 1] = tip_success(genome, sigma, t2, l2)
    pslot = plan.parent_slot
    for m in reversed(plan.order):  # 1. bottom-up: children before their parent
        (t1, t2), (l1, l2) = T[m], Lt[m]
        s = transfer_factor(genome, 0.5 * (t1 + t2), 0.5 * (l1 + l2)) * (S[2 * m] + S[2 * m + 1])
        S_m[m] = s
        if pslot[m] >= 0:
            S[pslot[m]] = s
    V = [x * x for x in S] if beta == 2.0 else [x**beta for x in S]  # 2. vessels
    R_out = [0.0] * (n * L)
    R = [0.0] * n
    R0 = constants.R0
    for m in plan.order:  # 3. top-down: parents before their children
        r = R0 if pslot[m] < 0 else R_out[pslot[m]]
        R[m] = r
        v1, v2 = V[2 * m], V[2 * m + 1]
        tot = v1 + v2
        if tot > 0.0:
            R_out[2 * m], R_out[2 * m + 1] = r * v1 / tot, r * v2 / tot
        else:
            R_out[2 * m] = R_out[2 * m + 1] = r / L
    S_m_a = np.array(S_m)
    return TreeArrays(
        V=np.array(V).reshape(n, L),
        R_out=np.array(R_out).reshape(n, L),
        S_leaf=np.array(S).reshape(n, L),
        R=np.array(R),
        S_m=S_m_a,
        S_out=S_m_a[plan.perm[plan.e_new]],  # the child of each connection, compiled numbering
    )
