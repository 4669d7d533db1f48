"""Every stable steady state of a structure, from several starts; cycles; a plant's own start.

On a forest the steady state is unique (S does not depend on V there) and the exact engine
gives it: the answer is *proved* unique. With several parents, β > 1 can make more than
one steady state stable (a parent link that carries no flow stays starved), and which one
a plant reaches depends on its history (docs/model.md, "Several parents"). Then
:func:`steady_states` iterates synchronously from K starts at once — the documented V0,
one *extreme* start per parent port (every module with several parents fed through that
port only), and seeded random vessels — clusters where they end, and reports every distinct
steady state with the fraction of starts that reached it, plus every cycle found. Given the
plant's current vessels (:class:`InitialState`), it also says which state the plant reaches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .genome import Genome, RunConstants
from .iterate import batch_step, iterate_chunked
from .solver import ArraySolution, CompiledStructure, Cycle, Solution, _row, _solve_exact, named_solution
from .structure import LEAVES_PER_MODULE, Structure
from .vmc import clamp01

SOLUTION_FORMAT = "vmcbraid.solution"
SOLUTION_VERSION = 2
DEFAULT_STARTS = 16
#: two end states are the same steady state when no share differs by more than this: the
#: split V_1/(V_1+V_2) of any module, or the part of its R a module with several parents
#: gets through any one of them (these fix every other value of a steady state)
SAME_STATE = 1e-6
#: relative size of the push that tells a stable steady state from an unstable one
PUSH = 1e-6
#: a parent link is starved when it carries less than this share of its child's R (all
#: links of a module are starved when the module gets less than this share of all R)
STARVED_SHARE = 1e-6
L = LEAVES_PER_MODULE


@dataclass(slots=True)
class InitialState:
    """Where an iteration starts: a plant's vessels and what its modules last sent.

    Attributes:
        V: ``(n, 2)`` vessel at each leaf port, in the compiled structure's module order.
        R_out: ``(n, 2)`` resource last sent on each leaf port (None: nothing sent yet, 0).
        S_out: per connection, success last sent up (None: 0).
        missing: modules that had no state (their vessels start at V0, nothing sent).
        source: where the state came from, for reports.
    """

    V: np.ndarray
    R_out: np.ndarray | None = None
    S_out: np.ndarray | None = None
    missing: list[str] = field(default_factory=list)
    source: str = "plant"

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
            modules: module id → ``{"V": [v1, v2], "R_out": [r1, r2], "S_out": [s1, s2, s3]}``
                (``S_out`` per parent port 1..3 as a node reports it; ``R_out`` and ``S_out``
                optional). Modules of the mapping that are not in the structure are ignored;
                modules of the structure missing from it start at V0 with nothing sent.
        """
        n = cs.n
        V = np.full((n, L), constants.V0)
        R_out = np.zeros((n, L))
        S_out = np.zeros(cs.e_child.size)
        missing = []
        for i, m in enumerate(cs.ids):
            st = modules.get(m)
            if st is None:
                missing.append(m)
                continue
            V[i] = _pair(st.get("V"), constants.V0)
            if st.get("R_out") is not None:
                R_out[i] = _pair(st.get("R_out"), 0.0)
            s_out = st.get("S_out")
            if s_out is not None:
                for k, e in enumerate(cs.in_edges[i]):
                    if k < len(s_out) and s_out[k] is not None:
                        S_out[e] = float(s_out[k])  # type: ignore[arg-type]
        return cls(V=V, R_out=R_out, S_out=S_out, missing=missing, source=source)


def _pair(v: Sequence[float | None] | None, default: float) -> list[float]:
    if v is None:
        return [default, default]
    return [default if x is None else float(x) for x in list(v)[:L]] + [default] * (L - len(v))


@dataclass(slots=True)
class FoundState:
    """One stable steady state.

    Attributes:
        label: ``A``, ``B``, … (most starts first).
        solution: its values (``Solution``); ``suggestion`` is where to braid next in it.
        starts: indices of the sampled starts that ended here.
        fraction: their share of the sampled starts (1.0 on a forest: proved).
        starved: leaf ports holding a module with several parents that send it (almost)
            no resource in this state: the parent links that carry no flow (less than
            ``STARVED_SHARE`` of the module's R, or all its links when the module itself
            gets less than that share of all R).
        parent_split: module with several parents → ``{parent leaf port: share of its R}``.
        stable: False when a small push away from it does not come back (see ``_stable``).
    """

    label: str
    solution: Solution
    starts: list[int]
    fraction: float
    starved: list[str]
    parent_split: dict[str, dict[str, float]]
    stable: bool = True

    @property
    def suggestion(self) -> str | None:
        s = self.solution.suggestion
        return None if s is None else s.port

    def to_json(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "stable": self.stable,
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
class SteadyStates:
    """Everything :func:`steady_states` found.

    Attributes:
        method: ``"exact"`` (a forest: one state, proved) or ``"multi-start"``.
        states: the distinct stable steady states, most starts first.
        cycles: the cycles or non-settling iterations some starts end in.
        unstable: steady states some starts settled on that a small push leaves.
        start_kinds: per sampled start, ``"V0"``, ``"extreme"`` or ``"random"``.
        reached: the outcome of the documented start: from the plant's vessels when an
            :class:`InitialState` was given (``reached_from == "plant"``), else from V0.
        initial: the plant's state, when given.
        seed: the seed the random starts came from, when known (for reports).
        tolerance, max_iterations: the iteration's settings.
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
    notes: list[str] = field(default_factory=list)

    @property
    def uniqueness(self) -> str:
        """``"proved"`` (forest), ``"sampled"`` (one state, no cycle, from all starts) or ``"none"``."""
        if self.method == "exact":
            return "proved"
        return "sampled" if len(self.states) == 1 and not self.cycles else "none"

    @property
    def unique(self) -> bool:
        return self.uniqueness != "none"

    @property
    def history_dependent(self) -> bool:
        """More than one possible outcome: the plant's history decides which."""
        return len(self.states) + len(self.cycles) > 1

    @property
    def suggestions(self) -> list[str | None]:
        """The suggested leaf of each steady state (in the order of ``states``)."""
        return [s.suggestion for s in self.states]

    @property
    def suggestion_same_in_all(self) -> bool:
        """True when every stable steady state suggests the same leaf and every cycle has
        that leaf first at every iteration."""
        leads = set(self.suggestions)
        for c in self.cycles:
            leads.update(c.cycle.leaders or [None])
        return len(leads) <= 1

    @property
    def converged(self) -> bool:
        return isinstance(self.reached, FoundState)

    def to_json(self) -> dict[str, Any]:
        """The documented ``vmcbraid solve --json`` object, version 2 (docs/model.md)."""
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
            "uniqueness": self.uniqueness,
            "unique": self.unique,
            "history_dependent": self.history_dependent,
            "suggestion_same_in_all": self.suggestion_same_in_all,
            "suggestions": self.suggestions,
            "starts": {"count": len(self.start_kinds), "kinds": kinds, "seed": self.seed},
            "reached_from": self.reached_from,
            "reached": r.label,
            "from": None if init is None else {"source": init.source, "missing": init.missing},
            "states": [s.to_json() for s in self.states],
            "cycles": [c.to_json() for c in self.cycles],
            "unstable_states": [s.to_json() for s in self.unstable],
            **top,
        }


def make_starts(
    cs: CompiledStructure, constants: RunConstants, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[str]]:
    """``count`` initial vessel states ``(count, n, 2)`` and their kinds.

    Start 0 is V0 everywhere. Then one *extreme* start per parent port ``j`` (up to the most
    parents any module has): every module with several parents gets vessel ``v`` on the link
    into its parent port ``j`` (its last port if it has fewer) and 0 on its other parent
    links; all other ports V0. The rest are *random*: every vessel uniform in ``[0, v]``.
    ``v`` is V0, or 1 when V0 is 0.
    """
    if count < 1:
        raise ValueError(f"expected at least 1 start, found {count}")
    n = cs.n
    v = constants.V0 if constants.V0 > 0 else 1.0
    V = np.empty((count, n, L))
    V[0] = constants.V0
    kinds = ["V0"]
    multi = cs.multi_parent()
    n_ext = min(max((len(cs.in_edges[m]) for m in multi), default=0), count - 1)
    flat_in = (cs.e_parent * L + cs.e_leaf).tolist()
    for j in range(n_ext):
        Vj = np.full(n * L, constants.V0)
        for m in multi:
            edges = cs.in_edges[m]
            keep = min(j, len(edges) - 1)
            for k, e in enumerate(edges):
                Vj[flat_in[e]] = v if k == keep else 0.0
        V[1 + j] = Vj.reshape(n, L)
        kinds.append("extreme")
    for k in range(1 + n_ext, count):
        V[k] = rng.uniform(0.0, v, (n, L))
        kinds.append("random")
    return V, kinds


def steady_states(
    structure: Structure | CompiledStructure,
    genome: Genome = Genome.PAPER,
    constants: RunConstants | None = None,
    *,
    starts: int = DEFAULT_STARTS,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    initial: InitialState | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
) -> SteadyStates:
    """Every stable steady state reached from ``starts`` starts, and the plant's.

    Args:
        structure: a :class:`Structure` or a compiled one.
        starts: sampled starts (:func:`make_starts`: V0, extremes, random); ignored on a
            forest, whose one steady state is computed exactly.
        rng: the generator for the random starts (default ``numpy.random.default_rng(seed)``,
            seed 0 when not given): the same seed gives the same starts.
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
        state = _found(cs, "A", named_solution(cs, a, engine="exact"), [], 1.0)
        return SteadyStates("exact", [state], [], [], state, reached_from, initial, seed, tolerance, max_iterations)
    if rng is None:
        rng = np.random.default_rng(0 if seed is None else seed)
        seed = 0 if seed is None else seed
    V, kinds = make_starts(cs, constants, starts, rng)
    K = V.shape[0]
    R_out = np.zeros((K, cs.n, L))
    S_out = np.zeros((K, cs.e_child.size))
    if initial is not None:
        V = np.concatenate([V, initial.V[None]])
        if initial.R_out is not None:
            R_out = np.concatenate([R_out, np.asarray(initial.R_out, dtype=float)[None]])
        else:
            R_out = np.concatenate([R_out, np.zeros((1, cs.n, L))])
        if initial.S_out is not None:
            S_out = np.concatenate([S_out, np.asarray(initial.S_out, dtype=float)[None]])
        else:
            S_out = np.concatenate([S_out, np.zeros((1, cs.e_child.size))])
    bp = cs.batch_plan(genome, constants)
    free_slots = cs.free_slots()
    free_ports = [cs.port_names()[k] for k in free_slots.tolist()]
    b = iterate_chunked(
        bp,
        genome,
        V,
        R_out,
        S_out,
        tolerance=tolerance,
        max_iterations=max_iterations,
        free_slots=free_slots,
        share_tolerance=tolerance,
    )
    total = V.shape[0]
    # cluster the settled ends by their shares (which fix every other value)
    settled = [k for k in range(total) if b.converged[k]]
    shares = b.shares
    assert shares is not None  # iterated with a share tolerance
    groups: list[list[int]] = []
    for k in settled:
        for grp in groups:
            if _same(shares[grp[0]], shares[k]):
                grp.append(k)
                break
        else:
            groups.append([k])
    cyc_groups: list[list[int]] = []
    for k in range(total):
        if b.converged[k]:
            continue
        for grp in cyc_groups:
            if _same_cycle(b, grp[0], k):
                grp.append(k)
                break
        else:
            cyc_groups.append([k])
    stable = _stable(bp, genome, b, [g[0] for g in groups], rng, tolerance, max_iterations)
    outcome_of: dict[int, Outcome] = {}
    order = sorted(range(len(groups)), key=lambda i: (not stable[i], -len(_sampled(groups[i], K)), groups[i][0]))
    states: list[FoundState] = []
    unstable: list[FoundState] = []
    for i in order:
        grp = groups[i]
        sol = named_solution(cs, _row(b, grp[0], tolerance), engine="vector")
        into = states if stable[i] else unstable
        label = _label(len(states)) if stable[i] else f"unstable {len(unstable) + 1}"
        st = _found(cs, label, sol, _sampled(grp, K), len(_sampled(grp, K)) / K, stable=stable[i])
        into.append(st)
        outcome_of.update(dict.fromkeys(grp, st))
    corder = sorted(range(len(cyc_groups)), key=lambda i: (-len(_sampled(cyc_groups[i], K)), cyc_groups[i][0]))
    cycles = []
    for lab, i in enumerate(corder):
        grp = cyc_groups[i]
        rec = b.cycles[grp[0]]
        sol = named_solution(cs, _row(b, grp[0], tolerance), engine="vector")
        cyc = Cycle.from_record(rec, free_ports) if rec is not None else Cycle(None, 0, {}, [], [], 0.0)
        sol.cycle = cyc
        fc = FoundCycle(f"cycle {lab + 1}", cyc, sol, _sampled(grp, K), len(_sampled(grp, K)) / K)
        cycles.append(fc)
        outcome_of.update(dict.fromkeys(grp, fc))
    reached = outcome_of[K if initial is not None else 0]
    return SteadyStates(
        "multi-start", states, cycles, kinds, reached, reached_from, initial, seed, tolerance, max_iterations, unstable
    )


def _sampled(grp: list[int], K: int) -> list[int]:
    """The sampled starts of a group (the plant's start, index K, is not sampled)."""
    return [k for k in grp if k < K]


def _label(i: int) -> str:
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    return letters[i] if i < 26 else f"S{i + 1}"


def _scale(x: np.ndarray) -> float:
    m = float(np.abs(x).max()) if x.size else 0.0
    return m if m > 0 else 1.0


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.abs(a - b).max(initial=0.0) <= SAME_STATE)


def _same_cycle(b: Any, i: int, j: int) -> bool:
    ci, cj = b.cycles[i], b.cycles[j]
    if ci is None or cj is None or ci.period != cj.period or ci.period is None:
        return False
    s = _scale(np.concatenate([ci.R_max, cj.R_max]))
    return bool(
        np.abs(ci.R_min - cj.R_min).max(initial=0.0) <= SAME_STATE * s
        and np.abs(ci.R_max - cj.R_max).max(initial=0.0) <= SAME_STATE * s
    )


def _stable(
    bp: Any,
    genome: Genome,
    b: Any,
    reps: list[int],
    rng: np.random.Generator,
    tolerance: float,
    max_iterations: int,
) -> list[bool]:
    """Whether each settled end state comes back after a small push (``PUSH``, relative).

    Every vessel ``V_i`` becomes ``V_i·(1 + PUSH·u) + PUSH·(V_1 + V_2)·w`` with ``u`` uniform in
    [-1, 1] and ``w`` in [0, 1] (a starved link gets a share of about ``PUSH`` of its
    module's vessels); the pushed state is iterated, and the state is stable when it settles
    back on the same shares. A start
    with symmetric vessels can settle on a symmetric steady state that is not stable (the
    synchronous iteration keeps the symmetry); a real plant's noise leaves it.
    """
    if not reps:
        return []
    V = b.V[reps]
    local = V.sum(axis=2, keepdims=True)  # each module's V_1 + V_2: its own scale
    V = V * (1.0 + PUSH * rng.uniform(-1.0, 1.0, V.shape)) + PUSH * local * rng.uniform(0.0, 1.0, V.shape)
    c = iterate_chunked(
        bp,
        genome,
        V,
        b.R_out[reps],
        b.S_out[reps],
        tolerance=tolerance,
        max_iterations=max_iterations,
        share_tolerance=tolerance,
    )
    before, after = b.shares, c.shares
    assert before is not None and after is not None  # both iterated with a share tolerance
    return [bool(c.converged[j]) and _same(before[k], after[j]) for j, k in enumerate(reps)]


def _found(
    cs: CompiledStructure, label: str, sol: Solution, starts: list[int], fraction: float, stable: bool = True
) -> FoundState:
    a = sol.arrays
    assert a is not None
    names = cs.port_names()
    split: dict[str, dict[str, float]] = {}
    starved = []
    is_root = np.ones(cs.n, dtype=bool)
    is_root[cs.e_child] = False
    R_total = float(a.R[is_root].sum())  # R0 times the number of roots
    for m in cs.multi_parent():
        R_m = float(a.R[m])
        fed = R_m > STARVED_SHARE * R_total
        shares = {}
        for e in cs.in_edges[m]:
            slot = int(cs.e_parent[e]) * L + int(cs.e_leaf[e])
            r = float(a.R_out.ravel()[slot])
            shares[names[slot]] = r / R_m if R_m > 0 else 0.0
            if not fed or r <= STARVED_SHARE * R_m:
                starved.append(names[slot])
        split[cs.ids[m]] = shares
    return FoundState(label, sol, starts, fraction, starved, split, stable)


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
    starts: int = DEFAULT_STARTS,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
) -> SteadyStates:
    """:func:`steady_states` of a running plant: its structure, the leaf sensors and the
    vessels, R sent and S sent of each module's latest record (``V``, ``R_out``, ``S_out``
    per parent port). ``constants`` default to :func:`constants_from_records`."""
    st = plant_structure(structure, records)
    c = constants if constants is not None else constants_from_records(st, records, genome)
    cs = CompiledStructure.from_structure(st)
    modules = {m: {"V": r.V, "R_out": r.R_out, "S_out": r.S_out} for m, r in records.items()}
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


def history_summary(res: SteadyStates) -> dict[str, Any]:
    """What growth advice needs to say about history, as a small JSON object.

    Keys: ``history_dependent``; ``uniqueness``; ``states`` and ``cycles`` (counts);
    ``reached`` (label of the outcome of the plant's vessels, or of V0) and
    ``reached_from``; ``settled`` (that outcome is a steady state); ``settled_suggestion``
    (its suggested leaf, or null when it cycles); ``suggestions`` (per stable state);
    ``suggestion_same_in_all``; ``starved_links`` of the outcome.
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
    }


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
    "history_summary",
    "make_starts",
    "plant_steady_states",
    "plant_structure",
    "steady_states",
]
