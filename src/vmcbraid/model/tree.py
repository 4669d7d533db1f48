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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, Structure
from .vmc import resource_split, tip_success, transfer_factor, vessel_target

L = LEAVES_PER_MODULE


class NotAForestError(ValueError):
    """The exact engine was asked to solve a structure with a module that has several parents."""


#: up to this many modules the plan is made and the passes run as a plain loop over the
#: modules (fewer operations than one numpy call per level; about 4 times faster at 20 modules)
SMALL = 128


def _level_index(occ: list[int]) -> np.ndarray | slice:
    """The flat leaves of one level that hold a child: a slice when there is one (a chain's
    level: no index array), else an index array."""
    return slice(occ[0], occ[0] + 1) if len(occ) == 1 else np.array(occ, dtype=np.intp)


@dataclass(frozen=True, slots=True)
class TreePlan:
    """A forest renumbered breadth-first, with what the passes over it need.

    Modules are renumbered level by level: the roots first (in module order), then the
    children of each level's modules in the order of their parents and leaves, so that every
    level is one contiguous range and the children plugged into one level's occupied leaves
    are exactly the next level, in order. A *flat leaf* is ``2 · module + leaf`` (leaf 0 or
    1). The exact engine here and the twin's link-aware state both pass over this plan.

    Attributes:
        perm: new number → module number (roots first, then level by level).
        inv: module number → new number.
        bounds: ``(start, end)`` of each level in the new numbering, roots first.
        slot: per module (new numbering), the flat leaf (new numbering) of its parent that
            it is plugged into; roots point at the extra slot ``2n``.
        free: ``(n, 2)`` True at free leaf ports (new numbering).
        e_new: per connection, the child's new number (so ``S_out[e] = S_m[e_new[e]]``).
        levels: number of levels (the depth + 1).
        identity: the modules are numbered breadth-first already (``perm`` is the identity),
            so the passes read and write the arrays in place, without renumbering.
        order, parent_slot: the breadth-first order and each module's parent flat leaf
            (``-1`` for a root) as Python lists, in the module numbering.
        occupied: per level, the flat leaves (new numbering) that hold a child, i.e. the
            next level's modules in order (a slice when there is one).
        occupied_all: every level's ``occupied``, one after the other (``slot`` without the roots).
        child: per flat leaf (new numbering), the new number of the module plugged into it
            (``-1``: free).
        free_leaves: the flat leaves (new numbering) of the free leaf ports, in module order
            (leaf 1 before leaf 2).
        ports: their names (``RPN2-1``) when the plan was made with the modules' ids.
    """

    perm: np.ndarray
    inv: np.ndarray
    bounds: tuple[tuple[int, int], ...]
    slot: np.ndarray
    free: np.ndarray
    e_new: np.ndarray
    levels: int
    identity: bool
    order: tuple[int, ...]
    parent_slot: tuple[int, ...]
    occupied: tuple[np.ndarray | slice, ...]
    occupied_all: np.ndarray
    child: tuple[int, ...]
    free_leaves: np.ndarray
    ports: tuple[str, ...] = ()

    @classmethod
    def build(
        cls,
        e_parent: np.ndarray,
        e_leaf: np.ndarray,
        e_child: np.ndarray,
        n: int,
        ids: Sequence[str] | None = None,
    ) -> TreePlan:
        """Plan the passes for a forest given by its connections (parent, leaf 0/1, child);
        ``ids``: the modules' ids, for :attr:`ports`. Up to :data:`SMALL` modules the plan is
        made by a plain loop over the modules (a few times faster there than numpy calls per
        level), above by array operations level by level; both make the same plan.

        Raises :class:`NotAForestError` when a module has several parents.
        """
        if n <= SMALL:
            return cls._build_small(e_parent.tolist(), e_leaf.tolist(), e_child.tolist(), n, ids)
        return cls._build_numpy(e_parent, e_leaf, e_child, n, ids)

    @classmethod
    def _build_numpy(
        cls, e_parent: np.ndarray, e_leaf: np.ndarray, e_child: np.ndarray, n: int, ids: Sequence[str] | None
    ) -> TreePlan:
        """:meth:`build` by array operations, level by level (the same plan)."""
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
        if perm.size != n:
            raise ValueError("the links do not form a forest")
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        bounds = []
        start = 0
        for lv in levels:
            bounds.append((start, start + lv.size))
            start += lv.size
        slot = np.full(n, n * L, dtype=np.intp)
        slot[inv[e_child]] = inv[e_parent] * L + e_leaf
        child_new = child[perm]  # rows in the new numbering, children still in the old one
        free = child_new < 0
        child_new[~free] = inv[child_new[~free]]
        occupied_flat = np.flatnonzero(~free.ravel())
        cut = np.searchsorted(occupied_flat, [L * b for _, b in bounds[:-1]])
        free_old = np.flatnonzero(child.ravel() < 0)  # free leaves in module order
        pslot = np.full(n, -1, dtype=np.int64)
        pslot[e_child] = e_parent * L + e_leaf
        return cls(
            perm=perm,
            inv=inv,
            bounds=tuple(bounds),
            slot=slot,
            free=free,
            e_new=inv[e_child],
            levels=len(levels),
            identity=bool(np.array_equal(perm, np.arange(n))),
            order=tuple(perm.tolist()),
            parent_slot=tuple(pslot.tolist()),
            occupied=tuple(_level_index(occ.tolist()) for occ in np.split(occupied_flat, cut)),
            occupied_all=slot[bounds[0][1] :] if bounds else slot,
            child=tuple(child_new.ravel().tolist()),
            free_leaves=(inv[free_old // L] * L + free_old % L).astype(np.intp),
            ports=() if ids is None else tuple(f"{ids[k // L]}-{k % L + 1}" for k in free_old.tolist()),
        )

    @classmethod
    def _build_small(
        cls, e_parent: list[int], e_leaf: list[int], e_child: list[int], n: int, ids: Sequence[str] | None
    ) -> TreePlan:
        """:meth:`build` as a loop over the modules (the same plan)."""
        kids = [[-1, -1] for _ in range(n)]
        pslot = [-1] * n
        for p, leaf, c in zip(e_parent, e_leaf, e_child):
            if pslot[c] >= 0:
                raise NotAForestError("a module has several parents: the exact engine solves forests only")
            pslot[c] = L * p + leaf
            kids[p][leaf] = c
        level = [i for i in range(n) if pslot[i] < 0]
        order: list[int] = []
        pos = [0] * n
        bounds: list[tuple[int, int]] = []
        occupied: list[list[int]] = []
        slot = [L * n] * len(level)
        while level:
            lo = len(order)
            for i in level:
                pos[i] = len(order)
                order.append(i)
            bounds.append((lo, len(order)))
            nxt, occ = [], []
            for i in level:
                for leaf in (0, 1):
                    c = kids[i][leaf]
                    if c >= 0:
                        occ.append(L * pos[i] + leaf)
                        nxt.append(c)
            occupied.append(occ)
            slot += occ
            level = nxt
        if len(order) != n:
            raise ValueError("the links do not form a forest")
        child = [-1] * (L * n)
        free_leaves, ports = [], []
        for i in range(n):
            for leaf in (0, 1):
                c = kids[i][leaf]
                if c < 0:
                    free_leaves.append(L * pos[i] + leaf)
                    if ids is not None:
                        ports.append(f"{ids[i]}-{leaf + 1}")
                else:
                    child[L * pos[i] + leaf] = pos[c]
        inv = np.array(pos, dtype=np.int64)
        slot_a = np.array(slot, dtype=np.intp)
        return cls(
            perm=np.array(order, dtype=np.int64),
            inv=inv,
            bounds=tuple(bounds),
            slot=slot_a,
            free=(np.array(child) < 0).reshape(n, L),
            e_new=inv[np.array(e_child, dtype=np.int64)],
            levels=len(bounds),
            identity=order == list(range(n)),
            order=tuple(order),
            parent_slot=tuple(pslot),
            occupied=tuple(_level_index(occ) for occ in occupied),
            occupied_all=slot_a[bounds[0][1] :] if bounds else slot_a,
            child=tuple(child),
            free_leaves=np.array(free_leaves, dtype=np.intp),
            ports=tuple(ports),
        )

    @classmethod
    def of(cls, structure: Structure) -> TreePlan | None:
        """The plan of a structure's forest (modules in the structure's order, connections
        in the order a compiled structure numbers them), with the modules' ids; None when a
        module has several parents."""
        index: dict[str, int] = {}
        ep, el, ec = [], [], []
        for i, m in enumerate(structure):
            index[m.id] = i
            ps = m.parents
            if ps:
                if len(ps) > 1:
                    return None
                ep.append(index[ps[0].module])
                el.append(ps[0].leaf - 1)
                ec.append(i)
        n = len(index)
        if n <= SMALL:
            return cls._build_small(ep, el, ec, n, list(index))
        return cls.build(_int64(ep), _int64(el), _int64(ec), n, list(index))


def _int64(x: list[int]) -> np.ndarray:
    return np.array(x, dtype=np.int64)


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


def exact_tree(
    plan: TreePlan,
    genome: Genome,
    constants: RunConstants,
    tilt: np.ndarray,
    light: np.ndarray,
    loop_up_to: int = SMALL,
) -> TreeArrays:
    """The two passes on a planned forest; ``tilt``, ``light``: ``(n, 2)`` leaf sensors in
    the compiled structure's module order (clamped into [0, 1] here). A forest of up to
    ``loop_up_to`` modules is passed as a loop over the modules, a larger one level by level
    with array operations; both give the same arrays."""
    if plan.perm.size <= loop_up_to:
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
    V = vessel_target(genome.beta, S_leaf)
    # 3. top-down: the roots generate R0
    R_flat = np.empty(n * L + 1)
    R_flat[n * L] = constants.R0
    R_out = R_flat[: n * L].reshape(n, L)
    R = np.empty(n)
    for a, b in plan.bounds:
        np.take(R_flat, slot[a:b], out=R[a:b])
        resource_split(R[a:b], V[a:b, 0], V[a:b, 1], out1=R_out[a:b, 0], out2=R_out[a:b, 1])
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
    V = [vessel_target(beta, x) for x in S]  # 2. vessels
    R_out = [0.0] * (n * L)
    R = [0.0] * n
    R0 = constants.R0
    for m in plan.order:  # 3. top-down: parents before their children
        r = R0 if pslot[m] < 0 else R_out[pslot[m]]
        R[m] = r
        R_out[2 * m], R_out[2 * m + 1] = resource_split(r, V[2 * m], V[2 * m + 1])
    S_m_a = np.array(S_m)
    return TreeArrays(
        V=np.array(V).reshape(n, L),
        R_out=np.array(R_out).reshape(n, L),
        S_leaf=np.array(S).reshape(n, L),
        R=np.array(R),
        S_m=S_m_a,
        S_out=S_m_a[plan.perm[plan.e_new]],  # the child of each connection, compiled numbering
    )
