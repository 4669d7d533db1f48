"""The evolution figure: fitness over the generations and the searched parameters' traces."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from ..files import read_text
from ..model import ConfigError, Genome
from ..model.reader import read_json
from .objectives import OBJECTIVES


def formula(weights: dict[str, float]) -> str:
    """The fitness as a formula, with the sign of each objective's score: ``−1·reach``."""
    parts = []
    for k, w in weights.items():
        sign = 1.0 if k not in OBJECTIVES or OBJECTIVES[k].higher_is_better else -1.0
        parts.append(f"{sign * w:g}·{k}")
    return " + ".join(parts).replace("+ -", "− ").replace("-", "−")


_GREEK = {
    "omega": r"\omega",
    "rho": r"\rho",
    "alpha": r"\alpha",
    "beta": r"\beta",
    "phi": r"\varphi",
    "lambda": r"\lambda",
}


def symbol(key: str) -> str:
    """A genome key as the paper writes it (mathtext): ``omega_lambda`` → ω_λ, ``beta`` → β."""
    parts = [_GREEK.get(p, p) for p in key.split("_")]
    if not all(p.startswith("\\") or len(p) == 1 for p in parts):
        return key
    return f"${parts[0]}_{{{parts[1]}}}$" if len(parts) == 2 else f"${parts[0]}$"


def read_history(out_dir: str | os.PathLike[str]) -> Any:
    """``DIR/history.csv`` as a pandas DataFrame (ConfigError when missing or malformed)."""
    import pandas as pd

    p = Path(out_dir) / "history.csv"
    if not p.is_file():
        raise ConfigError(
            "no history.csv here; expected the --out folder of `vmcbraid evolve run`", source=str(out_dir)
        )
    try:
        df = pd.read_csv(p)
    except Exception as exc:
        raise ConfigError(f"cannot read the history ({exc})", source=str(p)) from None
    missing = [c for c in ("generation", "best_fitness", "median_fitness", "best_so_far") if c not in df.columns]
    if missing:
        raise ConfigError(f"not an evolution history: no column {missing[0]!r}", source=str(p))
    return df


def evolution_figure(out_dir: str | os.PathLike[str], title: str | None = None, style: Any = None) -> Any:
    """The evolution figure of an ``evolve run`` folder.

    Top: best, median and best-so-far fitness per generation, the start genome's fitness as
    a dashed line; the legend beside the axes, outside the data. Below: each searched
    parameter of each generation's best and of the best so far, within its search bounds,
    with the paper genome's value as a dotted reference line; the bottom row's x axes say
    "generation"; one legend for them under the panels.

    Args:
        out_dir: the ``--out`` folder of ``vmcbraid evolve run`` (its ``history.csv``, and its
            ``summary.json`` for the bounds, the start genome and the objective).
        title: figure title (default: the config's name and its fitness formula).
        style: a :class:`~vmcbraid.views.figures.FigureStyle` (size, dpi, fonts, style sheet;
            default two columns wide).
    """
    from ..views.figures import FigureStyle

    style = style or FigureStyle()
    with style.context():
        return _evolution_figure(out_dir, title, style)


def _evolution_figure(out_dir: str | os.PathLike[str], title: str | None, style: Any) -> Any:
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    from ..views.figures import WIDTH_PRESETS, _fs

    df = read_history(out_dir)
    info: dict[str, Any] = {}
    sp = Path(out_dir) / "summary.json"
    if sp.is_file():
        try:
            info = dict(read_json(read_text(sp), str(sp)).data)
        except ConfigError:  # a summary that cannot be read: the figure goes without its bounds
            info = {}
    searched = [k for k in info.get("searched", Genome.KEYS) if k in df.columns]
    bounds = info.get("bounds", {})
    n = len(searched)
    fs = _fs()
    width = style.width if style.width is not None else WIDTH_PRESETS["2col"]
    narrow = width < 5.0
    cols = 4
    rows = math.ceil(n / cols) if n else 0
    legend_h = 0.45 * fs / 8 if narrow else 0.0  # the fitness legend's own row, under its axes
    size = style.size(width, lambda w: 2.3 * fs / 8 + 0.4 + legend_h + rows * (w / cols) * 0.62 + 0.5 * fs / 8)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    ratios = [2.0] + ([0.5] if narrow else []) + [1.0] * rows
    grid = fig.add_gridspec(len(ratios), cols, height_ratios=ratios)
    first_row = 2 if narrow else 1
    ax = fig.add_subplot(grid[0, :])
    g = df["generation"].to_numpy()

    def finite(col: str) -> Any:
        v = df[col].to_numpy(dtype=float)
        return np.where(np.isfinite(v), v, np.nan)

    ax.plot(g, finite("best_so_far"), color="C3", lw=2.0, label="best so far")
    ax.plot(g, finite("best_fitness"), color="C0", marker="o", ms=3, lw=1.0, label="generation's best")
    ax.plot(g, finite("median_fitness"), color="C0", ls=":", lw=1.0, label="generation's median")
    start_info = info.get("start") or {}
    start_name = str(start_info.get("genome", "start"))
    if start_info.get("fitness") is not None:
        ax.axhline(start_info["fitness"], color="0.4", ls="--", lw=1.0, label=f"start genome ({start_name})")
    weights = info.get("weights") or {}
    what = formula(weights) if weights else "fitness"
    ax.set_ylabel("fitness" if narrow else "fitness (higher is better)")
    ax.set_xlabel("generation")
    ax.set_title(title or f"{info.get('name', Path(out_dir).name)}: fitness = {what}", loc="left")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if narrow:  # in a row of its own under the axes: beside them it would take the panels' width
        holder = fig.add_subplot(grid[1, :])
        holder.axis("off")
        handles_top, labels_top = ax.get_legend_handles_labels()
        holder.legend(
            handles_top,
            labels_top,
            loc="center",
            ncols=2,
            frameon=False,
            borderaxespad=0.0,
            handlelength=1.5,
            columnspacing=1.0,
        )
    else:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, borderaxespad=0.0)
    # the parameters of the best so far: those of the generation where it was found
    bsf = df["best_so_far"].to_numpy(dtype=float)
    prev = np.concatenate([[-np.inf], bsf[:-1]])
    improved = (bsf > prev) & (df["best_fitness"].to_numpy(dtype=float) >= bsf)
    found = np.maximum.accumulate(np.where(improved, np.arange(len(df)), -1))
    paper = Genome.PAPER.to_dict()
    for i, k in enumerate(searched):
        a = fig.add_subplot(grid[first_row + i // cols, i % cols])
        v = df[k].to_numpy(dtype=float)
        a.plot(g, v, color="C2", lw=1.0, alpha=0.7)
        best = np.where(found >= 0, v[np.maximum(found, 0)], np.nan)
        a.step(g, best, where="post", color="C3", lw=1.5)
        if k in paper:
            a.axhline(paper[k], color="0.25", ls=":", lw=1.0, zorder=0)
        if k in bounds:
            a.set_ylim(*bounds[k])
        a.set_title(symbol(k), loc="left")
        a.grid(alpha=0.3)
        a.xaxis.set_major_locator(MaxNLocator(nbins=4, integer=True))
        if i + cols >= n and (not narrow or i % cols == 0):  # the lowest row (narrow: its first panel)
            a.set_xlabel("generation")
    if n:
        handles = [
            Line2D([], [], color="C2", lw=1.0, alpha=0.7, label="generation's best"),
            Line2D([], [], color="C3", lw=1.5, label="best so far"),
            Line2D([], [], color="0.25", ls=":", lw=1.0, label="the paper's genome"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncols=2 if narrow else 3, frameon=False)
    return fig
