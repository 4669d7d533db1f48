"""Scenarios are values: running one (a twin, a growth) never changes it.

Before, an event changed the scenario's own lamps, shades and placements, so a second run of
the same object, or a growth after a twin, started in another room."""

from __future__ import annotations

import dataclasses
import pickle

import pytest

from vmcbraid.model.geometry import Placement
from vmcbraid.twin.builtin import load_builtin_scenario
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.environment import Environment, Lamp
from vmcbraid.twin.grow import grow, twin_decisions
from vmcbraid.twin.run import run_to_end
from vmcbraid.twin.world import World

# characterisation: lamps moved, dimmed and switched, shades put up and taken away, the room
# light changed; interactive-growth: modules added and a branch bent over (a tilt event)
STORIES = ["characterisation", "interactive-growth"]


def _outcome(result) -> tuple:
    summary = {k: v for k, v in result.summary.items() if k != "wall_seconds"}
    return summary, twin_decisions(result.twin)


@pytest.mark.slow
@pytest.mark.parametrize("name", STORIES)
def test_the_same_scenario_object_runs_twice_as_a_fresh_load(name):
    sc = load_builtin_scenario(name)
    assert sc == load_builtin_scenario(name)
    first = _outcome(run_to_end(sc))
    second = _outcome(run_to_end(sc))
    fresh = _outcome(run_to_end(load_builtin_scenario(name)))
    assert first == second == fresh
    assert sc == load_builtin_scenario(name)  # its environment, modules and events as loaded


@pytest.mark.parametrize("name", STORIES)
def test_a_growth_after_a_twin_grows_in_the_scenarios_own_room(name):
    sc = load_builtin_scenario(name)
    tw = Twin(sc)
    try:
        tw.run()
    finally:
        tw.close()
    after = grow(sc)
    again = grow(sc)  # and a growth after a growth
    fresh = grow(load_builtin_scenario(name))
    assert [d.to_json() for d in after.decisions] == [d.to_json() for d in fresh.decisions]
    assert [d.to_json() for d in again.decisions] == [d.to_json() for d in fresh.decisions]
    assert after.world.environment == fresh.world.environment
    assert dict(after.world.placements) == dict(fresh.world.placements)
    assert sc.environment == load_builtin_scenario(name).environment


def test_values_refuse_to_be_changed_in_place():
    sc = load_builtin_scenario("characterisation")
    lamp = next(iter(sc.environment.lamps.values()))
    with pytest.raises(dataclasses.FrozenInstanceError):
        lamp.intensity = 0.0  # type: ignore[misc]  # the change refused is the test
    with pytest.raises(TypeError):
        sc.environment.lamps["new"] = lamp  # type: ignore[index]  # the change refused is the test
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.duration = 1.0  # type: ignore[misc]  # the change refused is the test
    with pytest.raises(TypeError):
        sc.events[0].params["value"] = 2.0  # type: ignore[index]  # the change refused is the test
    with pytest.raises(AttributeError):
        sc.events.append(sc.events[0])  # type: ignore[attr-defined]  # the change refused is the test
    # a variant is a new value; the old one stays as it was
    dimmer = dataclasses.replace(sc, environment=sc.environment.with_lamp(dataclasses.replace(lamp, intensity=0.1)))
    assert dimmer.environment.lamps[lamp.id].intensity == 0.1 and lamp.intensity != 0.1
    assert sc == load_builtin_scenario("characterisation")


def test_a_world_changes_only_through_its_methods_and_keeps_its_light_up_to_date():
    lamp = Lamp("left", (-1.5, 0.0, 1.0), 1.0, (1.0, 0.0, 0.0), 90.0)
    w = World(Environment(lamps={"left": lamp}))
    w.place(Placement("RPN1"))
    lit = w.light("RPN1").copy()
    with pytest.raises(TypeError):
        w.placements["RPN1"] = Placement("RPN1", lean=30.0)  # type: ignore[index]  # the change refused is the test
    w.environment = w.environment.with_lamp(dataclasses.replace(lamp, on=False))
    assert w.light("RPN1").max() == 0.0  # recomputed without being told
    w.environment = w.environment.with_lamp(lamp)
    assert (w.light("RPN1") == lit).all()
    before = w.tilt("RPN1")
    w.move("RPN1", lean=30.0)
    assert w.placements["RPN1"].lean == 30.0 and w.tilt("RPN1") != before


def test_scenarios_and_environments_pickle_as_values():
    sc = load_builtin_scenario("window-winter")  # with a sun
    again = pickle.loads(pickle.dumps(sc))
    assert again == sc and again.environment.lamps == sc.environment.lamps
    assert hash(sc.environment.lamps) == hash(again.environment.lamps)
