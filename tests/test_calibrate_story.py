"""A recording becomes a story (``twin from-run``), bad recordings are located, and the
reality gap (``twin compare``) between runs of one story."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from vmcbraid.calibrate.gap import reality_gap, view_of_recording
from vmcbraid.calibrate.recording import load_recording
from vmcbraid.calibrate.story import build_story
from vmcbraid.cli import main
from vmcbraid.model import ConfigError
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.run import run_to_end
from vmcbraid.twin.scenario import parse_scenario

# recordings replayed, fitted and compared in the twin: left out of make test-fast
pytestmark = pytest.mark.slow

ROOM = """
[link]
latency = 0.05
noise = 0.003
quantisation = 0.001

[environment]
ambient = 0.25

[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0
"""

STORY = (
    """
format = "vmcbraid.scenario"
version = 1
name = "story-test"
duration = 240.0
seed = 11
genome = "paper"

[constants]
l_max = 16
wait_min = 0.5
wait_max = 1.5
"""
    + ROOM
    + """
[[module]]
id = "RPN1"
level = "L0"

[[module]]
id = "RPN2"
level = "L1"
parent = "RPN1-1"

[[event]]
at = 60.0
action = "add_module"
id = "RPN3"
level = "L2"
parent = "RPN2-2"

[[event]]
at = 100.0
action = "tilt"
module = "RPN3"
lean = 60.0
lean_azimuth = 90.0

[[event]]
at = 130.0
action = "unplug"
module = "RPN3"

[[event]]
at = 150.0
action = "replug"
module = "RPN3"

[[event]]
at = 170.0
action = "crash"
module = "RPN2"
down = 20.0
"""
)


def run_scenario(text: str, out: Path, source: str = "story-test.toml") -> Twin:
    return run_to_end(parse_scenario(text, source), out).twin


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    run_scenario(STORY, out)
    return out


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_a_twin_run_becomes_the_story_that_made_it(recorded: Path) -> None:
    rec = load_recording(recorded)
    assert list(rec.modules) == ["RPN1", "RPN2", "RPN3"]
    assert rec.genome_checksum == parse_scenario(STORY, "x").genome.checksum()
    env = parse_scenario(STORY, "story-test.toml")
    story = build_story(rec, env)
    sc = story.scenario()
    # constants as the scenario had them, read from the records alone
    assert sc.constants.sigma == 1 / 16 and sc.constants.R0 == 1.0 and sc.constants.V0 == 1.0
    assert 0.45 < sc.constants.wait_min < 0.55 and 1.45 < sc.constants.wait_max < 1.56
    assert [m.id for m in sc.modules] == ["RPN1", "RPN2"]
    assert sc.modules[1].parents == ("RPN1-1",) and sc.modules[1].level == "L1"
    by_action: dict[str, list] = {}
    for ev in sc.events:
        by_action.setdefault(ev.action, []).append(ev)
    add = by_action["add_module"][0]
    assert add.params["id"] == "RPN3" and add.params["parent"] == ["RPN2-2"] and add.params["level"] == "L2"
    assert 59.0 < add.at < 61.6
    tilt = by_action["tilt"][0]
    assert tilt.params["module"] == "RPN3" and 99.0 < tilt.at < 101.6
    assert abs(tilt.params["lean"] - 60.0) < 1.0 and abs(tilt.params["lean_azimuth"] - 90.0) < 1.5
    (unplug,) = by_action["unplug"]
    (replug,) = by_action["replug"]
    assert unplug.params == {"module": "RPN3", "port": "RPN2-2"} and 129.0 < unplug.at < 131.6
    assert replug.params == {"module": "RPN3", "port": "RPN2-2"} and 149.0 < replug.at < 151.6
    (crash,) = by_action["crash"]
    assert crash.params["module"] == "RPN2" and 169.0 < crash.at < 171.6 and 18.0 < crash.params["down"] < 22.5
    # the room's lamp came with the environment scenario
    assert sc.environment.lamps["left"].position == (-1.5, 0.0, 1.2)


def test_a_change_of_light_moves_no_accelerometer() -> None:
    """The accelerometer noise's stretches of a still pose (what ``twin fit`` pools the spread
    over) run on through a lamp going off and a module added elsewhere; a tilt ends the
    tilted module's and those of the modules mounted on it, not its parent's."""
    from vmcbraid.calibrate.light import pose_stretches
    from vmcbraid.calibrate.replay import story_epochs

    lamp_off = '[[event]]\nat = 80.0\naction = "lamp"\nid = "left"\non = false\n\n'
    tilt_rpn2 = '[[event]]\nat = 120.0\naction = "tilt"\nmodule = "RPN2"\nlean = 10.0\n\n'
    text = STORY.replace("[[event]]\nat = 100.0", lamp_off + "[[event]]\nat = 100.0")
    text = text.replace("[[event]]\nat = 130.0", tilt_rpn2 + "[[event]]\nat = 130.0")
    epochs = story_epochs(parse_scenario(text, "story-test.toml"))
    assert [(e.start, e.end) for e in epochs] == [(0, 60), (60, 80), (80, 100), (100, 120), (120, 240)]
    assert pose_stretches(epochs, "RPN1") == [(0, 240)]
    assert pose_stretches(epochs, "RPN2") == [(0, 120), (120, 240)]
    assert pose_stretches(epochs, "RPN3") == [(60, 100), (100, 120), (120, 240)]


def test_a_station_csv_tells_the_same_story(recorded: Path) -> None:
    """The station's CSV (it samples the modules' records) with the connectivity file beside it:
    the same modules, growth, tilt, unplug, replug and crash as from the module CSVs, each event
    within a wait; the iterations the station missed are stated gaps at its lines."""
    env = parse_scenario(STORY, "story-test.toml")
    full = build_story(load_recording(recorded), env).scenario()
    rec = load_recording(recorded / "station.csv")
    assert list(rec.modules) == ["RPN1", "RPN2", "RPN3"] and rec.station is not None
    assert rec.gaps and all(g.where().startswith(f"{recorded / 'station.csv'}:") for g in rec.gaps)
    sampled = build_story(rec, env).scenario()
    assert [(m.id, m.parents) for m in sampled.modules] == [(m.id, m.parents) for m in full.modules]
    assert (
        [e.action for e in sampled.events]
        == [e.action for e in full.events]
        == [
            "add_module",
            "tilt",
            "unplug",
            "replug",
            "crash",
        ]
    )
    for a, b in zip(full.events, sampled.events):
        assert abs(a.at - b.at) <= 1.5 and set(a.params) == set(b.params), (a, b)
        for key, value in a.params.items():
            if isinstance(value, float):
                assert abs(value - b.params[key]) <= (1.0 if key != "down" else 1.5), (key, a, b)
            else:
                assert value == b.params[key], (key, a, b)


def test_from_run_writes_a_scenario_that_reenacts_the_recording(recorded: Path, tmp_path: Path) -> None:
    env = tmp_path / "room.toml"
    env.write_text(STORY, encoding="utf-8")
    story = tmp_path / "story.toml"
    assert main(["twin", "from-run", str(recorded), "-o", str(story), "--environment", str(env), "--seed", "3"]) == 0
    text = story.read_text(encoding="utf-8")
    assert "recorded:" in text and "seed = 3" in text
    again = tmp_path / "again"
    assert main(["twin", "run", str(story), "--out", str(again), "--no-progress"]) == 0
    a, b = view_of_recording(load_recording(recorded)), view_of_recording(load_recording(again))
    gap = reality_gap(a, b)
    assert gap.agreement == 1.0 and [g[3] for g in gap.growths] == [g[4] for g in gap.growths] == ["RPN2-2"]
    assert gap.score < 0.05


def test_compare_a_run_with_itself_and_with_another_room(recorded: Path, tmp_path: Path, capsys) -> None:
    view = view_of_recording(load_recording(recorded))
    same = reality_gap(view, view)
    assert same.score == 0.0 and same.agreement == 1.0 and same.rank_correlation == 1.0
    assert all(p.distance == 0.0 for p in same.phases) and all(v["R"] == 0.0 for v in same.rms.values())
    other = tmp_path / "other"
    run_scenario(
        STORY.replace("position = [-1.5, 0.0, 1.2]", "position = [1.5, 0.0, 1.2]").replace(
            "[1.0, 0.0, -0.2]", "[-1.0, 0.0, -0.2]"
        ),
        other,
    )
    fig = tmp_path / "gap.png"
    assert main(["twin", "compare", str(recorded), str(other), "--json", "-o", str(fig)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["format"] == "vmcbraid.gap" and fig.stat().st_size > 10_000
    # the lamp on the other side: the leaves swap places, so the gap is far from 0
    assert out["score"] > 0.1 and out["rank_correlation"]["mean"] < 0.5
    assert out["phases"][0]["distance"] > 0.1


# --- bad recordings: a located error or a stated gap, never a silent fit -------------------------


def _rewrite(path: Path, edit: Callable[[list[str]], list[str]]) -> None:
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    path.write_text("".join(edit(lines)), encoding="utf-8")


def test_a_missing_module_is_located(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    (run / "RPN2.csv").unlink()
    (run / "connectivity.toml").unlink()
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    msg = str(err.value)
    assert "RPN3.csv:" in msg and "missing" in msg and "parent_connected_1" in msg


def test_a_module_the_connectivity_file_names_without_a_log(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    _rewrite(run / "connectivity.toml", lambda ls: ls + ['\n[[module]]\nid = "RPN7"\nparent = ["RPN1-2"]\n'])
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    assert "connectivity.toml" in str(err.value) and "RPN7" in str(err.value) and "no log" in str(err.value)


def test_missing_rows_are_a_stated_gap(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    _rewrite(run / "RPN1.csv", lambda ls: ls[:40] + ls[60:])
    rec = load_recording(run)
    (gap,) = rec.gaps
    assert gap.module == "RPN1" and gap.line == 41 and "20 iterations missing" in gap.text
    assert gap.where().endswith("RPN1.csv:41")


def test_many_gaps_of_one_module_are_counted_on_the_console(recorded: Path, tmp_path: Path, capsys) -> None:
    """Five holes in RPN1's log: the console names the first three (file:line) and counts the rest."""
    run = copy_run(recorded, tmp_path / "run")
    _rewrite(run / "RPN1.csv", lambda ls: ls[:20] + ls[25:40] + ls[45:60] + ls[65:80] + ls[85:100] + ls[105:])
    assert len(load_recording(run).gaps) == 5
    capsys.readouterr()
    assert main(["twin", "compare", str(run), str(recorded)]) == 0
    err = capsys.readouterr().err
    named = [ln for ln in err.splitlines() if "RPN1.csv:" in ln and "iterations missing" in ln]
    assert len(named) == 3 and "RPN1.csv:21" in named[0], err
    assert "RPN1: 2 more stated gaps like these" in err


def test_a_restart_is_story_not_a_gap(recorded: Path) -> None:
    rec = load_recording(recorded)
    assert len(rec.modules["RPN2"].boots) == 2 and not rec.gaps


def test_a_clock_step_is_located(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")

    def step(lines: list[str]) -> list[str]:
        out = lines[:50]
        for ln in lines[50:]:
            t, rest = ln.split(",", 1)
            out.append(f"{float(t) + 3600.0!r},{rest}")
        return out

    _rewrite(run / "RPN1.csv", step)
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    assert "RPN1.csv:51" in str(err.value) and "clock" in str(err.value)


def test_an_unknown_id_is_located(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    (run / "RPN2.csv").rename(run / "RPN9.csv")
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    assert "RPN9.csv:2" in str(err.value) and "unknown id" in str(err.value)


def test_a_connectivity_file_that_disagrees_is_located(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    _rewrite(run / "connectivity.toml", lambda ls: [ln.replace('"RPN2-2"', '"RPN2-1"') for ln in ls])
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    msg = str(err.value)
    assert "connectivity.toml:" in msg and "RPN3" in msg and "RPN2-2" in msg and "disagrees" in msg


def test_a_run_of_another_genome_is_refused(recorded: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    genome = "[genome]\nomega_c = 0.1\nomega_phi = 0.4\nomega_lambda = 0.5\nrho_c = 0.9\nrho_phi = 0.1\nrho_lambda = 0.0\nalpha = 0.9\nbeta = 2.0\n"
    run_scenario(STORY.replace('genome = "paper"\n', "").replace("[constants]", genome + "\n[constants]"), other)
    env = parse_scenario(STORY, "story-test.toml")
    with pytest.raises(ConfigError) as err:
        build_story(load_recording(other), env)
    assert "another genome" in str(err.value) and "--genome" in str(err.value)
    # a run whose modules disagree on the genome is one no story tells
    run = copy_run(recorded, tmp_path / "mixed")
    shutil.copy(other / "RPN3.csv", run / "RPN3.csv")
    with pytest.raises(ConfigError) as err:
        load_recording(run)
    assert "mixes genomes" in str(err.value)


def test_the_photoresistors_response_in_a_scenario(tmp_path: Path) -> None:
    base = STORY.replace("duration = 240.0", "duration = 30.0").split("[[event]]")[0]
    plain = tmp_path / "plain"
    run_scenario(base, plain)
    same = tmp_path / "same"
    run_scenario(
        base.replace(
            "[environment]",
            "[sensors.photoresistor.RPN1-1]\ngain = [1, 1, 1, 1]\noffset = [0, 0, 0, 0]\n\n[environment]",
        ),
        same,
    )
    a = load_recording(plain).modules["RPN1"]
    b = load_recording(same).modules["RPN1"]
    assert np.array_equal(a.raw, b.raw) and np.array_equal(a.S, b.S)  # gain 1, offset 0: bit-identical
    half = tmp_path / "half"
    run_scenario(
        base.replace("[environment]", "[sensors.photoresistor.RPN1-1]\ngain = [0.5, 1, 1, 1]\n\n[environment]"), half
    )
    c = load_recording(half).modules["RPN1"]
    # the node still calibrates with 0.05..0.9, so sensor 1 of leaf 1 reads half the light
    assert np.allclose((c.raw[:, 0, 0] - 0.05), 0.5 * (a.raw[:, 0, 0] - 0.05), atol=0.02)
    assert np.array_equal(c.raw[:, 1], a.raw[:, 1])  # the other leaf's sensors as before
    with pytest.raises(ConfigError) as err:
        parse_scenario(base + "\n[sensors.photoresistor.lamp]\ngain = [1, 1, 1, 1]\n", "bad.toml")
    assert "sensors.photoresistor.lamp" in str(err.value) and "leaf port" in str(err.value)
    with pytest.raises(ConfigError) as err:
        parse_scenario(base + "\n[sensors.photoresistor.RPN1-2]\ngain = [1, 1, 0, 1]\n", "bad.toml")
    assert "gain" in str(err.value)


def test_a_link_that_flickers_is_a_stated_gap_not_an_unplug(recorded: Path, tmp_path: Path) -> None:
    run = copy_run(recorded, tmp_path / "run")
    header = (run / "RPN2.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    cols = [header.index(c) for c in ("parent_connected_1", "R_in_1", "S_out_1")]

    def flicker(lines: list[str]) -> list[str]:
        out = list(lines)
        for n in (80, 81):  # two records in the middle of RPN2's plugged stretch read nothing
            cells = out[n].rstrip("\n").split(",")
            cells[cols[0]], cells[cols[1]], cells[cols[2]] = "0", "", ""
            out[n] = ",".join(cells) + "\n"
        return out

    _rewrite(run / "RPN2.csv", flicker)
    rec = load_recording(run)
    assert [p.leaf for p in rec.plugs_of("RPN2")] == ["RPN1-1", "RPN1-1"]  # before and after its crash
    (gap,) = [g for g in rec.gaps if "flicker" in g.text]
    assert gap.module == "RPN2" and gap.line == 83 and "2 records" in gap.text  # where it reads again
    story = build_story(rec, parse_scenario(STORY, "story-test.toml")).scenario()
    assert not [e for e in story.events if e.action in ("unplug", "replug") and e.params["module"] == "RPN2"]


LATE = """
format = "vmcbraid.scenario"
version = 1
duration = 120
seed = 3

[environment]
ambient = 0.25

[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0

[[module]]
id = "RPN1"
level = "L0"

[[event]]
at = 40
action = "add_module"
id = "RPN2"
level = "L1"
parent = "RPN1-1"

[[event]]
at = 119.9
action = "add_module"
id = "RPN3"
level = "L2"
parent = "RPN2-2"
"""


def test_a_module_plugged_in_as_the_run_ends_is_left_out_with_a_note(tmp_path: Path, capsys) -> None:
    """Its CSV has the header and no rows: every command reads the rest and says so; and a fit
    from the very room that recorded the run writes none of the room's values (nothing invented)."""
    from vmcbraid.calibrate.fit import fit_run

    run = tmp_path / "run"
    run_scenario(LATE, run)
    assert len((run / "RPN3.csv").read_text(encoding="utf-8").splitlines()) == 1
    rec = load_recording(run)
    assert list(rec.modules) == ["RPN1", "RPN2"] and rec.unrecorded == ("RPN3",)
    (gap,) = [g for g in rec.gaps if g.module == "RPN3"]
    assert gap.where().endswith("RPN3.csv:2") and "no rows" in gap.text
    capsys.readouterr()
    assert main(["twin", "compare", str(run), str(run)]) == 0
    out = capsys.readouterr()
    assert "RPN3.csv:2" in out.err and "left out" in out.err and "gap score 0.000" in out.out
    story = tmp_path / "story.toml"
    assert main(["twin", "from-run", str(run), "-o", str(story), "--environment", str(_write(tmp_path, LATE))]) == 0
    assert "RPN3.csv:2" in capsys.readouterr().err
    told = parse_scenario(story.read_text(encoding="utf-8"), str(story))
    added = [e.params["id"] for e in told.events if e.action == "add_module"]
    assert [m.id for m in told.modules] == ["RPN1"] and added == ["RPN2"]
    res = fit_run(rec, parse_scenario(LATE, "late.toml"), reenact_runs=False)
    room = [r for r in res.reported if r.key.startswith(("environment.", "sensors.photoresistor."))]
    assert room and not [r.key for r in room if r.applied]
    assert res.light is not None and res.light.chi2_after <= res.light.chi2_before + 1e-9


def _write(folder: Path, text: str) -> Path:
    p = folder / "late.toml"
    p.write_text(text, encoding="utf-8")
    return p
