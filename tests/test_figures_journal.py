"""Figures a journal accepts, from twin runs: sizes, fonts, labels that never collide, one V
scale, slots from the run's summary, the run's time on every axis (issue 10, items 1 and 2)."""

from __future__ import annotations

import json
import struct
from itertools import combinations
from pathlib import Path

import matplotlib.text
import pandas as pd
import pytest

from vmcbraid.cli import main
from vmcbraid.model.errors import ConfigError
from vmcbraid.views.figures import FigureStyle, growth_figure, module_figure, module_records, parse_width
from vmcbraid.views.logs import load_log
from vmcbraid.views.timefmt import parse_times


@pytest.fixture(scope="module")
def autogrow(builtin_run) -> Path:
    return builtin_run("autogrow")


@pytest.fixture(scope="module")
def characterisation(builtin_run) -> Path:
    return builtin_run("characterisation")


def _text_boxes(fig):
    """Every visible text of the figure and its box in display pixels."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    found = {id(t): t for t in fig.findobj(matplotlib.text.Text)}
    for ax in fig.axes:  # tick labels: only those of the ticks drawn (in the view)
        for axis in (ax.xaxis, ax.yaxis):
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                found.pop(id(tick.label1), None)
                found.pop(id(tick.label2), None)
            if ax.get_visible():
                found.update({id(t): t for t in axis.get_ticklabels(which="both") if _in_view(ax, axis, t, renderer)})
    texts = [t for t in found.values() if a_visible(t)]
    return [(t.get_text(), t.get_window_extent(renderer)) for t in texts]


def _in_view(ax, axis, label, renderer) -> bool:
    """A tick label is drawn when its tick lies within the axes (located ticks go beyond)."""
    box, bb = ax.get_window_extent(renderer), label.get_window_extent(renderer)
    if axis is ax.xaxis:
        return box.x0 - 1 <= (bb.x0 + bb.x1) / 2 <= box.x1 + 1
    return box.y0 - 1 <= (bb.y0 + bb.y1) / 2 <= box.y1 + 1


def a_visible(t) -> bool:
    return t.get_visible() and bool(t.get_text().strip()) and (t.axes is None or t.axes.get_visible())


def _collisions(fig):
    boxes = _text_boxes(fig)
    return [(a, b) for (a, ba), (b, bb) in combinations(boxes, 2) if ba.overlaps(bb)]


@pytest.mark.slow
@pytest.mark.parametrize("width", ["2col", "1col", "120mm"])
def test_growth_labels_never_collide_on_the_8_module_autogrow_run(autogrow, width):
    log = load_log(autogrow / "station.csv")
    style = FigureStyle(width=parse_width(width))
    fig = growth_figure(log, style=style)
    graphs = [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]
    assert len(graphs) == 6  # the start, six modules grown, the lamp moved: 9 changes, at most 6 panels
    assert fig.get_figwidth() == pytest.approx(parse_width(width))
    assert _collisions(fig) == []
    # every module is named in every panel (labels are left out only for leaves that do not fit)
    last = graphs[-1]
    shown = {t.get_text() for t in last.texts}
    assert {f"RPN{i}" for i in range(1, 9)} <= shown
    assert "8 modules" in last.get_title()
    # the suggested leaf is named in the title, never glued to another label
    assert "★ RPN" in last.get_title() and not any("★" in t.get_text() for t in last.texts)


@pytest.mark.slow
def test_growth_figure_speaks_run_time(autogrow, tmp_path, capsys):
    out = tmp_path / "g.png"
    assert (
        main(
            [
                "plot",
                "growth",
                str(autogrow / "station.csv"),
                "--at",
                "600,20:00,3600",
                "-o",
                str(out),
                "--width",
                "1col",
                "--dpi",
                "200",
            ]
        )
        == 0
    )
    assert "3 snapshots" in capsys.readouterr().out
    w, _h = struct.unpack(">II", out.read_bytes()[16:24])
    assert w == pytest.approx(3.5 * 200, abs=2)  # one journal column at 200 dpi
    fig = growth_figure(load_log(autogrow / "station.csv"), [600.0, 1200.0])
    assert [ax.get_title().splitlines()[0] for ax in fig.axes[:2]] == ["t = 10:00 (600 s)", "t = 20:00 (1200 s)"]
    # outside the run: named in run time
    assert main(["plot", "growth", str(autogrow / "station.csv"), "--at", "4000", "-o", str(out)]) == 2
    assert "since the run's start" in capsys.readouterr().err


@pytest.mark.slow
def test_characterisation_in_two_commands(characterisation, tmp_path, capsys):
    """From `twin run ... --out run` to the A-J figure and a growth figure, nothing written by hand."""
    a_j = tmp_path / "a-j.png"
    assert main(["plot", "module", str(characterisation / "RPN1.csv"), "-o", str(a_j)]) == 0
    assert "slots from" in capsys.readouterr().out
    log = load_log(characterisation / "RPN1.csv")
    fig = module_figure(module_records(log), _summary_slots(characterisation), start_time=log.run_start)
    slot_labels = [t.get_text() for t in fig.axes[0].texts if (t.get_gid() or "").startswith("slot:")]
    assert slot_labels == list("ABCDEFGHIJ")
    assert fig.axes[-1].get_xlabel() == "time (s) since the run's start"
    assert _collisions(fig) == []
    assert (
        main(
            [
                "plot",
                "growth",
                str(characterisation / "station.csv"),
                "--at",
                "5:00,25:00,45:00",
                "-o",
                str(tmp_path / "g.pdf"),
            ]
        )
        == 0
    )


def _summary_slots(run: Path):
    from vmcbraid.views.figures import slots_from_summary

    return slots_from_summary(json.loads((run / "summary.json").read_text()))


@pytest.mark.slow
def test_module_figure_sizes_fonts_and_style(characterisation, tmp_path):
    log = load_log(characterisation / "RPN1.csv")
    recs = module_records(log)
    for width in ("1col", "2col"):
        style = FigureStyle(width=parse_width(width), font_size=7)
        fig = module_figure(recs, _summary_slots(characterisation), start_time=log.run_start, style=style)
        assert fig.get_figwidth() == pytest.approx(parse_width(width))
        assert fig.axes[0].yaxis.label.get_fontsize() == 7
        assert _collisions(fig) == []
    out = tmp_path / "gray.svg"
    assert (
        main(
            [
                "plot",
                "module",
                str(characterisation / "RPN1.csv"),
                "--style",
                "grayscale",
                "--font-size",
                "9",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert "font-size: 9px" in out.read_text() or "font: 9px" in out.read_text() or "9px" in out.read_text()
    assert main(["plot", "module", str(characterisation / "RPN1.csv"), "--style", "no-such-style", "-o", str(out)]) == 2
    assert main(["plot", "module", str(characterisation / "RPN1.csv"), "--width", "3furlong", "-o", str(out)]) == 2
    assert main(["plot", "module", str(characterisation / "RPN1.csv"), "--slots", "none", "-o", str(out)]) == 0


def test_parse_width_and_times():
    assert parse_width("1col") == 3.5 and parse_width("2col") == 7.2
    assert parse_width("89mm") == pytest.approx(3.504, abs=1e-3)
    assert parse_width("8.9cm") == pytest.approx(3.504, abs=1e-3)
    assert parse_width("3.5in") == parse_width("3.5") == 3.5
    for bad in ("0", "nan", "abc", "100in", "-3mm"):
        with pytest.raises(ConfigError, match="1col"):
            parse_width(bad)
    assert parse_times("600, 20:00,1:00:00") == [600.0, 1200.0, 3600.0]
    assert parse_times("90.5,1:30.5,0:00") == [90.5, 90.5, 0.0]
    for bad, why in [
        ("10:xx", "mm:ss"),
        ("99:99", "seconds of '99:99' must be below 60"),
        ("1:75:00", "minutes of '1:75:00' must be below 60"),
        ("1.5:00", "mm:ss"),
        ("-5", "0 or more"),
        ("1:-5", "0 or more"),
        ("nan", "0 or more"),
        ("1::2", "mm:ss"),
        ("1:2:3:4", "mm:ss"),
    ]:
        with pytest.raises(ConfigError, match=why) as e:
            parse_times(bad)
        assert e.value.key == "--at"


@pytest.mark.slow
def test_twin_station_csv_is_on_the_run_clock(autogrow):
    df = pd.read_csv(autogrow / "station.csv", dtype={"events": str})  # as docs/telemetry.md shows
    summary = json.loads((autogrow / "summary.json").read_text())
    assert df["station_time"].min() == pytest.approx(1.0) and df["station_time"].max() == pytest.approx(summary["time"])
    # about one row per module per second of run time, never a row before the module existed
    grown = {g["module"]: g["time"] for g in summary["grown"]}
    for m, t in grown.items():
        assert df.loc[df.module == m, "station_time"].min() >= t
    per_second = df.groupby("station_time").size()
    assert per_second.max() == 8 and len(per_second) >= 0.99 * summary["time"]
    # the parents are the structure's, and the record times never lie after the row's time
    last = df[df.station_time == df.station_time.max()].set_index("module")
    for m, info in summary["modules"].items():
        assert (last.loc[m, "parents"] if isinstance(last.loc[m, "parents"], str) else "") == ";".join(info["parents"])
    assert (df["time"] <= df["station_time"] + 1e-9).all()
    assert (df["stale"] == 0).all()
