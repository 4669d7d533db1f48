"""Analytic oracles for the VMC equations (docs/model.md)."""

import math
import random

import pytest

from vmcbraid.model import (
    Genome,
    ModuleState,
    RunConstants,
    StepInputs,
    Structure,
    rank_free_leaves,
    solve,
    step,
    suggestion,
    tip_success,
    vessel_update,
)

PAPER = Genome.PAPER


def test_paper_preset_is_the_table():
    assert PAPER.to_dict() == {
        "omega_c": 0.0,
        "omega_phi": 0.5,
        "omega_lambda": 0.5,
        "rho_c": 0.9,
        "rho_phi": 0.1,
        "rho_lambda": 0.0,
        "alpha": 0.9,
        "beta": 2.0,
    }


def test_vessel_sequence_from_one_with_half_success():
    v, seen = 1.0, []
    for _ in range(3):
        v = vessel_update(PAPER, v, 0.5)
        seen.append(v)
    assert seen == pytest.approx([0.325, 0.2575, 0.25075], abs=1e-12)


def test_vessel_sequence_through_step():
    # one module, no parent, two free leaves: leaf 2 produces S = 0.5 (tilt 1, light 0)
    state = ModuleState((1.0, 1.0))
    c = RunConstants(sigma=1.0)
    seen = []
    for _ in range(3):
        state, out = step(PAPER, c, state, StepInputs([None, None, None], [None, None], [1.0, 1.0], [1.0, 0.0]))
        seen.append(state.V[1])
    assert out.S == (1.0, 0.5)
    assert seen == pytest.approx([0.325, 0.2575, 0.25075], abs=1e-12)


def test_two_leaves_share_point_eight_and_point_two():
    s = Structure()
    s.add_module("RPN1", light=(1.0, 0.0), tilt=(1.0, 1.0))  # S = 1 and 0.5
    sol = solve(s, PAPER, RunConstants(sigma=1.0))
    assert sol.converged
    assert sol.free_leaf_R["RPN1-1"] == pytest.approx(0.8, abs=1e-9)
    assert sol.free_leaf_R["RPN1-2"] == pytest.approx(0.2, abs=1e-9)
    assert sol.suggestion.port == "RPN1-1"
    assert sol.suggestion.share == pytest.approx(0.8, abs=1e-9)


@pytest.mark.parametrize(
    "genome",
    [
        PAPER,
        Genome(0.1, 0.2, 0.7, 0.5, 0.3, 0.2, 0.3, 3.0),
        Genome(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.5),
    ],
)
def test_steady_state_vessel_is_success_to_the_beta(genome):
    s = Structure()
    s.add_module("RPN1", light=(0.8, 0.3), tilt=(0.9, 0.6))
    s.add_module("RPN2", light=(0.2, 0.9), tilt=(0.5, 1.0))
    s.attach("RPN2", "RPN1-2")
    sol = solve(s, genome, RunConstants(sigma=0.25), max_iterations=100_000)
    assert sol.converged
    c = RunConstants(sigma=0.25)
    S2 = [tip_success(genome, c.sigma, t, lam) for t, lam in zip((0.5, 1.0), (0.2, 0.9))]
    S1_1 = tip_success(genome, c.sigma, 0.9, 0.8)
    for port, S in (("RPN2-1", S2[0]), ("RPN2-2", S2[1]), ("RPN1-1", S1_1), ("RPN1-2", sol.S["RPN2"])):
        assert sol.V[port] == pytest.approx(S**genome.beta, rel=1e-9, abs=1e-15)


def test_tip_success_is_clamped_and_scaled():
    g = Genome(0.5, 0.5, 0.5, 0.9, 0.1, 0.0, 0.9, 2.0)
    assert tip_success(g, 0.1, 1.0, 1.0) == pytest.approx(0.1)  # 1.5 clamped to 1, times sigma
    g2 = Genome(-1.0, 0.5, 0.0, 0.9, 0.1, 0.0, 0.9, 2.0)
    assert tip_success(g2, 0.5, 1.0, 0.0) == 0.0  # negative clamped to 0


def test_equal_split_when_vessels_are_zero():
    g = Genome(0.0, 0.0, 0.0, 0.9, 0.1, 0.0, 1.0, 2.0)  # no production: S = 0, V -> 0 in one step
    state, out = step(g, RunConstants(), ModuleState((1.0, 1.0)), StepInputs([None], [None, None], [1, 1], [1, 1]))
    assert state.V == (0.0, 0.0)
    assert out.R_out == (0.5, 0.5)


def test_success_split_between_parents_follows_resource():
    c = RunConstants(sigma=0.5)
    _, out = step(PAPER, c, ModuleState((0.25, 0.25)), StepInputs([0.3, None, 0.1], [None, None], [1, 1], [1, 1]))
    assert pytest.approx(0.4) == out.R
    assert not out.generated
    assert out.S_out[1] is None
    assert out.S_out[0] == pytest.approx(out.S_m * 0.75)
    assert out.S_out[2] == pytest.approx(out.S_m * 0.25)
    # S_m = clamp(0.9 + 0.1*1) * (0.5 + 0.5)
    assert out.S_m == pytest.approx(1.0)


def test_success_split_equally_when_parents_send_no_resource():
    _, out = step(
        PAPER, RunConstants(sigma=0.5), ModuleState((1, 1)), StepInputs([0.0, 0.0, None], [None, None], [1, 1], [0, 0])
    )
    assert out.R == 0.0 and not out.generated
    assert out.S_out[0] == out.S_out[1] == pytest.approx(out.S_m / 2)


def test_root_generates_R0_without_parent():
    _, out = step(
        PAPER, RunConstants(R0=0.7), ModuleState((1, 1)), StepInputs([None, None, None], [None, None], [1, 1], [1, 1])
    )
    assert out.generated and out.R == 0.7
    assert sum(out.R_out) == pytest.approx(0.7)
    assert out.S_out == (None, None, None)


def test_child_success_replaces_tip_production():
    _, out = step(PAPER, RunConstants(sigma=0.1), ModuleState((1, 1)), StepInputs([None], [0.03, None], [1, 1], [1, 1]))
    assert (0.03, pytest.approx(0.1)) == out.S


def test_ranking_orders_by_resource_then_name():
    ranks = rank_free_leaves({"RPN10-1": 0.2, "RPN2-1": 0.2, "RPN1-2": 0.6})
    assert [r.port for r in ranks] == ["RPN1-2", "RPN2-1", "RPN10-1"]
    assert math.isclose(sum(r.share for r in ranks), 1.0)
    assert ranks[0].share == pytest.approx(0.6)


def test_suggestion_is_the_first_of_the_ranking():
    rng = random.Random(7)
    for n in range(60):
        # few distinct values, so that ties (ordered by the port's natural name) are common
        values = [0.0, 0.1, 0.25, 0.5] if n % 2 else [rng.random() for _ in range(4)]
        free = {f"RPN{rng.randrange(1, 40)}-{rng.randrange(1, 3)}": rng.choice(values) for _ in range(n)}
        first = rank_free_leaves(free)[0] if free else None
        assert suggestion(free) == first, free


def test_genome_toml_round_trip_and_checksum():
    text = PAPER.to_toml(name="paper")
    back = Genome.from_toml(text, "x.toml")
    assert back == PAPER
    assert back.checksum() == PAPER.checksum()
    other = Genome(**{**PAPER.to_dict(), "beta": 3.0})
    assert other.checksum() != PAPER.checksum()
    # comments and the name do not change the checksum; it is stable text
    assert Genome.from_toml("# hi\n" + PAPER.to_toml(name="x"), "y").checksum() == PAPER.checksum()
    assert len(PAPER.checksum()) == 16 and int(PAPER.checksum(), 16) >= 0


def test_structure_toml_round_trip():
    s = Structure()
    s.add_module("RPN1", light=(0.1, 0.2), tilt=(0.3, 0.4))
    s.add_module("RPN2", "L1")
    s.add_module("RPN3", "L2")
    s.attach("RPN2", "RPN1-1")
    s.attach("RPN3", "RPN2-2")
    s.attach("RPN3", "RPN1-2")
    back = Structure.from_toml(s.to_toml(), "s.toml")
    assert [(m.id, m.level, m.light, m.tilt, [str(p) for p in m.parents]) for m in back] == [
        (m.id, m.level, m.light, m.tilt, [str(p) for p in m.parents]) for m in s
    ]


def test_structure_detach_and_remove():
    s = Structure()
    for m in ("RPN1", "RPN2"):
        s.add_module(m)
    assert s.attach("RPN2", "RPN1-2") == 1
    assert [str(p) for p in s.free_leaves()] == ["RPN1-1", "RPN2-1", "RPN2-2"]
    s.detach("RPN2", "RPN1-2")
    assert s.child_at("RPN1-2") is None and s.roots() == ["RPN1", "RPN2"]
    s.attach("RPN2", "RPN1-1")
    s.remove_module("RPN2")
    assert s.ids == ["RPN1"] and s.child_at("RPN1-1") is None


def test_topological_order_puts_every_parent_first():
    s = Structure()
    for m in ("RPN3", "RPN1", "RPN2", "RPN4"):  # inserted out of order on purpose
        s.add_module(m)
    s.attach("RPN2", "RPN1-1")
    s.attach("RPN3", "RPN2-1")
    s.attach("RPN3", "RPN4-2")  # two parents
    order = s.topological_order()
    assert sorted(order) == sorted(s.ids)
    for m in s:
        for p in m.parents:
            assert order.index(p.module) < order.index(m.id)
