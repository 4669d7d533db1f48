"""The plant drawing shared by the dashboard and the figures: layout, colours, widths, flags."""

from __future__ import annotations

import dataclasses

import pytest

from helpers.sample import run_sample
from vmcbraid.model.advisor import rank_free_leaves
from vmcbraid.model.structure import LeafPort
from vmcbraid.views.plant import (
    MAX_WIDTH,
    MIN_WIDTH,
    RESOURCE_SCALE,
    build_plant,
    layout,
    resource_colour,
    vessel_width,
)
from vmcbraid.views.replay import RecordedStation
from vmcbraid.views.view import StationSnapshot


@pytest.fixture(scope="module")
def run():
    return run_sample()


def _snapshot(run, iteration: int) -> StationSnapshot:
    st = RecordedStation(run.entries)
    st.seek(run.script.start + iteration * run.script.period + 0.75 * run.script.period)
    return st.snapshot()


def test_scale_ends_are_dark_red_and_purple():
    assert resource_colour(0.0) == RESOURCE_SCALE[0][1] == "#4a0000"
    assert resource_colour(1.0) == RESOURCE_SCALE[-1][1] == "#7a1fa2"
    assert resource_colour(-3) == resource_colour(0.0) and resource_colour(7) == resource_colour(1.0)
    # every step of 0.05 gives a new colour: R is readable from the colour
    colours = [resource_colour(k / 20) for k in range(21)]
    assert len(set(colours)) == 21


def test_vessel_width_follows_V_relative_to_the_widest():
    assert vessel_width(0.2, 0.2) == MAX_WIDTH
    assert vessel_width(0.0, 0.2) == MIN_WIDTH
    assert MIN_WIDTH < vessel_width(0.05, 0.2) < vessel_width(0.1, 0.2) < MAX_WIDTH
    assert vessel_width(0.3, 0.0) == MIN_WIDTH


def test_layout_root_at_bottom_growth_upward_no_overlap():
    parents = {"B": [LeafPort("A", 1)], "C": [LeafPort("B", 2)], "D": [LeafPort("A", 2)], "E": [LeafPort("B", 1)]}
    pos = layout(["A", "B", "C", "D", "E"], parents)
    assert pos["A"][1] == min(z for _, z in pos.values())  # the root module is lowest
    for child, ports in parents.items():
        leaf = str(ports[0])
        assert pos[child][1] > pos[leaf][1] > pos[ports[0].module][1]  # child above the leaf above its root
        assert pos[child][0] == pytest.approx(pos[leaf][0])  # standing right on its leaf
    for m in "ABCDE":
        assert pos[f"{m}-1"][0] < pos[m][0] < pos[f"{m}-2"][0]  # leaf 1 left, leaf 2 right
    leaves = sorted(pos[n] for n in pos if "-" in n)
    assert len({p for p in leaves}) == len(leaves)  # no two nodes on the same spot


def test_build_plant_counts_colours_suggestion(run):
    snap = _snapshot(run, 60)  # RPN1..RPN4 grown, lamp on the left
    plant = build_plant(snap)
    assert plant.modules == ["RPN1", "RPN2", "RPN3", "RPN4"]
    assert len(plant.nodes) == 3 * 4
    vessels = [e for e in plant.edges if e.kind == "vessel"]
    plugs = [e for e in plant.edges if e.kind == "plug"]
    assert len(vessels) == 8 and {(e.source, e.target) for e in plugs} == {
        ("RPN1-1", "RPN2"),
        ("RPN2-1", "RPN3"),
        ("RPN3-1", "RPN4"),
    }
    assert all(e.connected for e in plugs)
    free = {}
    for rec in snap.records.values():
        free.update(rec.free_leaf_R())
    best = rank_free_leaves(free)[0]
    sug = [n for n in plant.nodes if n.suggested]
    assert [n.id for n in sug] == [best.port] and f"{100 * best.share:.0f}%" in sug[0].label
    for n in plant.nodes:
        rec = snap.records[n.module]
        R = rec.R if n.kind == "root" else rec.R_out[n.leaf - 1]
        assert n.R == R and n.colour == resource_colour(R)
    widest = max(vessels, key=lambda e: e.V)
    assert widest.width == MAX_WIDTH


def test_stale_and_unplugged_are_flagged(run):
    snap = _snapshot(run, 95)  # RPN2's telemetry is lost from iteration 90 to 99
    plant = build_plant(snap)
    assert snap.status["RPN2"].stale and not snap.status["RPN1"].stale
    assert all(n.stale == (n.module == "RPN2") for n in plant.nodes)
    # a plug listed in the connectivity but reported free by the parent is drawn unplugged
    rec = snap.records["RPN1"]
    snap.records["RPN1"] = dataclasses.replace(rec, child_connected=[False, False])
    plug = next(e for e in build_plant(snap).edges if e.id == "RPN1-1>RPN2")
    assert not plug.connected
    # a module the connectivity names but that never sent anything is drawn grey
    snap.parents["RPN9"] = ["RPN5-1"]
    plant = build_plant(snap)
    assert plant.node("RPN9").missing and plant.node("RPN9").R is None


def test_last_events_keep_every_event_however_many_records_arrive_between_refreshes():
    # a fast twin sends dozens of records per module between two refreshes of the page
    import collections

    from telemetry_records import make_record
    from vmcbraid.views.dashboard import RECENT_EVENTS, _collect_events
    from vmcbraid.views.logs import LogEntry

    entries = []
    for k in range(200):
        rec = make_record("RPN1", "b", k, float(k))
        if k == 120:
            rec = dataclasses.replace(rec, events=["tilt 40 deg"])
        entries.append(LogEntry(station_time=float(k), record=rec))
    station = RecordedStation(entries)
    recent: collections.deque = collections.deque(maxlen=RECENT_EVENTS)
    seen: dict = {}
    station.seek(10.0)
    _collect_events(station, station.snapshot(), recent, seen)
    assert [e for _, _, e in recent] == ["boot"]
    station.seek(199.0)  # 189 records later, the event 79 records before the newest
    _collect_events(station, station.snapshot(), recent, seen)
    assert [(t, m, e) for t, m, e in recent] == [(0.0, "RPN1", "boot"), (120.0, "RPN1", "tilt 40 deg")]
