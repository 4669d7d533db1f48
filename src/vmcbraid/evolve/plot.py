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


def evolution_figure(out_dir: str | os.PathLike[str], title: str | None = None) -> Any:
    """Top: best, median and best-so-far fitness per generation (the start genome's as a
    dashed line). Below: each searched parameter of each generation's best, within its
    search bounds."""
    # matplotlib (an optional extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # after the backend is chosen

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
    cols = 4
    rows = math.ceil(n / cols) if n else 0
    fig = plt.figure(figsize=(10, 3.6 + 2.0 * rows), layout="constrained")
    grid = fig.add_gridspec(1 + rows, cols, height_ratios=[2.2] + [1.0] * rows)
    ax = fig.add_subplot(grid[0, :])
    g = df["generation"].to_numpy()

    def finite(col: str) -> Any:
        v = df[col].to_numpy(dtype=float)
        return np.where(np.isfinite(v), v, np.nan)

    ax.plot(g, finite("best_so_far"), color="C3", lw=2.0, label="best so far")
    ax.plot(g, finite("best_fitness"), color="C0", marker="o", ms=3, lw=1.0, label="best of the generation")
    ax.plot(g, finite("median_fitness"), color="C0", ls=":", lw=1.0, label="median of the generation")
    start = (info.get("start") or {}).get("fitness")
    if start is not None:
        ax.axhline(
            start,
            color="0.4",
            ls="--",
            lw=1.0,
            label=f"start genome ({(info.get('start') or {}).get('genome', 'start')})",
        )
    weights = info.get("weights") or {}
    what = formula(weights) if weights else "fitness"
    ax.set_ylabel("fitness (higher is better)")
    ax.set_xlabel("generation")
    ax.set_title(title or f"{info.get('name', Path(out_dir).name)}: fitness = {what}", loc="left", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    # the parameters of the best so far: those of the generation where it was found
    bsf = df["best_so_far"].to_numpy(dtype=float)
    prev = np.concatenate([[-np.inf], bsf[:-1]])
    improved = (bsf > prev) & (df["best_fitness"].to_numpy(dtype=float) >= bsf)
    found = np.maximum.accumulate(np.where(improved, np.arange(len(df)), -1))
    for i, k in enumerate(searched):
        a = fig.add_subplot(grid[1 + i // cols, i % cols])
        v = df[k].to_numpy(dtype=float)
        a.plot(g, v, color="C2", lw=1.0, alpha=0.6, label="best of the generation")
        best = np.where(found >= 0, v[np.maximum(found, 0)], np.nan)
        a.step(g, best, where="post", color="C3", lw=1.5, label="best so far")
        if i == 0:
            a.legend(fontsize=6, loc="best")
        if k in bounds:
            a.set_ylim(*bounds[k])
        a.set_title(k, fontsize=9, loc="left")
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
    return fig
