"""Structures with loops: steady states told by which parent links carry flow.

A module braided onto several leaves splits the success it sends by the resource it gets
from each parent, ``S_{m→p} = S_m · R_{p→m} / R_m``. Write ``t_e = R_{p→m} / R_m`` for the
*share* of connection ``e`` (1 on a connection into a module with one parent). Given every
share, a steady state follows in two passes, as on a tree:

1. **S, bottom-up**: ``S_m = transfer_m · (S_1 + S_2)``; a connection sends ``S_m · t_e`` up;
2. **V = S^β** at every leaf port;
3. **R, top-down**: roots generate ``R₀``, a module splits its R by ``V_i / ΣV``
   (:func:`~vmcbraid.model.vmc.resource_split`) and gets the sum of what its parents send.

The shares are a steady state when they come back: ``R_{p→m} / R_m = t_e`` for every
connection. A *pattern* gives every module with several parents one parent link that carries
its flow (share 1) and closes the others (share 0): a closed link gets no resource (its
vessel is 0) and so sends no success back, and the open one gets all, so every pattern is a
steady state (:func:`pattern_flows`) unless an equal split sends resource down a closed link
(both vessels of a module 0 while it still gets resource), which the equations reject.

**What can be observed** (:func:`flow_masks`, :func:`signature`): a connection *carries
flow* when its parent carries flow and the connection gets more than :data:`STARVED_SHARE`
of its parent's R and gives more than that share of its child's R; a module carries flow
when it is a root or one of its parent links does. Two steady states are one when every
module that carries flow splits its R alike and every module with several parents gets the
same parts through each link; what a module without flow would split is no difference (both
of its leaves send nothing that anyone receives).

**Stability** (:func:`stable`) is judged on the links that carry flow: a link without flow
stays without it when β > 1 (a trickle of R brings back a success proportional to it, whose
``S^β`` is smaller still), and the flowing part is a system of its own. In a pattern's state
that part is a forest (each module fed through one link): S does not depend on R or V there,
so the iteration converges to it from every start, and the state is stable for every β > 1
and 0 < α ≤ 1. Other steady states (a module fed through two links or more) are checked on
the linearised iteration of their flowing variables (:func:`spectral_radius`), or, on large
structures, by a push.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .genome import Genome, RunConstants
from .iterate import BatchPlan, pack_state, step_packed
from .structure import LEAVES_PER_MODULE
from .vmc import resource_split, success_split, tip_success, transfer_factor, vessel_target

if TYPE_CHECKING:  # the compiled structure imports nothing from here; this is for the type only
    from .solver import CompiledStructure

L = LEAVES_PER_MODULE
#: a connection carries no flow when it gets at most this share of its parent's R or gives
#: at most this share of its child's R
STARVED_SHARE = 1e-6
#: two steady states are one when no share of a module that carries flow differs by more
SAME_STATE = 1e-6
#: a state is stable when the linearised iteration of its flowing variables shrinks every
#: push by at least this much per iteration (its spectral radius is below ``1 - STABLE_MARGIN``)
STABLE_MARGIN = 1e-9
#: up to this many flowing variables the linearisation is built and its eigenvalues computed;
#: above, a push is iterated instead
JACOBIAN_LIMIT = 800


@dataclass(frozen=True, slots=True)
class LoopPlan:
    """Index arrays of a structure for the passes given shares (built once per genome and
    constants, like :class:`~vmcbraid.model.iterate.BatchPlan`).

    Attributes:
        n, E: modules and connections.
        e_parent, e_leaf, e_child: per connection; slot: the parent's flat leaf
            ``parent*2 + leaf`` of each connection.
        in_edges: per module, its connections in parent-port order.
        parents: ``(n,)`` number of parents of each module (0 for a root).
        down: per depth (roots first), the modules and their parents' flat leaves ``(k, 3)``
            (``2n``, a constant 0, where a module has fewer parents).
        up: per height (modules without children first), the modules and the connections
            into them.
        multi: modules with several parents, in module order; multi_edges: their connections.
        tip_S: ``(n, 2)`` what each leaf port produces as a growing tip; factor: ``(n,)``
            each module's transfer factor; free: ``(n, 2)`` True at free leaf ports.
        R0: what a root generates.
    """

    n: int
    E: int
    e_parent: np.ndarray
    e_leaf: np.ndarray
    e_child: np.ndarray
    slot: np.ndarray
    in_edges: tuple[tuple[int, ...], ...]
    parents: np.ndarray
    down: tuple[tuple[np.ndarray, np.ndarray], ...]
    up: tuple[tuple[np.ndarray, np.ndarray], ...]
    multi: tuple[int, ...]
    multi_edges: tuple[tuple[int, ...], ...]
    tip_S: np.ndarray
    factor: np.ndarray
    free: np.ndarray
    R0: float

    @property
    def patterns(self) -> int:
        """How many patterns there are: the product of the parent counts of the modules with
        several parents (Python's integer: it can be astronomically large)."""
        out = 1
        for edges in self.multi_edges:
            out *= len(edges)
        return out


def loop_plan(cs: CompiledStructure, genome: Genome, constants: RunConstants) -> LoopPlan:
    """The :class:`LoopPlan` of a compiled structure for a genome and constants (cached on it)."""
    key = (genome, constants.sigma, constants.R0)
    cached = cs._cache.get("loop_plan")
    if cached is not None and cached[0] == key:
        known: LoopPlan = cached[1]
        return known
    n, E = cs.n, cs.e_child.size
    e_parent, e_leaf, e_child = cs.e_parent.astype(np.intp), cs.e_leaf.astype(np.intp), cs.e_child.astype(np.intp)
    slot = e_parent * L + e_leaf
    in_edges = tuple(tuple(x) for x in cs.in_edges)
    parents = np.array([len(x) for x in in_edges], dtype=np.int64)
    # depth: 1 + the deepest parent; height: 1 + the highest child (Kahn's order both ways)
    kids: list[list[int]] = [[] for _ in range(n)]
    for e in range(E):
        kids[int(e_parent[e])].append(int(e_child[e]))
    depth = [0] * n
    waiting = parents.tolist()
    order = [m for m in range(n) if waiting[m] == 0]
    for m in order:  # grows while it is read: a breadth-first topological order
        for c in kids[m]:
            depth[c] = max(depth[c], depth[m] + 1)
            waiting[c] -= 1
            if waiting[c] == 0:
                order.append(c)
    if len(order) != n:
        raise ValueError("the connections form a cycle")
    height = [0] * n
    for m in reversed(order):
        for c in kids[m]:
            height[m] = max(height[m], height[c] + 1)
    down = []
    for d in range(max(depth, default=-1) + 1):
        ms = np.array([m for m in order if depth[m] == d], dtype=np.intp)
        slots = np.full((ms.size, 3), n * L, dtype=np.intp)
        for k, m in enumerate(ms.tolist()):
            for j, e in enumerate(in_edges[m]):
                slots[k, j] = slot[e]
        down.append((ms, slots))
    by_height: list[list[int]] = [[] for _ in range(max(height, default=-1) + 1)]
    for m in range(n):
        by_height[height[m]].append(m)
    up = []
    for mods in by_height:
        edges = [e for m in mods for e in in_edges[m]]
        up.append((np.array(mods, dtype=np.intp), np.array(edges, dtype=np.intp)))
    multi = tuple(m for m in range(n) if parents[m] > 1)
    t, lt = np.clip(cs.tilt, 0.0, 1.0), np.clip(cs.light, 0.0, 1.0)
    plan = LoopPlan(
        n=n,
        E=E,
        e_parent=e_parent,
        e_leaf=e_leaf,
        e_child=e_child,
        slot=slot,
        in_edges=in_edges,
        parents=parents,
        down=tuple(down),
        up=tuple(up),
        multi=multi,
        multi_edges=tuple(in_edges[m] for m in multi),
        tip_S=np.asarray(tip_success(genome, constants.sigma, t, lt), dtype=float),
        factor=np.asarray(transfer_factor(genome, 0.5 * (t[:, 0] + t[:, 1]), 0.5 * (lt[:, 0] + lt[:, 1])), dtype=float),
        free=cs.leaf_edge < 0,
        R0=float(constants.R0),
    )
    cs._cache["loop_plan"] = (key, plan)
    return plan


@dataclass(slots=True)
class Flows:
    """K states of one structure, with the leading axis of the states.

    Attributes:
        V, R_out, S_leaf: ``(K, n, 2)`` vessel, resource sent and success at each leaf port.
        S_out: ``(K, E)`` success sent up each connection. S_m, R: ``(K, n)``.
    """

    V: np.ndarray
    R_out: np.ndarray
    S_leaf: np.ndarray
    S_out: np.ndarray
    S_m: np.ndarray
    R: np.ndarray

    def __len__(self) -> int:
        return int(self.V.shape[0])

    def take(self, rows: np.ndarray | list[int]) -> Flows:
        """Some of the states (copies)."""
        return Flows(*(np.array(getattr(self, f)[rows]) for f in ("V", "R_out", "S_leaf", "S_out", "S_m", "R")))


def _resource_down(plan: LoopPlan, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R top-down from vessels ``V (K, n, 2)``: each module's R and what it sends."""
    K, n = V.shape[0], plan.n
    R_ext = np.zeros((K, n * L + 1))  # R sent per flat leaf, and a constant 0
    R_out = R_ext[:, : n * L].reshape(K, n, L)
    R = np.zeros((K, n))
    for ms, slots in plan.down:
        r = R_ext[:, slots[:, 0]] + R_ext[:, slots[:, 1]] + R_ext[:, slots[:, 2]]
        r[:, plan.parents[ms] == 0] = plan.R0
        R[:, ms] = r
        a, b = resource_split(r, V[:, ms, 0], V[:, ms, 1])
        R_out[:, ms, 0], R_out[:, ms, 1] = a, b
    return R, R_out.copy()


def _success_up(
    plan: LoopPlan, send: Callable[[np.ndarray, np.ndarray], np.ndarray], K: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S bottom-up: ``send(S_m, edges)`` says what each connection sends up given its child's
    S; returns ``S_leaf (K, n, 2)``, ``S_m (K, n)`` and ``S_out (K, E)``."""
    n = plan.n
    S_leaf = np.empty((K, n, L))
    S_leaf[:] = plan.tip_S
    flat = S_leaf.reshape(K, n * L)
    S_m = np.zeros((K, n))
    S_out = np.zeros((K, plan.E))
    for ms, edges in plan.up:
        S_m[:, ms] = plan.factor[ms] * (S_leaf[:, ms, 0] + S_leaf[:, ms, 1])
        if edges.size:
            s = send(S_m, edges)
            S_out[:, edges] = s
            flat[:, plan.slot[edges]] = s
    return S_leaf, S_m, S_out


def flows_from_shares(plan: LoopPlan, genome: Genome, T: np.ndarray) -> Flows:
    """The passes of the module docstring for K sets of shares ``T (K, E)`` (each
    connection's part of its child's R): S bottom-up, ``V = S^β``, R top-down. A steady
    state when the shares come back (:func:`share_error`)."""
    K = T.shape[0]
    e_child = plan.e_child
    # a connection sends its child's S times its share (the success split, S_m R_p / R_m)
    S_leaf, S_m, S_out = _success_up(plan, lambda S, edges: S[:, e_child[edges]] * T[:, edges], K)
    V = vessel_target(genome.beta, S_leaf)
    R, R_out = _resource_down(plan, V)
    return Flows(V, R_out, S_leaf, S_out, S_m, R)


def flows_from_vessels(plan: LoopPlan, V: np.ndarray) -> Flows:
    """What vessels ``V (K, n, 2)`` carry: R top-down (the resource split), then S bottom-up
    split over several parents by the R each sends (the success split). A plant's vessels
    always come with these flows; iterating from them is a start "with running flows"."""
    R, R_out = _resource_down(plan, V)
    R_flat = R_out.reshape(V.shape[0], plan.n * L)
    e_child, slot, parents = plan.e_child, plan.slot, plan.parents

    def send(S: np.ndarray, edges: np.ndarray) -> np.ndarray:
        c = e_child[edges]
        return success_split(S[:, c], R_flat[:, slot[edges]], R[:, c], parents[c].astype(float))

    S_leaf, S_m, S_out = _success_up(plan, send, V.shape[0])
    return Flows(np.array(V, dtype=float), R_out, S_leaf, S_out, S_m, R)


def flows_from_sent(
    plan: LoopPlan, V: np.ndarray, R_out: np.ndarray, S_out: np.ndarray | None, known: np.ndarray | None
) -> Flows:
    """A plant's state as it reported it: vessels ``V`` and resource sent ``R_out`` as given,
    the success sent up as given where ``known (K, E)`` says so and, elsewhere, what the
    vessels and resource send (the success split, one pass up from the tips)."""
    K = V.shape[0]
    R_flat = np.asarray(R_out, dtype=float).reshape(K, plan.n * L)
    R = np.zeros((K, plan.n))
    np.add.at(R.T, plan.e_child, R_flat[:, plan.slot].T)
    R[:, plan.parents == 0] = plan.R0
    e_child, slot, parents = plan.e_child, plan.slot, plan.parents
    given = np.zeros((K, plan.E)) if S_out is None else np.asarray(S_out, dtype=float).reshape(K, plan.E)
    mask = np.zeros((K, plan.E), dtype=bool) if known is None else np.asarray(known, dtype=bool).reshape(K, plan.E)

    def send(S: np.ndarray, edges: np.ndarray) -> np.ndarray:
        c = e_child[edges]
        own = success_split(S[:, c], R_flat[:, slot[edges]], R[:, c], parents[c].astype(float))
        return np.where(mask[:, edges], given[:, edges], own)

    S_leaf, S_m, S_out_ = _success_up(plan, send, K)
    return Flows(np.array(V, dtype=float), np.array(R_out, dtype=float).reshape(K, plan.n, L), S_leaf, S_out_, S_m, R)


def shares_of(plan: LoopPlan, f: Flows) -> np.ndarray:
    """``(K, E)`` each connection's part of its child's R (equal parts when the child gets none)."""
    K = len(f)
    R_sent = f.R_out.reshape(K, plan.n * L)[:, plan.slot]
    Rc = f.R[:, plan.e_child]
    eq = np.broadcast_to(1.0 / plan.parents[plan.e_child], Rc.shape)
    return np.where(Rc > 0.0, R_sent / np.where(Rc > 0.0, Rc, 1.0), eq)


def pattern_shares(plan: LoopPlan, choices: np.ndarray) -> np.ndarray:
    """Shares ``(K, E)`` of K patterns: ``choices (K, len(multi))`` is, per module with several
    parents, which of its parent links carries its flow (0 = its parent port 1)."""
    K = choices.shape[0]
    T = np.ones((K, plan.E))
    for j, edges in enumerate(plan.multi_edges):
        e = np.asarray(edges, dtype=np.intp)
        T[:, e] = 0.0
        T[np.arange(K), e[choices[:, j]]] = 1.0
    return T


def all_patterns(plan: LoopPlan) -> np.ndarray:
    """Every pattern, ``(patterns, len(multi))`` (only for structures with few of them)."""
    sizes = [len(e) for e in plan.multi_edges]
    if not sizes:
        return np.zeros((1, 0), dtype=np.intp)
    grids = np.meshgrid(*[np.arange(k) for k in sizes], indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1).astype(np.intp)


def random_patterns(plan: LoopPlan, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` patterns drawn uniformly (each module's open link independently)."""
    sizes = np.array([len(e) for e in plan.multi_edges], dtype=np.int64)
    return (rng.random((count, sizes.size)) * sizes).astype(np.intp)


def equation_error(bp: BatchPlan, genome: Genome, f: Flows) -> np.ndarray:
    """Per state, how far one synchronous iteration moves it, relative to each value: the
    largest ``|new − old| / |old|`` over every V, R sent, S of a module and S sent (0 where
    both are 0). 0 up to rounding at a steady state the passes computed."""
    x = pack_state(bp, f.V, f.R_out, f.S_out)
    y = step_packed(bp, genome, x)
    d = np.abs(y - x)
    scale = np.maximum(np.abs(x), np.abs(y))
    rel = np.where(scale > 0.0, d / np.where(scale > 0.0, scale, 1.0), 0.0)
    out: np.ndarray = rel.max(axis=1, initial=0.0)
    return out


@dataclass(slots=True)
class FlowMasks:
    """Which parts of K states carry flow.

    Attributes:
        link: ``(K, E)`` the connection carries flow.
        alive: ``(K, n)`` the module carries flow (a root, or a parent link does).
        fed: ``(K, n)`` for a module with several parents, how many of its links carry flow.
    """

    link: np.ndarray
    alive: np.ndarray
    fed: np.ndarray

    def pattern_like(self, plan: LoopPlan) -> np.ndarray:
        """``(K,)`` every module with several parents that carries flow gets it through exactly
        one link: the flowing part is a forest (a pattern's state)."""
        if not plan.multi:
            return np.ones(self.alive.shape[0], dtype=bool)
        m = np.asarray(plan.multi, dtype=np.intp)
        out: np.ndarray = ((self.fed[:, m] == 1) | ~self.alive[:, m]).all(axis=1)
        return out


def flow_masks(plan: LoopPlan, f: Flows) -> FlowMasks:
    """Which connections and modules of K states carry flow (module docstring)."""
    K, n = len(f), plan.n
    R_flat = f.R_out.reshape(K, n * L)
    alive = np.zeros((K, n), dtype=bool)
    link = np.zeros((K, plan.E), dtype=bool)
    least = STARVED_SHARE * f.R
    for ms, _ in plan.down:  # depth by depth (every parent is higher up), parent port by port
        level = ms.tolist()
        roots = [m for m in level if not plan.in_edges[m]]
        if roots:
            alive[:, roots] = True
        for j in range(max(len(plan.in_edges[m]) for m in level)):
            mods = np.array([m for m in level if len(plan.in_edges[m]) > j], dtype=np.intp)
            edges = np.array([plan.in_edges[m][j] for m in mods.tolist()], dtype=np.intp)
            p = plan.e_parent[edges]
            r = R_flat[:, plan.slot[edges]]
            through = alive[:, p] & (r > least[:, p]) & (r > least[:, mods])
            link[:, edges] = through
            alive[:, mods] = through if j == 0 else alive[:, mods] | through
    fed = np.zeros((K, n), dtype=np.int64)
    np.add.at(fed.T, plan.e_child, link.T)
    return FlowMasks(link, alive, fed)


def signature(plan: LoopPlan, f: Flows, masks: FlowMasks) -> np.ndarray:
    """``(K, n + links into modules with several parents)``: each module's split
    ``V_1 / (V_1 + V_2)`` (half when both are 0) and each such link's part of its child's R,
    NaN where the module carries no flow (there it is no difference)."""
    V = f.V
    tot = V[:, :, 0] + V[:, :, 1]
    F = np.where(tot > 0.0, V[:, :, 0] / np.where(tot > 0.0, tot, 1.0), 0.5)
    F[~masks.alive] = np.nan
    if not plan.multi:
        return F
    edges = np.array([e for es in plan.multi_edges for e in es], dtype=np.intp)
    G = shares_of(plan, f)[:, edges]
    G[~masks.alive[:, plan.e_child[edges]]] = np.nan
    return np.concatenate([F, G], axis=1)


def same_state(a: np.ndarray, b: np.ndarray) -> bool:
    """Two signatures are one state: the same modules carry flow, and their shares agree
    within :data:`SAME_STATE`."""
    na, nb = np.isnan(a), np.isnan(b)
    if not np.array_equal(na, nb):
        return False
    return bool(np.abs(a[~na] - b[~na]).max(initial=0.0) <= SAME_STATE)


def flowing_variables(bp: BatchPlan, plan: LoopPlan, masks: FlowMasks, k: int) -> np.ndarray:
    """Which entries of the packed state (:func:`~vmcbraid.model.iterate.pack_state`) of state
    ``k`` belong to the flowing part: the V and R sent of every leaf port of a module that
    carries flow whose port is free or whose link carries flow, the S of every module that
    carries flow and sends it to one parent, the S on every flowing link into a module with
    several parents."""
    n = plan.n
    port = np.zeros((n, L), dtype=bool)
    alive = masks.alive[k]
    port[alive] = plan.free[alive]
    occupied = ~plan.free
    link_at = np.zeros((n, L), dtype=bool)
    link_at[plan.e_parent, plan.e_leaf] = masks.link[k]
    port |= occupied & link_at
    single_child = bp.single_child
    return np.concatenate(
        [
            port.ravel(),
            port.ravel(),
            alive[single_child] & masks.link[k, bp.single_edges],
            masks.link[k, bp.split_edges],
        ]
    )


def spectral_radius(bp: BatchPlan, genome: Genome, f: Flows, k: int, flowing: np.ndarray) -> float:
    """The largest modulus of an eigenvalue of one synchronous iteration, linearised at state
    ``k`` on its flowing variables (finite differences, each variable pushed by 10⁻⁷ of itself;
    the push scales out of the eigenvalues)."""
    x = pack_state(bp, f.V[k : k + 1], f.R_out[k : k + 1], f.S_out[k : k + 1])[0]
    idx = np.flatnonzero(flowing)
    if idx.size == 0:
        return 0.0
    h = 1e-7 * np.where(x[idx] != 0.0, np.abs(x[idx]), 1e-12)
    X = np.repeat(x[None], idx.size + 1, axis=0)
    X[np.arange(1, idx.size + 1), idx] += h
    Y = step_packed(bp, genome, X)
    J = (Y[1:, idx] - Y[0, idx]).T / h  # J[i, j]: change of variable i per unit of variable j
    scale = np.where(x[idx] != 0.0, np.abs(x[idx]), 1.0)
    J = J * scale[None, :] / scale[:, None]  # the same eigenvalues, better conditioned
    if not np.isfinite(J).all():
        return float("inf")
    return float(np.abs(np.linalg.eigvals(J)).max(initial=0.0))


def iter_pattern_chunks(plan: LoopPlan, limit: int, chunk: int) -> Iterator[np.ndarray]:
    """Every pattern in chunks of at most ``chunk`` (when there are at most ``limit``)."""
    everything = all_patterns(plan)[:limit]
    for a in range(0, everything.shape[0], chunk):
        yield everything[a : a + chunk]


__all__ = [
    "JACOBIAN_LIMIT",
    "SAME_STATE",
    "STABLE_MARGIN",
    "STARVED_SHARE",
    "FlowMasks",
    "Flows",
    "LoopPlan",
    "all_patterns",
    "equation_error",
    "flow_masks",
    "flowing_variables",
    "flows_from_sent",
    "flows_from_shares",
    "flows_from_vessels",
    "loop_plan",
    "pattern_shares",
    "random_patterns",
    "same_state",
    "shares_of",
    "signature",
    "spectral_radius",
]
