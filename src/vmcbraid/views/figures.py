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
from typing import Any

import matplotlib
import matplotlib.style as mstyle
import matplotlib.transforms
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrowPatch

from ..files import read_text
from ..model.errors import ConfigError
from ..telemetry.schema import IterationRecord
from .logs import Log, with_breaks
from .plant import RESOURCE_SCALE, build_plant
from .replay import RecordedStation
from .slots import Slot, load_slots, parse_slots
from .timefmt import axis_label, axis_origin, clock_text, is_run_time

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
        rc: dict[str, object] = {"svg.fonttype": "none", "pdf.fonttype": 42}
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
    return slots_from_summary(doc)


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
    positive = [v for r in records for v in r.V if v > 0]
    if positive and max(positive) / min(positive) > 20:
        axes[1].set_yscale("log")
        axes[1].set_ylabel("V (vessel, log)")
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


def snapshot_times(log: Log, count: int = 4) -> list[float]:
    """``count`` station snapshot times spread over the log (at 1/count, 2/count, ... of it,
    the last at its end: the first moments are a transient), seconds since :attr:`Log.run_start`."""
    times = sorted({e.station_time for e in log.entries})
    t0 = log.run_start
    if count <= 1 or len(times) == 1:
        return [times[-1] - t0]
    picks = [times[round(k * (len(times) - 1) / count)] for k in range(1, count + 1)]
    return sorted({p - t0 for p in picks})


def _t_text(T: float, origin: float, short: bool = False) -> str:
    if is_run_time(origin):
        return f"t = {clock_text(T)}" if short else f"t = {clock_text(T)} ({T:g} s)"
    return f"t = {T:g} s"


MIN_PANEL = 1.2
"""Narrowest panel of the growth figure (inches); more snapshots wrap into rows."""


VESSEL_LW = (0.6, 5.0)
"""Line widths (points) of a vessel with V = 0 and with the figure's largest V."""


def growth_figure(
    log: Log, at: Sequence[float] | None = None, title: str | None = None, style: FigureStyle | None = None
) -> Figure:
    """The growth figure: the structure at each snapshot time.

    Args:
        log: a station log (or recording) — it knows which leaf each module is plugged into.
        at: snapshot times in seconds since :attr:`Log.run_start` (the run's start for a twin
            run; default: 4 spread over the log).
        title: figure title.
        style: size, dpi, fonts, style sheet (default two columns wide).

    Returns:
        A figure with one axis per snapshot: vessels as arrows whose width follows V on one
        scale for every panel (a key shows it), nodes coloured by R, modules and leaves
        labelled where their labels fit without touching another (:func:`place_labels`), the
        suggested leaf starred and named in the panel's title; one colour bar.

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
    times = list(at) if at else snapshot_times(log)
    for T in times:
        if not first - 1e-9 <= T <= last + 1e-9:
            since = "the run's start" if is_run_time(start) else f"its first record ({clock_text(start)})"
            raise ConfigError(
                f"snapshot time {T:g} s is outside the log: its station rows span {first:g} to {last:g} s since {since}",
                source=log.path,
            )
    plants = []
    for T in times:
        station.seek(start + T)
        plants.append((T, build_plant(station.snapshot())))
    n = len(plants)
    V_max = max((e.V for _, p in plants for e in p.edges if e.kind == "vessel" and e.V is not None), default=0.0)
    fs = _fs()
    xs = [nd.x for _, plant in plants for nd in plant.nodes]
    zs = [nd.z for _, plant in plants for nd in plant.nodes]
    span_x, span_z = max(xs) - min(xs) + 1.4, max(zs) - min(zs) + 0.9
    width = style.width if style.width is not None else WIDTH_PRESETS["2col"]
    narrow = width < 5.0
    # panels at least MIN_PANEL wide: more snapshots than fit side by side wrap into rows
    cols = max(1, min(n, int((width - 0.7) // MIN_PANEL)))
    rows = -(-n // cols)
    panel_w = (width - 0.7) / cols
    panel_h = panel_w * span_z / span_x
    height = (
        style.height
        if style.height is not None
        else min(10.0, max(2.4, rows * (panel_h + 0.45 * fs / 8) + 0.9 * fs / 8 + 0.5))
    )
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)  # text extents for placing the labels
    grid = fig.subplots(rows, cols, squeeze=False)
    axes = [grid[i // cols][i % cols] for i in range(n)]
    for extra in range(n, rows * cols):
        grid[extra // cols][extra % cols].set_visible(False)
    norm = Normalize(0.0, 1.0)
    lw0, lw1 = VESSEL_LW
    # nodes as large as the drawing's scale allows (points per layout unit of a panel)
    per_unit = 72.0 * min(panel_w / span_x, max(panel_h, 0.5) / span_z)
    marker_pt = max(2.5, min(0.9 * fs, 0.3 * per_unit))
    lw1 = max(1.5, min(lw1, 0.3 * per_unit))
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
        ax.set_ylim(min(zs) - 0.4, max(zs) + 0.5)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        for side in ax.spines.values():
            side.set_visible(False)
        sug = plant.suggestion
        mods = f"{len(plant.modules)} module{'s' if len(plant.modules) != 1 else ''}"
        sub = f"{_t_text(T, start, short=narrow)}" + "\n" + mods
        if sug:
            sub += ("\n" if narrow else ", ") + f"★ {sug.port} {100 * sug.share:.0f}%"
        ax.set_title(sub)
    bar = fig.colorbar(
        ScalarMappable(norm=norm, cmap=RESOURCE_CMAP), ax=grid.ravel().tolist(), shrink=0.8, pad=0.02, aspect=25
    )
    bar.set_label("R (resource)")
    if V_max > 0:
        keys = [V_max, V_max / 2, V_max / 10]
        handles = [
            Line2D([], [], color="#5b4a2f", lw=lw0 + (lw1 - lw0) * v / V_max, label=f"V = {v:.3g}") for v in keys
        ]
        fig.legend(
            handles=handles,
            loc="outside lower center",
            ncols=3,
            frameon=False,
            title="arrow width: V (one scale)" if narrow else "arrow width follows V (one scale for all panels)",
        )
    since = "" if is_run_time(start) else f" (t since {clock_text(start)})"
    default = f"Growth{since}" if narrow else f"Growth of the structure{since}: colour R, width V, ★ suggested leaf"
    fig.suptitle(title or default)
    # fix the layout, then place the labels where they touch nothing else
    fig.draw_without_rendering()
    fig.set_layout_engine("none")
    for ax, (_, plant) in zip(axes, plants):
        place_labels(fig, ax, plant, marker_pt)
    return fig


def _overlaps(a: Any, b: Any, pad: float = 3.0) -> bool:
    return not (a.x1 + pad <= b.x0 or b.x1 + pad <= a.x0 or a.y1 + pad <= b.y0 or b.y1 + pad <= a.y0)


def place_labels(fig: Figure, ax: Any, plant: Any, marker_pt: float) -> list[Any]:
    """Label a panel's modules and leaves so that no two labels touch, nor a label a node.

    Labels are placed in order of importance — the roots (module ids, bold), the suggested
    leaf, the free leaves, then the other leaves — each at the first of a few positions
    around its node where it touches no label placed before, no node and stays inside the
    panel; a leaf label that does not fit in full is tried as its leaf number (``1``,
    ``2``), and one that fits nowhere is left out. Returns the labels drawn.
    """
    renderer = fig.canvas.get_renderer()
    fs = _fs()
    to_px = fig.dpi / 72.0
    axbox = ax.get_window_extent(renderer)
    trans = ax.transData
    obstacles = []
    r = marker_pt * to_px * 0.6
    for nd in plant.nodes:
        x, y = trans.transform((nd.x, nd.z))
        obstacles.append(matplotlib.transforms.Bbox([[x - r, y - r], [x + r, y + r]]))
    order = sorted(plant.nodes, key=lambda nd: 0 if nd.kind == "root" else 1 if nd.suggested else 2 if nd.free else 3)
    placed: list[Any] = []
    texts = []
    gap = marker_pt * 0.75 + 1.0
    for nd in order:
        if nd.kind == "root":
            candidates = [(nd.module, dict(fontweight="bold"))]
            spots = [
                ((gap, 0), "left", "center"),
                ((-gap, 0), "right", "center"),
                ((0, -gap), "center", "top"),
                ((0, gap), "center", "bottom"),
            ]
        else:
            colour = "#8a6d00" if nd.suggested else "#222222"
            candidates = [(nd.id, dict(color=colour)), (str(nd.leaf), dict(color=colour))]
            spots = [
                ((0, gap), "center", "bottom"),
                (((-1 if nd.leaf == 1 else 1) * gap, 0), "right" if nd.leaf == 1 else "left", "center"),
                (((1 if nd.leaf == 1 else -1) * gap, 0), "left" if nd.leaf == 1 else "right", "center"),
                ((0, -gap), "center", "top"),
            ]
        done = False
        for text, kw in candidates:
            for (dx, dy), ha, va in spots:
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
                inside = (
                    bb.x0 >= axbox.x0 - 2 and bb.x1 <= axbox.x1 + 2 and bb.y0 >= axbox.y0 - 2 and bb.y1 <= axbox.y1 + 2
                )
                if (
                    inside
                    and not any(_overlaps(bb, o) for o in placed)
                    and not any(_overlaps(bb, o, 0.0) for o in obstacles)
                ):
                    placed.append(bb)
                    t.set_gid(f"label:{nd.id}")
                    texts.append(t)
                    done = True
                    break
                t.remove()
            if done:
                break
    return texts


def save_figure(fig: Figure, path: str | os.PathLike[str], style: FigureStyle | None = None) -> Path:
    """Save as PNG, SVG or PDF, chosen by the file's suffix; SVG keeps text as text.

    Raises:
        ConfigError: the suffix is not one of .png, .svg, .pdf, or the file (or its folder)
            cannot be written.
    """
    p = Path(path)
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ConfigError(f"unknown figure format {p.suffix!r}; use .png, .svg or .pdf", source=str(p))
    style = style or FigureStyle()
    try:
        if str(p.parent):
            p.parent.mkdir(parents=True, exist_ok=True)
        with style.context():
            fig.savefig(p, format=fmt, dpi=style.dpi)
    except OSError as exc:
        raise ConfigError(f"cannot write the figure: {exc.strerror or exc}", source=str(p)) from None
    return p
