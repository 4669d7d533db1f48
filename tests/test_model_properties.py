"""Invariants of the VMC on random structures (hypothesis)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from strategies import genomes, structures
from vmcbraid.model import CompiledStructure, Genome, RunConstants, solve, solve_arrays

PAPER = Genome.PAPER


def _constants(s, **kw):
    return RunConstants.for_max_leaves(max(1, len(s.free_leaves())), **kw)


@settings(max_examples=60, deadline=None)
@given(structures(max_modules=15), genomes)
def test_free_leaf_resource_sums_to_R0_on_trees(s, g):
    c = _constants(s, R0=0.8)
    sol = solve(s, g, c, max_iterations=20_000)
    # on a tree S does not depend on R, so the synchronous iteration always settles; in
    # transients a tip's share and its ancestors' shares come from different iterations
    assert sol.converged
    assert sum(sol.free_leaf_R.values()) == pytest.approx(0.8, abs=1e-9)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(structures(max_modules=15, multi_parent=True), genomes)
def test_resource_is_conserved_with_several_parents_at_steady_state(s, g):
    # on a DAG, shares arrive over paths of different lengths: conservation holds once settled
    # (synchronous iteration with alpha near 1 can also oscillate there: docs/model.md)
    c = _constants(s)
    sol = solve(s, g, c, max_iterations=5_000, tolerance=1e-13)
    assume(sol.converged)
    assert sum(sol.free_leaf_R.values()) == pytest.approx(c.R0 * len(s.roots()), abs=1e-9)


def _assert_unit(a, slack=1e-12):
    for arr in (a.V, a.R_out, a.S_leaf, a.R, a.S_m, a.S_out):
        assert np.all(arr >= 0.0) and np.all(arr <= 1.0 + slack)


@settings(max_examples=60, deadline=None)
@given(structures(max_modules=15), genomes, st.integers(0, 3))
def test_every_value_stays_in_unit_interval_on_trees_at_every_iteration(s, g, extra_leaves):
    # sigma = 1/L_max with L_max >= the number of leaves
    c = RunConstants.for_max_leaves(len(s.free_leaves()) + extra_leaves)
    cs = CompiledStructure.from_structure(s)
    for iterations in (1, 2, 3, 5, 8, 50):
        _assert_unit(solve_arrays(cs, g, c, max_iterations=iterations))


@settings(max_examples=60, deadline=None)
@given(structures(max_modules=15, multi_parent=True), genomes, st.integers(0, 3))
def test_every_value_stays_in_unit_interval_with_several_parents_at_steady_state(s, g, extra_leaves):
    # during transients a module with several parents can sum shares sent at different
    # times and briefly exceed R0 (docs/model.md); the steady state is inside [0, 1]
    c = RunConstants.for_max_leaves(len(s.free_leaves()) + extra_leaves)
    a = solve_arrays(CompiledStructure.from_structure(s), g, c, max_iterations=5_000, tolerance=1e-13)
    assume(a.converged)
    _assert_unit(a, slack=1e-9)


@settings(max_examples=60, deadline=None)
@given(structures(max_modules=12), genomes, st.data())
def test_more_light_on_a_leaf_never_lowers_its_share(s, g, data):
    leaf = data.draw(st.sampled_from(s.free_leaves()))
    c = _constants(s)
    before = solve(s, g, c, max_iterations=20_000)
    brighter = s.copy()
    m = brighter.module(leaf.module)
    old = m.light[leaf.leaf - 1]
    new = data.draw(st.floats(min_value=old, max_value=1.0))
    light = list(m.light)
    light[leaf.leaf - 1] = new
    m.light = (light[0], light[1])
    after = solve(brighter, g, c, max_iterations=20_000)
    assert before.converged and after.converged
    share = lambda sol: {r.port: r.share for r in sol.ranking}[str(leaf)]
    assert share(after) >= share(before) - 1e-9


@settings(max_examples=40, deadline=None)
@given(structures(max_modules=10, multi_parent=True), genomes, st.integers(1, 40))
def test_vector_solver_equals_per_module_step(s, g, iterations):
    c = _constants(s, V0=0.7)
    cs = CompiledStructure.from_structure(s)
    a = solve_arrays(cs, g, c, max_iterations=iterations, engine="vector")
    b = solve_arrays(cs, g, c, max_iterations=iterations, engine="step")
    assert a.iterations == b.iterations
    for x, y in ((a.V, b.V), (a.R_out, b.R_out), (a.S_leaf, b.S_leaf), (a.R, b.R), (a.S_m, b.S_m), (a.S_out, b.S_out)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15)


def test_vector_solver_equals_step_at_convergence_on_a_large_random_tree():
    rng = np.random.default_rng(7)
    cs = CompiledStructure.random_tree(300, rng)
    c = RunConstants.for_max_leaves(301)
    a = solve_arrays(cs, PAPER, c, engine="vector")
    b = solve_arrays(cs, PAPER, c, engine="step")
    assert a.converged and b.converged and a.iterations == b.iterations
    np.testing.assert_allclose(a.R_out, b.R_out, rtol=1e-12, atol=1e-15)
    free = cs.leaf_edge < 0
    assert a.R_out[free].sum() == pytest.approx(1.0)
    assert free.sum() == 301


def test_random_tree_is_a_tree():
    cs = CompiledStructure.random_tree(1000, np.random.default_rng(1))
    assert cs.e_child.size == 999
    assert np.all(cs.e_parent < cs.e_child)  # parents come first
    assert (cs.leaf_edge >= 0).sum() == 999  # each connection occupies one leaf port
    assert len(np.unique(cs.e_parent * 2 + cs.e_leaf)) == 999
