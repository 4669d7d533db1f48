"""Reference solver: the steady state of a whole structure.

Engines:

* ``"exact"`` — forests only: S in one bottom-up pass, ``V = S^β``, R in one top-down pass
  (:mod:`vmcbraid.model.tree`); no iteration. The default for forests.
* ``"vector"`` — synchronous iteration (every module updates at once from what its
  neighbours sent in the previous iteration, Jacobi style) as numpy array operations over
  all modules and connections (:mod:`vmcbraid.model.iterate`); the default for
  structures with several parents, and the engine for transients.
* ``"step"`` — the same iteration as a plain loop calling :func:`vmcbraid.model.vmc.step`
  per module, as the Pi runtime does; the oracle for the vector engine.

Several steady states, cycles and starts from a plant's vessels: :mod:`vmcbraid.model.multistart`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .advisor import LeafRank, natural_key
from .genome import Genome, RunConstants
from .iterate import BatchPlan, CycleRecord, iterate, settled
from .structure import LEAVES_PER_MODULE, Structure
from .tree import TreePlan, exact_tree
from .vmc import ModuleState, StepInputs, resource_split, step, tip_success, transfer_factor, vessel_update

Engine = Literal["auto", "exact", "vector", "step"]
ENGINES = ("auto", "exact", "vector", "step")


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
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n(self) -> int:
        return len(self.ids)

    def is_forest(self) -> bool:
        """True when no module has more than one parent."""
        if "forest" not in self._cache:
            self._cache["forest"] = self.e_child.size == 0 or int(np.bincount(self.e_child).max()) <= 1
        return bool(self._cache["forest"])

    def tree_plan(self) -> TreePlan:
        """The breadth-first plan of the exact engine (built once, then reused).

        Raises :class:`~vmcbraid.model.tree.NotAForestError` when a module has several parents.
        """
        plan = self._cache.get("tree_plan")
        if plan is None:
            plan = self._cache["tree_plan"] = TreePlan.build(self.e_parent, self.e_leaf, self.e_child, self.n)
        return plan

    def batch_plan(self, genome: Genome, constants: RunConstants) -> BatchPlan:
        """Index arrays of the iterative engine for this genome and these constants (cached)."""
        key = (genome, constants.sigma, constants.R0)
        cached = self._cache.get("batch_plan")
        if cached is not None and cached[0] == key:
            plan: BatchPlan = cached[1]
            return plan
        bp = BatchPlan.build(
            self.e_parent,
            self.e_leaf,
            self.e_child,
            self.leaf_edge,
            self.in_edges,
            self.tilt,
            self.light,
            genome,
            constants,
        )
        self._cache["batch_plan"] = (key, bp)
        return bp

    def port_names(self) -> list[str]:
        """Names of the leaf ports in flat slot order (``module*2 + leaf``)."""
        names = self._cache.get("port_names")
        if names is None:
            names = self._cache["port_names"] = [
                f"{m}-{leaf + 1}" for m in self.ids for leaf in range(LEAVES_PER_MODULE)
            ]
        return names

    def free_slots(self) -> np.ndarray:
        """Flat slots of the free leaf ports, in natural order of their names (RPN2-1 before RPN10-1)."""
        slots = self._cache.get("free_slots")
        if slots is None:
            names = self.port_names()
            free = np.flatnonzero(self.leaf_edge.ravel() < 0)
            slots = np.array(sorted(free.tolist(), key=lambda k: natural_key(names[k])), dtype=np.intp)
            self._cache["free_slots"] = slots
        return slots

    def multi_parent(self) -> list[int]:
        """Modules with more than one parent, in module order."""
        if self.e_child.size == 0:
            return []
        return np.flatnonzero(np.bincount(self.e_child, minlength=self.n) > 1).tolist()

    @classmethod
    def from_structure(cls, st: Structure) -> CompiledStructure:
        ids = st.ids
        index = {m: i for i, m in enumerate(ids)}
        ep: list[int] = []
        el: list[int] = []
        ec: list[int] = []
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
    def random_tree(cls, n: int, rng: np.random.Generator) -> CompiledStructure:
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
        in_edges: list[list[int]] = [[]] + [[e] for e in range(n - 1)]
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

    def breadth_first(self) -> CompiledStructure:
        """The same forest with its modules numbered breadth-first (roots, then level by
        level): the exact engine then reads and writes its arrays in order, without
        renumbering (which costs a random-access gather per array on large structures)."""
        perm = self.tree_plan().perm
        inv = np.empty(self.n, dtype=np.int64)
        inv[perm] = np.arange(self.n)
        return CompiledStructure(
            ids=[self.ids[i] for i in perm.tolist()],
            e_parent=inv[self.e_parent],
            e_leaf=self.e_leaf.copy(),
            e_child=inv[self.e_child],
            leaf_edge=self.leaf_edge[perm],
            tilt=self.tilt[perm],
            light=self.light[perm],
            in_edges=[self.in_edges[i] for i in perm.tolist()],
        )

    @classmethod
    def random_braided(cls, n: int, rng: np.random.Generator, several: float = 0.05) -> CompiledStructure:
        """Like :meth:`random_tree`, but each new module is also plugged into one or two more
        free leaf ports (of the modules before it) with probability ``several``: a structure
        with loops, for benchmarks and studies of several parents."""
        free = [0, 1]
        ep: list[int] = []
        el: list[int] = []
        ec: list[int] = []
        in_edges: list[list[int]] = [[]]
        picks = rng.random((n, 4))
        for child in range(1, n):
            k_par = 1
            if picks[child, 0] < several and len(free) >= 2:
                k_par = 2 if picks[child, 1] < 0.7 or len(free) < 3 else 3
            mine = []
            for j in range(k_par):
                k = int(picks[child, 2 + min(j, 1)] * len(free)) if j < 2 else int(rng.random() * len(free))
                port = free[k]
                free[k] = free[-1]
                free.pop()
                mine.append(len(ep))
                p_, l_ = divmod(port, 2)
                ep.append(p_)
                el.append(l_)
                ec.append(child)
            in_edges.append(mine)
            free.extend((2 * child, 2 * child + 1))
        e_parent = np.asarray(ep, dtype=np.int64)
        e_leaf = np.asarray(el, dtype=np.int64)
        leaf_edge = np.full((n, LEAVES_PER_MODULE), -1, dtype=np.int64)
        leaf_edge[e_parent, e_leaf] = np.arange(len(ep))
        return cls(
            ids=[f"M{i}" for i in range(n)],
            e_parent=e_parent,
            e_leaf=e_leaf,
            e_child=np.asarray(ec, dtype=np.int64),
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
class Cycle:
    """An iteration that does not settle: what the free-leaf R do over its cycle.

    Attributes:
        period: iterations per cycle; None when no period was found (the iteration kept
            moving until ``max_iterations``; the figures are then over ``iterations`` more).
        iterations: iterations the figures are taken over.
        R_range: ``port -> (min, max)`` of R at every free leaf over those iterations.
        rank_changes: free leaves whose place in the ranking changes over the cycle.
        leaders: free leaves that rank first at some iteration of the cycle.
        amplitude: the largest change of any value in one iteration during the cycle.
    """

    period: int | None
    iterations: int
    R_range: dict[str, tuple[float, float]]
    rank_changes: list[str]
    leaders: list[str]
    amplitude: float

    @classmethod
    def from_record(cls, rec: CycleRecord, free_ports: list[str]) -> Cycle:
        return cls(
            period=rec.period,
            iterations=rec.iterations,
            R_range={p: (float(rec.R_min[i]), float(rec.R_max[i])) for i, p in enumerate(free_ports)},
            rank_changes=[p for i, p in enumerate(free_ports) if rec.pos_min[i] != rec.pos_max[i]],
            leaders=[free_ports[i] for i in rec.leaders],
            amplitude=float(rec.amplitude),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "period": self.period,
            "iterations": self.iterations,
            "R_range": {p: [lo, hi] for p, (lo, hi) in self.R_range.items()},
            "rank_changes": self.rank_changes,
            "leaders": self.leaders,
            "amplitude": self.amplitude,
        }


@dataclass(slots=True)
class Solution:
    """The solver's result keyed by module and port names.

    Attributes:
        S: success of each module. R: resource of each module.
        V, R_port: vessel and resource per leaf port (``RPN1-1``).
        free_leaf_R: resource at each free leaf port.
        ranking: free leaves from most to least R with their shares.
        suggestion: the first of ``ranking`` (or None).
        iterations: iterations run (0 for the exact engine). converged: a steady state
            was reached (always True for the exact engine). residual: the last iteration's
            largest change (0 for the exact engine). tolerance: the stopping tolerance.
        engine: ``"exact"``, ``"vector"`` or ``"step"``.
        cycle: when the iteration did not settle and cycles were looked for, what it does.
        arrays: the same numbers as arrays in the compiled structure's module order.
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
    engine: str = "vector"
    cycle: Cycle | None = None
    arrays: ArraySolution | None = field(default=None, repr=False, compare=False)

    @property
    def suggestion(self) -> LeafRank | None:
        return self.ranking[0] if self.ranking else None

    def to_json(self) -> dict[str, Any]:
        """One steady state as in ``vmcbraid solve --json`` (docs/model.md).

        When the iteration did not settle, ``suggestion`` is null: the other values are
        those of the last iteration, not a steady state.
        """
        sug = self.suggestion if self.converged else None
        return {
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
            "engine": self.engine,
            "cycle": None if self.cycle is None else self.cycle.to_json(),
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
    """The steady state as arrays.

    ``"vector"`` (the default here) and ``"step"`` iterate synchronously from V = V0 (and
    nothing sent yet) until the largest change of V, R_out and S_out in one iteration is at
    most ``tolerance``, or ``max_iterations``: use them for transients. ``"exact"`` solves a
    forest in two passes (``iterations`` 0); ``"auto"`` is ``"exact"`` on forests and
    ``"vector"`` otherwise.
    """
    if engine == "auto":
        engine = "exact" if cs.is_forest() else "vector"
    if engine == "exact":
        return _solve_exact(cs, genome, constants, cs.tilt, cs.light, tolerance)
    if engine == "vector":
        if cs.is_forest():
            return _solve_vector_forest(cs, genome, constants, tolerance, max_iterations)
        return _solve_vector(cs, genome, constants, tolerance, max_iterations)
    if engine == "step":
        return _solve_step(cs, genome, constants, tolerance, max_iterations)
    raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")


def solve(
    structure: Structure | CompiledStructure,
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    engine: Engine = "auto",
) -> Solution:
    """The steady state reached from V = V0, named by module and port (see :class:`Solution`).

    ``engine="auto"`` (default): the exact two-pass engine on forests, where the steady
    state is unique; synchronous iteration (``"vector"``) from V0 with cycle detection
    otherwise. With several parents there can be several stable steady states: this
    returns the one reached from V0 only; :func:`vmcbraid.model.steady_states` finds them all.
    """
    if constants is None:
        constants = RunConstants()
    cs = structure if isinstance(structure, CompiledStructure) else CompiledStructure.from_structure(structure)
    if engine == "auto":
        engine = "exact" if cs.is_forest() else "vector"
    if engine == "vector" and not cs.is_forest():
        bp = cs.batch_plan(genome, constants)
        V = np.full((1, cs.n, LEAVES_PER_MODULE), constants.V0)
        b = iterate(
            bp,
            genome,
            V,
            tolerance=tolerance,
            max_iterations=max_iterations,
            free_slots=cs.free_slots(),
            share_tolerance=tolerance,
        )
        a = _row(b, 0, tolerance)
        rec = b.cycles[0]
        cycle = None if rec is None else Cycle.from_record(rec, [cs.port_names()[k] for k in cs.free_slots()])
        return named_solution(cs, a, engine="vector", cycle=cycle)
    a = solve_arrays(cs, genome, constants, tolerance=tolerance, max_iterations=max_iterations, engine=engine)
    return named_solution(cs, a, engine=engine)


def steady_state(
    structure: Structure | CompiledStructure,
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    tilt: np.ndarray | None = None,
    light: np.ndarray | None = None,
) -> Solution:
    """The exact steady state of a forest (trees, or several trees), in two passes.

    Args:
        structure: a :class:`Structure`, or a :class:`CompiledStructure` compiled once and
            reused (its breadth-first plan is cached on it, so repeated calls on the same
            compiled structure cost two vectorised passes and building the result).
        genome, constants: as for :func:`solve` (default: the paper's genome, R0 = 1, σ = 1).
        tilt, light: ``(n, 2)`` leaf sensor values (φ, λ) in the compiled structure's
            module order, instead of those stored in the structure (e.g. from a simulated
            world at every call).

    Returns:
        A :class:`Solution` with ``engine="exact"``, ``iterations=0``, ``converged=True``:
        ``free_leaf_R``, ``ranking`` (and ``suggestion``), V, R, S per port and module, and
        the same as arrays in ``Solution.arrays``.

    Raises:
        NotAForestError: a module has several parents (then the steady state need not be
            unique: use :func:`vmcbraid.model.steady_states`).
    """
    if constants is None:
        constants = RunConstants()
    cs = structure if isinstance(structure, CompiledStructure) else CompiledStructure.from_structure(structure)
    t = cs.tilt if tilt is None else _sensor_array(tilt, cs.n, "tilt")
    lt = cs.light if light is None else _sensor_array(light, cs.n, "light")
    return named_solution(cs, _solve_exact(cs, genome, constants, t, lt, 0.0), engine="exact")


def _sensor_array(x: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n, LEAVES_PER_MODULE):
        raise ValueError(f"{what}: expected an array of shape ({n}, {LEAVES_PER_MODULE}), found {a.shape}")
    return a


def _solve_exact(
    cs: CompiledStructure, g: Genome, c: RunConstants, tilt: np.ndarray, light: np.ndarray, tol: float
) -> ArraySolution:
    t = exact_tree(cs.tree_plan(), g, c, tilt, light)
    return ArraySolution(t.V, t.R_out, t.S_leaf, t.R, t.S_m, t.S_out, 0, True, 0.0, tol)


def named_solution(
    cs: CompiledStructure, a: ArraySolution, *, engine: str = "vector", cycle: Cycle | None = None
) -> Solution:
    """Name an :class:`ArraySolution` by module and port."""
    names = cs.port_names()
    V_flat = a.V.ravel().tolist()
    R_flat = a.R_out.ravel().tolist()
    V = dict(zip(names, V_flat))
    R_port = dict(zip(names, R_flat))
    slots = cs.free_slots().tolist()  # natural name order: ties keep it (as rank_free_leaves)
    free = {names[k]: R_flat[k] for k in slots}
    return Solution(
        S=dict(zip(cs.ids, a.S_m.tolist())),
        R=dict(zip(cs.ids, a.R.tolist())),
        V=V,
        R_port=R_port,
        free_leaf_R=free,
        ranking=_rank(free),
        iterations=a.iterations,
        converged=a.converged,
        residual=a.residual,
        tolerance=a.tolerance,
        engine=engine,
        cycle=cycle,
        arrays=a,
    )


def _rank(free: dict[str, float]) -> list[LeafRank]:
    """:func:`rank_free_leaves` for a dict already in natural port order (a stable sort keeps it on ties)."""
    total = sum(free.values())
    n = len(free)
    items = sorted(free.items(), key=lambda kv: -kv[1])
    if total > 0:
        return [LeafRank(p, r, r / total) for p, r in items]
    return [LeafRank(p, r, 1.0 / n) for p, r in items]


def _row(b: Any, k: int, tol: float) -> ArraySolution:
    """Start ``k`` of a batch result as an :class:`ArraySolution`."""
    return ArraySolution(
        V=b.V[k],
        R_out=b.R_out[k],
        S_leaf=b.S_leaf[k],
        R=b.R[k],
        S_m=b.S_m[k],
        S_out=b.S_out[k],
        iterations=int(b.iterations[k]),
        converged=bool(b.converged[k]),
        residual=float(b.residual[k]),
        tolerance=tol,
    )


#: no links into modules with several parents (a forest), for :func:`settled`
NO_PARTS = np.zeros((1, 0))


def _solve_vector(cs: CompiledStructure, g: Genome, c: RunConstants, tol: float, max_it: int) -> ArraySolution:
    """The batched iteration (:mod:`vmcbraid.model.iterate`) with one start, V = V0."""
    bp = cs.batch_plan(g, c)
    V = np.full((1, cs.n, LEAVES_PER_MODULE), c.V0)
    b = iterate(bp, g, V, tolerance=tol, max_iterations=max_it, detect_cycles=False, share_tolerance=tol)
    return _row(b, 0, tol)


def _solve_vector_forest(cs: CompiledStructure, g: Genome, c: RunConstants, tol: float, max_it: int) -> ArraySolution:
    """The vector engine when every module has at most one parent.

    Then R of a module is what its one parent sent, and S sent up equals the module's S:
    each iteration is two gathers and a few elementwise operations on preallocated arrays.
    Modules are renumbered breadth-first so that the gathers read memory nearly in order.
    """
    n = cs.n
    L = LEAVES_PER_MODULE
    plan = cs.tree_plan()
    perm, inv = plan.perm, plan.inv  # new number <-> old number (breadth-first)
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
    pidx_flat = pidx.ravel()
    factor = transfer_factor(g, tilt.mean(axis=1), light.mean(axis=1))

    V = np.full((n, L), c.V0, dtype=float)
    V_new = np.empty_like(V)
    S = np.empty((n, L))
    R = np.empty(n)
    R_new = np.empty_like(V)
    S_m_new = np.empty(n)
    diff2 = np.empty_like(V)
    diff1 = np.empty(n)
    residual = np.inf
    done = False
    it = 0
    while it < max_it:
        it += 1
        np.take(R_ext, src, out=R)  # 1. R in
        np.take(S_ext, pidx_flat, out=S.ravel())  # 2. S in
        vessel_update(g, V, S, out=V_new)  # 3. vessels
        resource_split(R, V_new[:, 0], V_new[:, 1], out1=R_new[:, 0], out2=R_new[:, 1])  # 4. R out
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
        done = residual <= tol and bool(
            settled(np.array([residual]), tol, V_new[None], V[None], NO_PARTS, NO_PARTS, NO_PARTS)[0]
        )
        if done:
            break
    return ArraySolution(
        V=V[inv],
        R_out=R_out[inv],
        S_leaf=S[inv],
        R=R[inv],
        S_m=S_m[inv],
        S_out=S_m[e_child],
        iterations=it,
        converged=done,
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
    # the links into modules with several parents: each one's part of its child's R (for settled())
    split = [e for e in range(len(e_parent)) if len(in_edges[cs.e_child[e]]) > 1]
    equal = np.array([[1.0 / len(in_edges[cs.e_child[e]]) for e in split]])
    G = equal
    done = False
    it = 0
    while it < max_it:
        it += 1
        R_in = [R_out[e_parent[e]][e_leaf[e]] for e in split]
        Rc = np.array([[sum(R_out[e_parent[f]][e_leaf[f]] for f in in_edges[cs.e_child[e]]) for e in split]])
        G_new = np.divide(np.array([R_in]), Rc, out=equal.copy(), where=Rc > 0.0)  # equal parts when R is 0
        new_states: list[ModuleState] = list(states)
        new_R_out: list[tuple[float, float]] = list(R_out)
        new_S_out: list[float] = [0.0] * len(e_parent)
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
                sent = out.S_out[k]
                assert sent is not None  # a parent port with an edge is connected: it always sends
                new_S_out[e] = sent
                residual = max(residual, abs(sent - S_out[e]))
            for i in range(LEAVES_PER_MODULE):
                residual = max(residual, abs(st.V[i] - states[m].V[i]), abs(out.R_out[i] - R_out[m][i]))
        if residual <= tol:
            V_old, V_new = (np.array([[x.V for x in y]], dtype=float) for y in (states, new_states))
            done = bool(settled(np.array([residual]), tol, V_old, V_new, G, G_new, Rc)[0])
        states, R_out, S_out, G = new_states, new_R_out, new_S_out, G_new
        if done:
            break
    return ArraySolution(
        V=np.array([s.V for s in states], dtype=float).reshape(n, LEAVES_PER_MODULE),
        R_out=np.array(R_out, dtype=float).reshape(n, LEAVES_PER_MODULE),
        S_leaf=np.array([o.S for o in outs], dtype=float).reshape(n, LEAVES_PER_MODULE),
        R=np.array([o.R for o in outs], dtype=float),
        S_m=np.array([o.S_m for o in outs], dtype=float),
        S_out=np.array(S_out, dtype=float),
        iterations=it,
        converged=done,
        residual=float(residual),
        tolerance=tol,
    )
