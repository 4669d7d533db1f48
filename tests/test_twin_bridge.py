"""The asynchronous twin on a bridge structure lands in one of the steady states that
``vmcbraid solve`` reports, and in the one that ``solve --from`` predicts from the twin's
own state files (issue 12: the solver's reports against the real node code).

The bridge: RPN1 on the floor, RPN2 on RPN1-2, RPN3 braided onto both RPN2-1 and RPN1-1.
Run from the start with all three modules plugged in, the twin starves RPN2-1; with one of
RPN3's links braided 300 s later, which link starves depends on that order and on the
run's own noise (the links' and sensors' noise, the random waits). Each run is checked
twice: against the reported states, and against the prediction from the state files it
wrote at an earlier moment.
"""

from __future__ import annotations

import json
import subprocess

import pytest

import vmcbraid
from conftest import VMCBRAID
from vmcbraid.twin.engine import Twin, reference_structure
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import load_scenario

LINKS = ("RPN2-1", "RPN1-1")  # the two parent links of RPN3

SCENARIO = """format = "vmcbraid.scenario"
version = 1
name = "bridge"
duration = {duration}
seed = {seed}
wiring = "fast"
genome = "paper"

[constants]
R0 = 1.0
l_max = 3
V0 = 1.0
wait_min = 0.5
wait_max = 1.5

[link]
latency = 0.05
noise = 0.003
quantisation = 0.001

[sensors]
light_noise = 0.004
accel_noise = 0.01

[environment]
ambient = 0.3
self_shading = true

[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.5]
direction = [1.0, 0.0, -0.3]
intensity = 0.8
beam_width = 70.0

[[module]]
id = "RPN1"
level = "L0"

[[module]]
id = "RPN2"
level = "L1"
parent = "RPN1-2"

[[module]]
id = "RPN3"
level = "L1"
parent = ["RPN2-1", "RPN1-1"]
"""

LATER = """
[[event]]
at = 1.0
action = "unplug"
module = "RPN3"
port = "{port}"

[[event]]
at = 300.0
action = "replug"
module = "RPN3"
port = "{port}"
"""

# (name, seed, the link braided 300 s later or None, when the state files are read, end)
RUNS = [
    ("together", 1, None, 150.0, 900.0),
    ("together", 2, None, 150.0, 900.0),
    ("RPN1-1 later", 3, "RPN1-1", 450.0, 1200.0),
    ("RPN2-1 later", 4, "RPN2-1", 450.0, 1200.0),
]


def _cli(*args):
    return subprocess.run([*VMCBRAID, *args], capture_output=True, text=True, timeout=120)


def _starved(twin) -> list[str]:
    """The parent links of RPN3 that carry (almost) no resource in the twin now."""
    R = {p: twin.latest[p.split("-")[0]].R_out[int(p[-1]) - 1] for p in LINKS}
    total = sum(R.values())
    return [p for p in LINKS if R[p] < 1e-3 * total]


@pytest.mark.slow
def test_twin_lands_in_a_reported_state_and_in_the_predicted_one(tmp_path):
    landed_all = {}
    for name, seed, later, read_at, end in RUNS:
        landed_all[(name, seed)] = _run(tmp_path / f"{name}-{seed}".replace(" ", "-"), seed, later, read_at, end)
    # both states occur over these runs (which one depends on the braiding order and, when
    # the second link comes later, on the run's own noise)
    assert {tuple(x) for x in landed_all.values()} == {("RPN1-1",), ("RPN2-1",)}, landed_all
    assert landed_all[("together", 1)] == landed_all[("together", 2)] == ["RPN2-1"]


def _run(folder, seed, later, read_at, end):
    folder.mkdir()
    text = SCENARIO.format(duration=end, seed=seed) + (LATER.format(port=later) if later else "")
    (folder / "bridge.toml").write_text(text)
    out = folder / "out"
    tmp_path = folder
    sc = load_scenario(folder / "bridge.toml")
    twin = Twin(sc, open_run_files(sc, out))
    try:
        # the structure file for solve: the twin's structure, its noise-free sensors, its constants
        ref = reference_structure(twin)
        structure = tmp_path / "bridge-structure.toml"
        structure.write_text(ref.to_toml() + "\n[constants]\nl_max = 3\nR0 = 1.0\n")
        report = _cli("solve", str(structure), "--json", "--starts", "32")
        assert report.returncode == 0, report.stderr
        states = json.loads(report.stdout)["states"]
        assert sorted(tuple(s["starved_links"]) for s in states) == [("RPN1-1",), ("RPN2-1",)]

        twin.run(until=read_at)  # the state files as the modules wrote them (at most 10 s ago)
        pred = _cli("solve", str(structure), "--from", str(out), "--json")
        assert pred.returncode == 0, pred.stderr
        doc = json.loads(pred.stdout)
        assert doc["reached_from"] == "plant" and doc["from"]["missing"] == []
        predicted = next(s for s in doc["states"] if s["label"] == doc["reached"])
        # the Python API reads the same state files to the same answer
        api = vmcbraid.steady_states(structure, from_state=out)
        assert api.reached_from == "plant" and api.to_json()["reached"] == doc["reached"] and api.notes == doc["notes"]

        twin.run()
        landed = _starved(twin)
        # one of the reported states: the same link without flow, the same free-leaf R
        # (within the sensors' and links' noise)
        match = [s for s in states if s["starved_links"] == landed]
        assert len(match) == 1, f"the twin starved {landed}; solve reported {[s['starved_links'] for s in states]}"
        free = twin.free_leaf_R()
        for port, R in match[0]["free_leaf_R"].items():
            assert free[port] == pytest.approx(R, abs=0.03)
        # and the one predicted from the state files read earlier
        assert predicted["starved_links"] == landed
        # the twin's own summary flags the suggestion as history-dependent
        summary = twin.summary()
        assert summary["history_dependent"] is True
        last = summary["events"][-1]["history"]
        assert last["several_parents"] == ["RPN3"] and last["settled"]
        assert last["starved_links"] == landed
        return landed
    finally:
        twin.close()
