"""The paper's figures from module or station logs: matplotlib, headless (no pyplot).

* :func:`module_figure` — the single-module figure: stacked time series of S, V, R,
  light and tilt for the module's two leaves, with labelled state slots.
* :func:`growth_figure` — the growth figure: one graph of the structure per snapshot time,
  V as arrow width, R as node colour on the paper's scale, labels by module.

Figures are built on :class:`matplotlib.figure.Figure` directly (the Agg family of
canvases; no display, no global pyplot state) and saved as PNG, SVG or PDF by
:func:`save_figure`. Times (axes, slots, snapshot times) are seconds since the run's start
(:attr:`~vmcbraid.views.logs.Log.run_start`: 0 for a twin run, whose records carry run time;
the first record for a hardware run's wall-clock times). :class:`FigureStyle` sizes a figure
for a journal (one or two columns, dpi, font size, a matplotlib style sheet).
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import matplotlib.style as mstyle
import matplotlib.transforms
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrowPatch
from matplotlib.path import Path as MplPath

from ..files import read_text
from ..model.errors import ConfigError
from ..model.words import count
from ..telemetry.schema import IterationRecord
from .logs import Log, with_breaks
from .plant import RESOURCE_SCALE, Plant, build_plant
from .replay import RecordedStation
from .slots import Slot, load_slots, parse_slots
from .timefmt import axis_label, axis_origin, clock_text, is_run_time

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

FORMATS = ("png", "svg", "pdf")

#: The paper's resource scale as a matplotlib colour map (0 = least, 1 = most resource).
RESOURCE_CMAP = LinearSegmentedColormap.from_list("vmc_resource", [(x, c) for x, c in RESOURCE_SCALE])

PANELS = (
    ("S", "S (success)"),
    ("V", "V (vessel)"),
    ("R", "R (resource)"),
    ("light", "λ (light)"),
    ("tilt", "φ (tilt)"),
)
LEAF_COLOURS = ("#1f77b4", "#d62728")


def module_records(log: Log, module: str | None = None, key: str = "--module") -> list[IterationRecord]:
    """The records of one module in a log, one per iteration, oldest first.

    Args:
        log: a module or station log.
        module: the module to take; may be omitted when the log holds only one.
        key: how the caller chooses the module, named in the error (``--module``, ``module=``).

    Raises:
        ConfigError: the module is not in the log, or the log holds several and none was chosen.
    """
    modules = log.modules
    if module is None:
        if len(modules) != 1:
            raise ConfigError(f"the log holds modules {', '.join(modules)}; choose one with {key}", source=log.path)
        module = modules[0]
    if module not in modules:
        raise ConfigError(f"module {module!r} is not in the log (it holds {', '.join(modules)})", source=log.path)
    seen: set[tuple[str, int]] = set()
    out = []
    for e in sorted(log.entries, key=lambda e: e.station_time):
        r = e.record
        if r.module == module and (r.boot_id, r.iteration) not in seen:
            seen.add((r.boot_id, r.iteration))
            out.append(r)
    out.sort(key=lambda r: r.time)
    return out


# --- journal sizes and styles ----------------------------------------------------------------

MM_PER_INCH = 25.4
WIDTH_PRESETS = {"1col": 3.5, "2col": 7.2}
"""Figure widths (inches) of a journal's one column (89 mm) and two columns (183 mm)."""


def parse_width(text: str, key: str = "--width") -> float:
    """A figure width in inches from ``1col``, ``2col``, ``89mm``, ``8.9cm``, ``3.5in`` or ``3.5`` (inches).

    Raises:
        ConfigError: not one of these forms, or not between 1 and 30 inches.
    """
    t = str(text).strip().lower().replace(" ", "")
    if t in WIDTH_PRESETS:
        return WIDTH_PRESETS[t]
    factor = 1.0
    for unit, f in (("mm", 1 / MM_PER_INCH), ("cm", 10 / MM_PER_INCH), ("in", 1.0)):
        if t.endswith(unit):
            t, factor = t[: -len(unit)], f
            break
    try:
        inches = float(t) * factor
    except ValueError:
        inches = float("nan")
    if not 1.0 <= inches <= 30.0:  # NaN fails too
        raise ConfigError(
            f"expected a width such as 1col (3.5 in, one journal column), 2col (7.2 in), 89mm, 8.9cm or 3.5in "
            f"(1 to 30 inches), found {text!r}",
            key=key,
        )
    return inches


@dataclass(frozen=True, slots=True)
class FigureStyle:
    """How a figure is sized and lettered (``vmcbraid plot --width --height --dpi --font-size --style``).

    Attributes:
        width, height: inches (None: the figure's default; widths see :func:`parse_width`).
        dpi: dots per inch of a PNG (SVG and PDF are vector; their images use it too).
        font_size: points of every text (None: 8, or the style sheet's when one is given).
        style: a matplotlib style sheet: a name of ``matplotlib.style.available`` or a file.
    """

    width: float | None = None
    height: float | None = None
    dpi: float = 300.0
    font_size: float | None = None
    style: str | None = None

    def context(self) -> contextlib.ExitStack:
        """A context in which figures are built and saved with this style."""
        stack = contextlib.ExitStack()
        if self.style:
            if self.style not in mstyle.available and not Path(self.style).is_file():
                raise ConfigError(
                    f"unknown style {self.style!r}: expected a matplotlib style sheet file or one of "
                    f"{', '.join(sorted(mstyle.available)[:8])}, ...",
                    key="--style",
                )
            try:
                stack.enter_context(mstyle.context(self.style))
            except (OSError, ValueError) as exc:
                raise ConfigError(f"cannot use the style sheet: {exc}", source=self.style) from None
        rc: dict[RcKeyType, object] = {"svg.fonttype": "none", "pdf.fonttype": 42}
        fs = self.font_size if self.font_size is not None else (None if self.style else 8.0)
        if fs is not None:
            rc.update(
                {
                    "font.size": fs,
                    "axes.titlesize": fs,
                    "axes.labelsize": fs,
                    "legend.fontsize": fs,
                    "xtick.labelsize": fs * 0.9,
                    "ytick.labelsize": fs * 0.9,
                    "figure.titlesize": fs * 1.15,
                    "legend.title_fontsize": fs,
                }
            )
        stack.enter_context(matplotlib.rc_context(rc))
        return stack

    def size(self, default_width: float, height_for: Callable[[float], float]) -> tuple[float, float]:
        w = self.width if self.width is not None else default_width
        return w, self.height if self.height is not None else height_for(w)


def _fs() -> float:
    return float(matplotlib.rcParams["font.size"])


# --- slots and markers from the run -----------------------------------------------------------


def slots_from_summary(summary: dict[str, Any]) -> list[Slot]:
    """The labelled states of a twin run (``summary.json``): each labelled event starts a slot
    that lasts until the next labelled event (or the end of the run), named by its label."""
    events = [e for e in summary.get("events", []) if e.get("label")]
    end_of_run = float(summary.get("time") or summary.get("duration") or 0.0)
    out = []
    for i, e in enumerate(events):
        start = float(e["at"])
        end = float(events[i + 1]["at"]) if i + 1 < len(events) else end_of_run
        if end > start:
            out.append(Slot(str(e["label"]), start, end))
    return out


def find_summary(log_path: str | os.PathLike[str]) -> Path | None:
    """The twin's ``summary.json`` beside a log (a ``twin run --out`` folder), if there is one."""
    p = Path(log_path).parent / "summary.json"
    return p if p.is_file() else None


def load_summary_slots(path: str | os.PathLike[str]) -> list[Slot]:
    """Slots from a twin run's ``summary.json`` (:func:`slots_from_summary`)."""
    from ..model.reader import read_json

    doc = read_json(read_text(path), str(path)).data  # the one reader: syntax, nesting and huge numbers, located
    if doc.get("format") != "vmcbraid.twin-summary":
        raise ConfigError('expected a twin run summary (format "vmcbraid.twin-summary")', source=str(path))
    return slots_from_summary(dict(doc))


def slots_for(spec: str | None, log_path: str | os.PathLike[str]) -> tuple[list[Slot], Path | None]:
    """The state slots of ``plot module --slots SPEC`` for a log, and the summary they came from.

    Args:
        spec: ``'A=0:300,B=300:600'`` (seconds since the run's start), a slots TOML file
            (``.toml``, format ``vmcbraid.slots``), a twin ``summary.json`` (``.json``), ``'none'``,
            or None: the ``summary.json`` beside the log (a twin run's folder), if there is one.
        log_path: the log the figure is drawn from.

    Returns:
        The slots, and the ``summary.json`` found beside the log when ``spec`` is None and one
        was there (else None).
    """
    if spec is None:
        found = find_summary(log_path)
        if found is None:
            return [], None
        return load_summary_slots(found), found
    if spec.strip().lower() == "none":
        return [], None
    if spec.endswith(".toml"):
        return load_slots(spec), None
    if spec.endswith(".json"):
        return load_summary_slots(spec), None
    return parse_slots(spec), None


_QUIET_EVENT = re.compile(r"^(boot 1|state file .* not found.*|log .*|genome .*)$")


def event_markers(records: Sequence[IterationRecord]) -> list[tuple[float, str]]:
    """``(time, text)`` of the notable events in the records' ``events`` column: restarts
    (``boot N`` after the first), resumes, sensor and link faults — not the first boot."""
    out = []
    for r in records:
        notable = [e for e in r.events if not _QUIET_EVENT.match(e)]
        if notable:
            out.append((r.time, "; ".join(notable)))
    return out


# --- the single-module figure -------------------------------------------------------------------

SETTLE_ITERATIONS = 5
"""Iterations after a boot in which V is still on its way from V0 (the vessel rate α = 0.9
closes 90 % of the gap per iteration: after 5, 1e-5 of it is left)."""


def settled_records(records: Sequence[IterationRecord]) -> list[IterationRecord]:
    """The records but the first :data:`SETTLE_ITERATIONS` of each boot (all of them when
    that would leave none): what the single-module figure's S and V axes are scaled to."""
    out = []
    boot, n = None, 0
    for r in records:
        if r.boot_id != boot:
            boot, n = r.boot_id, 0
        n += 1
        if n > SETTLE_ITERATIONS:
            out.append(r)
    return out or list(records)


def module_figure(
    records: Sequence[IterationRecord],
    slots: Sequence[Slot] = (),
    title: str | None = None,
    start_time: float | None = None,
    style: FigureStyle | None = None,
) -> Figure:
    """The single-module figure: S, V, R, light and tilt of both leaves over time.

    Args:
        records: one module's records, oldest first.
        slots: state slots to shade and label (seconds since ``start_time``).
        title: figure title (default: the module id).
        start_time: time 0 of the axis; default :func:`~vmcbraid.views.timefmt.axis_origin`
            of the first record (the run's start for run time, else the first record). Pass
            :attr:`Log.run_start` so slots and times count from the run's start.
        style: size, dpi, fonts, style sheet (default :class:`FigureStyle`: two columns wide).

    Returns:
        A figure with five stacked axes sharing the time axis (V on a log scale: it spans
        orders of magnitude); a line breaks where records are missing (e.g. telemetry lost)
        rather than bridging the gap; notable events (restarts, faults) are dotted lines.
    """
    if not records:
        raise ConfigError("no records to plot")
    style = style or FigureStyle()
    with style.context():
        return _module_figure(records, slots, title, start_time, style)


def _module_figure(
    records: Sequence[IterationRecord],
    slots: Sequence[Slot],
    title: str | None,
    start_time: float | None,
    style: FigureStyle,
) -> Figure:
    module = records[0].module
    t0 = axis_origin(records[0].time) if start_time is None else start_time
    t, rows = with_breaks([r.time - t0 for r in records], records)
    nan = float("nan")
    fs = _fs()
    fig = Figure(
        figsize=style.size(WIDTH_PRESETS["2col"], lambda w: 0.9 + 5 * max(0.85, 0.14 * w + 0.1 * fs / 8)),
        layout="constrained",
    )
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(PANELS), 1, sharex=True)
    handles = []
    for ax, (key, label) in zip(axes, PANELS):
        for i in range(2):
            port = f"{module}-{i + 1}"
            if key == "R":
                ys = [nan if r is None else r.R_out[i] for r in rows]
                name = f"R at leaf {i + 1} ({port})"
            else:
                ys = [nan if r is None else getattr(r, key)[i] for r in rows]
                name = f"leaf {i + 1} ({port})"
            (ln,) = ax.plot(t, ys, color=LEAF_COLOURS[i], lw=1.1, label=name)
            if key == "S":
                handles.append(ln)
        if key == "R":
            (ln,) = ax.plot(
                t, [nan if r is None else r.R for r in rows], color="#555555", lw=0.9, ls="--", label=f"{module} R"
            )
            handles.append(ln)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    # S and V: the axes show the settled data; the first iterations of each boot (V starts at
    # V0, often far from S**beta) are drawn but may run off the axis, which says so
    settled = settled_records(records)
    for ax, key in ((axes[0], "S"), (axes[1], "V")):
        values = [v for r in settled for v in getattr(r, key) if v == v]
        every = [v for r in records for v in getattr(r, key) if v == v]
        if not values:
            continue
        lo, hi = min(values), max(values)
        log_scale = key == "V" and lo > 0 and hi / lo > 20
        if log_scale:
            ax.set_yscale("log")
            ax.set_ylabel("V (vessel, log)")
            ax.set_ylim(lo / 1.3, hi * 1.3)
        else:
            margin = 0.08 * (hi - lo) if hi > lo else 0.05 * max(abs(hi), 1e-6)
            ax.set_ylim(lo - margin, hi + margin)
        top = ax.get_ylim()[1]
        off = max(every) if every else top
        if off > top:
            first = next(r for r in records if max(getattr(r, key)) > top)
            ax.annotate(
                f"↑ {max(getattr(first, key)):.2g} at the start (off the axis)",
                (first.time - t0, 1.0),
                xycoords=ax.get_xaxis_transform(),
                xytext=(4, -2),
                textcoords="offset points",
                ha="left",
                va="top",
                fontsize=fs * 0.75,
                color="#444444",
                gid=f"off-axis:{key}",
            )
    for ax in axes[2:]:
        ax.set_ylim(-0.03, 1.03)
    for j, s in enumerate(slots):
        for ax in axes:
            ax.axvspan(s.start, s.end, color="#f0e6c8" if j % 2 == 0 else "#d9e8f5", alpha=0.6, lw=0, zorder=0)
        axes[0].text(
            (s.start + s.end) / 2,
            1.02,
            s.name,
            transform=axes[0].get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontweight="bold",
            gid=f"slot:{s.name}",
        )
    for tm, text in event_markers(records):
        for ax in axes:
            ax.axvline(tm - t0, color="#666666", lw=0.8, ls=":", zorder=1)
        axes[-1].text(
            tm - t0,
            0.02,
            " " + text[:40],
            transform=axes[-1].get_xaxis_transform(),
            rotation=90,
            ha="left",
            va="bottom",
            fontsize=fs * 0.75,
            color="#444444",
            gid="event",
        )
    axes[-1].set_xlabel(axis_label(t0))
    narrow = fig.get_figwidth() < 5.0
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=3,
        frameon=False,
        handlelength=1.2 if narrow else 2.0,
        columnspacing=0.8 if narrow else 2.0,
    )
    fig.suptitle(
        title or (f"{module} per leaf" if narrow else f"{module}: success, vessels, resource and sensors per leaf")
    )
    return fig


# --- the growth figure ------------------------------------------------------------------------------


SETTLE = 60.0
"""Seconds after a change of the story (a module braided on, a branch bent over, a lamp
switched) at which the growth figure's default snapshot shows it: the values have settled."""
MAX_SNAPSHOTS = 6
"""Most default snapshots of the growth figure (the first, the last and evenly between)."""
SENSOR_STEP = 0.1
"""A step of a module's mean light or tilt (0..1) between two station intervals that is a
change of the story (someone bent a branch, switched a lamp), not noise (about ±0.01)."""


def story_changes(log: Log) -> list[float]:
    """When the story of a station log changes (station times): its first interval; each
    interval where a module appears, goes or is plugged elsewhere; each step of a module's
    mean light or tilt by more than :data:`SENSOR_STEP`; and the events of the twin run's
    ``summary.json`` beside the log, when there is one. Changes closer than a few seconds
    (or 1 % of the log) count once."""
    by_time: dict[float, list[Any]] = {}
    for e in log.entries:
        by_time.setdefault(e.station_time, []).append(e)
    times = sorted(by_time)
    changes = [times[0]]
    prev_key: frozenset[tuple[str, tuple[str, ...]]] | None = None
    prev_sense: dict[str, tuple[float, float]] = {}
    for tm in times:
        rows = by_time[tm]
        key = frozenset((e.record.module, tuple(e.parents or ())) for e in rows)
        sense = {
            e.record.module: (sum(e.record.tilt) / len(e.record.tilt), sum(e.record.light) / len(e.record.light))
            for e in rows
        }
        if prev_key is not None and (
            key != prev_key
            or any(
                abs(a - b) > SENSOR_STEP
                for m, now in sense.items()
                if m in prev_sense
                for a, b in zip(now, prev_sense[m])
            )
        ):
            changes.append(tm)
        prev_key, prev_sense = key, sense
    found = find_summary(log.path) if log.path else None
    if found is not None:
        from ..model.reader import read_json

        try:
            doc = read_json(read_text(found), str(found)).data
        except ConfigError:
            doc = {}
        start = log.run_start
        changes += [
            start + float(e["at"]) for e in doc.get("events", []) if times[0] <= start + float(e["at"]) <= times[-1]
        ]
    changes.sort()
    gap = max(5.0, 0.01 * (times[-1] - times[0]))
    merged: list[float] = []
    for c in changes:
        if not merged or c - merged[-1] > gap:
            merged.append(c)
    return merged


def story_times(log: Log) -> list[float]:
    """The growth figure's default snapshot times (seconds since :attr:`Log.run_start`): just
    after each change of :func:`story_changes` (:data:`SETTLE` seconds, or half the way to the
    next change when that comes sooner), the last at the log's end; at most
    :data:`MAX_SNAPSHOTS` (the first, the last and evenly between)."""
    times = sorted({e.station_time for e in log.entries})
    end = times[-1]
    changes = story_changes(log)
    picks = []
    for i, c in enumerate(changes):
        if i + 1 < len(changes):
            picks.append(min(c + SETTLE, c + (changes[i + 1] - c) / 2))
        else:
            picks.append(end)
    if len(picks) > MAX_SNAPSHOTS:
        step = (len(picks) - 1) / (MAX_SNAPSHOTS - 1)
        picks = [picks[round(k * step)] for k in range(MAX_SNAPSHOTS)]
    t0 = log.run_start
    # whole seconds of the run (titles read 11:00, not 11:00.4), within the log
    return sorted({min(max(float(round(p - t0)), times[0] - t0), end - t0) for p in picks})


def _t_text(T: float, origin: float, short: bool = False) -> str:
    if is_run_time(origin):
        return f"t = {clock_text(T)}" if short else f"t = {clock_text(T)} ({T:g} s)"
    return f"t = {T:g} s"


def panel_titles(T: float, origin: float, plant: Any) -> list[str]:
    """A growth panel's title, longest form first: the time (run time and seconds), the
    modules, the suggested leaf and its share; the shorter forms break lines and drop the
    seconds, then the module count (the drawing shows the modules)."""
    mods = count(len(plant.modules), "module")
    sug = plant.suggestion
    star = f"★ {sug.port} {100 * sug.share:.0f}%" if sug else ""
    long_t, short_t = _t_text(T, origin), _t_text(T, origin, short=True)
    forms = [
        f"{long_t}\n{mods}" + (f", {star}" if star else ""),
        f"{short_t}\n{mods}" + (f", {star}" if star else ""),
        f"{short_t}\n{mods}" + (f"\n{star}" if star else ""),
        f"{short_t}" + (f"\n{star}" if star else ""),
        f"{clock_text(T) if is_run_time(origin) else f'{T:g} s'}" + (f"\n{star}" if star else ""),
    ]
    return list(dict.fromkeys(forms))


def _plant_signature(plant: Any) -> tuple[Any, ...]:
    """What a growth panel shows, to the percent: two panels with one signature look alike."""
    sug = plant.suggestion
    shares = tuple((r.port, round(100 * r.share)) for r in plant.ranking)
    return (
        tuple(sorted((nd.id, round(nd.x, 2), round(nd.z, 2)) for nd in plant.nodes)),
        sug.port if sug else None,
        shares,
    )


MIN_PANEL = 1.2
"""Narrowest panel of the growth figure (inches) at two columns; more snapshots wrap into rows."""
MIN_PANEL_NARROW = 0.95
"""Narrowest panel of a figure narrower than 5 in (one journal column)."""
ONE_COLUMN_HEIGHT = 5.0
"""Tallest default height (inches) of a growth figure narrower than 5 in: it fits a column."""


VESSEL_LW = (0.6, 5.0)
"""Line widths (points) of a vessel with V = 0 and with the figure's largest V."""


def growth_figure(
    log: Log, at: Sequence[float] | None = None, title: str | None = None, style: FigureStyle | None = None
) -> Figure:
    """The growth figure: the structure at each snapshot time.

    Args:
        log: a station log (or recording) — it knows which leaf each module is plugged into.
        at: snapshot times in seconds since :attr:`Log.run_start` (the run's start for a twin
            run; default: just after each change of the story, :func:`story_times`, leaving
            out a panel that would look like the one before).
        title: figure title.
        style: size, dpi, fonts, style sheet (default two columns wide).

    Returns:
        A figure with one axis per snapshot: vessels as arrows whose width follows V on one
        scale for every panel (a key shows it), nodes coloured by R, modules and leaves
        labelled where their labels fit without touching another label, a node or an arrow
        (:func:`place_labels`), the suggested leaf ringed and named in the panel's title (in
        the longest form that fits the panel, :func:`panel_titles`); one colour bar (below
        the panels when the figure is narrower than 5 in).

    Raises:
        ConfigError: the log has no connectivity (a module CSV) or a time lies outside it.
    """
    if log.kind == "module" or all(e.parents is None for e in log.entries):
        raise ConfigError(
            "the growth figure needs a station CSV (it says which leaf each module is plugged into); "
            "this is a module CSV",
            source=log.path,
        )
    style = style or FigureStyle()
    with style.context():
        return _growth_figure(log, at, title, style)


def _growth_figure(log: Log, at: Sequence[float] | None, title: str | None, style: FigureStyle) -> Figure:
    station = RecordedStation(log.entries)
    start = log.run_start
    first, last = station.start_time - start, station.end_time - start
    times = list(at) if at else story_times(log)
    for T in times:
        if not first - 1e-9 <= T <= last + 1e-9:
            since = "the run's start" if is_run_time(start) else f"its first record ({clock_text(start)})"
            raise ConfigError(
                f"snapshot time {T:g} s is outside the log: its station rows span {first:g} to {last:g} s since {since}",
                source=log.path,
            )
    plants: list[tuple[float, Plant]] = []
    for T in times:
        station.seek(start + T)
        plant = build_plant(station.snapshot())
        if not at and plants and _plant_signature(plant) == _plant_signature(plants[-1][1]):
            continue  # the default times: a panel like the one before tells nothing new
        plants.append((T, plant))
    n = len(plants)
    V_max = max((e.V for _, p in plants for e in p.edges if e.kind == "vessel" and e.V is not None), default=0.0)
    fs = _fs()
    xs = [nd.x for _, plant in plants for nd in plant.nodes]
    span_x = max(xs) - min(xs) + 1.4
    width = style.width if style.width is not None else WIDTH_PRESETS["2col"]
    narrow = width < 5.0
    # the colour bar beside the panels, or below them in one column (the width goes to the panels)
    side = 0.2 if narrow else 0.7
    min_panel = MIN_PANEL_NARROW if narrow else MIN_PANEL
    most = max(1, min(n, int((width - side) // min_panel)))
    rows = -(-n // most)
    cols = -(-n // rows)  # rows as even as can be (6 panels: 3 + 3, not 5 + 1)
    panel_w = (width - side) / cols
    # one scale for every panel (metres per inch), each row as tall as its tallest plant needs
    row_z = []
    for r in range(rows):
        zr = [nd.z for _, plant in plants[r * cols : (r + 1) * cols] for nd in plant.nodes]
        row_z.append((min(zr) - 0.4, max(zr) + 0.5))
    row_h = [panel_w * (hi - lo) / span_x for lo, hi in row_z]
    title_h = 3 * 1.25 * fs / 72  # up to three lines
    bottom = (1.25 if narrow else 0.9) * fs / 8
    top = 0.35 * fs / 8
    height = style.height
    if height is None:
        height = sum(row_h) + rows * title_h + bottom + top
        if narrow and height > ONE_COLUMN_HEIGHT:  # the panels shrink to fit a column
            shrink = max(0.2, (ONE_COLUMN_HEIGHT - bottom - top - rows * title_h) / sum(row_h))
            row_h = [h * shrink for h in row_h]
            height = ONE_COLUMN_HEIGHT
        height = min(10.0, max(2.0, height))
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)  # text extents for placing the labels and fitting the titles
    grid = fig.subplots(rows, cols, squeeze=False, gridspec_kw={"height_ratios": row_h})
    axes = [grid[i // cols][i % cols] for i in range(n)]
    for extra in range(n, rows * cols):
        grid[extra // cols][extra % cols].set_visible(False)
    norm = Normalize(0.0, 1.0)
    lw0, lw1 = VESSEL_LW
    # nodes as large as the drawing's scale allows (points per layout unit of a panel)
    per_unit = 72.0 * row_h[0] / (row_z[0][1] - row_z[0][0])
    marker_pt = max(2.5, min(0.9 * fs, 0.3 * per_unit))
    lw1 = max(1.5, min(lw1, 0.3 * per_unit))
    renderer = _renderer(fig)
    room = (panel_w - 0.08) * fig.dpi  # a title's width in pixels: its panel's share of the figure
    for ax, (T, plant) in zip(axes, plants):
        pos = {nd.id: (nd.x, nd.z) for nd in plant.nodes}
        for e in plant.edges:
            if e.kind == "vessel":
                w = lw0 if e.V is None or V_max <= 0 else lw0 + (lw1 - lw0) * min(max(e.V / V_max, 0.0), 1.0)
                arrow = FancyArrowPatch(
                    pos[e.source],
                    pos[e.target],
                    arrowstyle="-|>",
                    mutation_scale=4 + 1.6 * w,
                    lw=w,
                    color="#5b4a2f",
                    shrinkA=marker_pt * 0.6,
                    shrinkB=marker_pt * 0.6,
                    zorder=1,
                    alpha=0.45 if e.stale else 1.0,
                )
            else:
                arrow = FancyArrowPatch(
                    pos[e.source],
                    pos[e.target],
                    arrowstyle="-",
                    lw=0.8,
                    color="#888888" if e.connected else "#cc0000",
                    ls=":",
                    shrinkA=marker_pt * 0.6,
                    shrinkB=marker_pt * 0.6,
                    zorder=1,
                )
            arrow.set_gid(f"{e.kind}:{e.id}")
            ax.add_patch(arrow)
        for nd in plant.nodes:
            colour = "#bbbbbb" if nd.R is None else RESOURCE_CMAP(norm(nd.R))
            size = (marker_pt * (1.25 if nd.kind == "root" else 1.0)) ** 2
            ax.scatter(
                [nd.x],
                [nd.z],
                s=size * (1.6 if nd.suggested else 1.0),
                c=[colour],
                marker="s" if nd.kind == "root" else "o",
                edgecolors="#ffbf00" if nd.suggested else "#333333",
                linewidths=2.0 if nd.suggested else 0.5,
                zorder=3,
                alpha=0.5 if nd.stale else 1.0,
            )
        ax.set_xlim(min(xs) - 0.7, max(xs) + 0.7)
        ax.set_ylim(*row_z[axes.index(ax) // cols])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        for side_ in ax.spines.values():
            side_.set_visible(False)
        forms = panel_titles(T, start, plant)
        title_text = ax.set_title(forms[0])
        for form in forms:  # the longest form that fits the panel's width
            title_text.set_text(form)
            if title_text.get_window_extent(renderer).width <= room:
                break
        else:  # not even the shortest: smaller letters
            size_ = fs
            while title_text.get_window_extent(renderer).width > room and size_ > 4.0:
                size_ -= 0.5
                title_text.set_fontsize(size_)
    if narrow:
        bar = fig.colorbar(
            ScalarMappable(norm=norm, cmap=RESOURCE_CMAP),
            ax=grid.ravel().tolist(),
            orientation="horizontal",
            location="bottom",
            shrink=0.6,
            pad=0.02,
            aspect=30,
            fraction=0.05,
        )
    else:
        bar = fig.colorbar(
            ScalarMappable(norm=norm, cmap=RESOURCE_CMAP), ax=grid.ravel().tolist(), shrink=0.8, pad=0.02, aspect=25
        )
    bar.set_label("R (resource)")
    if V_max > 0:
        keys = [V_max, V_max / 2, V_max / 10]
        handles = [
            Line2D(
                [],
                [],
                color="#5b4a2f",
                lw=lw0 + (lw1 - lw0) * v / V_max,
                label=f"{v:.2g}" if narrow else f"V = {v:.3g}",
            )
            for v in keys
        ]
        fig.legend(
            handles=handles,
            loc="outside lower center",
            ncols=3,
            frameon=False,
            handlelength=1.6 if narrow else 2.0,
            columnspacing=1.0 if narrow else 2.0,
            title="arrow width: V (one scale)" if narrow else "arrow width follows V (one scale for all panels)",
        )
    since = "" if is_run_time(start) else f" (t since {clock_text(start)})"
    default = f"Growth{since}" if narrow else f"Growth of the structure{since}: colour R, width V, ★ suggested leaf"
    sup = fig.suptitle(title or default)
    # fix the layout, then place the labels where they touch nothing else
    fig.draw_without_rendering()
    fig.set_layout_engine("none")
    renderer = _renderer(fig)
    titles = [a.title.get_window_extent(renderer) for a in axes] + [sup.get_window_extent(renderer)]
    for ax, (_, plant) in zip(axes, plants):
        place_labels(fig, ax, plant, marker_pt, avoid=titles)
    return fig


def _overlaps(a: Any, b: Any, pad: float = 3.0) -> bool:
    return not (a.x1 + pad <= b.x0 or b.x1 + pad <= a.x0 or a.y1 + pad <= b.y0 or b.y1 + pad <= a.y0)


def _renderer(fig: Figure) -> RendererAgg:
    """The renderer of a figure's canvas, for text extents (the figures here draw on Agg)."""
    canvas = fig.canvas
    if not isinstance(canvas, FigureCanvasAgg):
        canvas = FigureCanvasAgg(fig)
    return canvas.get_renderer()


def place_labels(fig: Figure, ax: Any, plant: Any, marker_pt: float, avoid: Sequence[Any] = ()) -> list[Any]:
    """Label a panel's modules and leaves so that no two labels touch, nor a label a node or
    an arrow.

    Labels are placed in order of importance — the roots (module ids, bold), the suggested
    leaf, the free leaves, then the other leaves — each at the first of a few positions
    around its node where it keeps a small gap to every label placed before, touches no node
    and no arrow (vessels and plugs) and stays inside the panel; a leaf label that does not
    fit in full is tried as its leaf number (``1``, ``2``), and one that fits nowhere is left
    out. ``avoid`` are further boxes (display pixels) no label may touch: the panels' titles.
    Returns the labels drawn.
    """
    renderer = _renderer(fig)
    fs = _fs()
    to_px = fig.dpi / 72.0
    axbox = ax.get_window_extent(renderer)
    trans = ax.transData
    obstacles = []
    r = marker_pt * to_px * 0.6
    pos = {}
    for nd in plant.nodes:
        x, y = trans.transform((nd.x, nd.z))
        pos[nd.id] = (x, y)
        obstacles.append(matplotlib.transforms.Bbox([[x - r, y - r], [x + r, y + r]]))
    arrows = [MplPath([pos[e.source], pos[e.target]]) for e in plant.edges if e.source in pos and e.target in pos]
    order = sorted(plant.nodes, key=lambda nd: 0 if nd.kind == "root" else 1 if nd.suggested else 2 if nd.free else 3)
    placed: list[Any] = list(avoid)
    texts = []
    gap = marker_pt * 0.75 + 1.0
    diag = gap * 0.8
    pad = 1.5 * to_px  # the least gap between two labels (1.5 pt)
    for nd in order:
        if nd.kind == "root":
            bold = dict(fontweight="bold")
            spots = [
                ((gap, 0), "left", "center"),
                ((-gap, 0), "right", "center"),
                ((0, -gap), "center", "top"),
                ((0, gap), "center", "bottom"),
                ((diag, -diag), "left", "top"),
                ((-diag, -diag), "right", "top"),
            ]
            # every module is named: where no spot clears the arrows, one clear of labels and nodes
            tries = [(nd.module, bold, s, True) for s in spots] + [(nd.module, bold, s, False) for s in spots]
        else:
            kw = dict(color="#8a6d00" if nd.suggested else "#222222")
            out = -1 if nd.leaf == 1 else 1  # leaf 1 is the left arm
            outward = [
                ((0, gap), "center", "bottom"),
                ((out * gap, 0), "right" if out < 0 else "left", "center"),
                ((out * diag, diag), "right" if out < 0 else "left", "bottom"),
            ]
            inward = [
                ((-out * gap, 0), "left" if out < 0 else "right", "center"),
                ((-out * diag, diag), "left" if out < 0 else "right", "bottom"),
                ((0, -gap), "center", "top"),
            ]
            # the full name away from the module, else the leaf number there, else towards it
            tries = [
                *((nd.id, kw, s, True) for s in outward),
                *((str(nd.leaf), kw, s, True) for s in outward),
                *((nd.id, kw, s, True) for s in inward),
                *((str(nd.leaf), kw, s, True) for s in inward),
            ]
        for text, kw, ((dx, dy), ha, va), clear_of_arrows in tries:
            t = ax.annotate(
                text,
                (nd.x, nd.z),
                xytext=(dx, dy),
                textcoords="offset points",
                ha=ha,
                va=va,
                fontsize=fs * (1.0 if nd.kind == "root" else 0.85),
                zorder=4,
                **kw,
            )
            t.set_in_layout(False)
            bb = t.get_window_extent(renderer)
            inside = bb.x0 >= axbox.x0 - 2 and bb.x1 <= axbox.x1 + 2 and bb.y0 >= axbox.y0 - 2 and bb.y1 <= axbox.y1 + 2
            if (
                inside
                and not any(_overlaps(bb, o, pad) for o in placed)
                and not any(_overlaps(bb, o, 0.0) for o in obstacles)
                and not (clear_of_arrows and any(a.intersects_bbox(bb, filled=False) for a in arrows))
            ):
                placed.append(bb)
                t.set_gid(f"label:{nd.id}")
                texts.append(t)
                break
            t.remove()
    return texts


def save_figure(fig: Figure, path: str | os.PathLike[str], style: FigureStyle | None = None) -> Path:
    """Save as PNG, SVG or PDF, chosen by the file's suffix; SVG keeps text as text.

    Raises:
        ConfigError: the suffix is not one of .png, .svg, .pdf, or the file (or its folder)
            cannot be written.
    """
    import io

    from ..files import check_output, write_output

    p = Path(path)
    check_output(path, key="-o")  # before anything: a FIFO, a device, a folder, a dangling link
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ConfigError(f"unknown figure format {p.suffix!r}; use .png, .svg or .pdf", source=str(p))
    style = style or FigureStyle()
    buf = io.BytesIO()
    with style.context():
        fig.savefig(buf, format=fmt, dpi=style.dpi)
    write_output(p, buf.getvalue(), key="-o")
    return p
