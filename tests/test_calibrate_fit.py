"""``twin fit`` against a known truth: a twin whose room differs from the nominal scenario
records a run; the fit, started from the nominal scenario, recovers the difference."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from vmcbraid.calibrate.fit import fit_run, parse_params
from vmcbraid.calibrate.recording import load_recording
from vmcbraid.cli import main
from vmcbraid.model import ConfigError
from vmcbraid.twin.run import run_to_end
from vmcbraid.twin.scenario import parse_scenario

# recordings made in the twin, then fitted (minutes): left out of make test-fast
pytestmark = pytest.mark.slow

NOMINAL = """
format = "vmcbraid.scenario"
version = 1
name = "calibration-test"
duration = 180.0
seed = 2018
genome = "paper"

[constants]
l_max = 16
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
ambient = 0.25                 # the room light as we guessed it

[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]    # metres, as measured with a tape
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0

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
parent = "RPN2-1"

[[event]]
at = 60.0
action = "lamp"
id = "left"
on = false

[[event]]
at = 110.0
action = "lamp"
id = "left"
on = true

[[event]]
at = 140.0
action = "add_module"
id = "RPN5"
level = "L2"
parent = "RPN3-2"
"""

TRUE_POSITION = (-1.32, 0.14, 1.08)  # the lamp 22 cm from where the scenario has it
TRUE_INTENSITY = 1.1  # x1.375
TRUE_GAINS = {("RPN2-1", 1): 0.75, ("RPN4-2", 3): 1.25}
TRUE_LINK_NOISE = 0.009  # three times the nominal


def truth_text(seed: int = 7) -> str:
    """The room as it really is: the lamp moved and brighter, two photoresistors off their
    calibration, noisier links, RPN3 leaning 15° away from the experimenter."""
    s = NOMINAL.replace("position = [-1.5, 0.0, 1.2]", f"position = {list(TRUE_POSITION)}")
    s = s.replace("intensity = 0.8", f"intensity = {TRUE_INTENSITY}").replace(
        "noise = 0.003", f"noise = {TRUE_LINK_NOISE}"
    )
    s = s.replace("seed = 2018", f"seed = {seed}")
    s = s.replace('parent = "RPN1-2"\n', 'parent = "RPN1-2"\nlean = 15.0\nlean_azimuth = 90.0\n')
    tables = ""
    for (port, k), g in TRUE_GAINS.items():
        gains = [1.0] * 4
        gains[k] = g
        tables += f"[sensors.photoresistor.{port}]\ngain = {gains}\n\n"
    return s.replace("[environment]", tables + "[environment]")


def record(text: str, out: Path, wiring: str | None = None) -> Path:
    sc = parse_scenario(text, "truth.toml")
    run_to_end(sc, out, wiring=wiring)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record(truth_text(), tmp_path_factory.mktemp("truth") / "run")


@pytest.fixture(scope="module")
def nominal_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("nominal") / "nominal.toml"
    p.write_text(NOMINAL, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def fitted(recorded: Path, nominal_file: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("fit")
    fitted, report = out / "fitted.toml", out / "report"
    assert (
        main(
            ["twin", "fit", str(recorded), "--scenario", str(nominal_file), "-o", str(fitted), "--report", str(report)]
        )
        == 0
    )
    return fitted, report


def _params(report: Path) -> dict[str, dict]:
    doc = json.loads((report / "report.json").read_text(encoding="utf-8"))
    assert doc["format"] == "vmcbraid.fit-report"
    return {p["key"]: p for p in doc["parameters"]}


def test_the_fit_recovers_the_room_within_the_stated_tolerances(fitted: tuple[Path, Path]) -> None:
    path, report = fitted
    params = _params(report)
    # what this recording is made to tell (the lamp off and on, modules at several distances)
    pos = params["environment.lamp[left].position"]
    assert pos["identifiable"] and pos["applied"]
    assert math.dist(pos["fitted"], TRUE_POSITION) <= 0.03, pos
    inten = params["environment.lamp[left].intensity"]
    assert inten["identifiable"] and inten["applied"] and abs(inten["fitted"] / TRUE_INTENSITY - 1) <= 0.05, inten
    for (port, k), g in TRUE_GAINS.items():
        p = params[f"sensors.photoresistor.{port}.gain[{k}]"]
        assert p["identifiable"] and p["applied"] and abs(p["fitted"] / g - 1) <= 0.05, p
    # every other gain the fit can tell is left at the calibration's: no noise fitted into it
    others = [
        p
        for k, p in params.items()
        if ".gain[" in k and not any(k.endswith(f"{port}.gain[{i}]") for port, i in TRUE_GAINS)
    ]
    assert others and all(not p["applied"] and p["fitted"] == 1.0 for p in others)
    # every parameter called identifiable and written is near the truth (the rest are as nominal)
    truth = parse_scenario(truth_text(), "truth.toml")
    fitted_sc = parse_scenario(path.read_text(encoding="utf-8"), str(path))
    assert abs(fitted_sc.environment.ambient / truth.environment.ambient - 1) <= 0.05
    link = params["link.noise"]
    assert link["applied"] and abs(link["fitted"] / TRUE_LINK_NOISE - 1) <= 0.1, link
    assert params["link.quantisation"]["fitted"] == 0.001 and params["link.latency"]["fitted"] == 0.05
    assert abs(params["sensors.light_noise"]["fitted"] / 0.004 - 1) <= 0.1
    assert (
        abs(params["constants.wait_min"]["fitted"] - 0.5) < 0.02
        and abs(params["constants.wait_max"]["fitted"] - 1.5) < 0.02
    )
    # the beam width: whatever the report says, an unidentifiable value is the scenario's
    beam = params["environment.lamp[left].beam_width"]
    assert beam["applied"] or beam["fitted"] == 70.0


def test_the_fitted_file_keeps_the_layout_and_says_what_was_fitted(fitted: tuple[Path, Path], recorded: Path) -> None:
    path, _ = fitted
    text = path.read_text(encoding="utf-8")
    assert "# the room light as we guessed it" in text and "# metres, as measured with a tape" not in text
    assert f"fitted from {recorded}" in text
    doc = tomllib.loads(text)
    assert [m["id"] for m in doc["module"]] == ["RPN1", "RPN2", "RPN3", "RPN4"]  # the scenario's story, as it was
    assert doc["event"][0] == {"at": 60.0, "action": "lamp", "id": "left", "on": False}
    assert text.index("[constants]") < text.index("[link]") < text.index("[environment]") < text.index("[[module]]")
    parse_scenario(text, "fitted.toml")  # a scenario like any other


def test_the_fitted_room_reenacts_the_recording_at_the_noise_floor(fitted: tuple[Path, Path]) -> None:
    _, report = fitted
    doc = json.loads((report / "report.json").read_text(encoding="utf-8"))
    assert doc["decisions"]["after"] == 1.0 and doc["growth_moments"]["after"] == 1  # RPN5's, at 140 s
    res = doc["residuals"]
    leaves = list(res["after"])
    assert len(leaves) == 10
    moved = 0
    for leaf in leaves:
        after, floor, before = res["after"][leaf], res["floor"][leaf], res["before"][leaf]
        assert after["light"] <= 1.3 * floor["light"] + 0.002, (leaf, after, floor)
        assert after["R"] <= 1.3 * floor["R"] + 0.01, (leaf, after, floor)
        moved += before["light"] > 2.0 * after["light"] + 0.005
    assert moved >= 3  # the nominal room was visibly off at several leaves
    assert (report / "traces.png").stat().st_size > 20_000
    text = (report / "report.md").read_text(encoding="utf-8")
    assert "| environment.lamp[left].position |" in text and "noise floor" in text and "growth moments" in text


def test_the_leaning_module_comes_from_its_accelerometers(recorded: Path) -> None:
    from vmcbraid.calibrate.story import build_story

    sc = parse_scenario(NOMINAL, "nominal.toml")
    story = build_story(load_recording(recorded), sc).scenario()
    rpn3 = next(m for m in story.modules if m.id == "RPN3")
    assert abs(rpn3.lean - 15.0) < 1.0 and abs(rpn3.lean_azimuth - 90.0) < 3.0
    assert all(m.lean == 0.0 for m in story.modules if m.id != "RPN3")


def test_a_recording_that_cannot_tell_a_parameter_leaves_it(recorded: Path, tmp_path: Path) -> None:
    # only the first minute: the lamp never goes off, so a photoresistor's gain and the light
    # it gets cannot be told apart beyond the shared scale; the fit must say so, not invent
    short = tmp_path / "short"
    short.mkdir()
    for f in recorded.glob("RPN[1-4].csv"):  # RPN5 comes at 140 s
        lines = f.read_text(encoding="utf-8").splitlines(keepends=True)
        keep = [lines[0]] + [ln for ln in lines[1:] if float(ln.split(",", 1)[0]) < 55.0]
        (short / f.name).write_text("".join(keep), encoding="utf-8")
    sc = parse_scenario(NOMINAL.replace("duration = 180.0", "duration = 56.0").split("[[event]]")[0], "nominal.toml")
    res = fit_run(load_recording(short), sc, parse_params("lamps,ambient,gains,offsets"), reenact_runs=False)
    by_key = {r.key: r for r in res.reported}
    offsets = [r for k, r in by_key.items() if ".offset[" in k]
    assert offsets and all(not r.identifiable and not r.applied and r.after == 0.0 for r in offsets)
    unknown = [r for r in res.reported if not r.identifiable]
    assert unknown and all(r.after == r.before for r in unknown)


def test_params_and_bad_combinations_are_refused(recorded: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        parse_params("lamps,colour")
    assert "colour" in str(err.value) and "--params" in str(err.value)
    other = (
        NOMINAL.replace('id = "RPN1"', 'id = "RPN9"').replace('"RPN1-1"', '"RPN9-1"').replace('"RPN1-2"', '"RPN9-2"')
    )
    with pytest.raises(ConfigError) as err:
        fit_run(load_recording(recorded), parse_scenario(other, "other.toml"), reenact_runs=False)
    assert "other.toml" in str(err.value) and "RPN9" in str(err.value) and "unknown id" in str(err.value)
    assert main(["twin", "fit", str(recorded), "--scenario", "nowhere.toml", "-o", str(tmp_path / "x.toml")]) == 2


def test_the_same_from_a_faithful_recording(tmp_path: Path) -> None:
    """The node code on gpiozero's mock pins, asynchronous, in real time (30 s): the lamp
    moved and brighter and one photoresistor off its calibration, recovered as from the fast twin."""
    short = NOMINAL.replace("duration = 180.0", "duration = 30.0").replace("at = 60.0", "at = 10.0")
    short = short.replace("at = 110.0", "at = 20.0").split("[[event]]\nat = 140.0")[0]
    nominal = parse_scenario(short, "nominal.toml")
    truth = short.replace("position = [-1.5, 0.0, 1.2]", f"position = {list(TRUE_POSITION)}")
    truth = truth.replace("intensity = 0.8", f"intensity = {TRUE_INTENSITY}").replace("seed = 2018", "seed = 7")
    truth = truth.replace(
        "[environment]", "[sensors.photoresistor.RPN2-1]\ngain = [1.0, 0.75, 1.0, 1.0]\n\n[environment]"
    )
    run = record(truth, tmp_path / "run", wiring="faithful")
    rec = load_recording(run)
    assert rec.modules["RPN1"].calibration is not None  # the shipped wiring calibrates 0..1, read from the log
    res = fit_run(rec, nominal, parse_params("lamps,ambient,gains,offsets,sensor_noise"), reenact_runs=False)
    by_key = {r.key: r for r in res.reported}
    pos = by_key["environment.lamp[left].position"]
    assert pos.identifiable and pos.applied and math.dist(pos.after, TRUE_POSITION) <= 0.03, pos
    inten = by_key["environment.lamp[left].intensity"]
    assert inten.identifiable and inten.applied and abs(inten.after / TRUE_INTENSITY - 1) <= 0.05, inten
    gain = by_key["sensors.photoresistor.RPN2-1.gain[1]"]
    assert gain.identifiable and gain.applied and abs(gain.after / 0.75 - 1) <= 0.05, gain
    wrong = [r for r in res.reported if r.applied and ".gain[" in r.key and r.key != gain.key]
    assert wrong == []
    assert res.light is not None and res.light.chi2_after <= res.light.dof + 4 * math.sqrt(2 * res.light.dof)
    # the accelerometers read the world's "up" in faithful wiring too, with the scenario's noise on
    # each sample; the LIS3DH class averages 4 samples a reading, so a reading's is half of it
    assert abs(by_key["sensors.accel_noise"].after / (0.01 / 2) - 1) <= 0.2


def test_the_reenactments_run_the_same_on_the_pool_in_this_process_and_on_dask(
    recorded: Path, nominal_file: Path, tmp_path: Path, dask_client
) -> None:
    """The fixture's fit re-enacted on the CLI's default pool; here the re-enactments of one fit
    (the links' only: where the runs run is what differs, not the light fit) in a pool of two
    processes, in this process and on a Dask cluster: the same residuals and gaps to the last
    digit (every run seeded)."""
    from vmcbraid.calibrate.replay import mapper, reenactment_executor

    rec, sc = load_recording(recorded), parse_scenario(NOMINAL, "nominal.toml")
    seen = {}
    for name, workers, scheduler in (
        ("pool", 2, None),
        ("serial", 1, None),
        ("dask", None, dask_client.scheduler.address),
    ):
        executor = reenactment_executor(workers, scheduler, jobs=3)
        try:
            res = fit_run(rec, sc, parse_params("links"), map_runs=mapper(executor))
        finally:
            executor.close()
        assert len(res.residuals["after"]) == 10, name
        seen[name] = (res.residuals, {k: (g.score, g.agreement) for k, g in res.gaps.items()})
    assert seen["serial"] == seen["pool"] and seen["dask"] == seen["pool"]
    args = ["twin", "fit", str(recorded), "--scenario", str(nominal_file), "-o", str(tmp_path / "x.toml")]
    assert main([*args, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2


def test_the_other_ends_of_the_ranges(tmp_path: Path) -> None:
    """The lamp 10 cm off the other way and at 0.6 times the intensity, gains ×1.3 and ×0.7 on
    other photoresistors: each value the report calls identifiable and writes is within the
    stated tolerances, every other one is the scenario's (no re-enactment: the light and noise fits)."""
    position, intensity = (-1.5, -0.1, 1.2), 0.48
    gains = {("RPN2-1", 1): 1.3, ("RPN3-2", 2): 0.7}
    text = NOMINAL.replace("position = [-1.5, 0.0, 1.2]", f"position = {list(position)}")
    text = text.replace("intensity = 0.8", f"intensity = {intensity}").replace("noise = 0.003", "noise = 0.009")
    text = text.replace("seed = 2018", "seed = 5")
    tables = ""
    for (port, k), g in gains.items():
        row = [1.0] * 4
        row[k] = g
        tables += f"[sensors.photoresistor.{port}]\ngain = {row}\n\n"
    run = record(text.replace("[environment]", tables + "[environment]"), tmp_path / "run")
    res = fit_run(load_recording(run), parse_scenario(NOMINAL, "nominal.toml"), reenact_runs=False)
    by_key = {r.key: r for r in res.reported}
    pos = by_key["environment.lamp[left].position"]
    assert pos.identifiable and pos.applied and math.dist(pos.after, position) <= 0.03, pos
    inten = by_key["environment.lamp[left].intensity"]
    assert inten.identifiable and inten.applied and abs(inten.after / intensity - 1) <= 0.05, inten
    for (port, k), g in gains.items():
        p = by_key[f"sensors.photoresistor.{port}.gain[{k}]"]
        assert p.identifiable and p.applied and abs(p.after / g - 1) <= 0.05, p
    assert abs(by_key["link.noise"].after / 0.009 - 1) <= 0.1
    light = [r for k, r in by_key.items() if k.startswith(("environment.", "sensors.photoresistor."))]
    true_keys = {"environment.lamp[left].position", "environment.lamp[left].intensity"} | {
        f"sensors.photoresistor.{port}.gain[{k}]" for port, k in gains
    }
    assert all(r.after == r.before for r in light if r.key not in true_keys)
