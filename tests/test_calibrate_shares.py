"""The paper as a recording: a shares file, the steady-state prediction of a story's shares,
and the shipped room fitted to the paper's shares (interactive-growth-fitted)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vmcbraid.calibrate.shares import load_shares, measured_shares, parse_shares, predict, residuals
from vmcbraid.cli import main
from vmcbraid.model import ConfigError
from vmcbraid.twin.builtin import resolve_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "shares" / "paper-interactive-growth.toml"
PUBLISHED = [54, 46, 86, 14, 47, 39, 37, 51, 30, 75]
"""A 54/46; B 86 % (14/39/47); C 37 %; D 51 vs 30; E 75 %, in the order of the shipped file."""


def test_the_shipped_shares_file_holds_the_papers_figures() -> None:
    target = load_shares(PAPER)
    assert list(target.phases) == ["A", "B", "C", "D", "E"]
    values = [round(100 * t.value) for ts in target.phases.values() for t in ts]
    assert values == PUBLISHED
    assert target.scenario == "interactive-growth"
    assert main(["check", str(PAPER)]) == 0


def test_bad_shares_files_are_located() -> None:
    head = 'format = "vmcbraid.shares"\nversion = 1\n[[phase]]\nlabel = "A"\n[[phase.share]]\n'
    with pytest.raises(ConfigError) as err:
        parse_shares(head + 'leaves = ["RPN1-1"]\nrank = 1\nvalue = 0.5\n', "s.toml")
    assert "s.toml:" in str(err.value) and "not both" in str(err.value)
    with pytest.raises(ConfigError) as err:
        parse_shares(head + "value = 1.5\nrank = 1\n", "s.toml")
    assert "phase[0].share[0].value" in str(err.value)
    with pytest.raises(ConfigError) as err:
        parse_shares(head + 'leaves = ["lamp"]\nvalue = 0.5\n', "s.toml")
    assert "leaves" in str(err.value)


def test_the_prediction_is_what_the_twin_measures() -> None:
    """The steady states the fit works with against the twin's own run (the mean over each
    phase's last 120 s), in the scenario's room: within a point and a half."""
    target = load_shares(PAPER)
    sc = resolve_scenario("interactive-growth")
    pred = predict(sc)
    assert pred.decisions == [("RPN2", "RPN1-1"), ("RPN3", "RPN2-2"), ("RPN4", "RPN2-1")]
    twin = measured_shares(sc, [sc.seed])
    for label, shares in pred.shares.items():
        for t in target.phases[label]:
            assert abs(t.of(shares) - t.of(twin[label])) < 0.015, (label, t)
    # the unfitted room is off by up to ten points (docs/experiments.md: D 47.5 vs 21.3, E 65.5)
    assert max(abs(residuals(target, pred))) > 8.0


@pytest.mark.slow
def test_the_fitted_room_gives_the_papers_shares_within_three_points() -> None:
    target = load_shares(PAPER)
    sc = resolve_scenario("interactive-growth-fitted")
    assert "fitted to the shares" in (sc.text or "")
    twin = measured_shares(sc, [sc.seed])
    for label, targets in target.phases.items():
        for t in targets:
            assert abs(t.of(twin[label]) - t.value) <= 0.03, (label, t.describe(), t.of(twin[label]), t.value)
    # the story is the unfitted scenario's: the same events, only the room differs
    base = resolve_scenario("interactive-growth")
    assert [(e.at, e.action, e.label) for e in sc.events] == [(e.at, e.action, e.label) for e in base.events]
    assert sc.environment.lamps["left"] != base.environment.lamps["left"]
    assert base.environment.lamps["left"].position == (-1.5, 0.0, 1.2) and base.environment.ambient == 0.25
