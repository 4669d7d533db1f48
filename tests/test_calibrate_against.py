"""``evolve check DIR --against RUN``: an evolved genome's predicted growth against a recording,
and an evolve config naming a fitted scenario."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vmcbraid.cli import main
from vmcbraid.evolve.config import load_evolve_config
from vmcbraid.model import Genome
from vmcbraid.twin.run import run_to_end
from vmcbraid.twin.scenario import parse_scenario

ROOM = """
format = "vmcbraid.scenario"
version = 1
name = "grow-room"
duration = 420.0
seed = 5
genome = "paper"

[constants]
l_max = 8
wait_min = 0.5
wait_max = 1.5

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

[autogrow]
stable_for = 40.0
max_modules = 4
"""

CONFIG = """
format = "vmcbraid.evolve"
version = 1
name = "grow-test"
seed = 1
environment = "room.toml"

[evaluation]
budget = 4

[objective]
weights = { light = 1.0 }

[optimiser]
generations = 1
population = 4
"""


def record(text: str, out: Path) -> Path:
    sc = parse_scenario(text, "room.toml")
    run_to_end(sc, out)
    return out


@pytest.fixture(scope="module")
def evolved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """An evolution's folder (its best genome the paper's) and its config."""
    d = tmp_path_factory.mktemp("evolve")
    (d / "room.toml").write_text(ROOM, encoding="utf-8")
    (d / "config.toml").write_text(CONFIG, encoding="utf-8")
    run = d / "run"
    run.mkdir()
    (run / "best-genome.toml").write_text(Genome.PAPER.to_toml("best"), encoding="utf-8")
    return run, d / "config.toml"


@pytest.mark.slow
def test_a_recording_in_the_predicted_room_has_a_small_gap(evolved: tuple[Path, Path], tmp_path: Path, capsys) -> None:
    run, config = evolved
    rec = record(ROOM.replace("seed = 5", "seed = 9"), tmp_path / "plant")  # the plant: the same room, other noise
    assert main(["evolve", "check", str(run), "--config", str(config), "--against", str(rec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["format"] == "vmcbraid.evolve-against"
    assert len(out["recorded_decisions"]) == 3 and out["recorded_decisions"] == out["fast_evaluator_decisions"]
    assert out["same_decisions_from_start"] == 3
    gap = out["gap"]
    assert gap["decisions"]["agreement"] == 1.0 and gap["score"] < 0.1
    # another room (the lamp on the other side): the recorded growth is not the predicted one
    other = record(
        ROOM.replace("[-1.5, 0.0, 1.2]", "[1.5, 0.0, 1.2]").replace("[1.0, 0.0, -0.2]", "[-1.0, 0.0, -0.2]"),
        tmp_path / "elsewhere",
    )
    assert main(["evolve", "check", str(run), "--config", str(config), "--against", str(other), "--json"]) == 0
    far = json.loads(capsys.readouterr().out)
    assert far["same_decisions_from_start"] == 0 and far["gap"]["score"] > gap["score"] + 0.1
    assert main(["evolve", "check", str(run), "--config", str(config), "--against", str(other)]) == 0
    text = capsys.readouterr().out
    assert "gap score" in text and "recorded decisions" in text


def test_a_recording_of_another_genome_is_refused(evolved: tuple[Path, Path], tmp_path: Path, capsys) -> None:
    run, config = evolved
    genome = "[genome]\nomega_c = 0.1\nomega_phi = 0.4\nomega_lambda = 0.5\nrho_c = 0.9\nrho_phi = 0.1\nrho_lambda = 0.0\nalpha = 0.9\nbeta = 2.0\n"
    rec = record(
        ROOM.replace('genome = "paper"\n', "").replace("[constants]", genome + "\n[constants]"), tmp_path / "other"
    )
    assert main(["evolve", "check", str(run), "--config", str(config), "--against", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "RPN1.csv:2" in err and "evolved genome" in err


def test_an_evolve_config_can_name_the_fitted_scenario(tmp_path: Path) -> None:
    p = tmp_path / "fitted.toml"
    p.write_text(CONFIG.replace('"room.toml"', '"interactive-growth-fitted"'), encoding="utf-8")
    cfg = load_evolve_config(p)
    assert cfg.scenario.name == "interactive-growth-fitted"
    assert cfg.scenario.environment.lamps["left"].position != (-1.5, 0.0, 1.2)
