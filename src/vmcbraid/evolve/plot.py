"""The evolution figure: fitness over the generations and the searched parameters' traces."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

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


def read_history(out_dir: str | os.PathLike[str]) -> Any:
    """``DIR/history.csv`` as a pandas DataFrame (ConfigError when missing or malformed)."""
    # pandas (an optional extra, slow to import) only when a table is read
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


def evolution_figure(out_dir: str | os.PathLike[str], title: str | None = None, style: Any = None) -> Any:
    """The evolution figure of an ``evolve run`` folder.

    Top: best, median and best-so-far fitness per generation, the start genome's fitness as
    a dashed line; the legend beside the axes (under them in one column), outside the data.
    Then, when the run has a report, each reported genome in the training and held-out rooms.
    Below: each searched parameter of each generation's best and of the best so far, within
    its search bounds, with the paper genome's value as a dotted reference line; the lowest
    row's x axes say "generation"; one legend for them under the panels.

    Args:
        out_dir: the ``--out`` folder of ``vmcbraid evolve run`` (its ``history.csv``, and its
            ``summary.json`` for the bounds, the start genome, the objective and the report).
        title: figure title (default: the config's name and its fitness formula).
        style: a :class:`~vmcbraid.views.figures.FigureStyle` (size, dpi, fonts, style sheet;
            default two columns wide).
    """
    # matplotlib (an optional extra, slow to import) only when a figure is drawn
    from ..views.figures import FigureStyle

    style = style or FigureStyle()
    with style.context():
        return _evolution_figure(out_dir, title, style)


def _evolution_figure(out_dir: str | os.PathLike[str], title: str | None, style: Any) -> Any:
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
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
    rep = info.get("report") or {}
    has_rep = bool(rep.get("training") or rep.get("heldout"))
    legend_h = 0.45 * fs / 8 if narrow else 0.0  # the fitness legend's own row, under its axes
    report_h = (1.9 if narrow else 1.6) * fs / 8 if has_rep else 0.0
    size = style.size(
        width, lambda w: 2.3 * fs / 8 + 0.4 + legend_h + report_h + rows * (w / cols) * 0.62 + 0.5 * fs / 8
    )
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    ratios = [2.0] + ([0.5] if narrow else []) + ([1.8] if has_rep else []) + [1.0] * rows
    grid = fig.add_gridspec(len(ratios), cols, height_ratios=ratios)
    ax = fig.add_subplot(grid[0, :])
    g = df["generation"].to_numpy()

    def finite(col: str) -> Any:
        v = df[col].to_numpy(dtype=float)
        return np.where(np.isfinite(v), v, np.nan)

    ax.plot(g, finite("best_so_far"), color="C3", lw=2.0, label="best so far")
    ax.plot(g, finite("best_fitness"), color="C0", marker="o", ms=3, lw=1.0, label="generation's best")
    ax.plot(g, finite("median_fitness"), color="C0", ls=":", lw=1.0, label="generation's median")
    start_info = info.get("start") or {}
    if start_info.get("fitness") is not None:
        name = start_info.get("genome", "start")
        ax.axhline(start_info["fitness"], color="0.4", ls="--", lw=1.0, label=f"start genome ({name})")
    weights = info.get("weights") or {}
    what = formula(weights) if weights else "fitness"
    ax.set_ylabel(f"fitness{_unit(weights)}" + ("" if narrow else " (higher is better)"))
    ax.set_xlabel("generation")
    ax.set_title(title or f"{info.get('name', Path(out_dir).name)}: fitness = {what}", loc="left")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    row = 1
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
        row = 2
    else:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, borderaxespad=0.0)
    # the parameters of the best so far: those of the generation where it was found
    bsf = df["best_so_far"].to_numpy(dtype=float)
    prev = np.concatenate([[-np.inf], bsf[:-1]])
    improved = (bsf > prev) & (df["best_fitness"].to_numpy(dtype=float) >= bsf)
    found = np.maximum.accumulate(np.where(improved, np.arange(len(df)), -1))
    held = _incumbents(Path(out_dir), df, info)  # rooms drawn per generation: the best so far as judged again
    if has_rep:
        _report_panel(fig.add_subplot(grid[row, :]), rep, weights, info.get("rooms") or {}, narrow=narrow)
        row += 1
    paper = Genome.PAPER.to_dict()
    for i, k in enumerate(searched):
        a = fig.add_subplot(grid[row + i // cols, i % cols])
        v = df[k].to_numpy(dtype=float)
        a.plot(g, v, color="C2", lw=1.0, alpha=0.7)
        best = held[k] if held is not None else np.where(found >= 0, v[np.maximum(found, 0)], np.nan)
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


def _incumbents(out_dir: Path, df: Any, info: dict[str, Any]) -> dict[str, Any] | None:
    """With rooms drawn per generation the best so far is judged again in each generation's
    rooms (``index`` -1 in evaluations.csv): after generation g it is the genome judged again
    in generation g + 1, after the last the run's best. None when there are no such rows."""
    # numpy and pandas (the evolve extra) only when a figure is drawn
    import numpy as np
    import pandas as pd

    p = out_dir / "evaluations.csv"
    best = (info.get("best") or {}).get("genome")
    if not p.is_file() or not best:
        return None
    ev = pd.read_csv(p)
    again = ev[ev["index"] == -1].set_index("generation")
    if again.empty:
        return None
    out = {}
    gens = df["generation"].to_numpy()
    for k in df.columns:
        if k not in best:
            continue
        vals = []
        for gen in gens:
            if gen + 1 in again.index and k in again.columns:
                vals.append(float(again.loc[gen + 1, k]))
            elif gen == gens.max():
                vals.append(float(best[k]))
            else:
                vals.append(np.nan)
        out[k] = np.asarray(vals)
    return out


def _unit(weights: dict[str, float]) -> str:
    """The fitness's unit when every weighted objective has the same one (``, m``)."""
    units = {OBJECTIVES[k].unit for k in weights if k in OBJECTIVES}
    return f", {units.pop()}" if len(units) == 1 else ""


def _report_panel(
    ax: Any, rep: dict[str, Any], weights: dict[str, float], rooms: dict[str, Any], narrow: bool = False
) -> None:
    """Each genome of the report in the training and the held-out rooms: one dot per room
    and a bar from the lowest to the highest, the aggregate as a diamond. With one objective
    its own value is shown (in its unit, with its direction); otherwise the fitness."""
    # numpy and pandas (the evolve extra) only when a figure is drawn
    import numpy as np

    from .objectives import quantity

    single = next(iter(weights)) if len(weights) == 1 else None
    labels, pos = [], 0
    sets = (("training", "training rooms", "C0"), ("heldout", "held-out rooms\n(never searched)", "C1"))
    for g in rep.get("genomes") or []:
        for which, label, colour in sets:
            r = (rep.get(which) or {}).get(g)
            n_rooms = len((rep.get("rooms") or {}).get(which) or [])
            if not r or r.get("fitness") is None:
                continue
            vals = np.asarray(r["objectives_per_room"][single] if single else r["per_room"], dtype=float)
            jitter = np.linspace(-0.15, 0.15, len(vals)) if len(vals) > 1 else np.zeros(1)
            ax.scatter(pos + jitter, vals, s=14, color=colour, alpha=0.7, zorder=3)
            ax.plot([pos, pos], [vals.min(), vals.max()], color=colour, lw=1.0)
            if single is not None:
                ax.scatter([pos], [float(np.mean(vals))], marker="_", s=300, color="k", zorder=4)
            else:
                ax.scatter([pos], [r["fitness"]], marker="D", s=24, color="k", zorder=4)
            labels.append(f"{g}:{chr(10) if narrow else ' '}{n_rooms} {label}")
            pos += 1
    ax.set_xticks(range(len(labels)), labels, fontsize=7 if not narrow else 5.5)
    how = rooms.get("aggregate", "mean")
    if single is not None:
        ax.set_ylabel(f"{single} ({OBJECTIVES[single].unit})", fontsize=8)
        head = f"{quantity(single)}: a dot per room, a bar the mean"
    else:
        ax.set_ylabel("fitness (higher is better)", fontsize=8)
        head = f"fitness per room, higher is better (diamond: the {how} over the rooms)"
    if narrow:  # one column: the title in lines that fit it
        import textwrap

        head = "\n".join(textwrap.wrap(head, 48))
    ax.set_title(head, loc="left", fontsize=9 if not narrow else 7)
    ax.tick_params(axis="y", labelsize=7)
    ax.grid(alpha=0.3, axis="y")


def _read_summary(path: Path, kind: str, command: str) -> dict[str, Any]:
    """A search's summary.json through the one reader, checked to be ``command``'s."""
    if not path.is_file():
        raise ConfigError(
            f"no summary.json here; expected the --out folder of `vmcbraid evolve {command}`", source=str(path.parent)
        )
    return dict(read_json(read_text(path), str(path), kind, (1,)).data)


def map_figure(out_dir: str | os.PathLike[str], title: str | None = None) -> Any:
    """The quality-diversity map of ``vmcbraid evolve map``: each cell's elite coloured by its
    fitness (one objective: by that objective's value, in its unit), empty cells blank, the
    paper's genome marked where its plant falls."""
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg", force=False)
    # numpy and pandas (the evolve extra) only when a figure is drawn
    import matplotlib.pyplot as plt
    import numpy as np
    import pandas as pd

    d = Path(out_dir)
    info = _read_summary(d / "summary.json", "evolve-map-summary", "map")
    df = pd.read_csv(d / "archive.csv")
    desc = info["descriptors"]
    weights = info.get("weights") or {}
    single = next(iter(weights)) if len(weights) == 1 else None
    sign = -1.0 if single is not None and not OBJECTIVES[single].higher_is_better else 1.0
    w = weights.get(single, 1.0) if single else 1.0

    def shown(fit: Any) -> Any:  # the fitness as the objective's own value (one objective)
        return fit / (w * sign) if single else fit

    from .objectives import quantity

    label = f"{quantity(single)}" if single else f"fitness = {formula(weights)} (higher is better)"
    cmap = "viridis_r" if single and sign < 0 else "viridis"
    fig, ax = plt.subplots(figsize=(7.5, 5.6), layout="constrained")
    paper = info.get("paper") or {}
    if len(desc) == 2:
        a, b = desc
        grid = np.full((b["cells"], a["cells"]), np.nan)
        for _, row in df.iterrows():
            grid[int(row[f"{b['name']}_cell"]), int(row[f"{a['name']}_cell"])] = shown(row["fitness"])
        im = ax.imshow(
            grid,
            origin="lower",
            aspect="auto",
            cmap=cmap,
            extent=(a["range"][0], a["range"][1], b["range"][0], b["range"][1]),
            interpolation="nearest",
        )
        fig.colorbar(im, ax=ax, label=label if len(label) < 60 else label.replace(" (", "\n("))
        ax.set_xlabel(f"{a['name']}: {a['description']} ({a['unit']})")
        ax.set_ylabel(f"{b['name']}: {b['description']} ({b['unit']})")
        if paper.get("measures"):
            px, py = paper["measures"]
            ax.plot([px], [py], marker="*", ms=16, color="red", mec="white", ls="", label="paper genome")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xticks(np.linspace(a["range"][0], a["range"][1], a["cells"] + 1), minor=True)
        ax.set_yticks(np.linspace(b["range"][0], b["range"][1], b["cells"] + 1), minor=True)
        ax.grid(which="minor", color="w", lw=0.4, alpha=0.6)
    else:
        (a,) = desc
        edges = np.linspace(a["range"][0], a["range"][1], a["cells"] + 1)
        vals = np.full(a["cells"], np.nan)
        for _, row in df.iterrows():
            vals[int(row[f"{a['name']}_cell"])] = shown(row["fitness"])
        ax.bar(edges[:-1], np.nan_to_num(vals), width=np.diff(edges), align="edge", color="C0", edgecolor="w")
        ax.set_xlabel(f"{a['name']}: {a['description']} ({a['unit']})")
        ax.set_ylabel(label)
        if paper.get("measures") and paper.get("fitness") is not None:
            ax.plot([paper["measures"][0]], [shown(paper["fitness"])], "r*", ms=14, label="paper genome")
            ax.legend(fontsize=8)
    ax.set_title(
        title
        or f"{info.get('name', d.name)}: the best genome per cell ({info['filled']} of {info['cells']} cells, "
        f"{info['algorithm']}, {info['evaluations']} evaluations)",
        loc="left",
        fontsize=10,
    )
    return fig


def front_figure(out_dir: str | os.PathLike[str], title: str | None = None) -> Any:
    """The Pareto front of ``vmcbraid evolve front``: every genome evaluated (grey), the front
    (the genomes no other beats on every objective, numbered as in front.csv), the paper's
    genome (a red star); each axis an objective in its unit with its direction. Three
    objectives: the three pairs side by side."""
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg", force=False)
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib.pyplot as plt
    import pandas as pd

    from .objectives import quantity

    d = Path(out_dir)
    info = _read_summary(d / "summary.json", "evolve-front-summary", "front")
    names = [o["name"] for o in info["objectives"]]
    front = pd.read_csv(d / "front.csv")
    every = pd.read_csv(d / "evaluations.csv")
    pairs = [(0, 1)] if len(names) == 2 else [(0, 1), (0, 2), (1, 2)]
    fig, axes = plt.subplots(1, len(pairs), figsize=(6.4 * len(pairs), 5.2), layout="constrained", squeeze=False)
    paper = (info.get("paper") or {}).get("values")
    for ax, (i, j) in zip(axes[0], pairs):
        a, b = names[i], names[j]
        ax.scatter(every[a], every[b], s=8, color="0.75", label="every genome evaluated")
        fr = front.sort_values(a)
        ax.plot(fr[a], fr[b], "-o", color="C0", ms=5, lw=1.0, label=f"the front ({len(front)} genomes)")
        for _, row in fr.iterrows():
            ax.annotate(
                str(row["name"]).split("-")[-1], (row[a], row[b]), fontsize=6, xytext=(3, 3), textcoords="offset points"
            )
        if paper:
            ax.plot([paper[a]], [paper[b]], marker="*", ms=16, color="red", ls="", mec="white", label="paper genome")
        ax.set_xlabel(quantity(a), fontsize=8)
        ax.set_ylabel(quantity(b), fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    agg = info.get("aggregate", "mean")
    fig.suptitle(
        title
        or f"{info.get('name', d.name)}: Pareto front\nNSGA-II, {info['generation']} generations of "
        f"{info['population']}, {agg} over the training rooms",
        x=0.01,
        ha="left",
        fontsize=10,
    )
    return fig
