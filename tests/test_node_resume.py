"""A restarted node sends what it sent before its stop, so its neighbours' vessels do not
take the idle links of its boot for a success or resource of 0."""

from __future__ import annotations

import pytest

from test_twin import scenario_text
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import parse_scenario

CRASH = """
[[event]]
at = 100.0
action = "crash"
module = "RPN2"
down = 0.01
"""
CHAIN = [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1"), ("RPN3", "L2", "RPN2-1")]


def lowest_parent_vessel(seed: int, events: str, tmp_path) -> float:
    """RPN1's vessel towards RPN2 at its lowest in the 30 s after t = 100 s, relative to t = 100 s."""
    sc = parse_scenario(scenario_text(CHAIN, duration=140.0, seed=seed, events=events), "restart.toml")
    twin = Twin(sc, open_run_files(sc, tmp_path))
    try:
        twin.run(until=99.9)
        before = twin.latest["RPN1"].V[0]
        lowest, t = before, 100.0
        while t < 130.0:
            t += 0.25
            twin.run(until=t)
            lowest = min(lowest, twin.latest["RPN1"].V[0])
    finally:
        twin.close()
    return lowest / before


@pytest.mark.parametrize("seed", [1, 2, 7])  # seeds where the parent read the idle link before the fix
def test_a_restart_of_the_child_does_not_collapse_the_parents_vessel(seed, tmp_path):
    with_restart = lowest_parent_vessel(seed, CRASH, tmp_path / "crash")
    undisturbed = lowest_parent_vessel(seed, "", tmp_path / "calm")
    # before the fix: 0.10, 0.010 and 0.10 of the vessel (one reading of S = 0, α = 0.9)
    assert with_restart > undisturbed - 0.1, (with_restart, undisturbed)
