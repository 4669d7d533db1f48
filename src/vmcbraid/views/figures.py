"""The paper's figures from module or station logs: matplotlib, headless (no pyplot).

* :func:`module_figure` — the single-module figure: stacked time series of S, V, R,
  light and tilt for the module's two leaves, with labelled state slots.
* :func:`growth_figure` — the growth figure: one graph of the structure per snapshot time,
  V as arrow width, R as node colour on the paper's scale, labels by module.

Figures are built on :class:`matplotlib.figure.Figure` directly (the Agg family of
canvases; no display, no global pyplot state) and saved as PNG, SVG or PDF by
:func:`save_figure`. Times (axes, slots, snapshot times) are seconds since the log's
first record (:attr:`~vmcbraid.views.logs.Log.start_time`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import matplotlib
from matplotlib.colors import LinearSegmentedColormap, Normalize
from matplotlib.cm import ScalarMappable
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch

from ..model.errors import ConfigError
from .slots import Slot, load_slots, parse_slots, parse_slots_file  # noqa: F401  (re-exported)
from ..telemetry.schema import IterationRecord
from .logs import Log, with_breaks
from .plant import RESOURCE_SCALE, build_plant
from .replay import RecordedStation

FORMATS = ("png", "svg", "pdf")
from .slots import SLOTS_FORMAT_VERSION  # noqa: E402,F401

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


def module_records(log: Log, module: str | None = None) -> list[IterationRecord]:
    """The records of one module in a log, one per iteration, oldest first.

    Args:
        log: a module or station log.
        module: the module to take; may be omitted when the log holds only one.

    Raises:
        ConfigError: the module is not in the log, or the log holds several and none was chosen.
    """
    modules = log.modules
    if module is None:
        if len(modules) != 1:
            raise ConfigError(
                f"the log holds modules {', '.join(modules)}; choose one with --module", source=log.path
            )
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


def _utc(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def module_figure(
    records: Sequence[IterationRecord],
    slots: Sequence[Slot] = (),
    title: str | None = None,
    start_time: float | None = None,
) -> Figure:
    """The single-module figure: S, V, R, light and tilt of both leaves over time.

    Args:
        records: one module's records, oldest first.
        slots: state slots to shade and label (seconds since ``start_time``).
        title: figure title (default: the module id).
        start_time: time 0 of the axis (seconds since the epoch); default the first record's
            time. Pass :attr:`Log.start_time` so slots and times count from the log's start.

    Returns:
        A figure with five stacked axes sharing the time axis; a line breaks where records
        are missing (e.g. telemetry lost) rather than bridging the gap.
    """
    if not records:
        raise ConfigError("no records to plot")
    module = records[0].module
    t0 = records[0].time if start_time is None else start_time
    t, rows = with_breaks([r.time - t0 for r in records], records)
    nan = float("nan")
    fig = Figure(figsize=(8.0, 9.0), layout="constrained")
    axes = fig.subplots(len(PANELS), 1, sharex=True)
    for ax, (key, label) in zip(axes, PANELS):
        for i in range(2):
            port = f"{module}-{i + 1}"
            if key == "R":
                ys = [nan if r is None else r.R_out[i] for r in rows]
                name = f"R at leaf {i + 1} ({port})"
            else:
                ys = [nan if r is None else getattr(r, key)[i] for r in rows]
                name = f"leaf {i + 1} ({port})"
            ax.plot(t, ys, color=LEAF_COLOURS[i], lw=1.4, label=name)
        if key == "R":
            ax.plot(t, [nan if r is None else r.R for r in rows], color="#555555", lw=1.0, ls="--", label=f"{module} R")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7, ncols=3, frameon=False)
    axes[2].set_ylim(-0.03, 1.03)
    for ax in axes[3:]:
        ax.set_ylim(-0.03, 1.03)
    for j, s in enumerate(slots):
        for ax in axes:
            ax.axvspan(s.start, s.end, color="#f0e6c8" if j % 2 == 0 else "#d9e8f5", alpha=0.6, lw=0, zorder=0)
        axes[0].text(
            (s.start + s.end) / 2, 1.02, s.name, transform=axes[0].get_xaxis_transform(),
            ha="center", va="bottom", fontsize=9, fontweight="bold",
        )
    axes[-1].set_xlabel(f"time (s) since {_utc(t0)}")
    fig.suptitle(title or f"{module}: success, vessels, resource and sensors per leaf")
    return fig


def snapshot_times(log: Log, count: int = 4) -> list[float]:
    """``count`` station snapshot times spread over the log, seconds since :attr:`Log.start_time`."""
    times = sorted({e.station_time for e in log.entries})
    t0 = log.start_time
    if count <= 1 or len(times) == 1:
        return [times[-1] - t0]
    picks = [times[round(k * (len(times) - 1) / (count - 1))] for k in range(count)]
    return sorted({p - t0 for p in picks})


def growth_figure(log: Log, at: Sequence[float] | None = None, title: str | None = None) -> Figure:
    """The growth figure: the structure at each snapshot time.

    Args:
        log: a station log (or recording) — it knows which leaf each module is plugged into.
        at: snapshot times in seconds since the log's first record (default: 4 spread over it).
        title: figure title.

    Returns:
        A figure with one axis per snapshot: vessels as arrows whose width follows V,
        nodes coloured by R, module and leaf labels, the suggested leaf starred; one colour bar.

    Raises:
        ConfigError: the log has no connectivity (a module CSV) or a time lies outside it.
    """
    if log.kind == "module" or all(e.parents is None for e in log.entries):
        raise ConfigError(
            "the growth figure needs a station CSV (it says which leaf each module is plugged into); "
            "this is a module CSV",
            source=log.path,
        )
    station = RecordedStation(log.entries)
    start = log.start_time
    first, last = station.start_time - start, station.end_time - start
    times = list(at) if at else snapshot_times(log)
    for T in times:
        if not first - 1e-9 <= T <= last + 1e-9:
            raise ConfigError(
                f"snapshot time {T:g} s is outside the log: its station rows span {first:g} to {last:g} s "
                f"since its first record ({_utc(start)})",
                source=log.path,
            )
    plants = []
    for T in times:
        station.seek(start + T)
        plants.append((T, build_plant(station.snapshot())))
    n = len(plants)
    fig = Figure(figsize=(3.4 * n + 1.2, 5.2), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    norm = Normalize(0.0, 1.0)
    xs = [nd.x for _, plant in plants for nd in plant.nodes]
    zs = [nd.z for _, plant in plants for nd in plant.nodes]
    for ax, (T, plant) in zip(axes, plants):
        pos = {nd.id: (nd.x, nd.z) for nd in plant.nodes}
        for e in plant.edges:
            if e.kind == "vessel":
                arrow = FancyArrowPatch(
                    pos[e.source], pos[e.target], arrowstyle="-|>", mutation_scale=8 + e.width,
                    lw=0.55 * e.width, color="#5b4a2f", shrinkA=6, shrinkB=7, zorder=1,
                    alpha=0.45 if e.stale else 1.0,
                )
            else:
                arrow = FancyArrowPatch(
                    pos[e.source], pos[e.target], arrowstyle="-", lw=1.0,
                    color="#888888" if e.connected else "#cc0000", ls=":", shrinkA=6, shrinkB=6, zorder=1,
                )
            arrow.set_gid(f"{e.kind}:{e.id}")
            ax.add_patch(arrow)
        for nd in plant.nodes:
            colour = "#bbbbbb" if nd.R is None else RESOURCE_CMAP(norm(nd.R))
            ax.scatter(
                [nd.x], [nd.z], s=170 if nd.kind == "root" else 90, c=[colour],
                marker="s" if nd.kind == "root" else "o",
                edgecolors="#ffbf00" if nd.suggested else "#333333",
                linewidths=3.0 if nd.suggested else 0.8, zorder=3, alpha=0.5 if nd.stale else 1.0,
            )
            if nd.kind == "root":
                ax.annotate(nd.module, (nd.x, nd.z), xytext=(8, -2), textcoords="offset points",
                            ha="left", va="top", fontsize=8, fontweight="bold")
            else:
                ax.annotate(nd.label, (nd.x, nd.z), xytext=(0, 8), textcoords="offset points",
                            ha="center", va="bottom", fontsize=6.5,
                            color="#8a6d00" if nd.suggested else "#222222")
        ax.set_xlim(min(xs) - 0.7, max(xs) + 0.7)
        ax.set_ylim(min(zs) - 0.4, max(zs) + 0.5)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        for side in ax.spines.values():
            side.set_visible(False)
        sug = plant.suggestion
        sub = f"t = {T:g} s, {len(plant.modules)} module{'s' if len(plant.modules) != 1 else ''}"
        if sug:
            sub += f"\nsuggested {sug.port} ({100 * sug.share:.0f}%)"
        ax.set_title(sub, fontsize=9)
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=RESOURCE_CMAP), ax=list(axes), shrink=0.7, pad=0.02)
    bar.set_label("R (resource): dark red least, purple most")
    fig.suptitle(title or f"Growth; arrow width follows V; since {_utc(start)}")
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Save as PNG, SVG or PDF, chosen by the file's suffix; SVG keeps text as text.

    Raises:
        ConfigError: the suffix is not one of .png, .svg, .pdf, or the file (or its folder)
            cannot be written.
    """
    p = Path(path)
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ConfigError(f"unknown figure format {p.suffix!r}; use .png, .svg or .pdf", source=str(p))
    try:
        if str(p.parent):
            p.parent.mkdir(parents=True, exist_ok=True)
        with matplotlib.rc_context({"svg.fonttype": "none", "pdf.fonttype": 42}):
            fig.savefig(p, format=fmt, dpi=150)
    except OSError as exc:
        raise ConfigError(f"cannot write the figure: {exc.strerror or exc}", source=str(p)) from None
    return p

