"""The digital twin: physics, fast links, scenarios, the asynchronous twin against the
reference solver, the paper's growth decisions, crash/restart, the CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import random
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT, VMCBRAID, free_port, wait_for
from vmcbraid.clock import VirtualClock
from vmcbraid.model import ConfigError, LeafPort, solve
from vmcbraid.model.geometry import Placement
from vmcbraid.twin.engine import Twin, reference_structure
from vmcbraid.twin.links import FastLink, LinkModel
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import load_scenario, parse_scenario
from vmcbraid.twin.world import Environment, Lamp, Shade, World

SCENARIOS = ROOT / "examples" / "scenarios"

HEADER = """
format = "vmcbraid.scenario"
version = 1
duration = {duration}
seed = {seed}
[constants]
l_max = {l_max}
wait_min = 0.5
wait_max = 1.5
[link]
latency = 0.05
noise = {noise}
quantisation = {quantisation}
[environment]
ambient = 0.25
[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0
"""


def scenario_text(
    modules: list[tuple[str, str, str | None]],
    duration: float = 300.0,
    seed: int = 1,
    l_max: int = 16,
    noise: float = 0.003,
    quantisation: float = 0.001,
    events: str = "",
) -> str:
    body = HEADER.format(duration=duration, seed=seed, l_max=l_max, noise=noise, quantisation=quantisation)
    for mid, level, parent in modules:
        body += f'[[module]]\nid = "{mid}"\nlevel = "{level}"\n' + (f'parent = "{parent}"\n' if parent else "")
    return body + events


# --- physics -----------------------------------------------------------------------------
def test_upright_module_arms_read_30_degrees_and_tilting_left_makes_leaf_2_upright():
    w = World()
    w.place(Placement("RPN1"))
    assert w.tilt("RPN1") == pytest.approx((1 - 30 / 180, 1 - 30 / 180))
    assert np.linalg.norm(w.up("RPN1"), axis=1) == pytest.approx([1.0, 1.0])
    w.move("RPN1", lean=30.0)  # towards leaf 1 (left)
    assert w.tilt("RPN1") == pytest.approx((1 - 60 / 180, 1.0))


def test_child_follows_its_arm_and_bending_over_lowers_its_tilt():
    w = World()
    w.place(Placement("RPN1"))
    w.place(Placement("RPN2", "L1", ("RPN1", 1)))
    pos1, R1 = w.leaf_frame("RPN1", 1)
    pose2 = w.poses()["RPN2"]
    assert pose2.origin == pytest.approx(pos1)
    assert pose2.R[:, 2] == pytest.approx(R1[:, 2])  # the child's stem continues the arm
    assert w.tilt("RPN2") == pytest.approx((1 - 60 / 180, 1.0))
    w.move("RPN2", lean=120.0, lean_azimuth=90.0)
    assert max(w.tilt("RPN2")) < 0.5


def test_lamp_on_the_left_lights_the_left_leaf_and_its_lamp_side_photoresistors():
    env = Environment(lamps={"left": Lamp("left", (-1.5, 0.0, 1.2), 0.8, (1.0, 0.0, -0.2), 70.0)})
    w = World(env)
    w.place(Placement("RPN1"))
    light = w.light("RPN1")
    assert light[0].mean() > light[1].mean() > 0.0
    # the 4 photoresistors of a leaf face different ways: not all read the same
    assert light[0].max() - light[0].min() > 0.1
    w.environment = env.with_lamp(dataclasses.replace(env.lamps["left"], on=False))
    assert w.light("RPN1").max() == 0.0  # no ambient, no lamp: darkness


def test_shade_and_self_shading_block_light():
    env = Environment(ambient=0.0, lamps={"left": Lamp("left", (-1.5, 0.0, 0.85), 1.0, (1.0, 0.0, 0.0), 90.0)})
    w = World(env)
    w.place(Placement("RPN1"))
    lit = w.light("RPN1")[0].mean()
    w.environment = env.with_shade(Shade("s", (-0.8, 0.0, 0.85), (1.0, 0.0, 0.0), (1.0, 1.0)))
    assert w.light("RPN1")[0].mean() == pytest.approx(0.0)
    w.environment = w.environment.with_shade(dataclasses.replace(w.environment.shades["s"], opacity=0.5))
    assert w.light("RPN1")[0].mean() == pytest.approx(lit * 0.5)
    # a second module standing between the lamp and RPN1 shades its left leaf
    w.environment = w.environment.without_shade("s")
    w.place(Placement("block", "L0", position=(-0.6, 0.0, 0.0)))
    shaded = w.light("RPN1")[0].mean()
    w.self_shading = False
    assert w.light("RPN1")[0].mean() == pytest.approx(lit)
    assert shaded < lit - 0.05


# --- fast links --------------------------------------------------------------------------
def test_fast_link_latency_noise_quantisation_and_unplug():
    clock = VirtualClock()
    model = LinkModel(latency=0.5, noise=0.0, quantisation=0.01)
    a = FastLink(clock, model, random.Random(1), "a")
    b = FastLink(clock, model, random.Random(2), "b")
    assert a.receive() is None and not a.is_connected()
    a.plug(b)
    assert b.receive() == 0.0  # an idle transmitter sends 0 (duty 0.2): connected
    a.send(0.4237)
    clock.advance_to(0.4)
    assert b.receive() == 0.0
    clock.advance_to(0.5)
    assert b.receive() == pytest.approx(0.42)
    a.tx.alive = False  # a crashed module's transmitter
    assert b.receive() is None
    a.tx.alive = True
    a.unplug()
    assert b.receive() is None and a.receive() is None
    noisy = LinkModel(latency=0.0, noise=0.01, quantisation=0.0)
    c, d = FastLink(clock, noisy, random.Random(3), "c"), FastLink(clock, noisy, random.Random(4), "d")
    c.plug(d)
    c.send(0.5)
    vals = [d.receive() for _ in range(2000)]
    assert abs(np.mean(vals) - 0.5) < 0.002 and 0.008 < np.std(vals) < 0.012


# --- the asynchronous twin settles to the reference solver -------------------------------
def random_tree(rng: random.Random, n: int) -> list[tuple[str, str, str | None]]:
    mods = [("RPN1", "L0", None)]
    free = ["RPN1-1", "RPN1-2"]
    level = {"RPN1": 0}
    for k in range(2, n + 1):
        port = free.pop(rng.randrange(len(free)))
        parent = port.rsplit("-", 1)[0]
        mid = f"RPN{k}"
        level[mid] = min(level[parent] + 1, 2)
        mods.append((mid, f"L{level[mid]}", port))
        free += [f"{mid}-1", f"{mid}-2"]
    return mods


@pytest.mark.parametrize(
    "n, seed",
    [
        (1, 11),
        (3, 12),
        (8, 13),
        pytest.param(20, 14, marks=pytest.mark.slow),
        pytest.param(50, 15, marks=pytest.mark.slow),
    ],
)
def test_async_twin_with_link_noise_settles_to_reference_shares(n, seed):
    # sigma = 1/(leaves): a tip's S is about 0.01 here, so the link noise must be well below
    # that: noise on S is squared into the vessels and biases them by (noise/S)^2
    # (docs/experiments.md); 0.0005 noise and 0.0002 steps keep that bias under 0.3 %.
    text = scenario_text(
        random_tree(random.Random(seed), n), duration=400.0, seed=seed, l_max=n + 1, noise=0.0005, quantisation=0.0002
    )
    sc = parse_scenario(text, "tree.toml")
    twin = Twin(sc)
    twin.run(until=300.0)
    sums: dict[str, float] = {}
    samples = 100
    for k in range(samples):
        twin.run(until=300.0 + k + 1)
        for r in twin.ranking():
            sums[r.port] = sums.get(r.port, 0.0) + r.share
    reference = solve(reference_structure(twin), sc.genome, sc.constants)
    assert reference.converged
    ref = {r.port: r.share for r in reference.ranking}
    assert set(ref) == set(sums) and len(ref) == n + 1
    worst = max(abs(sums[p] / samples - ref[p]) for p in ref)
    assert worst < 0.01, f"largest share difference {worst:.4f}"
    # the twin really ran asynchronously: modules did different numbers of iterations
    counts = {m: mod.node.iteration for m, mod in twin.modules.items()}
    if n > 1:
        assert len(set(counts.values())) > 1


def test_same_seed_same_run_other_seed_other_noise():
    text = (SCENARIOS / "interactive-growth.toml").read_text()
    runs = []
    for seed in (5, 5, 6):
        sc = parse_scenario(text.replace("seed = 2018", f"seed = {seed}"), "growth.toml")
        twin = Twin(sc)
        twin.run(until=700.0)
        runs.append((twin.iterations, {m: r.R_out for m, r in twin.latest.items()}))
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


# --- the paper's experiments ---------------------------------------------------------------
@pytest.mark.slow
def test_shipped_growth_scenario_makes_the_papers_decisions_in_order():
    sc = load_scenario(SCENARIOS / "interactive-growth.toml")
    twin = Twin(sc)
    twin.run()
    ph = {p.label: p for p in twin.phases}
    assert [p.label for p in twin.phases] == ["A", "B", "C", "D", "E"]
    # A: the lamp-side (left) leaf of the L0 module leads, by a small margin
    assert ph["A"].suggestion == "RPN1-1" and 0.5 < ph["A"].shares["RPN1-1"] < 0.6
    # B: the L1 module goes there; the new branch takes most of the resource
    assert ph["B"].result["port"] == "RPN1-1"
    assert ph["B"].shares["RPN2-1"] + ph["B"].shares["RPN2-2"] > 0.8
    # C: the L2 module goes to the L1 module's leading leaf
    top_b = ph["B"].suggestion
    assert top_b in ("RPN2-1", "RPN2-2") and ph["C"].result["port"] == top_b
    other = "RPN2-1" if top_b == "RPN2-2" else "RPN2-2"
    # D: once RPN3 is bent over, the upright lower leaf (the other L1 leaf) takes the lead
    assert ph["C"].suggestion in ("RPN3-1", "RPN3-2")
    assert ph["D"].suggestion == other
    assert ph["D"].shares[other] > max(ph["D"].shares["RPN3-1"], ph["D"].shares["RPN3-2"]) + 0.15
    # E: the new L2 module grows there and gets most of the resource
    assert ph["E"].result["port"] == other
    assert ph["E"].shares["RPN4-1"] + ph["E"].shares["RPN4-2"] > 0.6


def test_characterisation_states_move_the_shares_the_expected_way():
    sc = load_scenario(SCENARIOS / "characterisation.toml")
    twin = Twin(sc)
    twin.run()
    s = {p.label: p.shares["RPN1-1"] for p in twin.phases if p.label}
    assert sorted(s) == list("ABCDEFGHIJ")
    assert s["A"] == pytest.approx(0.5, abs=0.01) and s["B"] == pytest.approx(0.5, abs=0.01)
    assert s["C"] > 0.52 and s["E"] < 0.48  # lamp left / right
    assert s["D"] > s["C"] and s["F"] < s["E"]  # shades deepen the contrast
    assert s["G"] < s["E"] and s["I"] < 0.4  # tilted left: the upright leaf 2 wins
    assert s["H"] < s["G"] and s["J"] > s["I"]


# --- crash and restart -----------------------------------------------------------------------
def test_crashed_module_resumes_from_its_state_file(tmp_path):
    events = """
[[event]]
at = 100.0
action = "crash"
module = "RPN2"
[[event]]
at = 130.0
action = "restart"
module = "RPN2"
"""
    sc = parse_scenario(
        scenario_text([("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")], duration=200.0, events=events), "crash.toml"
    )
    twin = Twin(sc, open_run_files(sc, tmp_path))
    twin.run(until=99.9)
    before = twin.modules["RPN2"].node.iteration
    V_before = list(twin.latest["RPN2"].V)
    twin.run(until=120.0)
    assert twin.modules["RPN2"].node is None
    # the parent sees its child gone: RPN1-1 is a free leaf again
    assert twin.latest["RPN1"].child_connected == [False, False]
    twin.run()
    twin.close()
    state = json.loads((tmp_path / "RPN2.state.json").read_text())
    assert state["boot_count"] == 2
    rows = list(csv.DictReader((tmp_path / "RPN2.csv").open()))
    its = [int(r["iteration"]) for r in rows]
    assert its == list(range(1, len(its) + 1))  # continues, never repeats or skips
    first = next(r for r in rows if int(r["iteration"]) == before + 1)
    assert float(first["time"]) >= 130.0
    assert "resume iteration" in first["events"] and "boot 2" in first["events"]
    assert [float(first["V_1"]), float(first["V_2"])] == pytest.approx(V_before, abs=0.01)
    assert twin.phases[-1].result["resumed_iteration"] == before
    assert twin.latest["RPN1"].child_connected == [True, False]


# --- scenario errors -----------------------------------------------------------------------------
def _error(text: str) -> ConfigError:
    with pytest.raises(ConfigError) as exc:
        parse_scenario(text, "bad.toml")
    return exc.value


BASE = [("RPN1", "L0", None)]


@pytest.mark.parametrize(
    "events, key, words",
    [
        (
            '[[event]]\nat = 10.0\naction = "tilt"\nmodule = "RPN9"\nlean = 30.0\n',
            "event[0].module",
            "unknown module 'RPN9'",
        ),
        (
            '[[event]]\nat = 50.0\naction = "mark"\n[[event]]\nat = 20.0\naction = "mark"\n',
            "event[1].at",
            "in the past",
        ),
        ('[[event]]\nat = -1.0\naction = "mark"\n', "event[0].at", "in the past"),
        ('[[event]]\nat = 500.0\naction = "mark"\n', "event[0].at", "after the end"),
        ('[[event]]\nat = 1.0\naction = "ambient"\nvalue = -0.5\n', "event[0].value", "out of range"),
        ('[[event]]\nat = 1.0\naction = "explode"\n', "event[0].action", "unknown action"),
        ('[[event]]\nat = 1.0\naction = "tilt"\nmodule = "RPN1"\nlaen = 3.0\n', "event[0].laen", "unknown key"),
        ('[[event]]\nat = 1.0\naction = "lamp"\nid = "nowhere"\non = true\n', "event[0].id", "unknown lamp"),
        (
            '[[event]]\nat = 1.0\naction = "add_module"\nid = "RPN2"\nparent = "RPN7-1"\n',
            "event[0].parent",
            "unknown module 'RPN7'",
        ),
        (
            '[[event]]\nat = 1.0\naction = "add_module"\nid = "RPN2"\nparent = "RPN1-3"\n',
            "event[0].parent",
            "leaf port",
        ),
    ],
)
def test_scenario_errors_name_file_key_and_line(events, key, words):
    err = _error(scenario_text(BASE, events=events))
    assert err.source == "bad.toml" and err.key == key
    assert words in err.message
    assert err.line is not None and str(err).startswith(f"bad.toml:{err.line}: {key}: ")


def test_scenario_errors_at_the_top():
    assert _error("format = 'vmcbraid.structure'\nversion = 1\n").key == "format"
    text = scenario_text(BASE)
    assert _error(text.replace("duration = 300.0", "duration = 0.0")).key == "duration"
    assert (
        _error(text.replace("wait_max = 1.5", "wait_max = 0.0").replace("wait_min = 0.5", "wait_min = 0.0")).key
        == "constants.wait_max"
    )
    assert _error(text + '[[module]]\nid = "RPN1"\n').key == "module[1].id"
    assert _error(text.replace('level = "L0"', 'level = "L7"')).key == "module[0].level"
    assert _error(text.replace("[link]", "[link]\nspeed = 3")).key == "link.speed"
    assert _error(text.replace("noise = 0.003", "noise = 'x'")).key == "link.noise"


# --- the CLI -----------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_twin_run_json_summary_and_bad_scenario_exit_code(tmp_path):
    p = subprocess.run(
        [
            *VMCBRAID,
            "twin",
            "run",
            str(SCENARIOS / "interactive-growth.toml"),
            "--json",
            "--until",
            "700",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["format"] == "vmcbraid.twin-summary" and summary["version"] == 1
    assert [e["label"] for e in summary["events"]] == ["A", "B"]
    assert summary["events"][1]["result"] == {"module": "RPN2", "port": "RPN1-1"}
    assert math.isclose(sum(summary["events"][0]["shares"].values()), 1.0, abs_tol=1e-9)
    # the same files as on a Pi: every iteration in the CSV, the state file at the last one
    import pandas as pd

    for m in ("RPN1", "RPN2"):
        df = pd.read_csv(tmp_path / f"{m}.csv")
        assert list(df["iteration"]) == list(range(1, len(df) + 1)) and len(df) > 10
        state = json.loads((tmp_path / f"{m}.state.json").read_text())
        assert state["iteration"] == df["iteration"].iloc[-1]
    assert "[[module]]" in (tmp_path / "structure.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario_text(BASE, events='[[event]]\nat = 10.0\naction = "crash"\nmodule = "RPN5"\n'))
    p = subprocess.run([*VMCBRAID, "twin", "run", str(bad)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert f"{bad}:" in p.stderr and "event[0].module" in p.stderr and "unknown module 'RPN5'" in p.stderr


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_demo_runs_headless_for_a_bounded_time_and_prints_suggestions(tmp_path):
    """--duration bounds a demo in real seconds: it stops by itself however far it got (here
    at a speed that gets nowhere in them), with the dashboard up meanwhile. Unpaced and without
    the dashboard it plays the whole scenario (the interactive growth's first 700 s) and ends,
    printing each suggestion and event as it comes (the virtual times are the scenario's: the
    same on any machine; --duration only a bound)."""
    from vmcbraid.twin.builtin import builtin_scenario_text

    args = [*VMCBRAID, "demo", "--no-out"]
    kw = {"capture_output": True, "text": True, "timeout": 300, "cwd": tmp_path}
    p = subprocess.run([*args, "--duration", "2", "--speed", "0.001", "--port", str(free_port())], **kw)
    assert p.returncode == 0, p.stderr
    assert "http://127.0.0.1:" in p.stdout and "vmcbraid demo: stopped at 00:00 of 50:00" in p.stdout
    text = builtin_scenario_text("interactive-growth").split("[[event]]\nat = 1200.0")[0]
    (tmp_path / "b.toml").write_text(text.replace("duration = 3000.0", "duration = 700.0"), encoding="utf-8")
    p = subprocess.run([*args, "--scenario", "b.toml", "--duration", "250", "--speed", "1e6", "--no-dashboard"], **kw)
    assert p.returncode == 0, p.stderr
    assert "] suggestion: grow at RPN1-1" in p.stdout
    assert "[10:00] event B: add L1 module RPN2 at RPN1-1" in p.stdout
    assert "vmcbraid demo: the whole scenario: RPN2 at RPN1-1 (suggested) 10:00" in p.stdout


def test_a_slow_run_reports_progress_while_it_waits_for_its_next_moment():
    """At a speed slower than its nodes' waits, a run waits minutes of real time for a node's
    next iteration: its progress (what stops a demo at its --duration) goes on meanwhile."""
    import threading

    twin = Twin(parse_scenario(scenario_text(BASE, duration=100.0), "slow.toml"))
    stop, seen = threading.Event(), []

    def progress(t):
        seen.append(t)
        if len(seen) >= 3:
            stop.set()

    try:
        twin.run(speed=0.001, stop=stop, progress=progress, progress_every=0.05)
    finally:
        twin.close()
    # the third report stopped it: the run ended by its stop event, not at the scenario's end
    assert len(seen) >= 3 and stop.is_set() and twin.now() < 100.0


# --- faithful mode -----------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(90)
def test_faithful_mode_runs_the_node_over_mockfactory_pwm_and_agrees_with_fast_mode(tmp_path):
    from vmcbraid.twin.run import run_faithful

    events = '[[event]]\nat = 0.0\naction = "mark"\n[[event]]\nat = 5.0\naction = "add_module"\nid = "RPN2"\nlevel = "L1"\nparent = "suggested"\n'
    text = (
        scenario_text([("RPN1", "L0", None)], duration=14.0, l_max=3, events=events)
        .replace("wait_min = 0.5", "wait_min = 0.3")
        .replace("wait_max = 1.5", "wait_max = 0.6")
    )
    faithful = run_faithful(
        parse_scenario(text.replace("seed = 1", 'seed = 1\nwiring = "faithful"'), "f.toml"),
        out_dir=tmp_path,
        progress=False,
    )
    fast = Twin(parse_scenario(text, "f.toml"))
    fast.run()
    assert faithful["wiring"] == "faithful"
    assert [e["result"].get("port") for e in faithful["events"]] == [None, "RPN1-1"]
    assert len(faithful["events"]) == len(fast.phases) == 2
    for ev_faithful, ph in zip(faithful["events"], fast.phases, strict=True):
        assert ev_faithful["suggestion"] == ph.suggestion
        for port, share in ph.shares.items():
            assert ev_faithful["shares"][port] == pytest.approx(share, abs=0.03)
    rows = list(csv.DictReader((tmp_path / "RPN2.csv").open()))
    assert rows and rows[-1]["parent_connected_1"] == "1"


# --- auto-grow, unplug/replug ------------------------------------------------------------------
def test_autogrow_adds_modules_at_the_stable_suggestion_up_to_the_limits():
    text = scenario_text(BASE, duration=900.0) + '[autogrow]\nstable_for = 60.0\nmax_modules = 4\nmax_level = "L1"\n'
    announced: list[tuple[float, str]] = []
    twin = Twin(parse_scenario(text, "grow.toml"), on_suggestion=lambda t, r: announced.append((t, r[0].port)))
    twin.run()
    assert [m for _, m, _ in twin.grown] == ["RPN2", "RPN3", "RPN4"] and len(twin.modules) == 4
    for t, mid, port in twin.grown:
        # grown at the suggestion announced last before, after it stayed for stable_for
        t_sug, last = max((a for a in announced if a[0] <= t), key=lambda a: a[0])
        assert last == port and t - t_sug >= 60.0 - 5.0 - 1e-9
        assert twin.structure.module(mid).parents[0] == LeafPort.parse(port)
    assert twin.grown[0][2] == "RPN1-1"  # the lamp side
    assert twin.modules["RPN2"].level == "L1" and twin.modules["RPN4"].level == "L1"  # capped at max_level


def test_unplug_makes_the_child_a_root_and_replug_restores_the_shares():
    events = """
[[event]]
at = 100.0
action = "unplug"
module = "RPN2"
[[event]]
at = 200.0
action = "replug"
module = "RPN2"
"""
    sc = parse_scenario(
        scenario_text([("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")], duration=300.0, events=events), "plug.toml"
    )
    twin = Twin(sc)
    twin.run()
    before, unplugged, after = twin.phases
    assert unplugged.result == {"ports": ["RPN1-1"]} and after.result == {"port": "RPN1-1"}
    # unplugged: both modules generate R0, RPN1-1 is a free tip again
    assert "RPN1-1" in unplugged.free_leaf_R
    assert sum(unplugged.free_leaf_R.values()) == pytest.approx(2.0, abs=0.02)
    # (single snapshots: link noise 0.003 on S of about 0.07 moves a share by about ±0.01)
    for port, share in before.shares.items():
        assert after.shares[port] == pytest.approx(share, abs=0.03)
    assert twin.latest["RPN2"].parent_connected[0] and not twin.latest["RPN2"].generated


# --- telemetry to a station on loopback ---------------------------------------------------------
@pytest.mark.timeout(60)
def test_twin_modules_publish_to_a_station_on_loopback(tmp_path):
    from vmcbraid.cli._twinstation import open_twin_station
    from vmcbraid.twin.runfiles import connectivity_toml

    sc = parse_scenario(scenario_text([("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1")], duration=120.0), "pub.toml")
    conn = tmp_path / "connectivity.toml"
    station = open_twin_station(5.0, str(tmp_path), conn, connectivity_toml({m.id: m.parents for m in sc.modules}))
    assert station.kind == "station"
    twin = Twin(sc, open_run_files(sc, None, conn), publisher_factory=station.publisher_factory)
    try:
        twin.run(speed=60.0)  # 2 s of wall time: the station receives while the twin runs

        def caught_up():
            snap = station.view.snapshot()
            done = (
                set(snap.records) == {"RPN1", "RPN2"}
                and snap.records["RPN2"].iteration >= twin.latest["RPN2"].iteration
            )
            return snap if done else None

        snap = wait_for(caught_up, what="the station holding the twin's last records")
        assert snap.records["RPN2"].iteration == twin.latest["RPN2"].iteration
        assert snap.parents.get("RPN2") == ["RPN1-1"]
    finally:
        twin.close()
        station.close()


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_demo_serves_the_dashboard_and_stops_cleanly_on_ctrl_c(tmp_path):
    """A real SIGINT to a real demo: it said at the start where it writes, and at the end it says
    the partial run is kept there (summary marked interrupted, the CSVs up to the stop)."""
    import signal
    import urllib.request

    p = subprocess.Popen(
        [*VMCBRAID, "demo", "--port", str(free_port()), "--speed", "100"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        url = folder = None
        for line in p.stdout:
            if "writing the run to " in line:
                folder = line.split("writing the run to ")[1].split("/ ")[0]
            if "live dashboard on " in line:
                url = line.split("live dashboard on ")[1].split()[0]
            if "suggestion: grow at" in line:
                break
        assert url is not None and folder is not None and folder.startswith("runs/demo-")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and "vmc-braid" in r.read().decode()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "stopped" in out and "Traceback" not in err
    assert f"the run is kept in {folder}/; open it with" in out
    summary = json.loads((tmp_path / folder / "summary.json").read_text())
    assert summary["interrupted"] is True
    rows = list(csv.DictReader((tmp_path / folder / "station.csv").open()))
    assert rows and float(rows[-1]["station_time"]) <= summary["time"] + 1.0


def test_autogrow_max_depth_and_remove_module():
    text = scenario_text(BASE, duration=900.0) + "[autogrow]\nstable_for = 30.0\nmax_modules = 10\nmax_depth = 2\n"
    twin = Twin(parse_scenario(text, "depth.toml"))
    twin.run()
    # depth 2: RPN1 and modules on its leaves only
    assert len(twin.modules) == 3 and all(
        twin.structure.module(m).parents[0].module == "RPN1" for m in ("RPN2", "RPN3")
    )
    events = '[[event]]\nat = 100.0\naction = "remove_module"\nmodule = "RPN2"\n'
    twin = Twin(
        parse_scenario(
            scenario_text(
                [("RPN1", "L0", None), ("RPN2", "L1", "RPN1-1"), ("RPN3", "L2", "RPN2-1")],
                duration=200.0,
                events=events,
            ),
            "rm.toml",
        )
    )
    twin.run()
    assert "RPN2" not in twin.modules and "RPN2" not in twin.structure
    assert twin.structure.roots() == ["RPN1", "RPN3"]  # RPN3 lost its parent: a root generating R0
    assert twin.latest["RPN3"].generated and twin.latest["RPN1"].child_connected == [False, False]


# --- invariants on random trees (hypothesis) ----------------------------------------------------


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 12), seed=st.integers(0, 10_000))
def test_twin_without_link_noise_conserves_resource_and_stays_in_range(n, seed):
    text = scenario_text(
        random_tree(random.Random(seed), n), duration=120.0, seed=seed, l_max=n + 1, noise=0.0, quantisation=0.0
    )
    text += "[sensors]\nlight_noise = 0.0\naccel_noise = 0.0\n"
    twin = Twin(parse_scenario(text, "inv.toml"))
    twin.run(until=100.0)
    # with exact links and sensors, the settled asynchronous tree hands all of R0 to its tips
    # (with noise, records of different moments disagree slightly: about 1e-3)
    assert sum(twin.free_leaf_R().values()) == pytest.approx(1.0, abs=1e-6)
    for rec in twin.latest.values():
        for v in [rec.R, rec.S_m, *rec.S, *rec.V, *rec.R_out, *[x for x in rec.R_in if x is not None]]:
            assert 0.0 <= v <= 1.0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_twin_run_publishes_to_a_station_listen_process_that_advises_the_same_leaf(tmp_path):
    from stationproc import Proc
    from vmcbraid.cli._twinstation import free_tcp_port

    port = free_tcp_port()
    conn = tmp_path / "connectivity.toml"
    conn.write_text('format = "vmcbraid.connectivity"\nversion = 1\n[[module]]\nid = "RPN1"\n')
    csv_path = tmp_path / "station.csv"
    station = Proc(
        "station",
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            f"tcp://127.0.0.1:{port}",
            "--csv",
            str(csv_path),
            "--connectivity",
            str(conn),
            "--interval",
            "0.5",
        ],
        tmp_path,
    )
    try:
        wait_for(lambda: "listening on" in station.text() or not station.alive(), timeout=60, what="station listening")
        assert station.alive(), station.text()
        p = subprocess.run(
            [
                *VMCBRAID,
                "twin",
                "run",
                str(SCENARIOS / "interactive-growth.toml"),
                "--station",
                f"tcp://127.0.0.1:{port}",
                "--speed",
                "300",
                "--until",
                "1500",
                "--out",
                str(tmp_path),
                "--json",
                "--no-progress",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 0, p.stderr
        twin_suggestion = json.loads(p.stdout)["events"][-1]["suggestion"]
        # the station has taken in the last module added (RPN3, at 1200 s)
        wait_for(
            lambda: csv_path.exists() and "RPN3" in csv_path.read_text(), timeout=60, what="RPN3 in the station CSV"
        )
    finally:
        try:
            rc = station.term(timeout=30)
        finally:
            station.kill()
    assert rc == 0, station.text()
    # the station merged the connectivity file the twin kept, and ranks the free leaves the same way
    assert "RPN3" in conn.read_text()
    nxt = subprocess.run(
        [*VMCBRAID, "station", "next", "--csv", str(csv_path), "--include-stale", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert nxt.returncode == 0, nxt.stderr
    advice = json.loads(nxt.stdout)
    assert advice["modules"] == ["RPN1", "RPN2", "RPN3"]
    ranking = {r["port"]: r["share"] for r in advice["ranking"]}
    assert set(ranking) == {"RPN1-2", "RPN2-1", "RPN3-1", "RPN3-2"}
    # the top two (RPN3's leaves) are within noise of each other; the twin's choice is one of them
    assert twin_suggestion in sorted(ranking, key=ranking.get)[-2:]
    assert sum(ranking[p] for p in ("RPN3-1", "RPN3-2")) > 0.6


def test_scenario_without_wait_bounds_gets_the_nodes_default() -> None:
    from vmcbraid.twin.scenario import DEFAULT_WAIT, parse_scenario

    text = 'format = "vmcbraid.scenario"\nversion = 1\nduration = 60\n[[module]]\nid = "RPN1"\n'
    sc = parse_scenario(text, "minimal.toml")
    assert (sc.constants.wait_min, sc.constants.wait_max) == DEFAULT_WAIT == (1.0, 3.0)
    with pytest.raises(ConfigError, match="wait_max"):
        parse_scenario(text + "[constants]\nwait_max = 0.0\n", "zero.toml")


def test_autogrow_leaves_the_ids_of_add_module_events_free():
    events = '[[event]]\nat = 600.0\naction = "add_module"\nid = "RPN2"\nlevel = "L1"\nparent = "suggested"\n'
    text = scenario_text(BASE, duration=700.0, events=events) + "[autogrow]\nstable_for = 60.0\nmax_modules = 6\n"
    twin = Twin(parse_scenario(text, "grow-and-add.toml"))
    twin.run()
    grown = [m for _, m, _ in twin.grown]
    assert grown and "RPN2" not in grown and grown[0] == "RPN3"
    assert "RPN2" in twin.modules  # the event could still add it at 600 s
