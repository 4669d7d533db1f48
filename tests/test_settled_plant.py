"""A plant settled where links carry no flow (issue 19, items 4 and 5): ``solve --from``
names the stable state it is in, and ``station next``, the dashboard's badge and the twin's
summary give that same answer.

The plant (the asynchronous twin): RPN1 on the floor, RPN2 on RPN1-1, RPN3 on RPN1-2, RPN4 on
RPN2-1 and RPN3-1, RPN5 on RPN2-2 and RPN3-2. RPN4 and RPN5 are braided onto RPN3 first and
onto RPN2 300 s later, so the links braided first keep the flow: both leaves of RPN2 feed
links without flow, RPN2 gets (almost) nothing, and its vessels decay together. After the
replug the structure lists RPN2's links last while they sit on parent port 1 of RPN4 and
RPN5: what each port sent is paired with its link by what the port received.
"""

from __future__ import annotations

import json
import subprocess

import pytest

from conftest import VMCBRAID
from test_twin_bridge import SCENARIO
from vmcbraid.cli._story import print_table
from vmcbraid.model import CompiledStructure, Genome, RunConstants, Structure
from vmcbraid.model.multistart import InitialState, history_dependent_overall
from vmcbraid.twin.engine import Twin, reference_structure
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import load_scenario
from vmcbraid.views.logs import LogEntry, write_station_csv
from vmcbraid.views.plant import HistoryAdvisor, history_lines, history_text
from vmcbraid.views.replay import RecordedStation

# a plant grown and settled in the twin, then asked (module fixture): left out of make test-fast
pytestmark = pytest.mark.slow

MODULES = """
[[module]]
id = "RPN1"
level = "L0"

[[module]]
id = "RPN2"
level = "L1"
parent = "RPN1-1"

[[module]]
id = "RPN3"
level = "L1"
parent = "RPN1-2"

[[module]]
id = "RPN4"
level = "L2"
parent = ["RPN2-1", "RPN3-1"]

[[module]]
id = "RPN5"
level = "L2"
parent = ["RPN2-2", "RPN3-2"]
"""
LATER = "".join(
    f'\n[[event]]\nat = {at}\naction = "{action}"\nmodule = "{m}"\nport = "{port}"\n'
    for at, action in ((1.0, "unplug"), (300.0, "replug"))
    for m, port in (("RPN4", "RPN2-1"), ("RPN5", "RPN2-2"))
)
DEAD = ["RPN2-1", "RPN2-2"]  # the links without flow: both leaves of RPN2


def _cli(*args):
    return subprocess.run([*VMCBRAID, *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    folder = tmp_path_factory.mktemp("settled")
    head = SCENARIO.split("[[module]]")[0].replace("l_max = 3", "l_max = 4")
    (folder / "plant.toml").write_text(head.format(duration=900.0, seed=1) + MODULES + LATER)
    sc = load_scenario(folder / "plant.toml")
    out = folder / "out"
    twin = Twin(sc, open_run_files(sc, out))
    entries: list[LogEntry] = []
    twin.on_record = lambda rec: entries.append(
        LogEntry(rec.time, rec, parents=[str(p) for p in twin.structure.module(rec.module).parents])
    )
    try:
        structure = folder / "structure.toml"
        structure.write_text(reference_structure(twin).to_toml() + "\n[constants]\nl_max = 4\nR0 = 1.0\n")
        twin.run()
        # the twin settled with RPN2 (almost) without resource: the links braided first kept the flow
        R = {m: sum(twin.latest[m].R_out) for m in ("RPN2", "RPN3")}
        assert R["RPN2"] < 1e-2 * R["RPN3"], R
        summary = twin.summary()
    finally:
        twin.close()
    csv = folder / "station.csv"
    write_station_csv(csv, [e for e in entries if e.station_time > 840.0])
    return {"structure": structure, "out": out, "summary": summary, "entries": entries, "csv": csv, "scenario": sc}


def test_solve_from_a_settled_plant_names_the_stable_state_it_is_in(plant):
    r = _cli("solve", str(plant["structure"]), "--from", str(plant["out"]), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["reached_from"] == "plant" and doc["complete"] is True
    reached = next(s for s in doc["states"] if s["label"] == doc["reached"])
    assert reached["stable"] and sorted(reached["starved_links"]) == DEAD
    t = _cli("solve", str(plant["structure"]), "--from", str(plant["out"]))
    assert t.returncode == 0, t.stderr
    assert f"state {doc['reached']} is where the iteration from the plant's vessels ends" in t.stdout
    assert "does not stay there" not in t.stdout


def test_station_next_the_dashboard_and_the_twin_summary_give_the_same_answer(plant):
    keys = ("history_dependent", "states", "cycles", "settled", "settled_suggestion", "complete")
    keys += ("suggestion_same_in_all", "several_parents")
    twin = plant["summary"]["events"][-1]["history"]
    r = _cli("station", "next", "--csv", str(plant["csv"]), "--json")
    assert r.returncode == 0, r.stderr
    station = json.loads(r.stdout)["history"]
    recorded = RecordedStation(plant["entries"])
    recorded.seek(recorded.end_time)
    dashboard = HistoryAdvisor(Genome.PAPER)(recorded.snapshot())
    for h in (twin, station, dashboard):
        assert h["settled"] and sorted(h["starved_links"]) == DEAD, h
        assert h["history_dependent"] is True and h["complete"] is True and h["cycles"] == 0
    assert {k: station[k] for k in keys} == {k: dashboard[k] for k in keys} == {k: twin[k] for k in keys}
    assert plant["summary"]["history_dependent"] is True
    # the same words: station next's lines, the twin run's table, the dashboard's badge
    text = _cli("station", "next", "--csv", str(plant["csv"])).stdout
    lines = history_lines(station)
    assert lines and all(line in text for line in lines)
    assert "4 possible steady states" in lines[0] and "(no flow from RPN2-1, RPN2-2)" in lines[1]
    assert "4 possible steady states" in history_text(dashboard)


def test_the_twin_run_table_says_what_station_next_says(plant, capsys):
    print_table(plant["summary"], plant["scenario"])
    out = capsys.readouterr().out
    assert all(line in out for line in history_lines(plant["summary"]["events"][-1]["history"]))
    assert "WARNING: RPN4, RPN5 on several parents: 4 possible steady states" in out


def test_a_parent_port_is_paired_with_its_link_by_what_it_received():
    # M3's links are listed as (M1-1, M2-1) while it sits on M2-1 with parent port 1 and on
    # M1-1 with port 2 (as after an unplug and a replug): its S sent per port goes to the link
    # whose parent sent what that port received
    s = Structure()
    s.add_module("M1")
    s.add_module("M2")
    s.attach("M2", "M1-2")
    s.add_module("M3")
    s.attach("M3", "M1-1")
    s.attach("M3", "M2-1")
    cs = CompiledStructure.from_structure(s)
    c = RunConstants.for_max_leaves(3)
    modules = {
        "M1": {"V": [0.3, 0.2], "R_out": [0.6, 0.4]},
        "M2": {"V": [1e-6, 0.2], "R_out": [0.002, 0.398], "S_out": [0.1, None, None], "R_in": [0.4, None, None]},
        "M3": {"V": [0.1, 0.1], "R_out": [0.3, 0.3], "S_out": [0.001, 0.25, None], "R_in": [0.002, 0.6, None]},
    }
    init = InitialState.from_modules(cs, modules, c)
    e = {(cs.ids[int(cs.e_parent[k])], cs.ids[int(cs.e_child[k])]): k for k in range(cs.e_child.size)}
    assert init.S_out[e["M1", "M3"]] == 0.25 and init.S_out[e["M2", "M3"]] == 0.001
    assert init.S_out[e["M1", "M2"]] == 0.1 and bool(init.S_known.all())
    # without R_in, the structure's order; with the ports of a module that has one link fewer
    # than the structure says, S sent is what its vessels and R sent carry
    del modules["M3"]["R_in"]
    init = InitialState.from_modules(cs, modules, c)
    assert init.S_out[e["M1", "M3"]] == 0.001 and init.S_out[e["M2", "M3"]] == 0.25
    modules["M3"]["S_out"] = [0.001, None, None]
    init = InitialState.from_modules(cs, modules, c)
    assert not init.S_known[e["M1", "M3"]] and not init.S_known[e["M2", "M3"]]


def test_history_over_a_run_is_never_stated_more_strongly_than_each_answer():
    tree = {"history_dependent": False}
    assert history_dependent_overall([]) is False and history_dependent_overall([None, tree]) is False
    assert history_dependent_overall([tree, {"history_dependent": None}]) is None
    assert history_dependent_overall([{"history_dependent": None}, {"history_dependent": True}]) is True
