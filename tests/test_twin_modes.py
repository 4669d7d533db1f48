"""The twin's event scenarios in both wiring modes: the same story over fast wiring (virtual
clock) and faithful wiring (gpiozero MockFactory PWM pins in real time, marked slow: a few
seconds each); auto-grow next to add_module and replug events; events a back end cannot do."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import threading
from dataclasses import dataclass, field

import pytest

from conftest import ROOT, wait_for
from vmcbraid.model import ConfigError
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.events import CAPABILITIES, EVENTS
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import parse_scenario
from vmcbraid.twin.wiring import FastWiring

MODES = ["fast", pytest.param("faithful", marks=[pytest.mark.slow, pytest.mark.timeout(120)])]

# short enough for real time: iterations every 0.2..0.4 s, events a few seconds apart
HEADER = """
format = "vmcbraid.scenario"
version = 1
duration = {duration}
seed = {seed}
[constants]
l_max = 4
wait_min = 0.2
wait_max = 0.4
[environment]
ambient = 0.25
[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0
"""


def text(modules, events="", duration=8.0, seed=1, extra=""):
    body = HEADER.format(duration=duration, seed=seed)
    for mid, level, parent in modules:
        body += f'[[module]]\nid = "{mid}"\nlevel = "{level}"\n' + (f'parent = "{parent}"\n' if parent else "")
    return body + events + extra


def event(at, action, **keys):
    out = f'[[event]]\nat = {at}\naction = "{action}"\n'
    for k, v in keys.items():
        out += f"{k} = {json.dumps(v)}\n"
    return out


BOUND = 60.0
"""The duration of a scenario told step by step (:func:`go_on`): a bound, not the time its story
needs; the test finishes the run once it has seen what it checks."""


@dataclass
class Told:
    """A twin and what its run showed: every record, and the run time each event took effect at."""

    twin: Twin | None = None
    records: list = field(default_factory=list)
    applied: dict = field(default_factory=dict)  # the event's time in the scenario -> the run's time then

    def at(self, t):
        """The run time the event of scenario time ``t`` took effect at (later than ``t`` when
        the machine was busy; 0 for the start)."""
        return self.applied[t] if t > 0 else 0.0


def tell(mode, body, out_dir=None, name="modes.toml", **kwargs):
    """A twin of ``body`` (not run yet) whose records and events the returned :class:`Told` keeps."""
    sc = parse_scenario(body, name)
    told = Told()

    def applied(ev, result):
        told.applied.setdefault(ev.at, told.twin.now())

    told.twin = Twin(
        sc, open_run_files(sc, out_dir), wiring=mode, on_record=told.records.append, on_event=applied, **kwargs
    )
    return told


def go_on(told, seen, what, before=math.inf):
    """Run the story on until ``seen()`` holds, never past ``before`` (the next event's time: the
    event waits for it, as a busy machine would have handled it late anyway). In fast wiring
    virtual time moves only with the run, so what is waited for must come before then; in
    faithful wiring the nodes go on in real time in their own threads meanwhile."""
    twin = told.twin

    def step():
        if twin.finished:
            raise AssertionError(f"the run ended ({BOUND:g} s) before {what}")
        now = twin.now()
        if now < before - 1e-3:
            twin.run(until=min(now + 0.25, before - 1e-3))
        elif twin.wiring.virtual:
            raise AssertionError(f"{what}: not by {before:g} s of virtual time")

    wait_for(lambda: seen(), what, check=step, interval=0.0 if twin.wiring.virtual else 0.05)


def settled(records, module, t0, test):
    """``module``'s records after ``t0`` (an event took effect), from the first that passes
    ``test`` on (before it the change is still on its way: a link's decoder reading the old
    waveform, an iteration under way)."""
    got = [r for r in list(records) if r.module == module and r.time > t0]
    first = next((i for i, r in enumerate(got) if test(r)), len(got))
    return got[first:]


def passing(records, module, t0, test):
    """How many of ``module``'s records after ``t0`` pass ``test``."""
    return sum(1 for r in settled(records, module, t0, test) if test(r))


def mostly(records, module, t0, t1, test, share=0.8):
    """``test`` holds for at least ``share`` of ``module``'s records from the first after ``t0``
    that passes it up to ``t1`` (at least 3 of them; real time under a loaded CPU may make a PWM
    link read as unplugged for an iteration)."""
    got = [test(r) for r in settled(records, module, t0, test) if r.time <= t1]
    return len(got) >= 3 and sum(got) >= share * len(got)


@pytest.mark.parametrize("mode", MODES)
def test_unplug_then_replug_without_port(mode):
    # faithful mode raised KeyError: 'port' here before the story was told once
    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")],
        event(2.5, "unplug", module="RPN2") + event(5.0, "replug", module="RPN2"),
        duration=BOUND,
    )
    told = tell(mode, body)
    twin, records = told.twin, told.records

    def leaf(plugged):  # RPN2 as RPN1's child, or a root generating R0 (RPN1-1 a free tip)
        return lambda r: r.parent_connected[0] == plugged and r.generated != plugged

    def tip(plugged):
        return lambda r: r.child_connected == [plugged, False]

    # plugged, unplugged, plugged again: each seen by both modules before the next event
    stretches = ((0.0, True, 2.5), (2.5, False, 5.0), (5.0, True, math.inf))
    try:
        for at, plugged, before in stretches:
            twin.run(until=at)
            t0 = told.at(at)
            go_on(
                told,
                lambda t0=t0, plugged=plugged: (
                    passing(records, "RPN2", t0, leaf(plugged)) >= 3 and passing(records, "RPN1", t0, tip(plugged)) >= 3
                ),
                f"both modules seeing RPN2 {'plugged' if plugged else 'unplugged'} after {at:g} s",
                before,
            )
        twin.finish()
        _start, unplugged, replugged = twin.phases
        assert unplugged.result == {"ports": ["RPN1-1"]} and replugged.result == {"port": "RPN1-1"}
        assert [str(p) for p in twin.structure.module("RPN2").parents] == ["RPN1-1"]
        summary = twin.summary()
        assert summary["wiring"] == mode and summary["modules"]["RPN2"] == {
            "level": "L1",
            "parents": ["RPN1-1"],
            "running": True,
        }
    finally:
        twin.close()
    for at, plugged, before in stretches:  # from each event's effect to the next one's
        t0, t1 = told.at(at), told.applied.get(before, math.inf)
        assert mostly(records, "RPN2", t0, t1, leaf(plugged)), (at, plugged)
        assert mostly(records, "RPN1", t0, t1, tip(plugged)), (at, plugged)
    assert "RPN1-1" in unplugged.free_leaf_R and "RPN1-1" not in replugged.free_leaf_R


@pytest.mark.parametrize("mode", MODES)
def test_crash_then_restart_resumes_from_the_state_file(mode, tmp_path):
    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")],
        event(2.5, "crash", module="RPN2", down=2.0),
        duration=BOUND,
    )
    told = tell(mode, body, tmp_path)
    twin, records = told.twin, told.records

    def child(connected):
        return lambda r: r.child_connected == [connected, False]

    try:
        twin.run(until=2.5)
        go_on(told, lambda: passing(records, "RPN1", told.at(2.5), child(False)) >= 3, "RPN1 seeing RPN2 gone", 4.5)
        twin.run(until=4.5)
        go_on(
            told,
            lambda: (
                passing(records, "RPN1", told.at(4.5), child(True)) >= 3
                and sum(r.module == "RPN2" and r.time > told.at(4.5) for r in records) >= 3
            ),
            "RPN2 running again and RPN1 seeing it",
        )
        twin.finish()
        crash, restart = twin.phases[-2:]
        assert crash.action == "crash" and restart.action == "restart"
        assert (crash.at, restart.at) == (2.5, 4.5)  # down for 2 s of the scenario's time
        k = crash.result["iteration"]
        assert k > 0 and restart.result == {"resumed_iteration": k, "boot": 2}
        assert "RPN1-1" in crash.free_leaf_R  # its parent saw it go: a free tip again
    finally:
        twin.close()
    rows = list(csv.DictReader((tmp_path / "RPN2.csv").open()))
    its = [int(r["iteration"]) for r in rows]
    assert its == list(range(1, len(its) + 1))  # continues after the crash: never repeats or skips
    first = rows[k]
    assert "boot 2" in first["events"] and f"resume iteration {k}" in first["events"]
    assert float(first["time"]) >= 4.5  # the run's clock in both modes
    state = json.loads((tmp_path / "RPN2.state.json").read_text())
    assert state["boot_count"] == 2 and state["iteration"] == its[-1]  # the end of the run writes the last state
    # its parent sees it gone while it is down and back once it runs again (from RPN2's own
    # records: on a busy machine the crash is handled after its scenario time)
    down_from = max(r.time for r in records if r.module == "RPN2" and r.iteration <= k)
    up_from = min(r.time for r in records if r.module == "RPN2" and r.iteration > k)
    assert mostly(records, "RPN1", down_from, up_from, child(False))
    assert mostly(records, "RPN1", up_from, math.inf, child(True))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_crash_in_the_middle_of_an_iteration_reports_the_iteration_the_state_file_holds(tmp_path, monkeypatch):
    """Faithful wiring runs each node in its own thread: a crash can come while an iteration is
    under way; the node ends that iteration, and its state file (what the restart resumes from)
    holds it. The crash reports that iteration, not the one before (it did, on a busy machine)."""
    from vmcbraid.node.runtime import Node

    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")], event(2.5, "crash", module="RPN2", down=1.0), duration=4.0
    )
    sc = parse_scenario(body, "modes.toml")
    twin = Twin(sc, open_run_files(sc, tmp_path), wiring="faithful")
    held, crashing = threading.Event(), threading.Event()
    iterate, stop = Node.iterate, twin.wiring.stop

    def iterate_held_by_the_crash(node, *args, **kwargs):
        # RPN2's third iteration waits, in the middle, for the crash to come
        if node.module == "RPN2" and node.iteration == 2 and not held.is_set():
            held.set()
            assert crashing.wait(60), "the crash never came"
        return iterate(node, *args, **kwargs)

    def stop_while_held(*modules):
        crashing.set()
        return stop(*modules)

    monkeypatch.setattr(Node, "iterate", iterate_held_by_the_crash)
    monkeypatch.setattr(twin.wiring, "stop", stop_while_held)
    try:
        twin.run()
        crash, restart = twin.phases[-2:]
    finally:
        twin.close()
    assert held.is_set() and crash.action == "crash"
    assert crash.result == {"iteration": 3} and restart.result == {"resumed_iteration": 3, "boot": 2}


@pytest.mark.parametrize("mode", MODES)
def test_remove_module_leaves_its_children_as_roots(mode):
    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1"), ("RPN3", "L2", "RPN2-1")],
        event(2.5, "remove_module", module="RPN2"),
        duration=BOUND,
    )
    told = tell(mode, body)
    twin, records = told.twin, told.records
    try:
        twin.run(until=2.5)
        go_on(
            told,
            lambda: (
                passing(records, "RPN1", told.at(2.5), lambda r: r.child_connected == [False, False]) >= 3
                and passing(records, "RPN3", told.at(2.5), lambda r: r.generated) >= 3
            ),
            "RPN1 seeing RPN2 gone and RPN3 a root",
        )
        twin.finish()
        assert twin.phases[-1].result == {}
        assert "RPN2" not in twin.modules and "RPN2" not in twin.structure
        assert twin.structure.roots() == ["RPN1", "RPN3"]
        assert twin.latest["RPN3"].generated and twin.latest["RPN1"].child_connected == [False, False]
        assert set(twin.phases[-1].free_leaf_R) == {"RPN1-1", "RPN1-2", "RPN3-1", "RPN3-2"}
    finally:
        twin.close()


@pytest.mark.parametrize("mode", MODES)
def test_add_module_at_the_suggested_leaf_and_auto_grow(mode):
    grow = "[autogrow]\nstable_for = 1.5\ncheck_every = 0.25\nmax_modules = 3\nstart_after = 3.0\n"
    body = text(
        [("RPN1", "L0", None)],
        event(0.0, "mark") + event(2.5, "add_module", id="B1", level="L1", parent="suggested"),
        duration=BOUND,
        extra=grow,
    )
    announced = []
    told = tell(
        mode,
        body,
        name="grow.toml",
        suggestion_settle=1.0,
        on_suggestion=lambda t, r: announced.append((t, r[0].port)),
    )
    twin, records = told.twin, told.records

    def in_place(r):  # on its leaf, not a root
        return r.parent_connected[0] and not r.generated

    try:
        twin.run(until=0.0)
        go_on(told, lambda: sum(r.module == "RPN1" for r in records) >= 3, "RPN1's first records", 2.5)
        twin.run(until=2.5)
        go_on(told, lambda: twin.grown, "auto-grow")
        t, mid, port = twin.grown[0]
        go_on(told, lambda: passing(records, mid, t, in_place) >= 3, f"{mid} running on its leaf")
        twin.finish()
        mark, added = twin.phases
        assert mark.suggestion == "RPN1-1"  # the lamp side
        assert added.result == {"module": "B1", "port": "RPN1-1"}
        assert len(twin.modules) == 3 and len(twin.grown) == 1
        assert mid == "RPN3" and port.startswith("B1-") and t >= 3.0  # the new branch takes the resource
        assert [str(p) for p in twin.structure.module(mid).parents] == [port]
        assert announced and announced[0][1] == "RPN1-1"
        assert set(twin.latest) == {"RPN1", "B1", "RPN3"}
        assert mostly(records, "RPN3", t, math.inf, in_place)
    finally:
        twin.close()


# --- auto-grow next to events that plug modules ------------------------------------------------
FAST_HEADER_GROW = "[autogrow]\nstable_for = 60.0\nmax_modules = 3\n"


def _long(modules, events="", seed=1, duration=200.0, grow=FAST_HEADER_GROW):
    return (
        text(modules, events, duration=duration, seed=seed)
        .replace("wait_min = 0.2", "wait_min = 0.5")
        .replace("wait_max = 0.4", "wait_max = 1.5")
        + grow
    )


@pytest.mark.slow
def test_auto_grow_and_an_add_module_at_the_same_moment_never_share_a_leaf():
    # on main, seeds 3, 17 and 19 stopped mid-run: "leaf port 'RPN1-1' is used twice" (no file, no line)
    for seed in range(1, 21):
        first = Twin(parse_scenario(_long([("RPN1", "L0", None)], seed=seed), "alone.toml"))
        first.run(until=150.0)
        t_grow = first.grown[0][0]
        ev = event(t_grow, "add_module", id="B1", level="L1", parent="suggested")
        twin = Twin(parse_scenario(_long([("RPN1", "L0", None)], ev, seed=seed), "same-moment.toml"))
        twin.run()
        assert twin.phases[-1].result == {"module": "B1", "port": "RPN1-1"}, seed
        assert all(port != "RPN1-1" for _, _, port in twin.grown), (seed, twin.grown)
        ports = [str(p) for m in twin.structure for p in m.parents]
        assert len(ports) == len(set(ports)) == len(twin.modules) - 1


def test_auto_grow_leaves_free_the_leaf_a_later_event_plugs_into():
    # auto-grow took RPN1-1 at 61 s, then the event at 111 s failed: "leaf port 'RPN1-1' is used twice"
    ev = event(111.0, "add_module", id="B1", level="L1", parent="RPN1-1")
    twin = Twin(parse_scenario(_long([("RPN1", "L0", None)], ev), "later.toml"))
    twin.run()
    assert twin.phases[-1].result == {"module": "B1", "port": "RPN1-1"}
    assert twin.grown and twin.grown[0][2] == "RPN1-2"  # the best leaf that no event needs
    # ... and the leaf an unplugged module waits to be replugged into
    evs = event(20.0, "unplug", module="RPN2") + event(150.0, "replug", module="RPN2")
    twin = Twin(
        parse_scenario(
            _long([("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")], evs, grow=FAST_HEADER_GROW.replace("3", "5")),
            "replug.toml",
        )
    )
    twin.run()
    assert twin.phases[-1].result == {"port": "RPN1-1"}
    assert len(twin.grown) >= 2 and "RPN1-1" not in [p for _, _, p in twin.grown]


# --- what a back end cannot do ---------------------------------------------------------------
class NoRemoval(FastWiring):
    """Fast wiring that cannot take a module away."""

    can = CAPABILITIES - {"remove"}


def test_a_wiring_that_cannot_do_an_event_says_so_before_the_run():
    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")],
        event(1.0, "mark") + event(2.0, "remove_module", module="RPN2"),
    )
    sc = parse_scenario(body, "remove.toml")
    with pytest.raises(ConfigError) as exc:
        Twin(sc, wiring=NoRemoval)
    err = exc.value
    assert (
        err.source == "remove.toml"
        and err.key == "event[1].action"
        and err.line == body.splitlines().index('action = "remove_module"') + 1
    )
    assert "remove_module events need a wiring that can remove modules; the fast wiring cannot" in err.message
    Twin(sc, wiring=FastWiring).close()  # the full back end takes it


def _documented_events() -> dict[str, tuple[set[str], set[str]]]:
    """docs/twin.md's table of events: action -> (its keys, the required ones, in bold)."""
    doc = (ROOT / "docs" / "twin.md").read_text()
    lines = doc[doc.index("Events (`action` and its keys") :].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("| action |"))
    out = {}
    for ln in itertools.takewhile(lambda ln: ln.startswith("|"), lines[start + 2 :]):
        action, keys = re.match(r"\| `(\w+)` \| ([^|]*) \|", ln).groups()
        items = [] if keys.strip() == "—" else [k.strip() for k in keys.split(",")]
        names = {re.match(r"\**(\w+)", k)[1] for k in items}
        out[action] = (names, {re.match(r"\*\*(\w+)\*\*", k)[1] for k in items if k.startswith("**")})
    return out


def test_the_scenario_reader_takes_the_event_keys_the_docs_give():
    """The events table of docs/twin.md against what parse_scenario does: for every action it
    names the documented keys when it refuses another one, and a missing bold key is refused."""
    documented = _documented_events()
    assert set(documented) == set(EVENTS) and len(documented) >= 13
    given = {"id": "B9", "parent": "RPN1-1", "value": 0.5, "module": "RPN1"}
    for action, (keys, required) in documented.items():
        with pytest.raises(ConfigError) as exc:
            parse_scenario(text([("RPN1", "L0", None)], event(1.0, action, bogus=1)), "keys.toml")
        assert exc.value.key == "event[0].bogus", action
        taken = exc.value.message.split("expected one of ", 1)[1].split(", ")
        assert set(taken) == keys | {"action", "at", "label"}, action
        for key in required:
            others = {k: given[k] for k in required - {key}}
            with pytest.raises(ConfigError) as exc:
                parse_scenario(text([("RPN1", "L0", None)], event(1.0, action, **others)), "keys.toml")
            assert exc.value.key == f"event[0].{key}" and "missing key" in exc.value.message, action


def test_every_event_needs_only_what_a_wiring_can_do():
    from vmcbraid.twin.scenario import Event

    for e in EVENTS.values():
        for params in ({"module": "RPN1"}, {"module": "RPN1", "down": 1.0}):
            assert e.needs_of(Event(0, 0.0, e.name, params)) <= CAPABILITIES
    assert EVENTS["crash"].needs_of(Event(0, 0.0, "crash", {"module": "RPN1", "down": 1.0})) == {"stop", "start"}
    assert EVENTS["crash"].needs_of(Event(0, 0.0, "crash", {"module": "RPN1"})) == {"stop"}


@pytest.mark.parametrize("where", ["module", "event"])
def test_module_ids_of_a_scenario_are_never_paths(where, tmp_path):
    if where == "module":
        body = text([("RPN1", "L0", None), ("../pwned", "L1", "RPN1-1")])
        key = "module[1].id"
    else:
        body = text([("RPN1", "L0", None)], event(1.0, "add_module", id="../pwned", parent="RPN1-1"))
        key = "event[0].id"
    with pytest.raises(ConfigError) as exc:
        parse_scenario(body, "ids.toml")
    assert exc.value.key == key and exc.value.line is not None and "'../pwned'" in exc.value.message
    assert not list(tmp_path.parent.glob("pwned*"))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_run_faithful_replug_without_port_resumes_as_in_fast_mode():
    """run_faithful (the faithful entry point before the story was one) raised KeyError: 'port'
    on a replug without a port; its unplug returned {} where fast mode gave the ports."""
    from vmcbraid.twin.run import run_faithful

    body = text(
        [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")],
        event(1.5, "unplug", module="RPN2") + event(3.0, "replug", module="RPN2"),
        duration=5.0,
    )
    faithful = run_faithful(
        parse_scenario(body.replace("seed = 1", 'seed = 1\nwiring = "faithful"'), "replug.toml"), progress=False
    )
    fast = Twin(parse_scenario(body, "replug.toml"))
    fast.run()
    fast.close()
    assert faithful["wiring"] == "faithful"
    assert (
        [e["result"] for e in faithful["events"]]
        == [p.result for p in fast.phases]
        == [{}, {"ports": ["RPN1-1"]}, {"port": "RPN1-1"}]
    )
    assert faithful["modules"]["RPN2"]["parents"] == ["RPN1-1"]
