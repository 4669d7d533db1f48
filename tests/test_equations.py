"""One equation each: the resource split, the success split and the vessel update of
``vmcbraid.model.vmc``, and the one breadth-first plan of a forest (``TreePlan``) that the
exact engine and the twin's link-aware state both pass over.

Every engine calls these functions, so what is checked here is that the float path (a
module's step, the small loops) and the array path (the batched and vectorised engines)
give the same numbers bit for bit, and that the plan is the same however it is built.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from strategies import structures
from vmcbraid.model import CompiledStructure, Genome, RunConstants
from vmcbraid.model.tree import SMALL, NotAForestError, TreePlan
from vmcbraid.model.vmc import resource_split, success_split, vessel_target, vessel_update

PAPER = Genome.PAPER
vessel = st.one_of(st.just(0.0), st.floats(min_value=1e-150, max_value=1.0))  # products stay normal numbers
positive = st.floats(min_value=1e-300, max_value=1.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(positive, vessel, vessel), min_size=1, max_size=30))
def test_resource_split_floats_and_arrays_agree_bit_for_bit(rows):
    R, V1, V2 = (np.array(x) for x in zip(*rows))
    a, b = resource_split(R, V1, V2)
    out1, out2 = np.empty_like(R), np.empty_like(R)
    c, d = resource_split(R, V1, V2, out1=out1, out2=out2)
    assert c is out1 and d is out2
    for k, (r, v1, v2) in enumerate(rows):
        x, y = resource_split(r, v1, v2)
        assert (x, y) == (a[k], b[k]) == (c[k], d[k])
        if v1 + v2 > 0.0:
            assert (x, y) == (r * v1 / (v1 + v2), r * v2 / (v1 + v2))
            assert x + y == pytest.approx(r, rel=1e-15)
        else:  # no vessel to follow: half each
            assert x == y == r / 2


def test_resource_split_examples():
    assert resource_split(1.0, 1.0, 0.25) == (0.8, 0.2)
    assert resource_split(0.6, 0.0, 0.0) == (0.3, 0.3)
    assert resource_split(0.6, 0.0, 2.0) == (0.0, 0.6)
    # strided outputs: the leaf axis of a (K, n, 2) array, as the batched engine writes it
    V = np.array([[[1.0, 0.25], [0.0, 0.0]], [[0.0, 3.0], [2.0, 2.0]]])
    R = np.array([[1.0, 0.6], [0.5, 0.2]])
    out = np.empty_like(V)
    resource_split(R, V[:, :, 0], V[:, :, 1], out1=out[:, :, 0], out2=out[:, :, 1])
    np.testing.assert_array_equal(out, [[[0.8, 0.2], [0.3, 0.3]], [[0.0, 0.5], [0.1, 0.1]]])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(vessel, vessel, vessel, st.integers(1, 3)), min_size=1, max_size=30))
def test_success_split_floats_and_arrays_agree_bit_for_bit(rows):
    S, Rp, Rm, k = (np.array(x, dtype=float) for x in zip(*rows))
    arr = success_split(S, Rp, Rm, k)
    for j, (s, rp, rm, kk) in enumerate(rows):
        x = success_split(s, rp, rm, kk)
        assert x == arr[j]
        assert x == (s * rp / rm if rm > 0.0 else s / kk)


def test_success_split_examples():
    # a module with S = 0.3 and R = 0.5, of which 0.4 came from this parent
    assert success_split(0.3, 0.4, 0.5, 2) == pytest.approx(0.24, rel=1e-15)
    # no resource from any parent: equal parts of S over the connected parents
    assert success_split(0.3, 0.0, 0.0, 3) == 0.3 / 3
    np.testing.assert_array_equal(
        success_split(np.array([0.3, 0.3]), np.array([0.4, 0.0]), np.array([0.5, 0.0]), 2), [0.3 * 0.4 / 0.5, 0.15]
    )


@settings(max_examples=100, deadline=None)
@given(
    st.floats(min_value=0.1, max_value=4.0),
    st.lists(vessel, min_size=1, max_size=20),
    st.lists(vessel, min_size=1, max_size=20),
)
def test_vessel_update_and_target_floats_and_arrays_agree(beta, S, V):
    g = Genome(**{**PAPER.to_dict(), "beta": beta})
    k = min(len(S), len(V))
    Sa, Va = np.array(S[:k]), np.array(V[:k])
    out = np.empty(k)
    arr = vessel_update(g, Va, Sa)
    into = vessel_update(g, Va, Sa, out=out)
    tgt = vessel_target(beta, Sa)
    for j in range(k):
        assert vessel_update(g, V[j], S[j]) == arr[j] == into[j]
        assert vessel_target(beta, S[j]) == tgt[j]
    # the target is the fixed point of the update
    np.testing.assert_array_equal(vessel_update(g, tgt, Sa), tgt)


def test_vessel_target_squares_at_the_papers_beta():
    assert vessel_target(2.0, 0.5) == 0.25
    assert vessel_target(3.0, 0.5) == 0.125
    np.testing.assert_array_equal(vessel_target(2.0, np.array([0.5, 0.1])), [0.25, 0.1 * 0.1])


# --- one plan ------------------------------------------------------------------------------------
def _fields(plan: TreePlan) -> dict:
    out = {}
    for name in TreePlan.__slots__:
        x = getattr(plan, name)
        if isinstance(x, np.ndarray):
            x = ("array", x.tolist())
        elif isinstance(x, tuple) and x and isinstance(x[0], (np.ndarray, slice)):
            x = tuple(("slice", s.start, s.stop) if isinstance(s, slice) else ("array", s.tolist()) for s in x)
        out[name] = x
    return out


def _numpy_plan(cs: CompiledStructure) -> TreePlan:
    """The plan by the array operations (the path of forests above ``SMALL`` modules), for a
    forest of any size: the same connections padded with modules that nothing links to
    would change the plan, so the array path is reached by calling it directly."""
    return TreePlan._build_numpy(cs.e_parent, cs.e_leaf, cs.e_child, cs.n, cs.ids)


@settings(max_examples=60, deadline=None)
@given(structures(max_modules=40), st.booleans())
def test_the_plan_is_the_same_by_loop_and_by_arrays(s, renumber):
    cs = CompiledStructure.from_structure(s)
    if renumber:  # connections whose children are not in increasing order
        cs = cs.breadth_first()
    small = TreePlan.build(cs.e_parent, cs.e_leaf, cs.e_child, cs.n, cs.ids)
    assert _fields(small) == _fields(_numpy_plan(cs))
    if not renumber:
        assert _fields(TreePlan.of(s)) == _fields(small)


def test_the_plan_of_a_structure_with_names_and_levels():
    cs = CompiledStructure.random_tree(SMALL + 50, np.random.default_rng(5))
    big = TreePlan.build(cs.e_parent, cs.e_leaf, cs.e_child, cs.n, cs.ids)
    assert _fields(big) == _fields(
        TreePlan._build_small(*(x.tolist() for x in (cs.e_parent, cs.e_leaf, cs.e_child)), cs.n, cs.ids)
    )
    n = cs.n
    # every level is one range; the children of a level's occupied leaves are the next level, in order
    for d, (a, b) in enumerate(big.bounds[:-1]):
        occ = np.arange(2 * n)[big.occupied[d]]
        assert [big.child[f] for f in occ.tolist()] == list(range(*big.bounds[d + 1]))
        assert (occ // 2 >= a).all() and (occ // 2 < b).all()
    assert sorted(big.free_leaves.tolist()) == np.flatnonzero(big.free.ravel()).tolist()
    names = cs.port_names()
    assert list(big.ports) == [names[k] for k in np.flatnonzero(cs.leaf_edge.ravel() < 0).tolist()]
    assert big.levels == len(big.bounds) and big.perm[big.inv].tolist() == list(range(n))


def test_the_plan_refuses_several_parents():
    cs = CompiledStructure.random_braided(30, np.random.default_rng(2), several=0.5)
    with pytest.raises(NotAForestError):
        TreePlan.build(cs.e_parent, cs.e_leaf, cs.e_child, cs.n)
    with pytest.raises(NotAForestError):
        TreePlan._build_numpy(cs.e_parent, cs.e_leaf, cs.e_child, cs.n, None)


def test_the_link_aware_state_without_noise_is_the_exact_engine_on_the_same_plan():
    # the twin's link-aware state and the exact engine pass over one plan: with ideal links
    # (no noise, no quantisation) they give the same R at every free leaf, bit for bit
    from vmcbraid.model import steady_state
    from vmcbraid.twin.linkstate import forest_link_state

    rng = np.random.default_rng(8)
    for n in (1, 5, 30):
        cs = CompiledStructure.random_tree(n, rng)
        c = RunConstants.for_max_leaves(n + 1)
        plan = TreePlan.build(cs.e_parent, cs.e_leaf, cs.e_child, cs.n, cs.ids)
        st_ = forest_link_state(plan, cs.tilt, cs.light, PAPER, c, 0.0, 0.0)
        exact = steady_state(cs, PAPER, c).free_leaf_R
        assert st_.free_leaf_R() == {p: exact[p] for p in st_.ports}
