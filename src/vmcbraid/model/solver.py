"""Reference solver: synchronous iteration of a whole structure until convergence.

Every module updates at once from what its neighbours sent in the previous iteration
(Jacobi style): R from parents, S from children. Two engines compute the same numbers:

* ``"vector"`` — numpy array operations over all modules and connections per
  iteration (no Python loop over modules); made for trees of a million modules.
* ``"step"`` — a straightforward loop that calls :func:`vmcbraid.model.vmc.step` per
  module, as the Pi runtime does; the oracle for the vector engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .advisor import LeafRank, rank_free_leaves
from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, Structure
from .vmc import ModuleState, StepInputs, step, tip_success, transfer_factor, vessel_update

Engine = Literal["vector", "step"]


@dataclass(slots=True)
class CompiledStructure:
    """A structure as index arrays.

    Attributes:
        ids: module ids, index = module number.
        e_parent, e_leaf, e_child: per connection, the parent module, its leaf (0 or 1)
            and the child module.
        leaf_edge: ``(n, 2)`` connection index at each leaf port, ``-1`` when free.
        in_edges: per module, its connections in parent-port order.
        tilt, light: ``(n, 2)`` leaf sensor values.
    """

    ids: list[str]
    e_parent: np.ndarray
    e_leaf: np.ndarray
    e_child: np.ndarray
    leaf_edge: np.ndarray
    tilt: np.ndarray
    light: np.ndarray
    in_edges: list[list[int]] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.ids)

    def is_forest(self) -> bool:
        """True when no module has more than one parent."""
        return self.e_child.size == 0 or int(np.bincount(self.e_child).max()) <= 1

    @classmethod
    def from_structure(cls, st: Structure) -> "CompiledStructure":
        ids = st.ids
        index = {m: i for i, m in enumerate(ids)}
        ep, el, ec = [], [], []
        in_edges: list[list[int]] = [[] for _ in ids]
        leaf_edge = np.full((len(ids), LEAVES_PER_MODULE), -1, dtype=np.int64)
        for m in st:
            for port in m.parents:
                e = len(ep)
                ep.append(index[port.module])
                el.append(port.leaf - 1)
                ec.append(index[m.id])
                in_edges[index[m.id]].append(e)
                leaf_edge[index[port.module], port.leaf - 1] = e
        return cls(
            ids=ids,
            e_parent=np.asarray(ep, dtype=np.int64),
            e_leaf=np.asarray(el, dtype=np.int64),
            e_child=np.asarray(ec, dtype=np.int64),
            leaf_edge=leaf_edge,
            tilt=np.asarray([m.tilt for m in st], dtype=float).reshape(-1, LEAVES_PER_MODULE),
            light=np.asarray([m.light for m in st], dtype=float).reshape(-1, LEAVES_PER_MODULE),
            in_edges=in_edges,
        )

    @classmethod
    def random_tree(cls, n: int, rng: np.random.Generator) -> "CompiledStructure":
        """A random tree of ``n`` modules grown by attaching each new module to a uniformly
        chosen free leaf port of the modules before it; random sensors. Built in arrays,
        for benchmarks and large studies."""
        leaf_edge = np.full((n, LEAVES_PER_MODULE), -1, dtype=np.int64)
        free = [0, 1]  # flat leaf-port numbers: module*2 + leaf
        ep = np.empty(n - 1, dtype=np.int64)
        el = np.empty(n - 1, dtype=np.int64)
        picks = rng.random(n - 1)
        for child in range(1, n):
            k = int(picks[child - 1] * len(free))
            port = free[k]
            free[k] = free[-1]
            free.pop()
            free.extend((2 * child, 2 * child + 1))
            ep[child - 1], el[child - 1] = divmod(port, 2)
        ec = np.arange(1, n, dtype=np.int64)
        leaf_edge[ep, el] = np.arange(n - 1)
        in_edges = [[]] + [[e] for e in range(n - 1)]
        return cls(
            ids=[f"M{i}" for i in range(n)],
            e_parent=ep,
            e_leaf=el,
            e_child=ec,
            leaf_edge=leaf_edge,
            tilt=rng.random((n, LEAVES_PER_MODULE)),
            light=rng.random((n, LEAVES_PER_MODULE)),
            in_edges=in_edges,
        )


@dataclass(slots=True)
class ArraySolution:
    """The solver's raw result.

    Attributes:
        V, R_out: ``(n, 2)`` vessel and resource sent per leaf port.
        S_leaf: ``(n, 2)`` success at each leaf port.
        R: ``(n,)`` resource of each module. S_m: ``(n,)`` success of each module.
        S_out: per connection, success sent from child to parent.
        iterations: iterations run. converged: residual <= tolerance.
        residual: the last iteration's largest change of V, R_out or S_out.
    """

    V: np.ndarray
    R_out: np.ndarray
    S_leaf: np.ndarray
    R: np.ndarray
    S_m: np.ndarray
    S_out: np.ndarray
    iterations: int
    converged: bool
    residual: float
    tolerance: float


@dataclass(slots=True)
class Solution:
    """The solver's result keyed by module and port names.

    Attributes:
        S: success of each module. R: resource of each module.
        V, R_port: vessel and resource per leaf port (``RPN1-1``).
        free_leaf_R: resource at each free leaf port.
        ranking: free leaves from most to least R with their shares.
        suggestion: the first of ``ranking`` (or None).
    """

    S: dict[str, float]
    R: dict[str, float]
    V: dict[str, float]
    R_port: dict[str, float]
    free_leaf_R: dict[str, float]
    ranking: list[LeafRank]
    iterations: int
    converged: bool
    residual: float
    tolerance: float

    @property
    def suggestion(self) -> LeafRank | None:
        return self.ranking[0] if self.ranking else None

    def to_json(self) -> dict[str, Any]:
        """The documented JSON object of ``vmcbraid solve --json`` (docs/model.md)."""
        sug = self.suggestion
        return {
            "format": "vmcbraid.solution",
            "version": 1,
            "free_leaf_R": self.free_leaf_R,
            "shares": {r.port: r.share for r in self.ranking},
            "ranking": [r.port for r in self.ranking],
            "suggestion": None if sug is None else {"port": sug.port, "R": sug.R, "share": sug.share},
            "V": self.V,
            "R": self.R_port,
            "S": self.S,
            "R_module": self.R,
            "iterations": self.iterations,
            "converged": self.converged,
            "residual": self.residual,
            "tolerance": self.tolerance,
        }


def solve_arrays(
    cs: CompiledStructure,
    genome: Genome,
    constants: RunConstants,
    *,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    engine: Engine = "vector",
) -> ArraySolution:
    """Iterate synchronously from V = V0 (and nothing sent yet) until the largest change
    of V, R_out and S_out in one iteration is at most ``tolerance``, or ``max_iterations``."""
    if engine == "vector":
        if cs.is_forest():
            return _solve_vector_forest(cs, genome, constants, tolerance, max_iterations)
        return _solve_vector(cs, genome, constants, tolerance, max_iterations)
    if engine == "step":
        return _solve_step(cs, genome, constants, tolerance, max_iterations)
    raise ValueError(f"unknown engine {engine!r}; expected 'vector' or 'step'")


def solve(
    structure: Structure,
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    engine: Engine = "vector",
) -> Solution:
    """Solve a structure and name the results by module and port (see :class:`Solution`)."""
    if constants is None:
        constants = RunConstants()
    cs = CompiledStructure.from_structure(structure)
    a = solve_arrays(cs, genome, constants, tolerance=tolerance, max_iterations=max_iterations, engine=engine)
    V: dict[str, float] = {}
    R_port: dict[str, float] = {}
    free: dict[str, float] = {}
    for i, m in enumerate(cs.ids):
        for leaf in range(LEAVES_PER_MODULE):
            name = f"{m}-{leaf + 1}"
            V[name] = float(a.V[i, leaf])
            R_port[name] = float(a.R_out[i, leaf])
            if cs.leaf_edge[i, leaf] < 0:
                free[name] = float(a.R_out[i, leaf])
    return Solution(
        S={m: float(a.S_m[i]) for i, m in enumerate(cs.ids)},
        R={m: float(a.R[i]) for i, m in enumerate(cs.ids)},
        V=V,
        R_port=R_port,
        free_leaf_R=free,
        ranking=rank_free_leaves(free),
        iterations=a.iterations,
        converged=a.converged,
        residual=a.residual,
        tolerance=tolerance,
    )


def _solve_vector(cs: CompiledStructure, g: Genome, c: RunConstants, tol: float, max_it: int) -> ArraySolution:
    n = cs.n
    free = cs.leaf_edge < 0
    child_edge = np.where(free, 0, cs.leaf_edge)
    tip_S = tip_success(g, c.sigma, np.clip(cs.tilt, 0, 1), np.clip(cs.light, 0, 1))
    factor = transfer_factor(g, np.clip(cs.tilt, 0, 1).mean(axis=1), np.clip(cs.light, 0, 1).mean(axis=1))
    n_par = np.bincount(cs.e_child, minlength=n)
    generated = n_par == 0
    par_of_edge = n_par[cs.e_child]
    has_edges = cs.e_child.size > 0
    flat_in = cs.e_parent * LEAVES_PER_MODULE + cs.e_leaf

    V = np.full((n, LEAVES_PER_MODULE), c.V0, dtype=float)
    R_out = np.zeros((n, LEAVES_PER_MODULE))
    S_out = np.zeros(cs.e_child.size)
    residual = np.inf
    it = 0
    S = tip_S.copy()
    R = np.zeros(n)
    S_m = np.zeros(n)
    while it < max_it:
        it += 1
        # 1. R in (from what parents sent last iteration)
        R_in = R_out.ravel()[flat_in]
        R = np.bincount(cs.e_child, weights=R_in, minlength=n) if has_edges else np.zeros(n)
        R[generated] = c.R0
        # 2. S in
        S = np.where(free, tip_S, S_out[child_edge]) if has_edges else tip_S
        # 3. vessels
        V_new = vessel_update(g, V, S)
        # 4. R out
        total = V_new.sum(axis=1)
        safe = np.where(total > 0, total, 1.0)
        R_new = np.where((total > 0)[:, None], V_new * (R / safe)[:, None], (R / LEAVES_PER_MODULE)[:, None])
        # 5. S out
        S_m_new = factor * S.sum(axis=1)
        if has_edges:
            R_child = R[cs.e_child]
            S_child_m = S_m_new[cs.e_child]
            S_out_new = np.where(
                R_child > 0, S_child_m * R_in / np.where(R_child > 0, R_child, 1.0), S_child_m / par_of_edge
            )
            residual = max(
                np.abs(V_new - V).max(),
                np.abs(R_new - R_out).max(),
                np.abs(S_m_new - S_m).max(),
                np.abs(S_out_new - S_out).max(),
            )
            S_out = S_out_new
        else:
            residual = max(np.abs(V_new - V).max(), np.abs(R_new - R_out).max(), np.abs(S_m_new - S_m).max())
        V, R_out, S_m = V_new, R_new, S_m_new
        if residual <= tol:
            break
    return ArraySolution(V, R_out, S, R, S_m, S_out, it, bool(residual <= tol), float(residual), tol)


def _breadth_first(cs: CompiledStructure) -> np.ndarray:
    """Module numbers of a forest in breadth-first order (level by level, vectorised)."""
    child = np.full((cs.n, LEAVES_PER_MODULE), -1, dtype=np.int64)
    child[cs.e_parent, cs.e_leaf] = cs.e_child
    has_parent = np.zeros(cs.n, dtype=bool)
    has_parent[cs.e_child] = True
    frontier = np.flatnonzero(~has_parent)
    levels = [frontier]
    while frontier.size:
        kids = child[frontier].ravel()
        frontier = kids[kids >= 0]
        levels.append(frontier)
    return np.concatenate(levels)


def _solve_vector_forest(cs: CompiledStructure, g: Genome, c: RunConstants, tol: float, max_it: int) -> ArraySolution:
    """The vector engine when every module has at most one parent.

    Then R of a module is what its one parent sent, and S sent up equals the module's S:
    each iteration is two gathers and a few elementwise operations on preallocated arrays.
    Modules are renumbered breadth-first so that the gathers read memory nearly in order.
    """
    n = cs.n
    L = LEAVES_PER_MODULE
    perm = _breadth_first(cs)  # new number -> old number
    inv = np.empty(n, dtype=np.int64)
    inv[perm] = np.arange(n)
    e_parent, e_child = inv[cs.e_parent], inv[cs.e_child]
    # R of module m is read from slot src[m] of [R_out (flat) ..., R0]
    src = np.full(n, n * L, dtype=np.intp)
    src[e_child] = e_parent * L + cs.e_leaf
    R_ext = np.zeros(n * L + 1)
    R_ext[n * L] = c.R0
    R_out = R_ext[: n * L].reshape(n, L)  # a view: writing R_out updates R_ext
    # S at leaf port k is read from slot pidx[k] of [S_m ..., tip S (flat) ...]
    tilt, light = np.clip(cs.tilt[perm], 0, 1), np.clip(cs.light[perm], 0, 1)
    S_ext = np.empty(n + n * L)
    S_ext[n:] = tip_success(g, c.sigma, tilt, light).ravel()
    S_ext[:n] = 0.0
    S_m = S_ext[:n]  # a view
    pidx = np.arange(n, n + n * L, dtype=np.intp).reshape(n, L)
    pidx[e_parent, cs.e_leaf] = e_child
    pidx = pidx.ravel()
    factor = transfer_factor(g, tilt.mean(axis=1), light.mean(axis=1))

    V = np.full((n, L), c.V0, dtype=float)
    V_new = np.empty_like(V)
    S = np.empty((n, L))
    R = np.empty(n)
    R_new = np.empty_like(V)
    total = np.empty(n)
    S_m_new = np.empty(n)
    diff2 = np.empty_like(V)
    diff1 = np.empty(n)
    residual = np.inf
    it = 0
    while it < max_it:
        it += 1
        np.take(R_ext, src, out=R)  # 1. R in
        np.take(S_ext, pidx, out=S.ravel())  # 2. S in
        vessel_update(g, V, S, out=V_new)  # 3. vessels
        np.add(V_new[:, 0], V_new[:, 1], out=total)  # 4. R out
        pos = total > 0
        if pos.all():
            np.divide(R, total, out=total)
            np.multiply(V_new, total[:, None], out=R_new)
        else:
            np.multiply(V_new, (R / np.where(pos, total, 1.0))[:, None], out=R_new)
            R_new[~pos] = (R[~pos] / L)[:, None]
        np.add(S[:, 0], S[:, 1], out=S_m_new)  # 5. S out
        S_m_new *= factor
        residual = 0.0
        for new, old, d in ((V_new, V, diff2), (R_new, R_out, diff2), (S_m_new, S_m, diff1)):
            np.subtract(new, old, out=d)
            np.abs(d, out=d)
            residual = max(residual, float(d.max()))
        V, V_new = V_new, V
        R_out[...] = R_new
        S_m[...] = S_m_new
        if residual <= tol:
            break
    return ArraySolution(
        V=V[inv],
        R_out=R_out[inv],
        S_leaf=S[inv],
        R=R[inv],
        S_m=S_m[inv],
        S_out=S_m[e_child],
        iterations=it,
        converged=bool(residual <= tol),
        residual=float(residual),
        tolerance=tol,
    )


def _solve_step(cs: CompiledStructure, g: Genome, c: RunConstants, tol: float, max_it: int) -> ArraySolution:
    n = cs.n
    e_parent = cs.e_parent.tolist()
    e_leaf = cs.e_leaf.tolist()
    leaf_edge = cs.leaf_edge.tolist()
    tilt = cs.tilt.tolist()
    light = cs.light.tolist()
    in_edges = cs.in_edges
    states = [ModuleState.initial(c)] * n
    R_out = [(0.0, 0.0)] * n
    S_out = [0.0] * len(e_parent)
    outs: list[Any] = [None] * n
    S_m = [0.0] * n
    residual = float("inf")
    it = 0
    while it < max_it:
        it += 1
        new_states = [None] * n
        new_R_out = [None] * n
        new_S_out = [0.0] * len(e_parent)
        residual = 0.0
        for m in range(n):
            inputs = StepInputs(
                R_in=[R_out[e_parent[e]][e_leaf[e]] for e in in_edges[m]],
                S_child=[None if e < 0 else S_out[e] for e in leaf_edge[m]],
                tilt=tilt[m],
                light=light[m],
            )
            st, out = step(g, c, states[m], inputs)
            new_states[m] = st
            new_R_out[m] = out.R_out
            outs[m] = out
            residual = max(residual, abs(out.S_m - S_m[m]))
            S_m[m] = out.S_m
            for k, e in enumerate(in_edges[m]):
                new_S_out[e] = out.S_out[k]
                residual = max(residual, abs(out.S_out[k] - S_out[e]))
            for i in range(LEAVES_PER_MODULE):
                residual = max(residual, abs(st.V[i] - states[m].V[i]), abs(out.R_out[i] - R_out[m][i]))
        states, R_out, S_out = new_states, new_R_out, new_S_out  # type: ignore[assignment]
        if residual <= tol:
            break
    return ArraySolution(
        V=np.array([s.V for s in states], dtype=float).reshape(n, LEAVES_PER_MODULE),
        R_out=np.array(R_out, dtype=float).reshape(n, LEAVES_PER_MODULE),
        S_leaf=np.array([o.S for o in outs], dtype=float).reshape(n, LEAVES_PER_MODULE),
        R=np.array([o.R for o in outs], dtype=float),
        S_m=np.array([o.S_m for o in outs], dtype=float),
        S_out=np.array(S_out, dtype=float),
        iterations=it,
        converged=residual <= tol,
        residual=float(residual),
        tolerance=tol,
    )
