"""Figure defaults that tell the story (issue 24, item 3): growth snapshots just after each
change, never two alike; titles and labels that never collide, on every shipped scenario and
on the run of an evolved genome, at one and two columns; a one-column figure that fits a
column; the module figure's axes scaled to the settled data; the evolution figure's legend
outside the data and the paper genome marked on every parameter."""

from __future__ import annotations

import functools
import json
from itertools import combinations
from pathlib import Path

import matplotlib.text
import numpy as np
import pytest
from matplotlib.collections import PathCollection
from matplotlib.patches import FancyArrowPatch

from vmcbraid.cli import main
from vmcbraid.evolve.plot import evolution_figure, symbol
from vmcbraid.files import load_genome
from vmcbraid.model import Genome
from vmcbraid.twin.builtin import builtin_scenario_names
from vmcbraid.views.figures import (
    ONE_COLUMN_HEIGHT,
    SETTLE,
    FigureStyle,
    growth_figure,
    module_figure,
    module_records,
    parse_width,
    story_changes,
    story_times,
)
from vmcbraid.views.logs import load_log

# every shipped scenario run in the twin, then drawn: left out of make test-fast
pytestmark = pytest.mark.slow

EVOLVE_TINY = """format = "vmcbraid.evolve"
version = 1
name = "tiny"
seed = 3
environment = "shelf"
[evaluation]
budget = 6
[objective]
weights = { reach = 1.0 }
target = [2.4, 0.0, 2.0]
[optimiser]
generations = 2
population = 4
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory, builtin_run) -> dict[str, Path]:
    """Every shipped scenario run in the twin, and the shelf grown by an evolved genome."""
    tmp = tmp_path_factory.mktemp("story")
    out = {name: builtin_run(name) for name in builtin_scenario_names()}
    config = tmp / "config" / "tiny.toml"  # in a folder of its own: a folder named "shelf" beside it would win
    config.parent.mkdir()
    config.write_text(EVOLVE_TINY)
    assert main(["evolve", "run", str(config), "--out", str(tmp / "evolved"), "--workers", "1", "--no-progress"]) == 0
    best = tmp / "evolved" / "best-genome.toml"
    assert load_genome(best) != Genome.PAPER  # the search moved away from its start
    out["evolved"] = tmp / "shelf-evolved"
    args = ["twin", "run", "shelf", "--genome", str(best), "--out", str(out["evolved"]), "--no-progress", "--json"]
    assert main(args) == 0
    out["evolution"] = tmp / "evolved"
    return out


@pytest.fixture(scope="module")
def station_log(runs):
    """The station log of a case's run, read once for the module (a figure only reads it)."""
    return functools.cache(lambda case: load_log(runs[case] / "station.csv"))


def _texts(fig) -> list[tuple[str, object]]:
    """Every visible text (titles, labels, legends, colour-bar label) and the tick labels drawn
    (those of ticks within the axis' view: matplotlib locates more than it draws)."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    ticks = set()
    drawn = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            eps = 1e-9 * max(1.0, abs(hi - lo))
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                ticks |= {id(tick.label1), id(tick.label2)}
                if ax.get_visible() and ax.axison and lo - eps <= tick.get_loc() <= hi + eps:
                    drawn += [lab for lab in (tick.label1, tick.label2) if lab.get_visible()]
    out = []
    for t in [*(t for t in fig.findobj(matplotlib.text.Text) if id(t) not in ticks), *drawn]:
        if not (t.get_visible() and t.get_text().strip()) or (t.axes is not None and not t.axes.get_visible()):
            continue
        out.append((t.get_text(), t.get_window_extent(renderer)))
    return out


def _panels(fig) -> list:
    return [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]


def _drawn(ax) -> tuple:
    """What a growth panel draws: node positions and colours, arrow widths (rounded)."""
    nodes = []
    for c in ax.collections:
        if isinstance(c, PathCollection):
            nodes.append((tuple(np.round(c.get_offsets(), 3).ravel()), tuple(np.round(c.get_facecolors(), 2).ravel())))
    arrows = tuple(round(p.get_linewidth(), 2) for p in ax.patches if isinstance(p, FancyArrowPatch))
    return tuple(sorted(nodes)), arrows


CASES = [*builtin_scenario_names(), "evolved"]


@pytest.mark.parametrize("width", ["2col", "1col"])
@pytest.mark.parametrize("case", CASES)
def test_growth_defaults_tell_the_story_without_collisions(station_log, case, width):
    log = station_log(case)
    fig = growth_figure(log, style=FigureStyle(width=parse_width(width), dpi=150))
    panels = _panels(fig)
    assert 1 <= len(panels) <= 6
    # never two panels that draw the same thing
    drawn = [_drawn(ax) for ax in panels]
    assert len(set(drawn)) == len(drawn), [ax.get_title() for ax in panels]
    # no text touches another (panel titles, labels, legend, colour bar, figure title), all inside the figure
    texts = _texts(fig)
    hits = [(a, b) for (a, ba), (b, bb) in combinations(texts, 2) if ba.overlaps(bb)]
    assert hits == []
    W, H = fig.get_figwidth() * fig.dpi, fig.get_figheight() * fig.dpi
    outside = [s for s, bb in texts if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > W + 1 or bb.y1 > H + 1]
    assert outside == []
    # every panel says when it is, and each module is named in the last panel where it fits
    assert all(ax.get_title().startswith(("t = ", "0", "1", "2", "3", "4", "5")) for ax in panels)
    assert fig.get_figwidth() == pytest.approx(parse_width(width))
    if width == "1col":
        assert fig.get_figheight() <= ONE_COLUMN_HEIGHT + 1e-9  # fits a column


def test_growth_snapshots_come_just_after_each_change_of_the_story(runs, station_log):
    """The interactive growth: the start, then L1 and L2 braided on (10:00, 20:00), the branch
    bent over (30:00), the last L2 (40:00): one panel just after each, the last at the end."""
    log = station_log("interactive-growth")
    summary = json.loads((runs["interactive-growth"] / "summary.json").read_text())
    events = [e["at"] for e in summary["events"]]
    assert events == [0.0, 600.0, 1200.0, 1800.0, 2400.0]
    changes = [c - log.run_start for c in story_changes(log)]
    assert len(changes) == 5 and all(abs(c - e) <= 2.0 for c, e in zip(changes, events))
    times = story_times(log)
    assert times[:-1] == pytest.approx([round(c + SETTLE) for c in changes[:-1]], abs=1.0)
    assert times[-1] == pytest.approx(summary["time"], abs=1.0)
    fig = growth_figure(log)
    titles = [ax.get_title() for ax in _panels(fig)]
    assert [t.count("module") and int(t.split(" module")[0].split()[-1]) for t in titles] == [1, 2, 3, 3, 4]
    # the bent branch moves the suggestion: panels 3 and 4 hold the same modules but differ
    assert titles[2].split("★")[1] != titles[3].split("★")[1]


def test_explicit_times_are_kept_even_when_alike(station_log):
    log = station_log("shelf")
    fig = growth_figure(log, at=[1500.0, 1600.0, 1700.0])
    assert len(_panels(fig)) == 3


def test_a_hardware_log_without_a_summary_takes_its_changes_from_the_rows():
    root = Path(__file__).resolve().parents[1]
    log = load_log(root / "examples" / "logs" / "growth-station.csv")
    times = story_times(log)
    counts = []
    for T in times:
        t = log.run_start + T
        counts.append(len({e.record.module for e in log.entries if e.station_time <= t}))
    assert counts == sorted(counts) and counts[-1] == len(log.modules) and len(set(counts)) > 1


def test_module_figure_axes_show_the_data_after_the_first_spike(runs):
    log = load_log(runs["characterisation"] / "RPN1.csv")
    records = module_records(log)
    fig = module_figure(records, start_time=log.run_start)
    v_axis = fig.axes[1]
    lo, hi = v_axis.get_ylim()
    settled = [v for r in records[5:] for v in r.V]
    assert lo <= min(settled) and max(settled) <= hi
    # the settled data fill the axis (the first iteration's V0 = 0.1 does not squash it)
    assert (max(settled) - min(settled)) / (hi - lo) > 0.7
    assert max(records[0].V) > hi
    notes = [t.get_text() for t in v_axis.texts if t.get_gid() == "off-axis:V"]
    assert notes == ["↑ 0.1 at the start (off the axis)"]
    s_lo, s_hi = fig.axes[0].get_ylim()
    s_settled = [v for r in records[5:] for v in r.S]
    assert s_lo <= min(s_settled) and max(s_settled) <= s_hi


def test_evolution_figure_legend_outside_the_data_and_the_paper_genome_marked(runs):
    for width in ("2col", "1col"):
        fig = evolution_figure(runs["evolution"], style=FigureStyle(width=parse_width(width), dpi=150))
        fig.draw_without_rendering()
        renderer = fig.canvas.get_renderer()
        top = fig.axes[0]
        legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None] + list(fig.legends)
        assert len(legends) == 2
        data_box = top.get_window_extent(renderer)
        for leg in legends:  # no legend over the fitness axes
            assert not leg.get_window_extent(renderer).overlaps(data_box)
        params = [a for a in fig.axes if a.get_title(loc="left").startswith("$")]
        assert len(params) == 8
        paper = Genome.PAPER.to_dict()
        for a in params:
            key = next(k for k in Genome.KEYS if symbol(k) == a.get_title(loc="left"))
            refs = [ln for ln in a.get_lines() if ln.get_linestyle() == ":"]
            assert len(refs) == 1 and refs[0].get_ydata()[0] == pytest.approx(paper[key])
        labelled = [a for a in params if a.get_xlabel() == "generation"]
        assert labelled and all(
            a.get_subplotspec().rowspan.stop == params[-1].get_subplotspec().rowspan.stop for a in labelled
        )
        texts = _texts(fig)
        hits = [(a, b) for (a, ba), (b, bb) in combinations(texts, 2) if ba.overlaps(bb)]
        assert hits == []
        W, H = fig.get_figwidth() * fig.dpi, fig.get_figheight() * fig.dpi
        assert [s for s, bb in texts if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > W + 1 or bb.y1 > H + 1] == []
