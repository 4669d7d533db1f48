"""Every stable steady state, each once, and claims only as strong as the search (issue 19).

The oracle is the brute force of ``tests/helpers/bruteforce.py``: its own equations, its own
iteration, its own starts (half with nothing sent, half with the flows their vessels carry
already running) and its own idea of one state (every R sent and S sent alike). The large
check with figures is ``benchmarks/steady_states.py``; here it runs bounded.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.bruteforce import brute_force, compare, observed, random_family, running_flows, same, settle
from vmcbraid.model import CompiledStructure, Genome, RunConstants, Structure
from vmcbraid.model.multistart import InitialState, history_summary, history_words, steady_states

PAPER = Genome.PAPER


def _constants(s: Structure) -> RunConstants:
    return RunConstants.for_max_leaves(max(1, s.free_leaf_count()))


@pytest.mark.slow
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from(["dag", "roots", "chain"]))
def test_small_random_families_against_the_brute_force_on_both_kinds_of_starts(seed, family):
    rng = np.random.default_rng(seed)
    s = random_family(rng, family)
    while len(s) > 6:  # bounded here (up to 6 modules: where the list can be proved complete)
        s = random_family(rng, family)
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    net, brute, _ = brute_force(s, PAPER, c, starts=500, seed=seed % 1000)
    cmp = compare(res, net, brute)
    # no stable state the brute force reached is missed where it changes the suggestion, and
    # no claim is stronger than what the brute force shows
    assert cmp.changes_suggestion == [] and cmp.claims_wrong == []
    if res.complete:
        assert cmp.missed == []  # a complete list has every state the brute force reached
    for x in res.states:
        assert x.stable
    # every start ends once: in a state, an unstable state or a cycle
    ends = sorted(k for o in res.states + res.unstable + res.cycles for k in o.starts)
    assert ends == list(range(len(res.start_kinds)))


def _two_roots() -> Structure:
    s = Structure()
    s.add_module("R1", light=(0.6, 0.3), tilt=(0.8, 0.7))
    s.add_module("R2", light=(0.2, 0.5), tilt=(0.9, 0.6))
    s.add_module("M", light=(0.7, 0.4), tilt=(0.5, 0.9))
    s.attach("M", "R1-1")
    s.attach("M", "R2-1")
    return s


def test_two_roots_whose_states_suggest_leaves_of_different_roots():
    # M hangs from both roots: fed through R1-1, R2's whole R goes to R2-2 (1.0), and the
    # other way round; each state suggests the other root's free leaf
    s = _two_roots()
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive"
    by_starved = {tuple(x.starved): x.suggestion for x in res.states}
    assert by_starved == {("R2-1",): "R2-2", ("R1-1",): "R1-2"}
    assert res.suggestion_same_in_all is False and res.history_dependent is True and res.unique is False
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert {b.suggestion(net) for b in brute} == {"R2-2", "R1-2"} and compare(res, net, brute).missed == []
    count, leaf = history_words(history_summary(res))
    assert count == "2 possible steady states" and leaf == "the suggested leaf is not the same in all of them"


def _dead_leaves() -> Structure:
    # D hangs from B-1 and C-1, E from B-2 and C-2: where D and E are fed through C, both
    # leaves of B feed links without flow, B gets no R, and its vessels are no difference
    s = Structure()
    for m, light in (("A", (0.5, 0.5)), ("B", (0.3, 0.6)), ("C", (0.6, 0.2)), ("D", (0.4, 0.9)), ("E", (0.8, 0.1))):
        s.add_module(m, light=light, tilt=(0.7, 0.6))
    s.attach("B", "A-1")
    s.attach("C", "A-2")
    for child, leaf in (("D", 1), ("E", 2)):
        s.attach(child, f"B-{leaf}")
        s.attach(child, f"C-{leaf}")
    return s


@pytest.mark.slow
def test_a_module_whose_two_leaves_feed_links_without_flow_is_one_state():
    s = _dead_leaves()
    c = _constants(s)
    cs = CompiledStructure.from_structure(s)
    res = steady_states(cs, PAPER, c)
    dead = next(x for x in res.states if sorted(x.starved) == ["B-1", "B-2"])
    assert dead.stable and dead.solution.R["B"] == 0.0
    # the four ways to feed D and E (through B or C each) are the stable states, each once
    assert sorted(tuple(sorted(x.starved)) for x in res.states) == [
        ("B-1", "B-2"),
        ("B-1", "C-2"),
        ("B-2", "C-1"),
        ("C-1", "C-2"),
    ]
    # no unstable state is a copy of a stable one: every unstable one has all four links flowing
    assert all(x.starved == [] for x in res.unstable)
    assert sum(x.fraction for x in res.states + res.unstable) + sum(x.fraction for x in res.cycles) == pytest.approx(1)
    # a plant that settled there, with B's vessels in any ratio (decaying together), is in that
    # state, a stable one: the plant's own start names it
    a = dead.solution.arrays
    for ratio in (0.1, 1.0, 7.0):
        V = a.V.copy()
        V[cs.ids.index("B")] = (1e-6 * ratio, 1e-6)
        plant = steady_states(cs, PAPER, c, initial=InitialState(V=V, R_out=a.R_out, S_out=a.S_out))
        assert plant.reached.label == dead.label and plant.reached.stable
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert compare(res, net, brute).missed == []


def test_claims_are_no_stronger_than_the_search():
    # beta < 1: a closed link is not stable, the exhaustive method does not apply, and the one
    # stable state found (both links feed M2) is "found", not "proved"
    s = Structure()
    s.add_module("M1", light=(0.3, 0.6), tilt=(0.8, 0.4))
    s.add_module("M2", light=(0.5, 0.2), tilt=(0.6, 0.9))
    s.attach("M2", "M1-1")
    s.attach("M2", "M1-2")
    g = Genome(**{**PAPER.to_dict(), "beta": 0.5})
    res = steady_states(s, g, _constants(s))
    assert len(res.states) == 1 and not res.cycles and not res.complete and "beta" in res.coverage.why_not
    assert res.uniqueness == "sampled" and res.unique is None and res.history_dependent is None
    assert res.suggestion_same_in_all is None
    count, leaf = history_words(history_summary(res))
    assert "not proved unique" in count and "more states may exist" in leaf
    doc = res.to_json()
    assert doc["complete"] is False and doc["unique"] is None and doc["suggestion_same_in_all"] is None
    assert sum(doc["coverage"]["starts"].values()) == doc["starts"]["count"]
    # more than 6 modules: searched by starts, and the JSON says so
    big = Structure()
    big.add_module("R", light=(0.5, 0.5), tilt=(0.8, 0.8))
    for i in range(7):
        big.add_module(f"T{i}", light=(0.4, 0.6), tilt=(0.7, 0.7))
        big.attach(f"T{i}", f"{'R' if i == 0 else f'T{i - 1}'}-1")
    big.add_module("X", light=(0.9, 0.2), tilt=(0.6, 0.6))
    big.attach("X", "T6-1")
    big.attach("X", "R-2")
    res = steady_states(big, PAPER, _constants(big))
    assert not res.complete and res.method == "search" and "at most 6 modules" in res.coverage.why_not
    assert len(res.states) == 2 and res.history_dependent is True  # both patterns, solved exactly


def test_the_exhaustive_method_keeps_a_fixed_point_where_a_module_has_both_links_closed():
    # B's two leaves feed D and E, which both have another parent C; F hangs from D and E. In
    # the face where D and E are fed through C alone, B carries no flow (both its links closed)
    # while F is fed through both of its links: a fixed point there, which a rule about a
    # module losing its flow must not drop
    from vmcbraid.model.exhaustive import interior_states
    from vmcbraid.model.loops import flows_from_shares, loop_plan, shares_of

    s = _dead_leaves()
    s.add_module("F", light=(0.2, 0.3), tilt=(0.7, 0.6))
    s.attach("F", "D-1")
    s.attach("F", "E-1")
    cs = CompiledStructure.from_structure(s)
    plan = loop_plan(cs, PAPER, _constants(s))
    inner = interior_states(plan, PAPER)
    edge = {(cs.ids[int(plan.e_parent[e])], cs.ids[int(plan.e_child[e])]): e for e in range(plan.E)}
    b_closed = [
        t
        for t in inner.shares
        if t[edge["B", "D"]] == 0.0 and t[edge["B", "E"]] == 0.0 and 0.0 < t[edge["D", "F"]] < 1.0
    ]
    assert len(b_closed) == 1
    back = shares_of(plan, flows_from_shares(plan, PAPER, b_closed[0][None]))[0]
    assert np.abs(back - b_closed[0]).max() < 1e-12  # a fixed point of the equations


def test_the_smallest_plant_with_a_module_whose_leaves_both_feed_links_without_flow():
    # docs/model.md: A the root, B on A-1, D on B-1 and A-2, E on B-2 and D-1, equal sensors
    s = Structure()
    for m in "ABDE":
        s.add_module(m, light=(0.5, 0.5), tilt=(0.6, 0.6))
    s.attach("B", "A-1")
    for child, ports in (("D", ("B-1", "A-2")), ("E", ("B-2", "D-1"))):
        for p in ports:
            s.attach(child, p)
    res = steady_states(s, PAPER, _constants(s))
    assert res.complete and len(res.states) == 4 and res.unstable == [] and res.cycles == []
    dead = [x for x in res.states if sorted(x.starved) == ["B-1", "B-2"]]
    assert len(dead) == 1 and dead[0].stable and dead[0].solution.R["B"] == 0.0
    assert len(dead[0].starts) > 1  # many starts, one state


def test_a_module_on_two_roots_whose_leaves_both_feed_one_module_is_proved_complete():
    # M3 on both roots (M1-2, M2-2); M4 on M3-2, M1-1 and M3-1. Where M4 is fed through M1-1,
    # M3 loses all its flow and its split between the roots is not defined: the boxes there are
    # dropped because M3 cannot get back what it would have to send (it has two parents)
    s = Structure()
    sensors = {"M1": ((0.3, 0.7), (0.6, 0.4)), "M2": ((0.8, 0.2), (0.5, 0.5))}
    sensors |= {"M3": ((0.4, 0.6), (0.7, 0.3)), "M4": ((0.6, 0.5), (0.4, 0.8))}
    for m, (light, tilt) in sensors.items():
        s.add_module(m, light=light, tilt=tilt)
    s.attach("M3", "M1-2")
    s.attach("M3", "M2-2")
    for p in ("M3-2", "M1-1", "M3-1"):
        s.attach("M4", p)
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive" and len(res.states) == 3
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert compare(res, net, brute).missed == []


def test_running_flows_reach_the_state_that_starts_with_nothing_sent_miss():
    # docs/model.md, "Why running flows matter": examples/two-parents.toml's state B (no flow
    # from M1-1, where plants grown by hand settle) with the default starts
    from collections import Counter

    from conftest import ROOT
    from vmcbraid.files import load_structure

    s, c = load_structure(ROOT / "examples" / "two-parents.toml")
    res = steady_states(s, PAPER, c)
    b = next(x for x in res.states if x.starved == ["M1-1"])
    kinds = Counter(res.start_kinds[k] for k in b.starts)
    assert kinds["random"] == 0 and kinds["running"] == 5 and res.start_kinds.count("running") == 20


def test_a_chain_of_modules_each_on_both_leaves_of_the_one_before_is_proved_complete():
    # every split of a module whose two leaves hold the same child is t_1^β / (t_1^β + t_2^β):
    # with the child's success counted once, the boxes shrink and the list is proved complete
    s = Structure()
    sensors = [((0.92, 0.13), (0.07, 0.07)), ((0.87, 0.63), (0.5, 0.16))]
    sensors += [((0.32, 0.71), (0.46, 0.51)), ((0.09, 0.58), (0.2, 0.81))]
    for i, (light, tilt) in enumerate(sensors):
        s.add_module(f"M{i + 1}", light=light, tilt=tilt)
        if i:
            s.attach(f"M{i + 1}", f"M{i}-1")
            s.attach(f"M{i + 1}", f"M{i}-2")
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive"
    assert len(res.states) == 8 and all(len(x.starved) == 3 for x in res.states)  # 2^3 patterns
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert compare(res, net, brute).missed == []


def test_a_ladder_of_five_modules_is_proved_complete_through_its_half_half_fixed_points():
    # M2 on both leaves of M1, M3 on both of M2, ... M5 on both of M4: wherever a module is fed
    # through both links, its half-half split solves its equation exactly, and Krawczyk's
    # X ∩ K shrank that side of the box to the point 1/2, where K never lies strictly inside:
    # the box was cut until too small and the list was not proved (a thin side is widened now)
    s = Structure()
    sensors = [((0.92, 0.13), (0.07, 0.07)), ((0.87, 0.63), (0.5, 0.16)), ((0.32, 0.71), (0.46, 0.51))]
    sensors += [((0.09, 0.58), (0.2, 0.81)), ((0.61, 0.27), (0.35, 0.94))]
    for i, (light, tilt) in enumerate(sensors):
        s.add_module(f"M{i + 1}", light=light, tilt=tilt)
        if i:
            s.attach(f"M{i + 1}", f"M{i}-1")
            s.attach(f"M{i + 1}", f"M{i}-2")
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive"
    assert len(res.states) == 16 and all(len(x.starved) == 4 for x in res.states)  # 2^4 patterns


def test_a_module_on_three_parents_two_of_them_one_modules_leaves_is_proved_complete():
    # M3 on M1-1, M2-2 and M2-1 (M2 on M1-2), M4 on both leaves of M3, M5 on both of M4, M6 on
    # M5-1: a link from one of M2's leaves brings split_i · R_2 of M3's R_2 + R_1-1; evaluated
    # as that (R_2's width counted once) the boxes shrink and the list is proved complete
    s = Structure()
    rows = [("M1", (), (0.99, 0.18), (0.96, 0.8)), ("M2", ("M1-2",), (0.48, 0.81), (0.6, 0.66))]
    rows += [("M3", ("M1-1", "M2-2", "M2-1"), (0.07, 0.83), (0.38, 0.33))]
    rows += [("M4", ("M3-1", "M3-2"), (0.49, 0.42), (0.88, 0.09)), ("M5", ("M4-2", "M4-1"), (0.79, 0.8), (0.32, 0.8))]
    rows += [("M6", ("M5-1",), (0.36, 0.42), (0.54, 0.11))]
    for m, parents, light, tilt in rows:
        s.add_module(m, light=light, tilt=tilt)
        for p in parents:
            s.attach(m, p)
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive"
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert compare(res, net, brute).missed == []


def _proved_and_equal_to_the_brute_force(
    rows: list[tuple[str, tuple[str, ...], tuple[float, float], tuple[float, float]]],
) -> None:
    s = Structure()
    for m, parents, light, tilt in rows:
        s.add_module(m, light=light, tilt=tilt)
        for p in parents:
            s.attach(m, p)
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive", res.coverage.why_not
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    cmp = compare(res, net, brute)
    assert cmp.missed == [] and cmp.claims_wrong == []
    # a reported state the brute force's starts did not reach is one of its stable states
    # too: its own iteration, started near it (vessels pushed by 1e-4), comes back to it
    seen = [observed(b.R_out[None], b.S_out[None])[0] for b in brute]
    extra = [x.solution.arrays for x in res.states]
    extra = [a for a in extra if not any(same(observed(a.R_out[None], a.S_out[None])[0], o, 1e-6) for o in seen)]
    assert len(extra) == cmp.reported - cmp.brute
    for a in extra:
        V = a.V[None] * (1.0 + 1e-4 * np.random.default_rng(1).uniform(-1.0, 1.0, (1, *a.V.shape)))
        R_out, S_out = running_flows(net, c, V)
        _, R_end, S_end, done = settle(net, PAPER, c, V, R_out, S_out)
        assert done[0] and same(observed(R_end, S_end)[0], observed(a.R_out[None], a.S_out[None])[0], 1e-4)


def test_a_module_on_both_leaves_of_one_parent_and_a_third_twice_in_a_row_is_proved_complete():
    # M3 on M2-1, M2-2 and M1-2; M5 on M4-2, M3-2 and M4-1: where both of M2's links into M3
    # carry flow their shares are equal at every fixed point (Φ_a / Φ_b = (t_a / t_b)^β), so
    # the pair is one unknown; with two such modules the boxes never shrank before
    _proved_and_equal_to_the_brute_force(
        [
            ("M1", (), (0.9819, 0.5714), (0.0064, 0.7726)),
            ("M2", ("M1-1",), (0.9783, 0.5899), (0.3197, 0.1875)),
            ("M3", ("M2-1", "M2-2", "M1-2"), (0.1951, 0.5777), (0.6022, 0.9624)),
            ("M4", ("M3-1",), (0.7441, 0.1772), (0.3881, 0.0629)),
            ("M5", ("M4-2", "M3-2", "M4-1"), (0.0878, 0.3951), (0.8735, 0.4723)),
        ]
    )


def test_a_module_losing_its_flow_through_a_parent_holding_it_on_both_leaves_is_proved_complete():
    # M4 on M1-2, M3-1 and M3-2; M6 on M5-2, M4-2 and M4-1: where M4's links into M6 carry
    # little, M4 and M3 (both of whose leaves hold M4, so all its success comes from M4) lose
    # their flow together; bounded through M3's own parents, the boxes there are dropped
    _proved_and_equal_to_the_brute_force(
        [
            ("M1", (), (0.4298, 0.4888), (0.9765, 0.7757)),
            ("M2", ("M1-1",), (0.3089, 0.2698), (0.8631, 0.8813)),
            ("M3", ("M2-1",), (0.3443, 0.9949), (0.3159, 0.1827)),
            ("M4", ("M1-2", "M3-1", "M3-2"), (0.6679, 0.9584), (0.9257, 0.7482)),
            ("M5", ("M2-2",), (0.1412, 0.6701), (0.7146, 0.1671)),
            ("M6", ("M5-2", "M4-2", "M4-1"), (0.9103, 0.5614), (0.5783, 0.1941)),
        ]
    )


def test_three_roots_and_a_module_on_both_leaves_of_one_parent_and_a_root_is_proved_complete():
    # M4 on M1-2 and M2-2, M5 on M3-1 and M4-2, M6 on M5-2, M1-1 and M5-1 (both of M5's leaves)
    _proved_and_equal_to_the_brute_force(
        [
            ("M1", (), (0.0251, 0.4592), (0.0112, 0.4637)),
            ("M2", (), (0.223, 0.57), (0.6487, 0.659)),
            ("M3", (), (0.1324, 0.4333), (0.7751, 0.4202)),
            ("M4", ("M1-2", "M2-2"), (0.795, 0.0695), (0.8771, 0.3772)),
            ("M5", ("M3-1", "M4-2"), (0.471, 0.5085), (0.8018, 0.4355)),
            ("M6", ("M5-2", "M1-1", "M5-1"), (0.1421, 0.2867), (0.3523, 0.6305)),
        ]
    )


def test_a_stable_state_fed_through_two_links_found_by_starts_and_by_the_proof_is_complete():
    # three roots; M4 on M1-2 and M3-2, M5 on M4-2 and M2-1, M6 on M4-1 and M3-1: a stable state
    # where M4 is fed through both of its links, which the starts reach first and the exhaustive
    # method proves too (the proof must count it as one it knows)
    s = Structure()
    rows = [("M1", (), (0.53, 0.5), (0.89, 0.02)), ("M2", (), (0.88, 0.83), (0.41, 0.35))]
    rows += [("M3", (), (0.69, 0.35), (0.54, 0.55)), ("M4", ("M1-2", "M3-2"), (0.88, 0.31), (0.43, 0.62))]
    rows += [("M5", ("M4-2", "M2-1"), (0.78, 0.85), (0.39, 0.32)), ("M6", ("M4-1", "M3-1"), (0.93, 0.15), (0.68, 0.87))]
    for m, parents, light, tilt in rows:
        s.add_module(m, light=light, tilt=tilt)
        for p in parents:
            s.attach(m, p)
    c = _constants(s)
    res = steady_states(s, PAPER, c)
    assert res.complete and res.method == "exhaustive", res.coverage.why_not
    both = [x for x in res.states if 0.0 < x.parent_split["M4"]["M1-2"] < 1.0]
    assert len(both) == 1 and both[0].stable
    net, brute, _ = brute_force(s, PAPER, c, starts=500)
    assert compare(res, net, brute).missed == []
