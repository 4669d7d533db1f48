"""Steady states: the exact engine on trees, several stable states and cycles with several
parents, the plant's own start (issue 12, the solver's side; issue 9 item 1).

The oracles here are independent of the batched array code: a per-module loop over
``vmcbraid.model.step`` (what a node runs), and the closed-form tree passes written out
module by module.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT, VMCBRAID
from strategies import genomes, structures
from vmcbraid.files import load_structure
from vmcbraid.model import (
    CompiledStructure,
    Genome,
    ModuleState,
    NotAForestError,
    RunConstants,
    StepInputs,
    Structure,
    solve,
    solve_arrays,
    steady_state,
    step,
)
from vmcbraid.model.iterate import moving_away
from vmcbraid.model.iterate import settled as settled_rule
from vmcbraid.model.multistart import InitialState, equation_residual, make_starts, steady_states
from vmcbraid.node.state import NodeState, StateStore

TWO_PARENTS = ROOT / "examples" / "two-parents.toml"
CYCLE = ROOT / "examples" / "cycle.toml"
PAPER = Genome.PAPER


def _constants(s, **kw):
    return RunConstants.for_max_leaves(max(1, len(s.free_leaves())), **kw)


# --- an independent oracle: Jacobi iteration with the per-module step() -----------------
def _step_all(cs, g, c, V, R_out, S_out):
    """One synchronous iteration of every module through ``step()``; returns the new
    (V, R_out, S_out) as lists."""
    e_parent, e_leaf = cs.e_parent.tolist(), cs.e_leaf.tolist()
    leaf_edge = cs.leaf_edge.tolist()
    nV, nR, nS = [None] * cs.n, [None] * cs.n, list(S_out)
    for m in range(cs.n):
        inputs = StepInputs(
            R_in=[R_out[e_parent[e]][e_leaf[e]] for e in cs.in_edges[m]],
            S_child=[None if e < 0 else S_out[e] for e in leaf_edge[m]],
            tilt=cs.tilt[m].tolist(),
            light=cs.light[m].tolist(),
        )
        state, out = step(g, c, ModuleState(tuple(V[m])), inputs)
        nV[m], nR[m] = list(state.V), list(out.R_out)
        for k, e in enumerate(cs.in_edges[m]):
            nS[e] = out.S_out[k]
    return nV, nR, nS


def _iterate_steps(cs, g, c, V, tol=1e-12, max_it=3000, min_it=0, R_out=None, S_out=None):
    """Iterate from vessels V with what was sent (default: nothing); settled when, after at
    least ``min_it`` iterations, no value changes by more than ``tol`` in one iteration."""
    V = [list(v) for v in np.asarray(V).tolist()]
    R_out = [[0.0, 0.0] for _ in range(cs.n)] if R_out is None else np.asarray(R_out).tolist()
    S_out = [0.0] * cs.e_child.size if S_out is None else np.asarray(S_out).tolist()
    for it in range(max_it):
        nV, nR, nS = _step_all(cs, g, c, V, R_out, S_out)
        change = max(
            max(abs(a - b) for x, y in zip(nV, V) for a, b in zip(x, y)),
            max(abs(a - b) for x, y in zip(nR, R_out) for a, b in zip(x, y)),
            max((abs(a - b) for a, b in zip(nS, S_out)), default=0.0),
        )
        V, R_out, S_out = nV, nR, nS
        if change <= tol and it + 1 >= min_it:
            return np.array(V), np.array(R_out), np.array(S_out), True
    return np.array(V), np.array(R_out), np.array(S_out), False


def _step_residual(cs, g, c, a):
    """Largest change of V, R sent and S sent in one step() iteration from a state."""
    V, R_out, S_out = a.V.tolist(), a.R_out.tolist(), a.S_out.tolist()
    nV, nR, nS = _step_all(cs, g, c, V, R_out, S_out)
    return max(
        float(np.abs(np.array(nV) - a.V).max()),
        float(np.abs(np.array(nR) - a.R_out).max()),
        float(np.abs(np.array(nS) - a.S_out).max(initial=0.0)),
    )


def _near(a_V, a_R, b, scale=1e-6):
    """The same steady state: every R sent within ``scale`` of the largest. (R is what a
    state means for growth; V can still be decaying towards 0 at ports whose success is 0,
    where the split between two such ports keeps the ratio of their starting vessels.)"""
    sR = max(float(np.abs(b.R_out).max()), 1e-300)
    return float(np.abs(a_R - b.R_out).max()) <= scale * sR


# --- A. the exact engine on trees ------------------------------------------------------------
# Genome weights and sensor readings at the resolution they have in practice (0, or at least
# 1e-3; sensors to 4 decimals). With a production of 1e-117 next to a vessel still decaying
# from V0, the iteration's R does not move in floating point until the decay has crossed
# that 1e-117, and it stops early on an answer the exact engine does not share.
weight = st.one_of(st.just(0.0), st.floats(min_value=1e-3, max_value=1.0))
practical_genomes = st.builds(
    Genome,
    omega_c=weight,
    omega_phi=weight,
    omega_lambda=weight,
    rho_c=weight,
    rho_phi=weight,
    rho_lambda=weight,
    alpha=st.floats(min_value=0.05, max_value=1.0),
    beta=st.floats(min_value=0.5, max_value=4.0),
)


def _rounded(s):
    for m in s:
        m.light = (round(m.light[0], 4), round(m.light[1], 4))
        m.tilt = (round(m.tilt[0], 4), round(m.tilt[1], 4))
    return s


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(structures(max_modules=25).map(_rounded), practical_genomes, st.floats(min_value=0.0, max_value=1.0))
def test_exact_tree_engine_agrees_with_iterating_to_1e_12(s, g, R0):
    c = _constants(s, R0=R0)
    cs = CompiledStructure.from_structure(s)
    exact = solve_arrays(cs, g, c, engine="exact")
    # iterate far below the exact engine's error: the iteration's distance to its fixed
    # point is about tolerance / alpha
    it = solve_arrays(cs, g, c, engine="vector", tolerance=1e-15, max_iterations=200_000)
    assert exact.converged and exact.iterations == 0
    for x, y in (
        (exact.V, it.V),
        (exact.R_out, it.R_out),
        (exact.S_m, it.S_m),
        (exact.R, it.R),
        (exact.S_out, it.S_out),
    ):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_exact_tree_engine_on_a_large_random_tree_and_a_long_chain():
    cs = CompiledStructure.random_tree(5000, np.random.default_rng(3))
    c = RunConstants.for_max_leaves(5001)
    a = solve_arrays(cs, PAPER, c, engine="exact")
    b = solve_arrays(cs, PAPER, c, engine="vector", tolerance=1e-16, max_iterations=20_000)
    np.testing.assert_allclose(a.R_out, b.R_out, rtol=0, atol=1e-12)
    assert a.R_out[cs.leaf_edge < 0].sum() == pytest.approx(1.0, abs=1e-12)
    chain = Structure()
    for i in range(200):
        chain.add_module(f"C{i}", light=(0.3, 0.7), tilt=(0.9, 0.4))
        if i:
            chain.attach(f"C{i}", f"C{i - 1}-2")
    cc = CompiledStructure.from_structure(chain)
    assert cc.tree_plan().levels == 200
    e = solve_arrays(cc, PAPER, _constants(chain), engine="exact")
    # a step moves the news one level down the chain: 200 steps, then rounding keeps the changes
    # near 1e-15 (the step engine's difference from the exact one: 8e-4 after 300, 1e-15 after 500)
    v = solve_arrays(cc, PAPER, _constants(chain), engine="step", tolerance=1e-15, max_iterations=1000)
    np.testing.assert_allclose(e.R_out, v.R_out, rtol=0, atol=1e-12)


def test_exact_engine_by_hand_on_two_modules():
    # M2 on M1-2; sigma = 1/3, paper genome. Written out: S bottom-up, V = S^2, R top-down.
    s = Structure()
    s.add_module("M1", light=(0.4, 0.8), tilt=(1.0, 0.5))
    s.add_module("M2", light=(1.0, 0.0), tilt=(0.5, 1.0))
    s.attach("M2", "M1-2")
    sig = 1 / 3
    S21, S22 = sig * (0.5 * 0.5 + 0.5 * 1.0), sig * (0.5 * 1.0 + 0.5 * 0.0)
    S2 = (0.9 + 0.1 * 0.75) * (S21 + S22)
    S11 = sig * (0.5 * 1.0 + 0.5 * 0.4)
    R12 = S2**2 / (S11**2 + S2**2)
    sol = steady_state(s, PAPER, RunConstants(sigma=sig))
    assert sol.engine == "exact" and sol.converged and sol.iterations == 0
    assert sol.S["M2"] == pytest.approx(S2, rel=1e-14)
    assert sol.free_leaf_R["M1-1"] == pytest.approx(1 - R12, rel=1e-14)
    assert sol.free_leaf_R["M2-1"] == pytest.approx(R12 * S21**2 / (S21**2 + S22**2), rel=1e-14)
    assert sol.V["M1-2"] == pytest.approx(S2**2, rel=1e-14)


def test_steady_state_takes_sensors_per_call_on_a_compiled_structure():
    rng = np.random.default_rng(4)
    cs = CompiledStructure.random_tree(20, rng)
    c = RunConstants.for_max_leaves(21)
    plan = cs.tree_plan()
    for _ in range(3):
        tilt, light = rng.random((20, 2)), rng.random((20, 2))
        sol = steady_state(cs, PAPER, c, tilt=tilt, light=light)
        assert cs.tree_plan() is plan  # compiled once, reused
        other = CompiledStructure(cs.ids, cs.e_parent, cs.e_leaf, cs.e_child, cs.leaf_edge, tilt, light, cs.in_edges)
        ref = solve_arrays(other, PAPER, c, engine="vector", tolerance=1e-15, max_iterations=100_000)
        np.testing.assert_allclose(sol.arrays.R_out, ref.R_out, rtol=0, atol=1e-12)
        assert sol.suggestion.port == max(sol.free_leaf_R, key=sol.free_leaf_R.get)
        assert [r.port for r in sol.ranking] == sorted(sol.free_leaf_R, key=lambda p: -sol.free_leaf_R[p])
    with pytest.raises(ValueError, match="shape"):
        steady_state(cs, PAPER, c, tilt=np.zeros((3, 2)))


def test_steady_state_refuses_several_parents():
    st_, c = load_structure(TWO_PARENTS)
    with pytest.raises(NotAForestError, match="several parents"):
        steady_state(st_, PAPER, c)


@settings(max_examples=40, deadline=None)
@given(structures(max_modules=12), genomes)
def test_trees_report_exactly_one_state_by_proof(s, g):
    res = steady_states(s, g, _constants(s))
    assert res.method == "exact" and res.uniqueness == "proved" and res.unique
    assert len(res.states) == 1 and not res.cycles and not res.history_dependent
    assert res.reached is res.states[0]
    assert _step_residual(CompiledStructure.from_structure(s), g, _constants(s), res.states[0].solution.arrays) <= 1e-12


# --- B. several parents: the smallest example ---------------------------------------------------
def test_smallest_example_has_exactly_two_steady_states():
    s, c = load_structure(TWO_PARENTS)
    cs = CompiledStructure.from_structure(s)
    res = steady_states(cs, PAPER, c, starts=64, rng=np.random.default_rng(11))
    assert len(res.states) == 2 and not res.cycles and not res.unstable
    assert res.history_dependent and not res.unique
    by_starved = {tuple(x.starved): x for x in res.states}
    assert set(by_starved) == {("M2-1",), ("M1-1",)}
    a, b = by_starved[("M2-1",)], by_starved[("M1-1",)]
    assert res.reached is a  # updating all modules at once from V0: M2-1's vessel -> 0
    assert a.solution.V["M2-1"] < 1e-15 and b.solution.V["M1-1"] < 1e-15
    assert abs(a.solution.free_leaf_R["M2-2"] - b.solution.free_leaf_R["M2-2"]) == pytest.approx(0.043, abs=1e-3)
    for x in res.states:
        assert _step_residual(cs, PAPER, c, x.solution.arrays) <= 1e-10
        assert sum(x.solution.free_leaf_R.values()) == pytest.approx(1.0, abs=1e-9)
    assert res.suggestion_same_in_all and a.suggestion == b.suggestion == "M3-1"


@pytest.mark.parametrize("seed", range(6))
def test_smallest_example_updated_one_module_at_a_time_ends_in_a_reported_state(seed):
    # modules updated one at a time in random order (as asynchronous modules do), from
    # random vessels: the plant ends in one of the two reported states
    s, c = load_structure(TWO_PARENTS)
    cs = CompiledStructure.from_structure(s)
    rng = np.random.default_rng(seed)
    V = rng.uniform(0.0, 0.05, (cs.n, 2)).tolist()
    R_out = [[0.0, 0.0] for _ in range(cs.n)]
    S_out = [0.0] * cs.e_child.size
    for m in rng.integers(0, cs.n, 3000).tolist():
        inputs = StepInputs(
            R_in=[R_out[int(cs.e_parent[e])][int(cs.e_leaf[e])] for e in cs.in_edges[m]],
            S_child=[None if e < 0 else S_out[e] for e in cs.leaf_edge[m].tolist()],
            tilt=cs.tilt[m].tolist(),
            light=cs.light[m].tolist(),
        )
        state, out = step(PAPER, c, ModuleState(tuple(V[m])), inputs)
        V[m], R_out[m] = list(state.V), list(out.R_out)
        for k, e in enumerate(cs.in_edges[m]):
            S_out[e] = out.S_out[k]
    res = steady_states(cs, PAPER, c)
    hits = [x.label for x in res.states if _near(np.array(V), np.array(R_out), x.solution.arrays)]
    assert len(hits) == 1
    # and the start from those vessels is predicted to stay there
    plant = steady_states(
        cs, PAPER, c, initial=InitialState(V=np.array(V), R_out=np.array(R_out), S_out=np.array(S_out))
    )
    assert plant.reached.label == hits[0]


def test_from_the_plant_vessels_reports_the_state_they_lead_to():
    s, c = load_structure(TWO_PARENTS)
    cs = CompiledStructure.from_structure(s)
    res = steady_states(cs, PAPER, c)
    for x in res.states:
        # a plant near state x, its vessels pushed by 20 %: it goes back to x
        V = x.solution.arrays.V * np.random.default_rng(1).uniform(0.8, 1.2, (cs.n, 2))
        near = steady_states(cs, PAPER, c, initial=InitialState(V=V, R_out=x.solution.arrays.R_out))
        assert near.reached_from == "plant" and near.reached.label == x.label
        assert near.converged


# --- B. several parents: random structures (hypothesis) ------------------------------------------
# The oracle below stops on absolute changes only: where a vessel's target is tiny (1e-30)
# its R can stay on a plateau while the vessel decays from V0, and a stop on absolute
# changes comes too early. So it runs at least 1500 iterations, with alpha >= 0.2 (a
# decay of 1e-30 in at most 310) and practical weights; omega_c and rho_c > 0, so that every
# port carries some success (where both ports of a module carry none, their vessels decay
# together and the split keeps the ratio they started with: docs/model.md).
loop_genomes = st.builds(
    Genome,
    omega_c=st.floats(min_value=1e-3, max_value=1.0),
    omega_phi=weight,
    omega_lambda=weight,
    rho_c=st.floats(min_value=1e-3, max_value=1.0),
    rho_phi=weight,
    rho_lambda=weight,
    alpha=st.floats(min_value=0.2, max_value=1.0),
    # near beta = 1 the splits are nearly neutral (at 1 whole families of them are steady)
    # and settling takes more than the iteration budget here
    beta=st.one_of(st.floats(min_value=0.5, max_value=0.9), st.floats(min_value=1.1, max_value=4.0)),
)


@pytest.mark.slow
# the same 25 examples on every run: CI must not fail at random; counterexamples found by random runs are reported (issue 19)
@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(structures(max_modules=7, multi_parent=True).map(_rounded), loop_genomes, st.integers(0, 2**32 - 1))
def test_every_reported_state_satisfies_the_equations_and_holds_every_start(s, g, seed):
    c = _constants(s)
    cs = CompiledStructure.from_structure(s)
    res = steady_states(cs, g, c, starts=8, rng=np.random.default_rng(seed), max_iterations=3000)
    if cs.is_forest():
        assert len(res.states) == 1 and res.uniqueness == "proved"
        return
    for x in res.states + res.unstable:
        assert _step_residual(cs, g, c, x.solution.arrays) <= 1e-10
        assert equation_residual(cs, g, c, x.solution.arrays) <= 1e-10
    members = {}
    for o in res.states + res.unstable + res.cycles:
        for k in o.starts:
            assert k not in members  # every start is accounted for once
            members[k] = o
    K = len(res.start_kinds)
    assert sorted(members) == list(range(K))
    first, _ = make_starts(cs, c, 8, np.random.default_rng(seed), genome=g)
    assert first.kinds == res.start_kinds[: len(first)]  # the later starts depend on what was found
    # V0, an extreme start, and one of every other kind of the first starts (random vessels
    # with nothing sent, with their flows running, loop extremes, faces), iterated independently
    picks = [0, 1] + [first.kinds.index(k) for k in dict.fromkeys(first.kinds[2:])]
    for k in picks:
        o = members[k]
        # an unstable state is left after a while by rounding alone: stop there at once
        at_least = 0 if o in res.unstable else 1500
        V, R_out, _, settled = _iterate_steps(
            cs, g, c, first.V[k], max_it=3000, min_it=at_least, R_out=first.R_out[k], S_out=first.S_out[k]
        )
        if settled:
            assert o in res.states + res.unstable and _near(V, R_out, o.solution.arrays)
        else:
            assert o in res.cycles


# --- B. cycles --------------------------------------------------------------------------------
@pytest.mark.slow
def test_cycling_structure_is_reported_as_a_cycle_not_a_steady_state():
    s, c = load_structure(CYCLE)
    cs = CompiledStructure.from_structure(s)
    res = steady_states(cs, PAPER, c)
    r = res.reached
    assert not res.converged and r.label.startswith("cycle")
    cyc = r.cycle
    assert cyc.period == 2 and set(cyc.rank_changes) == {"M2-2", "M3-2"} and cyc.leaders == ["M4-1"]
    lo, hi = cyc.R_range["M3-2"]
    assert hi - lo > 0.05
    # independently: from V0 the step() iteration comes back every 2 iterations, not every 1
    V = [[c.V0, c.V0] for _ in range(cs.n)]
    R_out = [[0.0, 0.0] for _ in range(cs.n)]
    S_out = [0.0] * cs.e_child.size
    seen = []
    for _ in range(3000):
        V, R_out, S_out = _step_all(cs, PAPER, c, V, R_out, S_out)
        seen.append(np.array(R_out).ravel())
    assert np.abs(seen[-1] - seen[-3]).max() < 1e-9 < np.abs(seen[-1] - seen[-2]).max()
    free = [i for i, p in enumerate(cs.port_names()) if p in cyc.R_range]
    for i, p in zip(free, [cs.port_names()[i] for i in free]):
        lo, hi = cyc.R_range[p]
        assert min(seen[-1][i], seen[-2][i]) == pytest.approx(lo, abs=1e-9)
        assert max(seen[-1][i], seen[-2][i]) == pytest.approx(hi, abs=1e-9)
    # solve() from V0 says the same: not converged, with the cycle
    sol = solve(s, PAPER, c)
    assert not sol.converged and sol.cycle is not None and sol.cycle.period == 2
    assert sol.to_json()["suggestion"] is None


def test_a_start_passing_near_an_unstable_cycle_is_not_a_cycle():
    # M2 on both leaves of M1, beta < 1, alpha just below 1: from the extreme start (vessel 0
    # on M1-2) the iteration swings with period 2 while 1e-16 on M1-2 grows (1e-8, 1e-4, ...)
    # and then settles where both links feed M2; step() settles there too
    s = Structure()
    s.add_module("M1", light=(0.0, 0.0), tilt=(0.0, 0.0))
    s.add_module("M2", light=(0.0, 0.0), tilt=(0.0, 0.0))
    s.attach("M2", "M1-1")
    s.attach("M2", "M1-2")
    g = Genome(omega_c=1, omega_phi=0, omega_lambda=0, rho_c=1, rho_phi=0, rho_lambda=0, alpha=1 - 2**-53, beta=0.5)
    c, cs = _constants(s), CompiledStructure.from_structure(s)
    res = steady_states(cs, g, c, starts=8, rng=np.random.default_rng(0), max_iterations=3000)
    assert res.start_kinds[1] == "extreme" and not res.cycles
    o = next(x for x in res.states + res.unstable if 1 in x.starts)
    first, _ = make_starts(cs, c, 8, np.random.default_rng(0), genome=g)
    V, R_out, _, settled = _iterate_steps(cs, g, c, first.V[1], min_it=1500)
    assert settled and _near(V, R_out, o.solution.arrays)
    assert o.stable and o.parent_split["M2"]["M1-2"] == pytest.approx(0.5, abs=1e-6)


def test_a_start_slowly_leaving_an_unstable_cycle_is_not_a_cycle():
    # the same plant with beta = 1.5: from both extreme starts the iteration swings with period
    # 2 while M1's split drifts from half-half by 1e-15, 1e-13, 1e-11 (about a sixth more every
    # iteration): after the 64 iterations that confirm a period it is still within 1e-9 of
    # where the record began, but its shares move away from one period to the next; step()
    # settles where M2 is fed through one link
    s = Structure()
    s.add_module("M1", light=(0.0, 0.0), tilt=(0.0, 0.0))
    s.add_module("M2", light=(0.0, 0.0), tilt=(0.0, 0.0))
    s.attach("M2", "M1-1")
    s.attach("M2", "M1-2")
    g = Genome(omega_c=1, omega_phi=0, omega_lambda=0, rho_c=1, rho_phi=0, rho_lambda=0, alpha=1 - 2**-53, beta=1.5)
    c, cs = _constants(s), CompiledStructure.from_structure(s)
    res = steady_states(cs, g, c, starts=8, rng=np.random.default_rng(0), max_iterations=3000)
    assert res.start_kinds[1:3] == ["extreme", "extreme"] and not res.cycles
    first, _ = make_starts(cs, c, 8, np.random.default_rng(0), genome=g)
    for k in (1, 2):
        o = next(x for x in res.states if k in x.starts)
        V, R_out, _, settled = _iterate_steps(cs, g, c, first.V[k], min_it=1500)
        assert settled and _near(V, R_out, o.solution.arrays)
        assert len(o.starved) == 1


def _chain_of_six():
    """RPN2 on both leaves of RPN1, RPN3 on RPN2-1, RPN4 on RPN3-1, RPN2-2 and RPN3-2, RPN5 on
    both leaves of RPN4, RPN6 on both leaves of RPN5."""
    s = Structure()
    for i in range(1, 7):
        s.add_module(f"RPN{i}", "L0" if i == 1 else "L1")
    for child, ports in (
        ("RPN2", ("RPN1-1", "RPN1-2")),
        ("RPN3", ("RPN2-1",)),
        ("RPN4", ("RPN3-1", "RPN2-2", "RPN3-2")),
        ("RPN5", ("RPN4-1", "RPN4-2")),
        ("RPN6", ("RPN5-1", "RPN5-2")),
    ):
        for port in ports:
            s.attach(child, port)
    return s


def test_a_start_is_not_settled_while_a_trickle_into_a_link_grows():
    # with rho_c = 0.001 every value is tiny: from the extreme starts 1 and 3 RPN2 still sends
    # a few 1e-12 of its R down RPN2-2 when no value changes by 1e-12 any more, and that
    # trickle grows by about a third every iteration until RPN4 is fed through RPN2-2; the
    # start ends in the state the step() iteration run on for 1500 iterations ends in
    s = _chain_of_six()
    g = Genome(
        omega_c=0.9299, omega_phi=0, omega_lambda=0, rho_c=0.001, rho_phi=0, rho_lambda=0, alpha=0.5, beta=1.3151
    )
    c, cs = _constants(s), CompiledStructure.from_structure(s)
    assert c.sigma == 0.5
    res = steady_states(cs, g, c, starts=8, rng=np.random.default_rng(0), max_iterations=3000)
    first, _ = make_starts(cs, c, 8, np.random.default_rng(0), genome=g)
    for k in (1, 3):
        assert first.kinds[k] == "extreme"
        o = next(x for x in res.states + res.unstable + res.cycles if k in x.starts)
        V, R_out, _, settled = _iterate_steps(cs, g, c, first.V[k], max_it=3000, min_it=1500)
        assert settled and o in res.states and _near(V, R_out, o.solution.arrays)


def test_the_settled_rule_waits_for_a_trickle_that_grows_not_for_one_that_shrinks():
    # one module whose leaf 2 gets 2.7e-12 of its R, then 3.5e-12: every value and share
    # changes by less than 1e-12, yet the link is opening
    none = np.zeros((1, 0))
    V_old = np.array([[[1.0, 2.7e-12]]])
    grows = np.array([[[1.0, 3.5e-12]]])
    shrinks = np.array([[[1.0, 2.0e-12]]])
    assert moving_away(V_old, grows, none, none, none, 1e-12).tolist() == [True]
    assert settled_rule(np.array([8e-13]), 1e-12, V_old, grows, none, none, none).tolist() == [False]
    assert settled_rule(np.array([7e-13]), 1e-12, V_old, shrinks, none, none, none).tolist() == [True]
    # the same for a link's part of its child's R, unless what it brings is below what
    # floating point resolves
    G_old, G_new = np.array([[1 - 2.7e-12, 2.7e-12]]), np.array([[1 - 3.5e-12, 3.5e-12]])
    same = np.array([[[0.5, 0.5]]])
    big, tiny = np.array([[1.0, 1.0]]), np.array([[1e-299, 1e-299]])
    assert settled_rule(np.array([0.0]), 1e-12, same, same, G_old, G_new, big).tolist() == [False]
    assert settled_rule(np.array([0.0]), 1e-12, same, same, G_old, G_new, tiny).tolist() == [True]
    # a value that changes by more is not settled, however the shares move
    assert settled_rule(np.array([2e-12]), 1e-12, same, same, none, none, none).tolist() == [False]


def test_not_settling_within_max_iterations_without_a_period():
    s, c = load_structure(TWO_PARENTS)
    slow = Genome(**{**PAPER.to_dict(), "alpha": 0.01})  # settles, but slowly
    res = steady_states(s, slow, c, starts=2, max_iterations=20)
    assert not res.converged
    cyc = res.reached.cycle
    assert cyc.period is None and cyc.iterations == 20


def test_symmetric_start_on_a_ladder_settles_on_an_unstable_state():
    # M2 on both leaves of M1, M3 on both leaves of M2: from V0 the synchronous iteration
    # keeps the symmetry and settles on the half-half split, which a push leaves
    s = Structure()
    for i, m in enumerate(("M1", "M2", "M3")):
        s.add_module(m, light=(0.5, 0.5), tilt=(0.8, 0.8))
        if i:
            prev = ("M1", "M2")[i - 1]
            s.attach(m, f"{prev}-1")
            s.attach(m, f"{prev}-2")
    res = steady_states(s, PAPER, _constants(s), starts=32)
    assert not res.reached.stable and res.reached in res.unstable
    assert all(abs(v - 0.5) < 1e-6 for split in res.reached.parent_split.values() for v in split.values())
    # the stable ones starve one link of each module: 2 x 2 combinations
    assert len(res.states) == 4
    assert all(len(x.starved) == 2 for x in res.states)


# --- the command ------------------------------------------------------------------------------
def _cli(*args):
    return subprocess.run([*VMCBRAID, *args], capture_output=True, text=True, timeout=120)


def test_cli_prints_both_states_of_the_smallest_example():
    r = _cli("solve", str(TWO_PARENTS))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "WARNING: 2 stable steady states: the next growth depends on which one the plant is in" in out
    assert "The suggested leaf is M3-1 in all of them." in out
    assert "state A:" in out and "state B:" in out
    assert "no flow from M2-1" in out and "no flow from M1-1" in out
    rows = [
        line.split()
        for line in out.splitlines()
        if line.split()[:1] and line.split()[0].isdigit() and "-" in line.split()[1]
    ]
    assert [row[1] for row in rows] == ["M3-1", "M2-2", "M3-2"]
    # both states side by side: R of M2-2 in A and in B
    m22 = next(row for row in rows if row[1] == "M2-2")
    assert float(m22[2]) == pytest.approx(0.3604, abs=1e-4) and float(m22[5]) == pytest.approx(0.4034, abs=1e-4)


def test_cli_json_version_3_fields():
    r = _cli("solve", str(TWO_PARENTS), "--json", "--starts", "8", "--seed", "3")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["format"] == "vmcbraid.solution" and doc["version"] == 3
    # 3 modules: every pattern solved and every face searched, so the list is complete
    assert doc["method"] == "exhaustive" and doc["complete"] is True and doc["coverage"]["complete"] is True
    assert doc["uniqueness"] == "none" and doc["history_dependent"] is True
    assert doc["suggestion_same_in_all"] is True and doc["reached_from"] == "V0" and doc["reached"] == "A"
    kinds = doc["starts"]["kinds"]
    assert doc["starts"]["seed"] == 3 and doc["starts"]["count"] == sum(kinds.values())
    # V0, one extreme per parent port, 5 sampled of three kinds, every face (3), a fifth as many pushes
    assert kinds == {"V0": 1, "extreme": 2, "random": 2, "running": 2, "loop": 1, "face": 3, "nearby": 1}
    assert doc["coverage"]["patterns"] == {"total": 2, "solved": 2} and doc["coverage"]["starts"] == kinds
    assert [x["label"] for x in doc["states"]] == ["A", "B"]
    assert sum(x["starts"] for x in doc["states"]) == doc["starts"]["count"]
    for x in doc["states"]:
        assert x["stable"] and x["converged"] and x["suggestion"]["port"] == "M3-1"
        assert abs(sum(x["free_leaf_R"].values()) - 1) < 1e-9
    assert doc["suggestion"]["port"] == "M3-1" and doc["converged"] is True and doc["cycle"] is None
    tree = json.loads(_cli("solve", str(ROOT / "examples" / "paper-five-modules.toml"), "--json").stdout)
    assert tree["method"] == "exact" and tree["uniqueness"] == "proved" and tree["unique"] is True
    assert tree["engine"] == "exact" and len(tree["states"]) == 1 and tree["starts"]["count"] == 0


@pytest.mark.slow
def test_cli_cycle_exits_4_with_no_suggestion():
    r = _cli("solve", str(CYCLE), "--json")
    assert r.returncode == 4, r.stderr
    doc = json.loads(r.stdout)
    assert doc["converged"] is False and doc["suggestion"] is None
    assert doc["cycle"]["period"] == 2 and set(doc["cycle"]["rank_changes"]) == {"M2-2", "M3-2"}
    t = _cli("solve", str(CYCLE))
    assert t.returncode == 4
    assert "NOT settled: the iteration cycles with period 2; M4-1 has the most R at every iteration" in t.stdout
    assert "M2-2, M3-2 change places. No suggestion is settled." in t.stdout
    assert "add the next module" not in t.stdout


@pytest.mark.slow
def test_cli_from_node_state_files_and_a_csv_log(tmp_path):
    s, c = load_structure(TWO_PARENTS)
    res = steady_states(s, PAPER, c)
    b = next(x for x in res.states if x.starved == ["M1-1"])
    folder = tmp_path / "states"
    sol = b.solution
    for m in ("M1", "M2", "M3"):
        StateStore(folder / f"{m}.state.json").save(
            NodeState(
                module=m,
                time=10.0,
                V=[sol.V[f"{m}-1"], sol.V[f"{m}-2"]],
                R_out=[sol.R_port[f"{m}-1"], sol.R_port[f"{m}-2"]],
                genome_checksum=PAPER.checksum(),
            )
        )
    # a station state file next to them is skipped in a folder
    (folder / "station.state.json").write_text(json.dumps({"format": "vmcbraid.station-state", "version": 1}))
    r = _cli("solve", str(TWO_PARENTS), "--from", str(folder), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["reached_from"] == "plant" and doc["from"]["missing"] == []
    assert next(x for x in doc["states"] if x["label"] == doc["reached"])["starved_links"] == ["M1-1"]
    t = _cli("solve", str(TWO_PARENTS), "--from", str(folder))
    assert f"state {doc['reached']} is where the iteration from the plant's vessels ends" in t.stdout
    # the same vessels as the last rows of a CSV log, one module missing
    from vmcbraid.telemetry.schema import RECORD_COLUMNS

    rows = [",".join(RECORD_COLUMNS)]
    for m in ("M1", "M2"):
        cells = dict.fromkeys(RECORD_COLUMNS, "0")
        cells.update(
            module=m,
            boot_id="b",
            genome_checksum=PAPER.checksum(),
            events="",
            V_1=repr(sol.V[f"{m}-1"]),
            V_2=repr(sol.V[f"{m}-2"]),
            R_out_1=repr(sol.R_port[f"{m}-1"]),
            R_out_2=repr(sol.R_port[f"{m}-2"]),
            S_out_1="",
            S_out_2="",
            S_out_3="",
            R_in_1="",
            R_in_2="",
            R_in_3="",
        )
        rows.append(",".join(cells[k] for k in RECORD_COLUMNS))
    log = tmp_path / "log.csv"
    log.write_text("\n".join(rows) + "\n")
    doc2 = json.loads(_cli("solve", str(TWO_PARENTS), "--from", str(log), "--json").stdout)
    assert doc2["from"]["missing"] == ["M3"]
    assert next(x for x in doc2["states"] if x["label"] == doc2["reached"])["starved_links"] == ["M1-1"]


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda p: p.write_text(json.dumps({"format": "vmcbraid.station-state", "version": 1})), "station CSV"),
        (lambda p: p.write_text("{not json"), "not valid JSON"),
        (lambda p: p.write_text('{"a": ' + "[" * 5000 + "]" * 5000 + "}"), "nested deeper than 16 levels"),
        (lambda p: p.write_text("a,b\n1,2\n"), "lacks the column(s) module"),
        (lambda p: p.write_text(json.dumps({"format": "vmcbraid.state", "version": 1, "module": "M1"})), "missing key"),
    ],
)
def test_cli_from_bad_state_is_one_clear_line(tmp_path, make, words):
    p = tmp_path / "bad.json"
    make(p)
    r = _cli("solve", str(TWO_PARENTS), "--from", str(p))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith("vmcbraid: error: ") and str(p) in r.stderr and words in r.stderr


@pytest.mark.slow
def test_cli_from_an_empty_folder_and_bad_starts(tmp_path):
    r = _cli("solve", str(TWO_PARENTS), "--from", str(tmp_path))
    assert r.returncode == 2 and "no node state files" in r.stderr
    r = _cli("solve", str(TWO_PARENTS), "--starts", "0")
    assert r.returncode == 2 and "--starts" in r.stderr


def test_small_tree_loop_equals_the_level_passes():
    from vmcbraid.model.tree import exact_tree

    for n in (1, 2, 7, 60, 128, 300):
        cs = CompiledStructure.random_tree(n, np.random.default_rng(n))
        c = RunConstants.for_max_leaves(n + 1)
        plan = cs.tree_plan()
        small = exact_tree(plan, PAPER, c, cs.tilt, cs.light, loop_up_to=n)
        levels = exact_tree(plan, PAPER, c, cs.tilt, cs.light, loop_up_to=0)
        for name in ("V", "R_out", "S_leaf", "R", "S_m", "S_out"):
            np.testing.assert_allclose(getattr(small, name), getattr(levels, name), rtol=0, atol=1e-15)
