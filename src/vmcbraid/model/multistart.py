"""Every stable steady state of a structure, each once; cycles; a plant's own start.

On a forest the steady state is unique (S does not depend on V there) and the exact engine
gives it: the answer is *proved* unique. With several parents, β > 1 makes a parent link
that carries no flow stable, so a structure has many stable steady states, and which one a
plant is in depends on its history (docs/model.md, "Several parents"). :func:`steady_states`
finds them in two ways (:mod:`vmcbraid.model.loops` has the equations):

* **Patterns**: every choice of one flowing parent link per module with several parents
  (all of them when there are at most :data:`PATTERN_LIMIT`, a sample otherwise) is solved
  exactly in two passes; each consistent one is a stable steady state (β > 1).
* **Starts**, iterated synchronously, K at once: V0, one extreme per parent port (nothing
  sent yet), random vessels with nothing sent, random vessels with the flows they carry
  already running, the extremes of every loop (each parent link of a module with several
  parents nearly closed or fully open), every *face* (some parent links of each such module
  closed, the others open with random vessels) and pushes around the states found. They
  find the steady states where a module is fed through several links, and the cycles.

End states are told apart by what can be observed (:func:`~vmcbraid.model.loops.signature`),
stability is judged on the links that carry flow, and the claims say how complete the search
was (:class:`Coverage`). Given the plant's current vessels (:class:`InitialState`), it also
says which state the plant is in, or reaches.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .defaults import DEFAULT_STARTS, DEFAULT_STARTS_LARGE, LARGE
from .exhaustive import EXHAUSTIVE_MODULES, interior_states
from .genome import Genome, RunConstants
from .iterate import BatchResult, batch_step, iterate_chunked
from .loops import (
    JACOBIAN_LIMIT,
    STABLE_MARGIN,
    FlowMasks,
    Flows,
    LoopPlan,
    all_patterns,
    equation_error,
    flow_masks,
    flowing_variables,
    flows_from_sent,
    flows_from_shares,
    flows_from_vessels,
    loop_plan,
    pattern_shares,
    random_patterns,
    same_state,
    shares_of,
    signature,
    spectral_radius,
)
from .solver import ArraySolution, CompiledStructure, Cycle, Solution, _row, _solve_exact, named_solution
from .structure import LEAVES_PER_MODULE, Structure
from .vmc import clamp01

SOLUTION_FORMAT = "vmcbraid.solution"
SOLUTION_VERSION = 3
#: every pattern is solved when there are at most this many, a sample of them otherwise
PATTERN_LIMIT = 4096
#: every face gets a start when there are at most this many
FACE_LIMIT = 512
#: relative push that tells a stable steady state from an unstable one on large structures
PUSH = 1e-6
#: a pattern's state is a steady state when one iteration moves no value by more than this
#: part of itself (it is computed exactly: rounding only)
CONSISTENT = 1e-9
#: rounds of block starts (a state fed through several links, with every other pattern elsewhere)
BLOCK_ROUNDS = 3
#: block starts per round, shared by the blocks found (at least ``starts`` each)
BLOCK_STARTS = 1024
#: blocks (and unions of blocks) started per round
BLOCK_COMBOS = 64
L = LEAVES_PER_MODULE
START_KINDS = ("V0", "extreme", "random", "running", "loop", "face", "block", "nearby", "plant")
"""The kinds of start: V0 and ``extreme`` and ``random`` have nothing sent yet; ``running``,
``loop``, ``face``, ``block`` and ``nearby`` start with the flows their vessels carry;
``plant`` is the plant's own state (``--from``)."""


def default_starts(n: int) -> int:
    """The number of starts for a structure of ``n`` modules when none is given."""
    return DEFAULT_STARTS if n <= LARGE else DEFAULT_STARTS_LARGE


@dataclass(slots=True)
class InitialState:
    """Where an iteration starts: a plant's vessels and what its modules last sent.

    Attributes:
        V: ``(n, 2)`` vessel at each leaf port, in the compiled structure's module order.
        R_out: ``(n, 2)`` resource last sent on each leaf port (None: not known; the R the
            vessels send, one pass down from the roots).
        S_out: per connection, success last sent up (None: not known).
        S_known: per connection, whether ``S_out`` was reported (None: all of it, when
            ``S_out`` is given); what was not is the S the vessels and ``R_out`` send, one
            pass up from the tips (a plant's links always carry what its vessels let through).
        missing: modules that had no state (their vessels start at V0, nothing sent).
        source: where the state came from, for reports.
    """

    V: np.ndarray
    R_out: np.ndarray | None = None
    S_out: np.ndarray | None = None
    missing: list[str] = field(default_factory=list)
    source: str = "plant"
    S_known: np.ndarray | None = None

    @classmethod
    def from_modules(
        cls,
        cs: CompiledStructure,
        modules: Mapping[str, Mapping[str, Sequence[float | None]]],
        constants: RunConstants,
        source: str = "plant",
    ) -> InitialState:
        """Build from each module's last values.

        Args:
            modules: module id → ``{"V": [v1, v2], "R_out": [r1, r2], "S_out": [s1, s2, s3],
                "R_in": [r1, r2, r3]}`` (``S_out`` and ``R_in`` per parent port 1..3 as a node
                reports them, None where a port is not connected; ``R_out``, ``S_out`` and
                ``R_in`` optional). Modules of the mapping that are not in the structure are
                ignored; modules of the structure missing from it start at V0 with nothing sent.

        Which parent port holds which parent link: a module's parent ports are physical and a
        structure's parent list need not follow them (a link unplugged and plugged back is
        listed last, a connectivity file lists them in any order). The connected ports (S_out
        not None) are paired with the module's parent links by what each port received: the
        pairing that puts every port's ``R_in`` closest to the R its parent reports sending on
        that leaf (the structure's order where that does not tell them apart, or where
        ``R_in`` is not given). A port left unpaired, or a module whose connected ports do not
        match its parent links in number, has its S sent taken as unknown (what its vessels
        and R sent carry).
        """
        n = cs.n
        V = np.full((n, L), constants.V0)
        R_out = np.zeros((n, L))
        S_out = np.zeros(cs.e_child.size)
        known = np.zeros(cs.e_child.size, dtype=bool)
        missing = []
        for i, m in enumerate(cs.ids):
            st = modules.get(m)
            if st is None:
                missing.append(m)
                known[cs.in_edges[i]] = True  # nothing sent: 0
                continue
            V[i] = _pair(st.get("V"), constants.V0)
            if st.get("R_out") is not None:
                R_out[i] = _pair(st.get("R_out"), 0.0)
        for i, m in enumerate(cs.ids):
            st = modules.get(m)
            if st is None or st.get("S_out") is None:
                continue
            s_out = st["S_out"]
            edges = cs.in_edges[i]
            sent = {k: float(x) for k, x in enumerate(s_out) if x is not None}
            if len(sent) != len(edges):
                continue  # the structure and the module disagree on its links: S as carried
            r_in = st.get("R_in")
            got = None if r_in is None else {k: float(x) for k, x in enumerate(r_in) if x is not None}
            for e, k in zip(edges, _pair_ports(cs, edges, sorted(sent), got, R_out, modules)):
                S_out[e] = sent[k]
                known[e] = True
        return cls(V=V, R_out=R_out, S_out=S_out, missing=missing, source=source, S_known=known)


def _pair_ports(
    cs: CompiledStructure,
    edges: Sequence[int],
    ports: list[int],
    R_in: Mapping[int, float] | None,
    R_out: np.ndarray,
    modules: Mapping[str, Mapping[str, Any]],
) -> tuple[int, ...]:
    """The connected parent ports ``ports`` in the order of the parent links ``edges``: the
    pairing whose ports received (``R_in``: port → R) closest to what each link's parent sent
    on that leaf (:meth:`InitialState.from_modules`); the ports in order where that cannot tell."""
    if len(edges) < 2 or R_in is None or any(k not in R_in for k in ports):
        return tuple(ports)
    sent = []
    for e in edges:
        p = int(cs.e_parent[e])
        if cs.ids[p] not in modules or modules[cs.ids[p]].get("R_out") is None:
            return tuple(ports)  # a parent that did not report: nothing to pair by
        sent.append(float(R_out[p, int(cs.e_leaf[e])]))
    best, best_cost = tuple(ports), np.inf
    for order in _orders(tuple(ports)):
        cost = sum(abs(R_in[k] - r) for k, r in zip(order, sent))
        if cost < best_cost - 1e-12:
            best, best_cost = order, cost
    return best


def _orders(items: tuple[int, ...]) -> list[tuple[int, ...]]:
    """Every order of ``items`` (at most three parent ports), the given one first."""
    if len(items) <= 1:
        return [items]
    return [(x, *rest) for i, x in enumerate(items) for rest in _orders(items[:i] + items[i + 1 :])]


def _pair(v: Sequence[float | None] | None, default: float) -> list[float]:
    if v is None:
        return [default, default]
    return [default if x is None else float(x) for x in list(v)[:L]] + [default] * (L - len(v))


@dataclass(slots=True)
class FoundState:
    """One steady state.

    Attributes:
        label: ``A``, ``B``, … (most starts first).
        solution: its values (``Solution``); ``suggestion`` is where to braid next in it.
        starts: indices of the sampled starts that ended here.
        fraction: their share of the sampled starts (1.0 on a forest: proved).
        starved: leaf ports holding a module with several parents whose link carries no
            flow in this state (it gets at most ``STARVED_SHARE`` of its parent's R or gives
            at most that share of the module's R, or the module gets no resource at all).
        parent_split: module with several parents → ``{parent leaf port: share of its R}``.
        stable: False when the iteration linearised at it on its flowing links grows a push
            (or, on large structures, a push does not come back).
        found_by: ``"pattern"`` (solved exactly for its links without flow), ``"start"``
            (an iteration ended there) or ``"exhaustive"`` (a fixed point the exhaustive method
            proved, inside a face with a module fed through several links).
    """

    label: str
    solution: Solution
    starts: list[int]
    fraction: float
    starved: list[str]
    parent_split: dict[str, dict[str, float]]
    stable: bool = True
    found_by: str = "start"

    @property
    def suggestion(self) -> str | None:
        s = self.solution.suggestion
        return None if s is None else s.port

    def to_json(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "stable": self.stable,
            "found_by": self.found_by,
            "starts": len(self.starts),
            "fraction": self.fraction,
            "starved_links": self.starved,
            "parent_split": self.parent_split,
            **self.solution.to_json(),
        }


@dataclass(slots=True)
class FoundCycle:
    """A cycle (or an iteration that does not settle) that some starts end in.

    Attributes:
        label: ``cycle 1``, …
        cycle: period, range of R over it, leaves whose rank changes, leaders.
        solution: the last iteration's values (not a steady state: no suggestion).
        starts, fraction: as for :class:`FoundState`.
    """

    label: str
    cycle: Cycle
    solution: Solution
    starts: list[int]
    fraction: float

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "starts": len(self.starts), "fraction": self.fraction, **self.cycle.to_json()}


Outcome = FoundState | FoundCycle


@dataclass(slots=True)
class Coverage:
    """How far the search went, and whether the list of stable steady states is complete.

    Attributes:
        complete: every stable steady state is in the list (a forest: always).
        why_not: when not complete, why (a sentence).
        patterns, patterns_solved: patterns there are (one flowing parent link per module
            with several parents) and how many were solved.
        faces, faces_started: faces there are (a non-empty set of open parent links per such
            module) and how many got a start.
        kinds: sampled starts of each kind.
        new_in_last_half: stable states that no pattern gave and no start of the first half
            reached, first reached in the second half of the starts (0: the starts found
            nothing new towards the end).
    """

    complete: bool
    why_not: str | None = None
    patterns: int = 1
    patterns_solved: int = 0
    faces: int = 1
    faces_started: int = 0
    kinds: dict[str, int] = field(default_factory=dict)
    new_in_last_half: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "complete": self.complete,
            "why_not": self.why_not,
            "patterns": {"total": self.patterns, "solved": self.patterns_solved},
            "faces": {"total": self.faces, "started": self.faces_started},
            "starts": dict(self.kinds),
            "new_in_last_half": self.new_in_last_half,
        }


@dataclass(slots=True)
class SteadyStates:
    """Everything :func:`steady_states` found.

    Attributes:
        method: ``"exact"`` (a forest: one state, proved) or ``"search"``.
        states: the distinct stable steady states, most starts first.
        cycles: the cycles or non-settling iterations some starts end in.
        unstable: steady states some starts settled on that grow a push (never a copy of a
            stable one: states are told apart by what can be observed).
        start_kinds: per sampled start, its kind (:data:`START_KINDS`).
        reached: the outcome of the documented start: from the plant's vessels when an
            :class:`InitialState` was given (``reached_from == "plant"``), else from V0.
        initial: the plant's state, when given.
        seed: the seed the random starts came from, when known (for reports).
        tolerance, max_iterations: the iteration's settings.
        coverage: how far the search went (:class:`Coverage`).
        notes: what did not match when the plant's state was read (filled by the caller).
    """

    method: str
    states: list[FoundState]
    cycles: list[FoundCycle]
    start_kinds: list[str]
    reached: Outcome
    reached_from: str
    initial: InitialState | None = None
    seed: int | None = None
    tolerance: float = 1e-12
    max_iterations: int = 10_000
    unstable: list[FoundState] = field(default_factory=list)
    coverage: Coverage = field(default_factory=lambda: Coverage(True))
    notes: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every stable steady state is listed (proved: a forest, or the exhaustive method)."""
        return self.coverage.complete

    @property
    def uniqueness(self) -> str:
        """``"proved"`` (one stable state and the list is complete), ``"sampled"`` (one
        outcome found, the list not proved complete) or ``"none"`` (several found)."""
        outcomes = len(self.states) + len(self.cycles)
        if outcomes > 1:
            return "none"
        return "proved" if self.complete and not self.cycles else "sampled"

    @property
    def unique(self) -> bool | None:
        """True when proved unique, False when several outcomes were found, None otherwise."""
        return {"proved": True, "none": False}.get(self.uniqueness)

    @property
    def history_dependent(self) -> bool | None:
        """More than one possible outcome (the plant's history decides which): True when
        several were found, False when the list is complete and holds one, None otherwise
        (one was found, more may exist)."""
        if len(self.states) + len(self.cycles) > 1:
            return True
        return False if self.complete else None

    @property
    def suggestions(self) -> list[str | None]:
        """The suggested leaf of each steady state (in the order of ``states``)."""
        return [s.suggestion for s in self.states]

    @property
    def suggestion_same_in_all(self) -> bool | None:
        """Every stable steady state suggests the same leaf and every cycle found has that
        leaf first at every iteration: False when two found differ, True when none differ
        and the list of states is complete, None when none differ but more may exist."""
        leads = set(self.suggestions)
        for c in self.cycles:
            leads.update(c.cycle.leaders or [None])
        if len(leads) > 1:
            return False
        return True if self.complete else None

    @property
    def converged(self) -> bool:
        return isinstance(self.reached, FoundState)

    def to_json(self) -> dict[str, Any]:
        """The documented ``vmcbraid solve --json`` object, version 3 (docs/model.md)."""
        kinds: dict[str, int] = {}
        for k in self.start_kinds:
            kinds[k] = kinds.get(k, 0) + 1
        r = self.reached
        top = r.solution.to_json()
        init = self.initial
        return {
            "format": SOLUTION_FORMAT,
            "version": SOLUTION_VERSION,
            "method": self.method,
            "complete": self.complete,
            "uniqueness": self.uniqueness,
            "unique": self.unique,
            "history_dependent": self.history_dependent,
            "suggestion_same_in_all": self.suggestion_same_in_all,
            "suggestions": self.suggestions,
            "starts": {"count": len(self.start_kinds), "kinds": kinds, "seed": self.seed},
            "coverage": self.coverage.to_json(),
            "reached_from": self.reached_from,
            "reached": r.label,
            "from": None if init is None else {"source": init.source, "missing": init.missing},
            "states": [s.to_json() for s in self.states],
            "cycles": [c.to_json() for c in self.cycles],
            "unstable_states": [s.to_json() for s in self.unstable],
            **top,
        }


# --- starts -------------------------------------------------------------------------------------
@dataclass(slots=True)
class Starts:
    """Initial states of the iteration: ``V, R_out (K, n, 2)``, ``S_out (K, E)`` and their kinds."""

    V: np.ndarray
    R_out: np.ndarray
    S_out: np.ndarray
    kinds: list[str]

    def __len__(self) -> int:
        return len(self.kinds)

    @classmethod
    def join(cls, parts: list[Starts]) -> Starts:
        parts = [p for p in parts if len(p)]
        return cls(
            np.concatenate([p.V for p in parts]),
            np.concatenate([p.R_out for p in parts]),
            np.concatenate([p.S_out for p in parts]),
            [k for p in parts for k in p.kinds],
        )


def _nothing_sent(plan: LoopPlan, V: np.ndarray, kind: str) -> Starts:
    K = V.shape[0]
    return Starts(V, np.zeros((K, plan.n, L)), np.zeros((K, plan.E)), [kind] * K)


def _running(plan: LoopPlan, V: np.ndarray, kind: str) -> Starts:
    f = flows_from_vessels(plan, V)
    return Starts(f.V, f.R_out, f.S_out, [kind] * V.shape[0])


def _spread(rng: np.random.Generator, v: float, shape: tuple[int, ...]) -> np.ndarray:
    """Vessels of very different sizes: ``v · 10^u``, ``u`` uniform in [-4, 0]."""
    return v * 10.0 ** rng.uniform(-4.0, 0.0, shape)


def face_count(plan: LoopPlan) -> int:
    """How many faces there are: per module with several parents, a non-empty set of open
    parent links (``2^k − 1`` of them for ``k`` parents)."""
    out = 1
    for edges in plan.multi_edges:
        out *= 2 ** len(edges) - 1
    return out


def _faces(plan: LoopPlan, count: int | None, rng: np.random.Generator) -> np.ndarray:
    """``(F, E)`` True on the connections a face closes: every face (``count`` None) or
    ``count`` of them drawn by ``rng``."""
    per = [np.arange(1, 2 ** len(e)) for e in plan.multi_edges]
    if count is None:
        grids = np.meshgrid(*per, indexing="ij") if per else []
        masks = np.stack([g.ravel() for g in grids], axis=1) if per else np.zeros((1, 0), dtype=np.int64)
    else:
        masks = np.stack([rng.integers(1, 2 ** len(e), count) for e in plan.multi_edges], axis=1)
    closed = np.zeros((masks.shape[0], plan.E), dtype=bool)
    for j, edges in enumerate(plan.multi_edges):
        for b, e in enumerate(edges):
            closed[:, e] = (masks[:, j] >> b) & 1 == 0
    return closed


def make_starts(
    cs: CompiledStructure,
    constants: RunConstants,
    count: int,
    rng: np.random.Generator,
    plan: LoopPlan | None = None,
    genome: Genome = Genome.PAPER,
) -> tuple[Starts, int]:
    """``count`` starts (and every face, when there are at most :data:`FACE_LIMIT`); returns
    them and how many faces got one.

    Start 0 is V0 everywhere, nothing sent. Then one *extreme* start per parent port ``j`` (up
    to the most parents any module has): every module with several parents gets vessel ``v``
    on the link into its parent port ``j`` (its last port if it has fewer) and 0 on its other
    parent links, all other ports V0, nothing sent. The rest, in equal parts: *random* (every
    vessel uniform in ``[0, v]``, nothing sent), *running* (vessels ``v · 10^u`` with ``u``
    uniform in [-4, 0], and the flows they carry), *loop* (the same, each parent link of a
    module with several parents then nearly closed, ``10⁻³ v``, or fully open, ``v``) and
    *face* (some parent links of each such module closed, the others with random parts of
    its R, and what those parts carry: the two passes of :func:`~vmcbraid.model.loops.flows_from_shares`,
    so that a module that gets nothing starts with nothing; the loop extremes are each scaled by a random factor in [0.5, 1], as a
    start with equal vessels on both links of a loop keeps that symmetry); when there are at most :data:`FACE_LIMIT` faces, every face gets one
    start and the face part goes to *running*. ``v`` is V0, or 1 when V0 is 0. (The *nearby*
    starts around the states found come later, in :func:`steady_states`.)
    """
    if count < 1:
        raise ValueError(f"expected at least 1 start, found {count}")
    plan = plan if plan is not None else loop_plan(cs, genome, constants)
    n = cs.n
    v = constants.V0 if constants.V0 > 0 else 1.0
    parts = [_nothing_sent(plan, np.full((1, n, L), constants.V0), "V0")]
    multi = list(plan.multi)
    n_ext = min(max((len(cs.in_edges[m]) for m in multi), default=0), count - 1)
    flat_in = (cs.e_parent * L + cs.e_leaf).tolist()
    if n_ext:
        Vx = np.full((n_ext, n * L), constants.V0)
        for j in range(n_ext):
            for m in multi:
                edges = cs.in_edges[m]
                keep = min(j, len(edges) - 1)
                for k, e in enumerate(edges):
                    Vx[j, flat_in[e]] = v if k == keep else 0.0
        parts.append(_nothing_sent(plan, Vx.reshape(n_ext, n, L), "extreme"))
    rest = count - 1 - n_ext
    every_face = face_count(plan) <= FACE_LIMIT
    shares = [0, 0, 0, 0]  # random, running, loop, face
    for i in range(rest):
        shares[i % (3 if every_face else 4)] += 1
    n_random, n_running, n_loop, n_face = shares
    if n_random:
        parts.append(_nothing_sent(plan, rng.uniform(0.0, v, (n_random, n, L)), "random"))
    if n_running:
        parts.append(_running(plan, _spread(rng, v, (n_running, n, L)), "running"))
    multi_slots = np.array([flat_in[e] for edges in plan.multi_edges for e in edges], dtype=np.intp)
    if n_loop:
        V = _spread(rng, v, (n_loop, n, L)).reshape(n_loop, n * L)
        open_ = rng.random((n_loop, multi_slots.size)) < 0.5
        jitter = rng.uniform(0.5, 1.0, open_.shape)  # unequal: a symmetric start keeps its symmetry
        V[:, multi_slots] = np.where(open_, v, 1e-3 * v) * jitter
        parts.append(_running(plan, V.reshape(n_loop, n, L), "loop"))
    closed = _faces(plan, None, rng) if every_face else _faces(plan, n_face, rng)
    if closed.shape[0] and plan.multi:
        # random parts of R on the open links of each face, and what they carry (the passes)
        T = np.where(closed, 0.0, rng.uniform(0.05, 1.0, closed.shape))
        for into in plan.multi_edges:
            cols = np.asarray(into, dtype=np.intp)
            T[:, cols] /= T[:, cols].sum(axis=1, keepdims=True)
        f = flows_from_shares(plan, genome, T)
        parts.append(Starts(f.V, f.R_out, f.S_out, ["face"] * T.shape[0]))
    else:
        closed = closed[:0]
    return Starts.join(parts), int(closed.shape[0])


# --- the search -------------------------------------------------------------------------------------
def _flows_of(b: BatchResult, rows: np.ndarray | list[int]) -> Flows:
    return Flows(b.V[rows], b.R_out[rows], b.S_leaf[rows], b.S_out[rows], b.S_m[rows], b.R[rows])


def _pattern_keys(plan: LoopPlan, masks: FlowMasks) -> list[tuple[int, ...] | None]:
    """Per state, which parent link feeds each module with several parents (``-1``: the
    module carries no flow); None when a module is fed through several links."""
    like = masks.pattern_like(plan)
    out: list[tuple[int, ...] | None] = []
    for k in range(masks.alive.shape[0]):
        if not like[k]:
            out.append(None)
            continue
        key = []
        for m, edges in zip(plan.multi, plan.multi_edges):
            flowing = [j for j, e in enumerate(edges) if masks.link[k, e]]
            key.append(flowing[0] if masks.alive[k, m] and flowing else -1)
        out.append(tuple(key))
    return out


@dataclass(slots=True)
class _Cluster:
    """One state while the search runs."""

    flows: Flows  # one state
    sig: np.ndarray
    masks: FlowMasks
    found_by: str
    starts: list[int] = field(default_factory=list)
    iterations: int = 0
    stable: bool | None = None


def steady_states(
    structure: Structure | CompiledStructure,
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    starts: int | None = None,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    initial: InitialState | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
) -> SteadyStates:
    """Every stable steady state (patterns and starts, module docstring), and the plant's.

    Args:
        structure: a :class:`Structure` or a compiled one.
        starts: sampled starts (:func:`make_starts`, and a fifth as many *nearby* ones around
            the states found); default :func:`default_starts`. Ignored on a forest, whose one
            steady state is computed exactly.
        rng: the generator for the random starts and patterns (default
            ``numpy.random.default_rng(seed)``, seed 0 when not given): the same seed gives
            the same answer.
        initial: the plant's current state; its outcome becomes ``reached``.
        tolerance, max_iterations: as for :func:`vmcbraid.model.solve`.
    """
    if constants is None:
        constants = RunConstants()
    cs = structure if isinstance(structure, CompiledStructure) else CompiledStructure.from_structure(structure)
    if initial is not None and initial.V.shape != (cs.n, L):
        raise ValueError(f"initial state: expected V of shape ({cs.n}, {L}), found {initial.V.shape}")
    reached_from = "V0" if initial is None else "plant"
    if cs.is_forest():
        a = _solve_exact(cs, genome, constants, cs.tilt, cs.light, tolerance)
        state = _found(cs, "A", named_solution(cs, a, engine="exact"), [], 1.0, found_by="pattern")
        cov = Coverage(True, patterns=1, patterns_solved=1)
        return SteadyStates(
            "exact", [state], [], [], state, reached_from, initial, seed, tolerance, max_iterations, coverage=cov
        )
    if rng is None:
        rng = np.random.default_rng(0 if seed is None else seed)
        seed = 0 if seed is None else seed
    count = default_starts(cs.n) if starts is None else starts
    plan = loop_plan(cs, genome, constants)
    bp = cs.batch_plan(genome, constants)
    beta_ok = genome.beta > 1.0
    clusters: list[_Cluster] = []
    by_key: dict[tuple[int, ...], int] = {}

    def add_patterns(choices: np.ndarray) -> None:
        """Solve patterns exactly; keep the consistent ones not known yet."""
        if choices.shape[0] == 0:
            return
        f = flows_from_shares(plan, genome, pattern_shares(plan, choices))
        ok = equation_error(bp, genome, f) <= CONSISTENT
        masks = flow_masks(plan, f)
        sig = signature(plan, f, masks)
        keys = _pattern_keys(plan, masks)
        for k in np.flatnonzero(ok).tolist():
            key = keys[k]
            if key is None or key in by_key:
                continue
            by_key[key] = len(clusters)
            clusters.append(_Cluster(f.take([k]), sig[k], _take_masks(masks, k), "pattern", stable=beta_ok))

    # 1. patterns
    total_patterns = plan.patterns
    if total_patterns <= PATTERN_LIMIT:
        choices = all_patterns(plan)
    else:
        choices = random_patterns(plan, max(count, 16), rng)
    add_patterns(choices)
    solved = int(choices.shape[0])
    run: dict[str, Any] = dict(
        tolerance=tolerance, max_iterations=max_iterations, free_slots=cs.free_slots(), share_tolerance=tolerance
    )
    outcome: dict[int, tuple[str, int]] = {}  # start index (-1: the plant) -> ("state" | "cycle", its index)
    cyc_groups: list[list[tuple[BatchResult, int, int]]] = []  # per cycle: (batch, row, start index)

    def absorb(batch: BatchResult, index: list[int]) -> None:
        """Each settled end to the state it is in (what can be observed), the others to cycles."""
        nonlocal solved
        rows = [r for r in range(len(index)) if batch.converged[r]]
        if rows:
            f = _flows_of(batch, rows)
            masks = flow_masks(plan, f)
            sig = signature(plan, f, masks)
            keys = _pattern_keys(plan, masks)
            missing = sorted({key for key in keys if key is not None and key not in by_key})
            if missing:  # patterns a sample did not have: solved exactly
                add_patterns(np.array(missing, dtype=np.intp).reshape(len(missing), len(plan.multi)))
                solved += len(missing)
            for j, r in enumerate(rows):
                key = keys[j]
                c = by_key.get(key) if key is not None else None
                if c is None or not same_state(clusters[c].sig, sig[j]):
                    c = next((i for i, x in enumerate(clusters) if same_state(x.sig, sig[j])), None)
                if c is None:
                    c = len(clusters)
                    clusters.append(_Cluster(f.take([j]), sig[j], _take_masks(masks, j), "start"))
                x = clusters[c]
                k = index[r]
                if k >= 0:
                    x.starts.append(k)
                x.iterations = x.iterations or int(batch.iterations[r])
                outcome[k] = ("state", c)
        for r, k in enumerate(index):
            if batch.converged[r]:
                continue
            for grp in cyc_groups:
                if _same_cycle(grp[0][0].cycles[grp[0][1]], batch.cycles[r]):
                    grp.append((batch, r, k))
                    break
            else:
                cyc_groups.append([(batch, r, k)])

    # 2. starts: V0, extremes, random, running, loop extremes, faces; the plant's
    st, faces_started = make_starts(cs, constants, count, rng, plan, genome)
    K1 = len(st)
    index = list(range(K1))
    if initial is not None:
        st = Starts.join([st, _plant_start(plan, initial)])
        index.append(-1)
    absorb(iterate_chunked(bp, genome, st.V, st.R_out, st.S_out, **run), index)
    kinds = st.kinds[:K1]

    # 3. blocks: a state where modules are fed through several links starts the same modules'
    # open links with every other choice of flowing link elsewhere (its faces)
    def judge() -> None:
        _judge(plan, bp, genome, [x for x in clusters if x.stable is None], rng, tolerance, max_iterations, beta_ok)

    judge()
    known: dict[tuple[tuple[int, tuple[int, ...]], ...], np.ndarray] = {}  # block -> its parts of R
    explored: set[tuple[tuple[int, tuple[int, ...]], ...]] = set()
    for _ in range(BLOCK_ROUNDS if cs.n <= LARGE else 0):
        fresh = {}
        for x in clusters:
            block = _block(plan, x.masks)
            if x.stable and block and block not in known:
                fresh[block] = known[block] = shares_of(plan, x.flows)[0]
        # each new block alone, and with every block of other modules found before (their union)
        todo = {}
        for block, T in fresh.items():
            todo[block] = T
            mods = {j for j, _ in block}
            for other, U in known.items():
                if mods.isdisjoint(j for j, _ in other):
                    union = tuple(sorted(block + other))
                    if union not in known and union not in todo:
                        W = T.copy()
                        for j, _ in other:
                            edges = list(plan.multi_edges[j])
                            W[edges] = U[edges]
                        todo[union] = W
        todo = {k: v for k, v in todo.items() if k not in explored}
        if not todo:
            break
        explored.update(todo)
        picked = list(todo.items())[:BLOCK_COMBOS]
        each = max(count, BLOCK_STARTS // len(picked))
        more = Starts.join([_block_starts(plan, genome, T, block, each, rng) for block, T in picked])
        absorb(
            iterate_chunked(bp, genome, more.V, more.R_out, more.S_out, **run),
            list(range(len(kinds), len(kinds) + len(more))),
        )
        kinds = kinds + more.kinds
        judge()
    # 4. nearby: pushes around the states found so far
    n_near = max(1, count // 5)
    around = rng.integers(0, len(clusters), n_near) if clusters else np.zeros(0, dtype=np.intp)
    if around.size:
        V = np.concatenate([clusters[i].flows.V for i in around.tolist()])
        near = _running(plan, V * np.exp(rng.normal(0.0, 0.5, V.shape)), "nearby")
        absorb(
            iterate_chunked(bp, genome, near.V, near.R_out, near.S_out, **run),
            list(range(len(kinds), len(kinds) + len(near))),
        )
        kinds = kinds + near.kinds
    K = len(kinds)
    judge()
    # 5. small structures: every face with a module fed through several links, proved
    complete, why_not = _prove(cs, plan, bp, genome, clusters, total_patterns, solved)
    # 6. labels: stable states by the starts that reached them, then in the patterns' order
    landed = {c for kind, c in outcome.values() if kind == "state"}
    order = sorted(
        range(len(clusters)), key=lambda i: (-len(clusters[i].starts), min(clusters[i].starts, default=K), i)
    )
    states: list[FoundState] = []
    unstable: list[FoundState] = []
    made: dict[int, FoundState] = {}
    for i in order:
        x = clusters[i]
        if not x.stable and i not in landed:
            continue  # an unstable steady state no start settled on
        sol = named_solution(cs, _array_solution(x, tolerance), engine="exact" if x.found_by == "pattern" else "vector")
        label = _label(len(states)) if x.stable else f"unstable {len(unstable) + 1}"
        fs = _found(cs, label, sol, sorted(x.starts), len(x.starts) / K, bool(x.stable), x.found_by, x.masks.link[0])
        (states if x.stable else unstable).append(fs)
        made[i] = fs
    cycles: list[FoundCycle] = []
    free_ports = [cs.port_names()[k] for k in cs.free_slots().tolist()]
    corder = sorted(
        range(len(cyc_groups)),
        key=lambda i: (-sum(k >= 0 for _, _, k in cyc_groups[i]), min(k if k >= 0 else K for _, _, k in cyc_groups[i])),
    )
    for lab, i in enumerate(corder):
        grp = cyc_groups[i]
        bb, r, _ = grp[0]
        rec = bb.cycles[r]
        sol = named_solution(cs, _row(bb, r, tolerance), engine="vector")
        cyc = Cycle.from_record(rec, free_ports) if rec is not None else Cycle(None, 0, {}, [], [], 0.0)
        sol.cycle = cyc
        members = sorted(k for _, _, k in grp if k >= 0)
        cycles.append(FoundCycle(f"cycle {lab + 1}", cyc, sol, members, len(members) / K))
        for _, _, k in grp:
            outcome[k] = ("cycle", len(cycles) - 1)
    kind, idx = outcome[-1 if initial is not None else 0]
    reached: Outcome = made[idx] if kind == "state" else cycles[idx]
    # 7. coverage
    first = [min(x.starts) for x in clusters if x.stable and x.found_by == "start" and x.starts]
    cov = Coverage(
        complete=complete,
        why_not=why_not,
        patterns=total_patterns,
        patterns_solved=solved,
        faces=face_count(plan),
        faces_started=faces_started,
        kinds={k: kinds.count(k) for k in START_KINDS if k in kinds},
        new_in_last_half=sum(1 for v in first if v >= K / 2),
    )
    method = "exhaustive" if complete else "search"
    return SteadyStates(
        method, states, cycles, kinds, reached, reached_from, initial, seed, tolerance, max_iterations, unstable, cov
    )


def _block(plan: LoopPlan, masks: FlowMasks) -> tuple[tuple[int, tuple[int, ...]], ...]:
    """The modules of a state fed through several links, each with its flowing links (empty
    for a pattern's state)."""
    out = []
    for j, edges in enumerate(plan.multi_edges):
        flowing = tuple(e for e in edges if masks.link[0, e])
        if len(flowing) > 1:
            out.append((j, flowing))
    return tuple(out)


def _block_starts(
    plan: LoopPlan,
    genome: Genome,
    shares: np.ndarray,
    block: tuple[tuple[int, tuple[int, ...]], ...],
    count: int,
    rng: np.random.Generator,
) -> Starts:
    """Starts near a state whose ``block`` modules are fed through several links: those keep
    their parts of R (``shares``, per connection); every other module with several parents
    gets one flowing link, in every combination (at most half of ``count`` of them, drawn at
    random beyond), and in the rest of the starts random parts of its R over a random set of
    open links (a second block may form there). Each start is what those shares carry (the
    passes), so that a module that gets nothing from them starts with nothing."""
    fixed = {j for j, _ in block}
    others = [j for j in range(len(plan.multi)) if j not in fixed]
    sizes = [len(plan.multi_edges[j]) for j in others]
    total = int(np.prod(sizes)) if sizes else 1
    half = max(1, count // 2)
    if total <= half:
        grids = np.meshgrid(*[np.arange(k) for k in sizes], indexing="ij") if sizes else []
        choice = np.stack([g.ravel() for g in grids], axis=1) if sizes else np.zeros((1, 0), dtype=np.intp)
    else:
        choice = (rng.random((half, len(sizes))) * np.array(sizes)).astype(np.intp)
    n_free = count - choice.shape[0] if others else 0
    T = np.repeat(shares.reshape(1, plan.E), choice.shape[0] + n_free, axis=0)
    rows = np.arange(choice.shape[0])
    for col, j in enumerate(others):
        edges = np.asarray(plan.multi_edges[j], dtype=np.intp)
        T[rows[:, None], edges[None, :]] = 0.0
        T[rows, edges[choice[:, col]]] = 1.0
        if n_free:  # random open links (at least one) with random parts
            w = rng.uniform(0.05, 1.0, (n_free, edges.size)) * (rng.random((n_free, edges.size)) < 0.5)
            w[np.arange(n_free), rng.integers(0, edges.size, n_free)] += rng.uniform(0.05, 1.0, n_free)
            T[choice.shape[0] :, edges] = w / w.sum(axis=1, keepdims=True)
    f = flows_from_shares(plan, genome, T)
    return Starts(f.V, f.R_out, f.S_out, ["block"] * T.shape[0])


def _prove(
    cs: CompiledStructure,
    plan: LoopPlan,
    bp: Any,
    genome: Genome,
    clusters: list[_Cluster],
    patterns: int,
    solved: int,
) -> tuple[bool, str | None]:
    """The exhaustive method (:mod:`vmcbraid.model.exhaustive`) on a small structure: every
    steady state inside a face with a module fed through several links; the stable ones not
    found yet join ``clusters``. Returns whether the list is complete, and why not."""
    if cs.n > EXHAUSTIVE_MODULES:
        return False, (
            f"the exhaustive method runs on structures of at most {EXHAUSTIVE_MODULES} modules; here states "
            "where a module is fed through several links are searched by starts"
        )
    if genome.beta <= 1.0:
        return False, "with beta <= 1 no parent link without flow is stable, and the exhaustive method needs beta > 1"
    if solved < patterns:
        return False, f"{patterns - solved} patterns of flowing parent links were not solved"
    inner = interior_states(plan, genome)
    if not inner.decided:
        return False, (
            f"the exhaustive method could not decide every box within {inner.boxes} boxes; the states where a "
            "module is fed through several links are searched by starts"
        )
    if inner.shares.shape[0]:
        f = flows_from_shares(plan, genome, inner.shares)
        ok = equation_error(bp, genome, f) <= CONSISTENT * 1e3
        masks = flow_masks(plan, f)
        sig = signature(plan, f, masks)
        for k in np.flatnonzero(ok).tolist():
            if any(same_state(x.sig, sig[k]) for x in clusters):
                continue
            x = _Cluster(f.take([k]), sig[k], _take_masks(masks, k), "exhaustive")
            fv = flowing_variables(bp, plan, x.masks, 0)
            x.stable = spectral_radius(bp, genome, x.flows, 0, fv) < 1.0 - STABLE_MARGIN
            clusters.append(x)
    proved = [x for x in clusters if x.found_by != "start"]
    for x in clusters:  # every stable state the starts found is one the proof knows
        if x.found_by == "start" and x.stable and not any(same_state(x.sig, y.sig) for y in proved):
            return False, "a state the starts found is not among those the exhaustive method found"
    return True, None


def _take_masks(m: FlowMasks, k: int) -> FlowMasks:
    return FlowMasks(m.link[k : k + 1], m.alive[k : k + 1], m.fed[k : k + 1])


def _plant_start(plan: LoopPlan, initial: InitialState) -> Starts:
    """The plant's own state as a start: its vessels and what its modules last sent; what
    they did not report (S sent up, R sent) as those vessels carry it."""
    V = np.asarray(initial.V, dtype=float)[None]
    if initial.R_out is None:
        return _running(plan, V, "plant")
    R_out = np.asarray(initial.R_out, dtype=float)[None]
    S_out = None if initial.S_out is None else np.asarray(initial.S_out, dtype=float)[None]
    known = None if initial.S_known is None else np.asarray(initial.S_known, dtype=bool)[None]
    f = flows_from_sent(plan, V, R_out, S_out, known)
    return Starts(f.V, f.R_out, f.S_out, ["plant"])


def _array_solution(x: _Cluster, tolerance: float) -> ArraySolution:
    f = x.flows
    return ArraySolution(
        V=f.V[0],
        R_out=f.R_out[0],
        S_leaf=f.S_leaf[0],
        R=f.R[0],
        S_m=f.S_m[0],
        S_out=f.S_out[0],
        iterations=x.iterations,
        converged=True,
        residual=0.0,
        tolerance=tolerance,
    )


def _judge(
    plan: LoopPlan,
    bp: Any,
    genome: Genome,
    xs: list[_Cluster],
    rng: np.random.Generator,
    tolerance: float,
    max_iterations: int,
    beta_ok: bool,
) -> None:
    """Whether each state found by starts is stable, judged on its links that carry flow."""
    pushed = []
    for x in xs:
        closed = bool((~x.masks.link).any() or (~x.masks.alive).any())
        if closed and not beta_ok:  # with β ≤ 1 a trickle into a link without flow grows (or stays)
            x.stable = False
            continue
        flowing = flowing_variables(bp, plan, x.masks, 0)
        if int(flowing.sum()) <= JACOBIAN_LIMIT:
            x.stable = spectral_radius(bp, genome, x.flows, 0, flowing) < 1.0 - STABLE_MARGIN
        else:
            pushed.append(x)
    if not pushed:
        return
    V = np.concatenate([x.flows.V for x in pushed])
    local = V.sum(axis=2, keepdims=True)
    V = V * (1.0 + PUSH * rng.uniform(-1.0, 1.0, V.shape)) + PUSH * local * rng.uniform(0.0, 1.0, V.shape)
    alive = np.concatenate([x.masks.alive for x in pushed])
    V[~alive] = np.concatenate([x.flows.V for x in pushed])[~alive]  # a module without flow is not pushed
    near = _running(plan, V, "push")
    c = iterate_chunked(
        bp,
        genome,
        near.V,
        near.R_out,
        near.S_out,
        tolerance=tolerance,
        max_iterations=max_iterations,
        share_tolerance=tolerance,
    )
    f = _flows_of(c, list(range(len(pushed))))
    sig = signature(plan, f, flow_masks(plan, f))
    for j, x in enumerate(pushed):
        x.stable = bool(c.converged[j]) and same_state(x.sig, sig[j])


def _label(i: int) -> str:
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    return letters[i] if i < 26 else f"S{i + 1}"


def _scale(x: np.ndarray) -> float:
    m = float(np.abs(x).max()) if x.size else 0.0
    return m if m > 0 else 1.0


def _same_cycle(ci: Any, cj: Any) -> bool:
    if ci is None or cj is None or ci.period != cj.period or ci.period is None:
        return False
    s = _scale(np.concatenate([ci.R_max, cj.R_max]))
    tol = 1e-6 * s
    return bool(
        np.abs(ci.R_min - cj.R_min).max(initial=0.0) <= tol and np.abs(ci.R_max - cj.R_max).max(initial=0.0) <= tol
    )


def _found(
    cs: CompiledStructure,
    label: str,
    sol: Solution,
    starts: list[int],
    fraction: float,
    stable: bool = True,
    found_by: str = "start",
    link_flow: np.ndarray | None = None,
) -> FoundState:
    """A :class:`FoundState`; ``link_flow``: per connection, whether it carries flow
    (:func:`~vmcbraid.model.loops.flow_masks`)."""
    a = sol.arrays
    assert a is not None
    names = cs.port_names()
    split: dict[str, dict[str, float]] = {}
    starved = []
    for m in cs.multi_parent():
        R_m = float(a.R[m])
        shares = {}
        for e in cs.in_edges[m]:
            slot = int(cs.e_parent[e]) * L + int(cs.e_leaf[e])
            r = float(a.R_out.ravel()[slot])
            shares[names[slot]] = r / R_m if R_m > 0 else 0.0
            if link_flow is not None and not link_flow[e]:
                starved.append(names[slot])
        split[cs.ids[m]] = shares
    return FoundState(label, sol, starts, fraction, starved, split, stable, found_by)


# --- a running plant: its records ------------------------------------------------------------
def plant_structure(structure: Structure, records: Mapping[str, Any]) -> Structure:
    """A copy of ``structure`` with each module's leaf sensors (``light``, ``tilt``) as its
    latest record reports them (records: module → an object with ``light`` and ``tilt``,
    e.g. a telemetry ``IterationRecord``); modules without a record keep theirs."""
    st = structure.copy()
    for m in st:
        rec = records.get(m.id)
        if rec is not None:
            m.light = (min(max(float(rec.light[0]), 0.0), 1.0), min(max(float(rec.light[1]), 0.0), 1.0))
            m.tilt = (min(max(float(rec.tilt[0]), 0.0), 1.0), min(max(float(rec.tilt[1]), 0.0), 1.0))
    return st


def constants_from_records(
    structure: Structure, records: Mapping[str, Any], genome: Genome, default: RunConstants | None = None
) -> RunConstants:
    """The run constants a plant runs with, read off its records.

    ``sigma``: a free tip sends ``S = σ · clamp(ω_c + ω_φ φ + ω_λ λ)``, so σ is the median of
    ``S / clamp(...)`` over the free leaves that produce (records need ``S``, ``light``,
    ``tilt``, ``child_connected``). ``R0``: the ``R`` of a module that generated it
    (``generated``). Whatever cannot be read comes from ``default`` (σ = 1 / free leaves).
    """
    ratios = []
    R0 = None
    for m in structure:
        rec = records.get(m.id)
        if rec is None:
            continue
        if getattr(rec, "generated", False) and R0 is None:
            R0 = float(rec.R)
        for i in range(L):
            if rec.child_connected[i]:
                continue
            prod = clamp01(
                genome.omega_c + genome.omega_phi * float(rec.tilt[i]) + genome.omega_lambda * float(rec.light[i])
            )
            if prod > 1e-6 and float(rec.S[i]) > 0.0:
                ratios.append(float(rec.S[i]) / prod)
    if default is None:
        default = RunConstants(sigma=1.0 / max(1, len(structure.free_leaves())))
    sigma = float(np.median(ratios)) if ratios else default.sigma
    sigma = min(max(sigma, 1e-12), 1.0)
    R0 = default.R0 if R0 is None else min(max(R0, 0.0), 1.0)
    return RunConstants(R0=R0, sigma=sigma, V0=default.V0, wait_min=default.wait_min, wait_max=default.wait_max)


def plant_steady_states(
    structure: Structure,
    records: Mapping[str, Any],
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    starts: int | None = None,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
) -> SteadyStates:
    """:func:`steady_states` of a running plant: its structure, the leaf sensors and the
    vessels, R sent and S sent of each module's latest record (``V``, ``R_out``, ``S_out``
    and ``R_in`` per parent port, paired with the parent links as
    :meth:`InitialState.from_modules` says). ``constants`` default to
    :func:`constants_from_records`; ``starts`` to :func:`default_starts`."""
    st = plant_structure(structure, records)
    c = constants if constants is not None else constants_from_records(st, records, genome)
    cs = CompiledStructure.from_structure(st)
    modules = {m: {"V": r.V, "R_out": r.R_out, "S_out": r.S_out, "R_in": r.R_in} for m, r in records.items()}
    initial = InitialState.from_modules(cs, modules, c, source="the modules' latest records")
    return steady_states(
        cs,
        genome,
        c,
        starts=starts,
        rng=rng,
        seed=seed,
        initial=initial,
        tolerance=tolerance,
        max_iterations=max_iterations,
    )


def plant_history(
    structure: Structure,
    records: Mapping[str, Any],
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
) -> dict[str, Any] | None:
    """The one answer growth advice gives about a running plant's history (``station
    next``, the dashboard's badge and the twin's summary alike): on a tree
    ``{"history_dependent": False, "uniqueness": "proved", "several_parents": []}``; with
    modules on several parents :func:`history_summary` of :func:`plant_steady_states` (the
    default starts, the same random stream every time) plus ``several_parents``. None
    before any module has reported."""
    if not records or len(structure) == 0:
        return None
    multi = [m.id for m in structure if len(m.parents) > 1]
    if not multi:
        return {"history_dependent": False, "uniqueness": "proved", "several_parents": []}
    res = plant_steady_states(structure, records, genome, constants, rng=np.random.default_rng(0))
    out = history_summary(res)
    out["several_parents"] = multi
    return out


def history_dependent_overall(answers: Iterable[Mapping[str, Any] | None]) -> bool | None:
    """Whether advice over several moments (a run's phases) depended on history, never more
    strongly than each answer: True when one of them is, False when every answer says
    False (or there is none), None otherwise (one found a single state, not proved unique)."""
    seen = [a.get("history_dependent") for a in answers if a]
    if any(x is True for x in seen):
        return True
    if any(x is None for x in seen):
        return None
    return False


def history_summary(res: SteadyStates) -> dict[str, Any]:
    """What growth advice needs to say about history, as a small JSON object.

    Keys: ``history_dependent``; ``uniqueness``; ``states`` and ``cycles`` (counts);
    ``reached`` (label of the outcome of the plant's vessels, or of V0) and
    ``reached_from``; ``settled`` (that outcome is a steady state); ``settled_suggestion``
    (its suggested leaf, or null when it cycles); ``suggestions`` (per stable state);
    ``suggestion_same_in_all``; ``starved_links`` of the outcome; ``complete`` (the list
    of stable states is proved complete) and ``searched`` (when not, why: what was searched).
    """
    r = res.reached
    settled = isinstance(r, FoundState)
    sug = r.solution.suggestion if settled else None
    return {
        "history_dependent": res.history_dependent,
        "uniqueness": res.uniqueness,
        "states": len(res.states),
        "cycles": len(res.cycles),
        "reached": r.label,
        "reached_from": res.reached_from,
        "settled": settled,
        "settled_suggestion": None if sug is None else sug.port,
        "settled_share": None if sug is None else sug.share,
        "suggestions": res.suggestions,
        "suggestion_same_in_all": res.suggestion_same_in_all,
        "starved_links": list(r.starved) if isinstance(r, FoundState) else [],
        "complete": res.complete,
        "searched": None if res.complete else res.coverage.why_not,
    }


def history_words(h: Mapping[str, Any]) -> tuple[str, str]:
    """The two claims growth advice makes about history, in words, from a
    :func:`history_summary`: how many outcomes (and whether that is all of them), and whether
    the suggested leaf is the same in all — never stronger than the search (``None`` claims
    say "found", and that more may exist)."""
    n = int(h["states"]) + int(h["cycles"])
    what = "possible steady states" if not h["cycles"] else "possible outcomes (steady states and cycles)"
    dependent = h["history_dependent"]
    if dependent is None:
        count = "one steady state found, not proved unique: more may exist (the list is not proved complete)"
    elif dependent:
        count = f"{n} {what}" + ("" if h.get("complete") else " found (the list is not proved complete)")
    else:
        count = "one stable steady state (the list is complete)"
    same = h["suggestion_same_in_all"]
    if same is None:
        leaf = "the suggested leaf is the same in every state found; more states may exist"
    elif same:
        leaf = "the suggested leaf is the same in all of them"
    else:
        leaf = "the suggested leaf is not the same in all of them"
    return count, leaf


def equation_residual(cs: CompiledStructure, genome: Genome, constants: RunConstants, a: ArraySolution) -> float:
    """How far a state is from the steady-state equations: the largest change of V, R sent
    or S sent in one synchronous iteration from it (0 at an exact steady state)."""
    bp = cs.batch_plan(genome, constants)
    s = batch_step(bp, genome, a.V[None], a.R_out[None], a.S_out[None])
    parts = [np.abs(s.V[0] - a.V).max(initial=0.0), np.abs(s.R_out[0] - a.R_out).max(initial=0.0)]
    if a.S_out.size:
        parts.append(np.abs(s.S_out[0] - a.S_out).max())
    return float(max(parts))


__all__ = [
    "DEFAULT_STARTS",
    "FoundCycle",
    "FoundState",
    "InitialState",
    "SteadyStates",
    "constants_from_records",
    "equation_residual",
    "history_dependent_overall",
    "history_summary",
    "history_words",
    "make_starts",
    "plant_history",
    "plant_steady_states",
    "plant_structure",
    "steady_states",
]
