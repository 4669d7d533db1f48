"""The paper's figures from the shipped logs: panels, labels, slots, formats, CLI errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import ROOT
from vmcbraid.cli import main
from vmcbraid.model.errors import ConfigError
from vmcbraid.views.figures import (
    VESSEL_LW,
    Slot,
    growth_figure,
    load_slots,
    module_figure,
    module_records,
    parse_slots,
    save_figure,
)
from vmcbraid.views.logs import load_log

LOGS = ROOT / "examples" / "logs"
STATION = LOGS / "growth-station.csv"
MODULE = LOGS / "growth-RPN1.csv"
SLOTS = LOGS / "growth-slots.toml"


def _svg_texts(path: Path) -> list[str]:
    return [re.sub(r"\s+", " ", t).strip() for t in re.findall(r"<text[^>]*>(.*?)</text>", path.read_text(), re.S)]


def test_module_figure_panels_and_slots(tmp_path):
    log = load_log(MODULE)
    records = module_records(log)
    slots = load_slots(SLOTS)
    assert slots == [Slot("lamp left", 0.0, 140.0), Slot("lamp right", 140.0, 240.0)]
    fig = module_figure(records, slots, start_time=log.start_time)
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == [
        "S (success)",
        "V (vessel, log)",
        "R (resource)",
        "λ (light)",
        "φ (tilt)",
    ]
    assert axes[1].get_yscale() == "log"  # V spans orders of magnitude
    for ax in axes:
        labels = [ln.get_label() for ln in ax.get_lines()]
        assert any("RPN1-1" in lb for lb in labels) and any("RPN1-2" in lb for lb in labels)
        xs = ax.get_lines()[0].get_xdata()
        assert len(xs) == len(records) == 120 and xs[0] == 0.0
    # the plotted data are the log's values: light of leaf 1 is high under the left lamp, low after
    light1 = axes[3].get_lines()[0].get_ydata()
    assert light1[:70].mean() > 0.7 > 0.35 > light1[75:].mean()
    assert axes[-1].get_xlabel().startswith("time (s) since 2026-06-01")
    assert [t.get_text() for t in axes[0].texts] == ["lamp left", "lamp right"]
    out = save_figure(fig, tmp_path / "module.svg")
    texts = _svg_texts(out)
    for want in (
        "S (success)",
        "V (vessel, log)",
        "R (resource)",
        "λ (light)",
        "φ (tilt)",
        "lamp left",
        "lamp right",
        "leaf 1 (RPN1-1)",
        "leaf 2 (RPN1-2)",
    ):
        assert want in texts, want


def test_module_figure_from_station_csv_needs_a_module():
    log = load_log(STATION)
    with pytest.raises(ConfigError, match="choose one with --module"):
        module_records(log)
    recs = module_records(log, "RPN3")
    assert {r.module for r in recs} == {"RPN3"}
    assert len({(r.boot_id, r.iteration) for r in recs}) == len(recs)  # one point per iteration
    with pytest.raises(ConfigError, match="not in the log"):
        module_records(log, "RPN9")
    # RPN2, braided on at iteration 15, starts 30 s into the log; its lost telemetry is a break
    rpn2 = module_records(log, "RPN2")
    fig = module_figure(rpn2, start_time=log.start_time)
    line = fig.axes[0].get_lines()[0]
    xs, ys = line.get_xdata(), line.get_ydata()
    assert xs[0] == pytest.approx(rpn2[0].time - log.start_time) and xs[0] > 29.0
    assert sum(1 for y in ys if y != y) == 1  # one NaN: the outage of iterations 90..99
    assert len(ys) == len(rpn2) + 1


def test_growth_figure_one_graph_per_snapshot(tmp_path):
    log = load_log(STATION)
    at = [20.0, 100.0, 238.0]
    fig = growth_figure(log, at)
    graphs, bar = fig.axes[:-1], fig.axes[-1]
    assert len(graphs) == 3
    per_V = []  # line width above the thinnest, per unit of V: one scale for every panel
    assert "R (resource)" in bar.get_ylabel()
    t0 = log.start_time
    for ax, T in zip(graphs, at):
        modules = {e.record.module for e in log.entries if e.station_time <= t0 + T}
        title = ax.get_title()
        assert title.startswith(f"t = {T:g} s\n{len(modules)} module")
        shown = {t.get_text() for t in ax.texts}
        assert modules <= shown  # every module labelled
        # one arrow per vessel (2 per module) plus one per plug
        assert len(ax.patches) == 2 * len(modules) + (len(modules) - 1)
        vessels = {
            p.get_gid().split(":", 1)[1]: p.get_linewidth() for p in ax.patches if p.get_gid().startswith("vessel:")
        }
        assert len(vessels) == 2 * len(modules)
        # width follows V: the vessels in order of their V in the log are in order of width
        snap = {}
        for e in log.entries:
            if e.station_time <= t0 + T:
                snap[e.record.module] = e.record
        V = {f"{m}>{m}-{i + 1}": r.V[i] for m, r in snap.items() for i in range(2)}
        by_V = sorted(vessels, key=lambda k: V[k])
        assert [vessels[k] for k in by_V] == sorted(vessels.values())
        per_V += [(vessels[k] - VESSEL_LW[0]) / V[k] for k in vessels]
    assert max(per_V) == pytest.approx(min(per_V), rel=1e-6)
    # the thickest vessel of the figure is drawn at full width; the key shows the scale
    key = fig.legends[0]
    assert "one scale" in key.get_title().get_text() and len(key.get_lines()) == 3
    out = save_figure(fig, tmp_path / "growth.svg")
    texts = _svg_texts(out)
    assert {"RPN1", "RPN2", "RPN3", "RPN4", "RPN5"} <= set(texts)
    assert any(re.search(r"★ RPN\d-\d \d+%", t) for t in texts)


@pytest.mark.slow
@pytest.mark.parametrize("suffix, magic", [(".png", b"\x89PNG"), (".pdf", b"%PDF"), (".svg", b"<?xml")])
def test_cli_plot_formats(tmp_path, suffix, magic, capsys):
    out = tmp_path / f"m{suffix}"
    assert main(["plot", "module", str(MODULE), "--slots", "A=0:100,B=100:240", "-o", str(out)]) == 0
    assert out.read_bytes().startswith(magic)
    gout = tmp_path / f"g{suffix}"
    assert main(["plot", "growth", str(STATION), "--at", "30,200", "-o", str(gout)]) == 0
    assert gout.read_bytes().startswith(magic)
    assert "2 snapshots" in capsys.readouterr().out


def test_cli_plot_errors_name_file_and_line(tmp_path, capsys):
    trunc = tmp_path / "cut.csv"
    trunc.write_text(STATION.read_text()[:20_000])
    assert main(["plot", "growth", str(trunc), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert re.search(rf"{re.escape(str(trunc))}:\d+: truncated or malformed row", err), err
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n")
    assert main(["plot", "module", str(foreign), "-o", str(tmp_path / "x.png")]) == 2
    assert f"{foreign}:1: not a vmcbraid module or station CSV" in capsys.readouterr().err
    assert main(["plot", "module", str(MODULE), "-o", str(tmp_path / "x.jpg")]) == 2
    assert "use .png, .svg or .pdf" in capsys.readouterr().err
    assert main(["plot", "growth", str(MODULE), "-o", str(tmp_path / "x.png")]) == 2
    assert "needs a station CSV" in capsys.readouterr().err
    assert main(["plot", "growth", str(STATION), "--at", "5000", "-o", str(tmp_path / "x.png")]) == 2
    assert "outside the log" in capsys.readouterr().err
    assert main(["plot", "module", str(MODULE), "--slots", "A=0-10", "-o", str(tmp_path / "x.png")]) == 2
    assert "NAME=START:END" in capsys.readouterr().err


def test_parse_slots():
    assert parse_slots("lamp left=0:150, lamp right=150:300") == [
        Slot("lamp left", 0, 150),
        Slot("lamp right", 150, 300),
    ]
    with pytest.raises(ConfigError, match="start must be before end"):
        parse_slots("A=5:1")
