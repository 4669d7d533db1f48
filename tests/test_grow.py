"""The twin's fast growth evaluator (twin/grow.py) against the asynchronous twin, the
link-aware steady state against the model's solver and the twin's links, and the World's
incremental light against a full recomputation."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from conftest import ROOT
from vmcbraid.clock import VirtualClock
from vmcbraid.model import ConfigError, Genome, RunConstants, Structure, solve, steady_state
from vmcbraid.model.geometry import Placement
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.grow import grow, twin_decisions
from vmcbraid.twin.links import FastLink, LinkModel
from vmcbraid.twin.linkstate import expected_reading, link_steady_state
from vmcbraid.twin.scenario import load_scenario, parse_scenario
from vmcbraid.twin.shading import max_last, sum_last
from vmcbraid.twin.world import World

SCENARIOS = ROOT / "examples" / "scenarios"
NEAR_TIE = 0.005  # shares closer than half a point: link noise decides, not the model


def _twin_ports(sc):
    tw = Twin(sc)
    try:
        tw.run()
        return [p for _, _, p in twin_decisions(tw)]
    finally:
        tw.close()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["autogrow.toml", "interactive-growth.toml"])
def test_fast_growth_makes_the_twins_decisions(name):
    """Both ways on the shipped environment: the same decisions in the same order up to the
    first near tie, and wherever the twin chose otherwise, the steady state on the twin's own
    structure had its choice within half a point of the top (docs/evolve.md)."""
    path = SCENARIOS / name
    twin = _twin_ports(load_scenario(path))
    fast = grow(load_scenario(path)).ports
    assert len(twin) == len(fast) >= 3
    followed = grow(load_scenario(path), follow=twin)
    assert followed.ports == twin
    ties = [i for i, d in enumerate(followed.decisions) if d.port != d.best]
    for i in ties:
        d = followed.decisions[i]
        assert abs(d.best_share - d.share) <= NEAR_TIE, (i, d)
    first = ties[0] if ties else len(twin)
    assert fast[:first] == twin[:first]
    assert followed.decisions[0].port == fast[0]


def test_interactive_growth_decisions_are_the_papers():
    g = grow(load_scenario(SCENARIOS / "interactive-growth.toml"))
    assert [(d.module, d.port, d.source) for d in g.decisions] == [
        ("RPN2", "RPN1-1", "event"),
        ("RPN3", "RPN2-2", "event"),
        ("RPN4", "RPN2-1", "event"),
    ]
    # the bend of the L2 branch (a world event at 1800 s) is applied before the last decision
    assert g.world.placements["RPN3"].lean == 120.0


@pytest.mark.slow
def test_timed_events_fall_between_the_same_growths_as_in_the_twin():
    text = (SCENARIOS / "autogrow.toml").read_text().replace("at = 1800.0", "at = 400.0")
    sc = parse_scenario(text, "autogrow-400.toml")
    g = grow(sc)
    before = [d for d in g.decisions if d.time < 400.0]
    assert len(before) == 3  # growth at about 122, 245, 368 s, then the lamp moves
    assert g.world.environment.lamps["lamp"].position == (1.5, 0.0, 1.2)
    assert sc.environment.lamps["lamp"].position == (-1.5, 0.0, 1.2)  # the scenario is not changed
    twin = _twin_ports(parse_scenario(text, "autogrow-400.toml"))
    followed = grow(parse_scenario(text, "autogrow-400.toml"), follow=twin)
    assert all(abs(d.best_share - d.share) <= NEAR_TIE for d in followed.decisions)
    without = grow(sc, events=False)
    assert without.world.environment.lamps["lamp"].position == (-1.5, 0.0, 1.2)
    assert without.ports != g.ports  # the moved lamp changes where it grows


@pytest.mark.slow
def test_low_signal_genome_the_link_model_predicts_the_twin():
    """A genome whose tips produce almost no success: through noisy, quantised links the
    twin grows the newest branch every time; the noise-free steady state would not, the
    link-aware one does."""
    genome = Genome(
        omega_c=-0.314,
        omega_phi=0.0871,
        omega_lambda=0.875,
        rho_c=0.259,
        rho_phi=0.454,
        rho_lambda=0.346,
        alpha=0.9,
        beta=0.751,
    )
    path = SCENARIOS / "shelf.toml"
    sc = dataclasses.replace(load_scenario(path), duration=800.0)
    twin = _twin_ports(dataclasses.replace(sc, genome=genome))
    aware = grow(load_scenario(path), genome, max_modules=12, events=False, links=True).ports
    ideal = grow(load_scenario(path), genome, max_modules=12, events=False, links=False).ports
    n = min(len(twin), 6)
    assert n >= 4
    assert aware[:n] == twin[:n]
    assert ideal[:n] != twin[:n]


def test_growth_is_deterministic_and_respects_the_rules():
    sc = load_scenario(SCENARIOS / "autogrow.toml")
    a, b = grow(sc, max_modules=10), grow(sc, max_modules=10)
    assert a.ports == b.ports and [d.time for d in a.decisions] == [d.time for d in b.decisions]
    levels = [d.level for d in a.decisions]
    assert levels[0] == "L1" and set(levels[1:]) == {"L2"}
    assert [d.module for d in a.decisions] == [f"RPN{k}" for k in range(2, 11)]
    deep = grow(dataclasses.replace(sc, autogrow=dataclasses.replace(sc.autogrow, max_depth=3)), max_modules=10)
    for m in deep.structure:
        depth, spec = 0, m
        while spec.parents:
            spec = deep.structure.module(spec.parents[0].module)
            depth += 1
        assert depth < 3
    noisy = [grow(sc, max_modules=6, noise=0.05, seed=s).ports for s in (1, 1, 2)]
    assert noisy[0] == noisy[1]


def test_growth_ends_at_the_duration():
    sc = load_scenario(SCENARIOS / "autogrow.toml")
    short = grow(dataclasses.replace(sc, duration=300.0), max_modules=10)
    assert len(short.structure) == 3 and short.time == 300.0  # growths at about 122 and 245 s


def test_events_the_evaluator_cannot_apply_are_refused():
    text = (SCENARIOS / "autogrow.toml").read_text() + '\n[[event]]\nat = 2000.0\naction = "crash"\nmodule = "RPN1"\n'
    sc = parse_scenario(text, "crash.toml")
    with pytest.raises(ConfigError, match="crash") as exc:
        grow(sc)
    assert exc.value.key == "event[1].action"
    assert len(grow(sc, events=False).structure) == 8


def _random_tree(rng, n):
    st = Structure()
    st.add_module("M0", light=rng.random(2), tilt=rng.random(2))
    free = ["M0-1", "M0-2"]
    for i in range(1, n):
        port = free.pop(int(rng.integers(len(free))))
        st.add_module(f"M{i}", light=rng.random(2), tilt=rng.random(2))
        st.attach(f"M{i}", port)
        free += [f"M{i}-1", f"M{i}-2"]
    return st


def test_link_steady_state_without_noise_is_the_model_solvers():
    rng = np.random.default_rng(5)
    for _ in range(60):
        n = int(rng.integers(1, 40))
        st = _random_tree(rng, n)
        g = Genome(*rng.uniform(-1, 1, 6), alpha=float(rng.uniform(0.2, 1)), beta=float(rng.uniform(0.3, 5)))
        c = RunConstants(R0=float(rng.uniform(0.2, 1)), sigma=1.0 / (n + 1))
        ref = steady_state(st, g, c).free_leaf_R  # the model's exact engine
        got = link_steady_state(st, g, c, 0.0, 0.0)
        assert got.keys() == ref.keys()
        assert max(abs(got[k] - ref[k]) for k in ref) < 1e-12
        it = solve(st, g, c, engine="vector", tolerance=1e-14, max_iterations=100_000).free_leaf_R
        assert max(abs(got[k] - it[k]) for k in it) < 1e-10


def test_expected_reading_is_what_the_twins_links_read():
    clock = VirtualClock()
    model = LinkModel(latency=0.0, noise=0.003, quantisation=0.001)
    a, b = FastLink(clock, model, random.Random(1), "a"), FastLink(clock, model, random.Random(2), "b")
    a.plug(b)
    for x in (0.0, 0.0004, 0.002, 0.03, 0.5, 0.999):
        b.send(x)
        reads = np.array([a.receive() for _ in range(60_000)])
        for f in (None, lambda r: r**0.6, lambda r: r**2.0):
            values = reads if f is None else f(reads)
            got = float(expected_reading(np.array([x]), model.noise, model.quantisation, f)[0])
            assert got == pytest.approx(values.mean(), abs=4 * values.std() / np.sqrt(len(reads)) + 1e-9)


def test_world_adds_modules_with_the_light_of_a_full_recomputation():
    g = grow(load_scenario(SCENARIOS / "interactive-growth.toml"), max_modules=14, events=False)
    placements = list(g.world.placements.values())
    inc = World(g.world.environment, True)
    for p in placements:  # one at a time, the light read after each: the incremental path
        inc.place(dataclasses.replace(p))
        inc.light(p.id)
    full = World(g.world.environment, True)
    for p in placements:
        full.place(dataclasses.replace(p))
    for m in g.world.placements:
        assert np.array_equal(inc.light(m), full.light(m))
        assert np.array_equal(inc.up(m), full.up(m))
    # tubes shade: the light differs from a world without self-shading
    flat = World(g.world.environment, False)
    for p in placements:
        flat.place(dataclasses.replace(p))
    assert any(not np.array_equal(flat.light(m), full.light(m)) for m in g.world.placements)
    # any other change recomputes everything: bending a module moves its children's sensors
    inc.move("RPN6", lean=60.0)
    full.move("RPN6", lean=60.0)
    fresh = World(g.world.environment, True)
    for p in inc.placements.values():
        fresh.place(dataclasses.replace(p))
    for m in g.world.placements:
        assert np.array_equal(inc.light(m), fresh.light(m))
    # a module placed before the one it mounts on stands on the floor, then moves onto it
    late = World(g.world.environment, True)
    late.place(Placement("B", "L1", ("A", 1)))
    late.light("B")
    late.place(Placement("A", "L0"))
    assert late.poses()["B"].origin[2] > 0.8


def test_world_after_a_change_of_light_tests_only_the_changed_rays_with_the_light_of_a_full_recomputation():
    """A lamp that moves, a shade put up, the room light and a lamp's beam changed: the rays
    whose geometry did not change keep their shadows (only the changed ones are tested
    again), and the light is still a fresh world's to the last bit; a module bent after it
    moves the tubes and every ray is tested again."""
    from vmcbraid.twin.world import Shade

    g = grow(load_scenario(SCENARIOS / "interactive-growth.toml"), max_modules=14, events=False)
    placements = list(g.world.placements.values())
    env = dataclasses.replace(
        g.world.environment,
        lamps={k: dataclasses.replace(v) for k, v in g.world.environment.lamps.items()},
        shades=dict(g.world.environment.shades),
    )
    world = World(env, True)
    for p in placements:
        world.place(dataclasses.replace(p))
    lid = next(iter(env.lamps))
    before = {m: world.light(m).copy() for m in world.placements}

    def lamp(**changes):
        world.environment = world.environment.with_lamp(dataclasses.replace(world.environment.lamps[lid], **changes))

    changes = [
        lambda: lamp(position=(lamp_at[0] + 0.7, lamp_at[1] - 0.3, lamp_at[2] + 0.2)),
        lambda: setattr(
            world,
            "environment",
            world.environment.with_shade(Shade("s", (0.3, 0.4, 1.2), (0.0, 1.0, 0.0), (0.5, 0.5), 0.8)),
        ),
        lambda: setattr(
            world, "environment", dataclasses.replace(world.environment, ambient=world.environment.ambient + 0.1)
        ),
        lambda: lamp(beam_width=40.0),
        lambda: world.move("RPN6", lean=50.0),
    ]
    lamp_at = env.lamps[lid].position
    for change in changes:
        change()
        fresh = World(world.environment, True)
        for p in world.placements.values():
            fresh.place(dataclasses.replace(p))
        for m in world.placements:
            assert np.array_equal(world.light(m), fresh.light(m)), (change, m)
    assert any(not np.array_equal(before[m], world.light(m)) for m in world.placements)


def test_tabulated_expected_readings_are_within_1e_5_of_the_exact_sums():
    from vmcbraid.twin.linkstate import _reading_table, expected_readings

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.random(3000), rng.random(2000) * 0.05, 1.0 - rng.random(1000) * 0.05, [0.0, 1.0]])
    for beta in (0.3, 1.0, 2.0, 8.0):
        xs, us, mean, log_vessel = _reading_table(0.003, 0.001, beta)
        want_mean, want_vessel = expected_readings(x, 0.003, 0.001, [lambda r: r, lambda r, beta=beta: r**beta])
        got_mean = np.interp(x, xs, mean)
        got_vessel = np.exp(np.interp(np.log(x + 0.003), us, log_vessel))
        assert np.max(np.abs(got_mean - want_mean) / want_mean) < 1e-5
        assert np.max(np.abs(got_vessel - want_vessel) / want_vessel) < 1e-5


@pytest.mark.slow
def test_leaves_that_later_events_name_are_left_free_as_in_the_twin():
    text = (SCENARIOS / "autogrow.toml").read_text() + (
        '\n[[event]]\nat = 2000.0\naction = "add_module"\nid = "RPN30"\nlevel = "L2"\nparent = "RPN1-1"\n'
    )
    plain = grow(load_scenario(SCENARIOS / "autogrow.toml"))
    assert plain.ports[0] == "RPN1-1"  # where auto-grow would braid the second module
    g = grow(parse_scenario(text, "reserved.toml"))
    assert g.ports[0] == "RPN1-2" and "RPN1-1" not in g.ports[:-1]
    assert g.decisions[-1].module == "RPN30" and g.decisions[-1].port == "RPN1-1"
    twin = _twin_ports(parse_scenario(text, "reserved.toml"))
    assert twin[0] == "RPN1-2" and twin[-1] == "RPN1-1" and "RPN1-1" not in twin[:-1]
    followed = grow(parse_scenario(text, "reserved.toml"), follow=twin)
    assert all(abs(d.best_share - d.share) <= NEAR_TIE for d in followed.decisions if d.source == "autogrow")


def _before_the_lamp_moves(events: str) -> str:
    """autogrow.toml with ``events`` before its lamp event (at 1800 s)."""
    text = (SCENARIOS / "autogrow.toml").read_text()
    assert text.count("[[event]]\nat = 1800.0") == 1
    return text.replace("[[event]]\nat = 1800.0", events + "[[event]]\nat = 1800.0")


@pytest.mark.slow
def test_unplug_and_replug_change_the_evaluators_structure_and_keep_the_port_as_in_the_twin():
    """One growth policy: while RPN20 is unplugged, the port it waits at (a replug without a
    port follows) is taken neither by the evaluator nor by the twin; the unplugged module
    stands as a root of its own (its leaves get R from its own R0) and goes back at 1000 s."""
    text = _before_the_lamp_moves(
        '[[event]]\nat = 200.0\naction = "add_module"\nid = "RPN20"\nlevel = "L1"\nparent = "RPN1-1"\n\n'
        '[[event]]\nat = 300.0\naction = "unplug"\nmodule = "RPN20"\n\n'
        '[[event]]\nat = 1000.0\naction = "replug"\nmodule = "RPN20"\n\n'
    )
    g = grow(parse_scenario(text, "unplug.toml"))
    assert [d.module for d in g.decisions if d.port == "RPN1-1"] == ["RPN20"]
    assert [str(p) for p in g.structure.module("RPN20").parents] == ["RPN1-1"]  # replugged at 1000 s
    between = [d.port for d in g.decisions if 300.0 < d.time < 1000.0]
    assert any(p.startswith("RPN20-") for p in between)  # the unplugged module's leaves compete
    twin = _twin_ports(parse_scenario(text, "unplug.toml"))
    assert twin.count("RPN1-1") == 1 and twin[1] == "RPN1-1"
    assert twin[: len(g.ports)] == g.ports  # (the link noise of this plant makes the evaluator's growth clock slow)


def test_a_replug_port_is_reserved_by_the_evaluator_too():
    """A later replug into a named leaf keeps that leaf free in the evaluator, as in the twin."""
    events = (
        '[[event]]\nat = 100.0\naction = "add_module"\nid = "RPN21"\nlevel = "L1"\nparent = "RPN1-2"\n\n'
        '[[event]]\nat = 200.0\naction = "add_module"\nid = "RPN20"\nlevel = "L1"\nparent = "RPN1-1"\n\n'
        '[[event]]\nat = 300.0\naction = "unplug"\nmodule = "RPN20"\n\n'
        '[[event]]\nat = 1000.0\naction = "replug"\nmodule = "RPN20"\n'
    )
    back = grow(parse_scenario(_before_the_lamp_moves(events + "\n"), "back.toml"))
    assert "RPN21-1" in [d.port for d in back.decisions if d.time < 1000.0]  # free while RPN20 is out
    g = grow(parse_scenario(_before_the_lamp_moves(events + 'port = "RPN21-1"\n\n'), "replug.toml"))
    assert "RPN21-1" not in [d.port for d in g.decisions]
    assert [str(p) for p in g.structure.module("RPN20").parents] == ["RPN21-1"]
    assert [str(p) for p in back.structure.module("RPN20").parents] == ["RPN1-1"]


@pytest.mark.slow
def test_the_sun_moves_in_the_evaluators_world_as_in_the_twin():
    """window-winter: the low sun comes in through the window and the plant grows towards it.
    The evaluator's world runs on the growth clock, so the sun stands where it stands in the
    twin: the same decisions in the same order, at about the same times (the growth clock
    waits while sensor noise keeps toppling the near tie of the morning)."""
    path = SCENARIOS / "window-winter.toml"
    sc = load_scenario(path)
    assert sc.environment.sun is not None
    fast = grow(load_scenario(path))
    tw = Twin(load_scenario(path))
    try:
        tw.run()
        twin = twin_decisions(tw)
    finally:
        tw.close()
    assert len(twin) == len(fast.decisions) == 4
    assert [p for _, _, p in twin] == fast.ports
    for (t, _, _), d in zip(twin, fast.decisions):
        assert abs(t - d.time) < 120.0, (t, d)
    followed = grow(load_scenario(path), follow=[p for _, _, p in twin])
    assert all(d.port == d.best for d in followed.decisions)
    # without the clock the sun would stand still at dawn: the first growth would come 4 minutes
    # after the start, not when the sun reaches the window
    assert fast.decisions[0].time > 900.0
    # the world at the end is the world of the scenario's end
    assert fast.world.sun_time() == pytest.approx(sc.duration, abs=sc.environment.sun.step())


def test_world_moves_the_sun_with_the_light_of_a_full_recomputation():
    g = grow(load_scenario(SCENARIOS / "window-winter.toml"), max_modules=8, events=False)
    placements = list(g.world.placements.values())
    clock = [0.0]
    moving = World(g.world.environment, True, clock=lambda: clock[0])
    for p in placements:
        moving.place(dataclasses.replace(p))
    seen = set()
    for t in np.arange(0.0, 3600.0, 41.0):  # the sun rises, crosses the window, sets behind the wall
        clock[0] = float(t)
        fresh = World(g.world.environment, True, clock=lambda t=t: float(t))
        for p in placements:
            fresh.place(dataclasses.replace(p))
        for m in moving.placements:
            assert np.array_equal(moving.light(m), fresh.light(m)), (t, m)
        seen.add(round(float(moving.light("RPN1").sum()), 6))
    assert len(seen) > 20  # the light did change with the sun


def test_a_growth_run_asks_for_each_steady_state_and_can_be_stepped_beside_others():
    """GrowthRun is grow() step by step: each steady state is a request the caller may solve
    (here two runs interleaved, as a batching caller would); the growths are grow()'s."""
    from vmcbraid.twin.grow import GrowthRun, SteadyStateRequest

    sc = load_scenario(SCENARIOS / "autogrow.toml")
    other = Genome(**{**Genome.PAPER.to_dict(), "beta": 1.5})
    runs = [GrowthRun(sc, max_modules=6), GrowthRun(sc, other, max_modules=6)]
    asked = [0, 0]
    while not all(r.done for r in runs):
        for i, r in enumerate(runs):
            if not r.done:
                assert isinstance(r.pending, SteadyStateRequest) and r.pending.structure is r.structure
                r.answer(r.pending.solve())
                asked[i] += 1
    for r, g, n in zip(runs, (None, other), asked):
        want = grow(sc, g, max_modules=6)
        assert [d.to_json() for d in r.result.decisions] == [d.to_json() for d in want.decisions]
        assert r.result.steps == want.steps == n and r.result.stability == want.stability
    assert runs[0].result.ports != runs[1].result.ports  # the genome decides where it grows
    with pytest.raises(RuntimeError, match="no request"):
        runs[0].answer(None)
    with pytest.raises(RuntimeError, match="not finished"):
        _ = GrowthRun(sc, max_modules=6).result


# --- the sun's steps ranked together, the snapshots' tape (issue 23) ----------------------------
def _step_by_step(monkeypatch):
    """grow() ranking every step of the sun on its own, as before the steps were ranked in blocks."""
    from vmcbraid.twin.grow import GrowthRun

    monkeypatch.setattr(GrowthRun, "_sun_candidates", lambda self, now, horizon: None)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "grown"), [("window-winter", 2), ("window-summer", 0)])
def test_the_suns_steps_ranked_in_blocks_give_the_growth_step_by_step(name, grown, monkeypatch):
    """A growth under the sun ranks its coming steps of the sun together (the sun's rays for
    all of them in one go, the link-aware states and their snapshots too): the same decisions,
    times, steps and stability estimates as ranking every step on its own — with the paper's
    genome and with another (window-summer's plant waits all day: no leaf stays the suggestion
    long enough)."""
    from vmcbraid.twin import grow as growmod
    from vmcbraid.twin.builtin import load_builtin_scenario

    sc = dataclasses.replace(load_builtin_scenario(name), duration=2400.0)
    other = Genome(**{**Genome.PAPER.to_dict(), "omega_lambda": 0.3, "beta": 1.5})
    blocks = []
    real = growmod.GrowthRun._new_sun_block

    def counted(self, now, horizon):
        b = real(self, now, horizon)
        blocks.append(0 if b is None else len(b.times))
        return b

    monkeypatch.setattr(growmod.GrowthRun, "_new_sun_block", counted)
    together = [grow(sc, g, stability_seed=7) for g in (None, other)]
    monkeypatch.undo()
    _step_by_step(monkeypatch)
    alone = [grow(sc, g, stability_seed=7) for g in (None, other)]
    for a, b in zip(together, alone):
        assert [d.to_json() for d in a.decisions] == [d.to_json() for d in b.decisions]
        assert (a.steps, a.stability, a.time) == (b.steps, b.stability, b.time)
        assert a.structure.to_toml() == b.structure.to_toml()
        assert len(a.decisions) >= grown and a.steps > 100
    assert any(p < 1.0 for g in together for p in g.stability)  # the chances were counted, not all 1
    assert sum(blocks) > 4 * len(blocks) > 0  # steps were ranked in blocks, several at a time


def test_a_normal_tape_reads_what_the_generator_draws_and_shares_its_numbers():
    from vmcbraid.twin.tape import NormalTape

    shapes = [(3, 128), (3, 128), (3, 2, 128), 1, (7,), (40000,), (5, 33)]
    gen = np.random.default_rng([4, 104729])
    a, b = NormalTape([4, 104729]), NormalTape([4, 104729])
    ahead = b.peek(200, offset=5)
    for shape in shapes:
        want = gen.standard_normal(shape)
        got = a.standard_normal(shape)
        assert got.shape == want.shape and np.array_equal(got, want)
    assert a.position == sum(int(np.prod(s)) for s in shapes)
    assert b.position == 0 and np.array_equal(ahead, a.peek(200, offset=5 - a.position))
    assert not a.standard_normal((2, 2)).flags.writeable  # shared: nobody may change them
    b.skip(7)
    assert np.array_equal(b.standard_normal(3), np.random.default_rng([4, 104729]).standard_normal(10)[7:])
    assert not np.array_equal(NormalTape([5, 104729]).standard_normal(4), NormalTape([4, 104729]).standard_normal(4))


@pytest.mark.parametrize("sensor_noise", [(0.0, 0.0), (0.01, 0.02)])
@pytest.mark.parametrize(("noise", "q"), [(0.003, 0.001), (0.0, 0.001), (0.05, 0.0)])
def test_link_states_of_several_moments_at_once_are_each_moments_own(sensor_noise, noise, q):
    from vmcbraid.model.tree import TreePlan
    from vmcbraid.twin.linkstate import forest_link_block, forest_link_state, normals_per_state
    from vmcbraid.twin.tape import NormalTape

    s = Structure()
    for i, (level, parent) in enumerate(
        [("L0", None), ("L1", "RPN1-2"), ("L2", "RPN2-1"), ("L2", "RPN1-1"), ("L2", "RPN3-2")]
    ):
        s.add_module(f"RPN{i + 1}", level)
        if parent:
            s.attach(f"RPN{i + 1}", parent)
    plan = TreePlan.of(s)
    assert plan is not None and not plan.identity  # the renumbering is exercised
    rng = np.random.default_rng(3)
    n, T, M = len(s), 7, 16
    tilt, lights = rng.uniform(0.3, 1.0, (n, 2)), rng.uniform(0.0, 1.0, (T, n, 2))
    g, c = Genome.PAPER, RunConstants(sigma=1 / 16)
    one, block = NormalTape([9, 1]), NormalTape([9, 1])
    each = [forest_link_state(plan, tilt, lights[t], g, c, noise, q, M, one, sensor_noise) for t in range(T)]
    k = normals_per_state(n, M, sensor_noise)
    R, samples = forest_link_block(plan, tilt, lights, g, c, noise, q, M, block.peek(T * k).reshape(T, k), sensor_noise)
    assert one.position == T * k
    assert np.array_equal(R, np.array([st.R for st in each]))
    assert np.array_equal(samples, np.concatenate([st.samples for st in each]))
    assert samples.shape == (T * M, len(plan.ports)) and len(np.unique(samples[:, 0])) >= T  # the moments differ


@pytest.mark.parametrize("sensor_noise", [(0.0, 0.0), (0.01, 0.02)])
@pytest.mark.parametrize(("noise", "q"), [(0.003, 0.001), (0.05, 0.0), (0.0, 0.0)])
def test_link_states_of_several_genomes_at_once_are_each_genomes_own(sensor_noise, noise, q):
    """A population's growths that braided alike, in one room: their link-aware states and
    snapshots computed together (the same numbers drawn) are each genome's own, to the last
    bit — genomes with β = 2 (squared), 0.5 (a square root), others (powers) and their own α."""
    from vmcbraid.model.tree import TreePlan
    from vmcbraid.twin.linkstate import forest_link_state, forest_link_states, normals_per_state
    from vmcbraid.twin.tape import NormalTape

    s = Structure()
    for i, (level, parent) in enumerate([("L0", None), ("L1", "RPN1-2"), ("L2", "RPN2-1"), ("L2", "RPN1-1")]):
        s.add_module(f"RPN{i + 1}", level)
        if parent:
            s.attach(f"RPN{i + 1}", parent)
    plan = TreePlan.of(s)
    assert plan is not None and not plan.identity  # the renumbering is exercised
    rng = np.random.default_rng(4)
    n, M = len(s), 16
    tilt, light = rng.uniform(0.3, 1.0, (n, 2)), rng.uniform(0.0, 1.0, (n, 2))
    paper = Genome.PAPER.to_dict()
    genomes = [Genome.PAPER] + [
        Genome(**{**paper, "beta": b, "alpha": a, "omega_lambda": w, "rho_c": r})
        for b, a, w, r in ((0.5, 0.9, 0.3, 0.8), (1.7, 0.5, 0.6, 0.95), (3.1, 0.2, 0.5, 0.7))
    ]
    c = RunConstants(sigma=1 / 16)
    each = [forest_link_state(plan, tilt, light, g, c, noise, q, M, NormalTape([5, 2]), sensor_noise) for g in genomes]
    k = normals_per_state(n, M, sensor_noise) if noise > 0.0 or q > 0.0 else 0
    together = forest_link_states(
        plan, tilt, light, genomes, c, noise, q, M, NormalTape([5, 2]).peek(k) if k else None, sensor_noise
    )
    for a, b in zip(together, each):
        assert a.ports == b.ports
        assert np.array_equal(a.R, b.R) and np.array_equal(a.samples, b.samples)
        assert a.samples.shape == ((M, len(a.ports)) if k else (0, len(a.ports)))
    assert len({tuple(st.R) for st in together}) == len(genomes)  # the genomes differ


def test_world_light_with_the_sun_at_several_times_is_the_light_at_each():
    """The light of several moments of the sun at once, from the world's rays as they are, is
    what the world gives when its clock reaches each moment."""
    from vmcbraid.twin.builtin import load_builtin_scenario

    sc = load_builtin_scenario("window-winter")
    now = [1500.0]
    world = World(sc.environment, sc.self_shading, clock=lambda: now[0])
    world.place(Placement("RPN1", "L0", None, turn=90.0))
    world.place(Placement("RPN2", "L1", ("RPN1", 1)))
    world.place(Placement("RPN3", "L2", ("RPN2", 0)))
    times = [1500.0 + 6.0 * k for k in range(40)]
    got = world.leaf_values_with_sun_at(times)
    assert got is not None and got[1].shape == (40, 3, 2)
    index, lights, tilt = got
    for t, light in zip(times, lights):
        now[0] = t
        want = world.leaf_values()
        assert want[0] == index and np.array_equal(want[2], tilt)
        np.testing.assert_allclose(light, want[1], rtol=1e-12, atol=1e-15)
    assert len({round(float(x.sum()), 9) for x in lights}) > 20  # the sun moved the light
    # before sunrise (07:00 in December): the world's rays are the day's, the night needs its own
    assert world.leaf_values_with_sun_at([0.0, 6.0]) is None
    now[0] = 0.0
    night = world.leaf_values()[1]
    got = world.leaf_values_with_sun_at([0.0, 6.0, 3000.0])  # the sun rises on the way: the night's moments only
    assert got is not None and len(got[1]) == 2 and np.array_equal(got[1][0], night)
    dark = World(sc.environment, sc.self_shading, clock=lambda: 0.0)
    assert dark.leaf_values_with_sun_at([0.0]) is None  # no module


def test_growths_stepped_together_sharing_their_worlds_are_each_growths_own():
    """A population grown at once (grow_together): the growths of one room share the world
    each history makes (SharedWorlds) and every growth is the one grow() gives alone — the
    same decisions, times, steps, stability estimates and end light — and a world kept for
    one is never changed by another's growth."""
    from vmcbraid.twin.grow import GrowthRun, SharedWorlds, grow_together

    sc = load_scenario(SCENARIOS / "autogrow.toml")  # its lamp moves at 1800 s: a world event, shared too
    paper = Genome.PAPER
    genomes = [paper, Genome(**{**paper.to_dict(), "beta": 1.5}), paper, Genome(**{**paper.to_dict(), "rho_c": 0.3})]
    shared = SharedWorlds()
    runs = [GrowthRun(sc, g, max_modules=6, stability_seed=3, worlds=shared) for g in genomes]
    together = grow_together(runs)
    alone = [grow(sc, g, max_modules=6, stability_seed=3) for g in genomes]
    for a, b in zip(together, alone):
        assert not isinstance(a, Exception)
        assert [d.to_json() for d in a.decisions] == [d.to_json() for d in b.decisions]
        assert (a.steps, a.stability, a.time) == (b.steps, b.stability, b.time)
        assert a.structure.to_toml() == b.structure.to_toml()
        ia, la, ta = a.world.leaf_values()
        ib, lb, tb = b.world.leaf_values()
        assert ia == ib and np.array_equal(la, lb) and np.array_equal(ta, tb)
    assert together[0].world is together[2].world  # the same history: one world
    assert together[0].ports != together[1].ports  # the genome decides: worlds of their own
    placed = sum(len(g.decisions) for g in alone) + 2 * len(genomes)  # a world per module and per lamp move, alone
    assert 0 < shared.kept < placed
    with pytest.raises(ValueError, match="same room"):
        GrowthRun(sc, max_modules=6, environment=dataclasses.replace(sc.environment, ambient=0.1), worlds=shared)


def test_short_reductions_give_numpys_numbers():
    """sum_last and max_last (the light of a leaf's 4 photoresistors, the free leaves' shares
    in the stability estimates) give exactly what numpy's reductions give, for every length."""
    rng = np.random.default_rng(11)
    for shape in [(1, 4), (5120, 4), (40, 5, 2, 4), (3, 7, 2, 4), (128, 7), (2, 3, 4, 6), (64, 9), (10, 21)]:
        for n in range(1, 13):
            x = rng.random(shape[:-1] + (n,)) * 10.0 ** rng.uniform(-3, 3, shape[:-1] + (n,))
            for a in (x, np.asfortranarray(x), x[..., ::-1]):
                assert np.array_equal(sum_last(a), np.add.reduce(a, axis=-1)), (shape, n)
                assert np.array_equal(max_last(a), np.maximum.reduce(a, axis=-1)), (shape, n)
