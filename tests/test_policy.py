"""The growth policy (twin/policy.py): the rules the twin and the growth evaluator share."""

from __future__ import annotations

import dataclasses

import pytest

from vmcbraid.model import ConfigError, Structure
from vmcbraid.model.advisor import LeafRank
from vmcbraid.twin import policy
from vmcbraid.twin.scenario import AutoGrow, Event


def _chain() -> Structure:
    st = Structure()
    for m in ("RPN1", "RPN2", "RPN3"):
        st.add_module(m, "L0")
    st.attach("RPN2", "RPN1-1")
    st.attach("RPN3", "RPN2-2")
    return st


def _ev(i: int, action: str, **params: object) -> Event:
    return Event(i, float(i), action, dict(params))


def test_depth_counts_modules_to_a_root_along_first_parents():
    st = _chain()
    assert [policy.depth(st, m) for m in ("RPN1", "RPN2", "RPN3")] == [0, 1, 2]


def test_next_id_skips_taken_and_event_ids():
    events = [_ev(0, "add_module", id="RPN4", parent=["RPN1-2"]), _ev(1, "mark")]
    reserved = policy.event_ids(events)
    assert reserved == {"RPN4"}
    assert policy.next_id(_chain(), reserved) == "RPN5"
    assert policy.next_id({"RPN1", "RPN3"}, ()) == "RPN4"  # from len + 1 on, the first one free
    assert policy.next_id({"RPN2"}, ()) == "RPN3"


def test_child_level_climbs_and_stops_at_max_level():
    assert [policy.child_level(lv, "L2") for lv in ("L0", "L1", "L2")] == ["L1", "L2", "L2"]
    assert policy.child_level("L0", "L0") == "L0"


def test_reserved_ports_are_named_parents_replug_ports_and_waiting_ports():
    later = [
        _ev(0, "add_module", id="RPN9", parent=["RPN2-1"]),
        _ev(1, "add_module", id="RPN8", parent=["suggested"]),
        _ev(2, "replug", module="RPN3", port="RPN1-2"),
        _ev(3, "replug", module="RPN5"),
    ]
    assert policy.reserved_ports(later) == {"RPN2-1", "RPN1-2"}
    # RPN5 waits where it was pulled out (its replug names no port); RPN6 has no replug coming
    unplugged = {"RPN5": ["RPN3-1"], "RPN6": ["RPN3-2"]}
    assert policy.reserved_ports(later, unplugged) == {"RPN2-1", "RPN1-2", "RPN3-1"}
    assert policy.reserved_ports(later[:3], unplugged) == {"RPN2-1", "RPN1-2"}


def test_replug_port_goes_back_where_it_was_or_refuses():
    assert policy.replug_port("RPN3", None, ["RPN1-1", "RPN1-2"]) == "RPN1-1"
    assert policy.replug_port("RPN3", "RPN2-2", ["RPN1-1"]) == "RPN2-2"
    with pytest.raises(ConfigError, match="has not been unplugged") as exc:
        policy.replug_port("RPN3", None, [])
    assert exc.value.key == "port"


def test_candidates_leave_out_reserved_occupied_and_too_deep_leaves():
    st = _chain()
    ranking = [LeafRank(p, 0.1 * (5 - i), 0.2) for i, p in enumerate(["RPN3-1", "RPN2-2", "RPN1-2", "RPN2-1"])]
    # RPN2-2 holds RPN3 (a crashed module's leaf reports like a free tip): never a candidate
    assert [r.port for r in policy.candidates(ranking, st)] == ["RPN3-1", "RPN1-2", "RPN2-1"]
    assert [r.port for r in policy.candidates(ranking, st, {"RPN1-2"})] == ["RPN3-1", "RPN2-1"]
    # max_depth 3: a module on RPN3 (depth 2) would be at depth 3
    assert [r.port for r in policy.candidates(ranking, st, (), max_depth=3)] == ["RPN1-2", "RPN2-1"]
    assert [r.port for r in policy.candidates(ranking, st, (), max_depth=2)] == ["RPN1-2"]


def test_keep_with_margin_is_the_hysteresis():
    r = [LeafRank("A", 0.5, 0.5), LeafRank("B", 0.49, 0.4925)]
    assert policy.keep_with_margin(r, "B", 0.01).port == "B"  # within the margin: stays
    assert policy.keep_with_margin(r, "B", 0.005).port == "A"
    assert policy.keep_with_margin(r, None, 0.01).port == "A"
    assert policy.keep_with_margin(r, "C", 0.5).port == "A"  # gone from the ranking
    assert policy.keep_with_margin([], "A", 0.01) is None


def test_may_grow_needs_enabled_start_after_and_budget():
    ag = AutoGrow(enabled=True, start_after=100.0, max_modules=3)
    assert policy.may_grow(ag, 100.0, 2)
    assert not policy.may_grow(ag, 99.9, 2)
    assert not policy.may_grow(ag, 100.0, 3)
    assert not policy.may_grow(dataclasses.replace(ag, enabled=False), 200.0, 1)
    assert policy.earliest_growth(ag, 50.0) == 100.0 and policy.earliest_growth(ag, 150.0) == 150.0
