"""The reality gap: how far two runs of one story differ (``vmcbraid twin compare``).

Two runs of one story — a recording and the twin's re-enactment of it, or two twins — are
compared by what a person growing the plant would see (docs/calibrate.md, "The reality gap",
defines each number; this module is that definition):

* **decisions** — at every moment a module was braided on (in either run; moments of both
  runs closer than :data:`SAME_MOMENT` are one), the leaf each run suggested just before
  (:data:`BEFORE` longest waits earlier: the free leaf with the highest R in its modules'
  latest records); ``agreement`` is the share of moments at which both suggested the same leaf.
  Beside it, the k-th growth of one run against the k-th of the other: the same leaf or not,
  and the time between them;
* **rank correlation** — every :data:`RANK_STEP` seconds, Spearman's correlation of the R of the
  free leaves both runs have; its mean over time;
* **shares per phase** — each phase (from one event of the story to the next) ends with each
  free leaf's share of the summed free-leaf R, averaged over its last :data:`SHARE_WINDOW`
  seconds (at most half the phase), side by side; their distance is the total-variation
  distance ``½ Σ |a − b|`` (0: the same shares, 1: no leaf in common);
* **RMS of R and V** per module — the root mean square difference of the module's R, and of its
  two vessels, sampled every second while both runs have the module, except for the
  :data:`BEFORE` longest waits after each event and growth (there the runs differ in when
  each module iterated next, not in what it did);
* **the gap score** ``G = ((1 − agreement) + mean share distance + (1 − mean rank correlation)/2) / 3``:
  0 when the two runs advise the same leaves with the same shares all along, 1 at the most
  apart. A story with no growth counts agreement 1; one with no two common free leaves counts
  correlation 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..files import read_text
from ..model import ConfigError
from ..model.advisor import natural_key, rank_free_leaves, suggestion
from ..model.reader import read_json
from .recording import SUMMARY_FILE, ModuleTrack, Recording
from .replay import Reenactment

SAME_MOMENT = 5.0
"""Growths of the two runs closer than this (seconds) are one moment."""
BEFORE = 2.0
"""The decision at a growth is the suggestion this many longest waits before the new module's first record."""
RANK_STEP = 10.0
"""Seconds between the samples of the rank correlation."""
SHARE_WINDOW = 120.0
"""Seconds at the end of each phase over which its shares are averaged (as docs/experiments.md does)."""
GAP_FORMAT = "vmcbraid.gap"
SMOOTH_SECONDS = 20.0
"""A trace of R is drawn as its mean over this many seconds (link noise moves it by hundredths every iteration)."""


@dataclass(slots=True)
class RunView:
    """What the gap needs of a run.

    Attributes:
        name: how the run is named in the output.
        tracks: per module, its records.
        growths: ``(time of its first record, module, leaf port)`` of each module braided on after the start.
        marks: ``(time, label)`` where the story's phases begin (events).
        end: the run's end (seconds).
    """

    name: str
    tracks: dict[str, ModuleTrack]
    growths: list[tuple[float, str, str]]
    marks: list[tuple[float, str]]
    end: float
    stale: float = field(default=0.0)

    def __post_init__(self) -> None:
        if not self.stale:
            d = np.concatenate([tr.intervals() for tr in self.tracks.values()] + [np.ones(1)])
            self.stale = 3.0 * float(np.percentile(d, 99)) + 1.0

    @property
    def longest_wait(self) -> float:
        return (self.stale - 1.0) / 3.0


def view_of_recording(rec: Recording, name: str | None = None) -> RunView:
    """A recording as the gap sees it (its phases from a twin's ``summary.json`` when the folder has one)."""
    starts = min(tr.first for tr in rec.modules.values())
    d = np.concatenate([tr.intervals() for tr in rec.modules.values()] + [np.ones(1)])
    at_start = 3.0 * float(np.percentile(d, 99))
    growths = []
    for m, tr in rec.modules.items():
        plugs = rec.plugs_of(m)
        if tr.first - starts > at_start and plugs:
            growths.append((tr.first, m, plugs[0].leaf))
    marks = _summary_marks(rec.folder / SUMMARY_FILE) if rec.folder is not None else None
    if marks is None:
        marks = [(0.0, "start")] + [(t, f"{m} on {p}") for t, m, p in sorted(growths)]
    return RunView(name or rec.source, rec.modules, sorted(growths), marks, rec.end)


def view_of_reenactment(run: Reenactment, name: str) -> RunView:
    """A re-enactment as the gap sees it."""
    return RunView(name, run.tracks, run.growths, run.marks or [(0.0, "start")], run.end)


def _summary_marks(path: Path) -> list[tuple[float, str]] | None:
    if not path.is_file():
        return None
    doc = read_json(read_text(path), str(path)).data
    if doc.get("format") != "vmcbraid.twin-summary" or not isinstance(doc.get("events"), list):
        raise ConfigError('expected a twin run summary (format "vmcbraid.twin-summary")', source=str(path))
    out = []
    for e in doc["events"]:
        if isinstance(e, dict) and isinstance(e.get("at"), (int, float)):
            out.append((float(e["at"]), str(e.get("label") or e.get("action") or "")))
    return out or None


def running_mean(t: np.ndarray, y: np.ndarray, seconds: float) -> np.ndarray:
    """The mean of ``y`` over the ``seconds`` around each time ``t`` (sorted)."""
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.searchsorted(t, t - seconds / 2, side="left")
    hi = np.searchsorted(t, t + seconds / 2, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


# --- sampling ------------------------------------------------------------------------------------


def _latest(tr: ModuleTrack, times: np.ndarray, stale: float) -> np.ndarray:
    """Per time, the index of ``tr``'s latest record then (-1: none, or older than ``stale``)."""
    i = np.searchsorted(tr.t, times, side="right") - 1
    ok = i >= 0
    ok[ok] &= times[ok] - tr.t[i[ok]] <= stale
    return np.where(ok, i, -1)


def free_leaf_R(view: RunView, times: np.ndarray) -> list[dict[str, float]]:
    """Per time, R at every free leaf of the modules reporting then."""
    out: list[dict[str, float]] = [{} for _ in times]
    for m, tr in view.tracks.items():
        idx = _latest(tr, times, view.stale)
        for k in np.flatnonzero(idx >= 0):
            i = idx[k]
            for leaf in range(2):
                if not tr.child_connected[i, leaf]:
                    out[k][f"{m}-{leaf + 1}"] = float(tr.R_out[i, leaf])
    return out


def _suggested(leaves: dict[str, float]) -> str | None:
    """The leaf the advice suggests (:func:`vmcbraid.model.advisor.suggestion`: the free leaf
    with the highest R, ties in natural order), or None with no free leaf."""
    best = suggestion(leaves)
    return None if best is None else best.port


def _shares(leaves: dict[str, float]) -> dict[str, float]:
    """Each free leaf's share of the summed free-leaf R (the advice's shares)."""
    return {r.port: r.share for r in rank_free_leaves(leaves)}


# --- the gap ----------------------------------------------------------------------------------------


@dataclass(slots=True)
class PhaseShares:
    """One phase of the story, both runs' shares at its end side by side."""

    label: str
    start: float
    end: float
    a: dict[str, float]
    b: dict[str, float]

    @property
    def distance(self) -> float:
        """Total-variation distance of the two share tables (0..1)."""
        keys = set(self.a) | set(self.b)
        return 0.5 * sum(abs(self.a.get(k, 0.0) - self.b.get(k, 0.0)) for k in keys)


@dataclass(slots=True)
class RealityGap:
    """The reality gap between runs ``a`` and ``b`` (see the module docstring)."""

    a: str
    b: str
    moments: list[tuple[float, str | None, str | None]]
    growths: list[tuple[int, float | None, float | None, str | None, str | None]]
    rank_correlation: float | None
    rank_samples: int
    phases: list[PhaseShares]
    rms: dict[str, dict[str, float]]

    @property
    def agreement(self) -> float:
        """Share of growth moments at which both runs suggested the same leaf (1 with none)."""
        if not self.moments:
            return 1.0
        return sum(1 for _, x, y in self.moments if x == y) / len(self.moments)

    @property
    def share_distance(self) -> float:
        """Mean total-variation distance of the phases' shares."""
        return float(np.mean([p.distance for p in self.phases])) if self.phases else 0.0

    @property
    def score(self) -> float:
        """The gap score ``G`` (0..1; see the module docstring)."""
        rho = 1.0 if self.rank_correlation is None else self.rank_correlation
        return ((1.0 - self.agreement) + self.share_distance + (1.0 - rho) / 2.0) / 3.0

    def to_json(self) -> dict[str, Any]:
        return {
            "format": GAP_FORMAT,
            "version": 1,
            "a": self.a,
            "b": self.b,
            "score": self.score,
            "decisions": {
                "agreement": self.agreement,
                "moments": [{"time": t, "a": x, "b": y} for t, x, y in self.moments],
                "growths": [
                    {
                        "k": k,
                        "a_time": ta,
                        "b_time": tb,
                        "a": pa,
                        "b": pb,
                        "same": pa == pb and pa is not None,
                        "seconds_apart": None if ta is None or tb is None else abs(ta - tb),
                    }
                    for k, ta, tb, pa, pb in self.growths
                ],
            },
            "rank_correlation": {
                "mean": self.rank_correlation,
                "samples": self.rank_samples,
                "every_seconds": RANK_STEP,
            },
            "phases": [
                {"label": p.label, "start": p.start, "end": p.end, "a": p.a, "b": p.b, "distance": p.distance}
                for p in self.phases
            ],
            "share_distance": self.share_distance,
            "rms": self.rms,
        }


def reality_gap(a: RunView, b: RunView) -> RealityGap:
    """The reality gap between two runs of one story (see the module docstring)."""
    # decisions at the moments a module was braided on
    before = BEFORE * max(a.longest_wait, b.longest_wait)
    times: list[float] = []
    for t, _, _ in sorted(a.growths + b.growths):
        if not times or t - times[-1] > SAME_MOMENT:
            times.append(t)
    moments = []
    if times:
        at = np.array(times) - before
        sa, sb = free_leaf_R(a, at), free_leaf_R(b, at)
        moments = [(float(t), _suggested(x), _suggested(y)) for t, x, y in zip(times, sa, sb)]
    growths = []
    for k in range(max(len(a.growths), len(b.growths))):
        ga = a.growths[k] if k < len(a.growths) else None
        gb = b.growths[k] if k < len(b.growths) else None
        growths.append(
            (k + 1, ga[0] if ga else None, gb[0] if gb else None, ga[2] if ga else None, gb[2] if gb else None)
        )
    # rank correlation over time
    start = max(min(tr.first for tr in a.tracks.values()), min(tr.first for tr in b.tracks.values()))
    end = min(a.end, b.end)
    grid = np.arange(math.ceil(start / RANK_STEP) * RANK_STEP, end, RANK_STEP)
    ra, rb = free_leaf_R(a, grid), free_leaf_R(b, grid)
    rhos = []
    for x, y in zip(ra, rb):
        common = sorted(set(x) & set(y), key=natural_key)
        if len(common) < 2:
            continue
        rho = _spearman([x[p] for p in common], [y[p] for p in common])
        if rho is not None:
            rhos.append(rho)
    # shares per phase (the first run's phases, else the second's)
    marks = a.marks if len(a.marks) > 1 or not b.marks else b.marks
    bounds = sorted({t for t, _ in marks if t < end})
    labels: dict[float, str] = {}
    for t, lab in marks:
        labels.setdefault(t, lab)
    phases = []
    for k, t0 in enumerate(bounds):
        t1 = bounds[k + 1] if k + 1 < len(bounds) else end
        if t1 <= t0:
            continue
        w = min(SHARE_WINDOW, 0.5 * (t1 - t0))
        sample = np.arange(t1 - w, t1, 1.0)
        phases.append(PhaseShares(labels[t0], t0, t1, mean_shares(a, sample), mean_shares(b, sample)))
    return RealityGap(
        a.name,
        b.name,
        moments,
        growths,
        float(np.mean(rhos)) if rhos else None,
        len(rhos),
        phases,
        rms_per_module(a, b),
    )


def _ranks(x: Sequence[float]) -> np.ndarray:
    """Ranks of ``x`` (ties share their mean rank)."""
    a = np.asarray(x, dtype=float)
    order = np.argsort(a, kind="stable")
    r = np.empty(len(a))
    r[order] = np.arange(len(a), dtype=float)
    for v in np.unique(a[np.r_[False, np.diff(a[order]) == 0] if len(a) else []]):
        r[a == v] = r[a == v].mean()
    return r


def _spearman(x: Sequence[float], y: Sequence[float]) -> float | None:
    rx, ry = _ranks(x), _ranks(y)
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def mean_shares(view: RunView, times: np.ndarray) -> dict[str, float]:
    """Each free leaf's share of the summed free-leaf R, averaged over ``times`` (largest first)."""
    acc: dict[str, float] = {}
    rows = [_shares(x) for x in free_leaf_R(view, times) if x]
    for row in rows:
        for p, v in row.items():
            acc[p] = acc.get(p, 0.0) + v / len(rows)
    return dict(sorted(acc.items(), key=lambda kv: -kv[1]))


def paired(a: RunView, b: RunView, module: str, step: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Indices of ``module``'s latest record in each run, every ``step`` seconds while both have one."""
    ta, tb = a.tracks.get(module), b.tracks.get(module)
    if ta is None or tb is None:
        return None
    lo, hi = max(ta.first, tb.first), min(ta.last, tb.last)
    if hi <= lo:
        return None
    grid = np.arange(lo, hi, step)
    ia, ib = _latest(ta, grid, a.stale), _latest(tb, grid, b.stale)
    ok = (ia >= 0) & (ib >= 0)
    # right after a change the two runs' modules see it at their own next iterations: leave
    # those seconds out (what differs there is when each iterated, not what it did)
    settle = BEFORE * max(a.longest_wait, b.longest_wait)
    for t in {t for t, _ in a.marks + b.marks} | {t for t, _, _ in a.growths + b.growths}:
        ok &= ~((grid >= t) & (grid < t + settle))
    return grid[ok], ia[ok], ib[ok]


def rms_per_module(a: RunView, b: RunView) -> dict[str, dict[str, float]]:
    """Per module both runs have: the RMS difference of R and of V (both leaves), sampled every second."""
    out: dict[str, dict[str, float]] = {}
    for m in sorted(set(a.tracks) & set(b.tracks), key=natural_key):
        p = paired(a, b, m)
        if p is None or not len(p[0]):
            continue
        _, ia, ib = p
        ta, tb = a.tracks[m], b.tracks[m]
        out[m] = {
            "R": float(np.sqrt(np.mean((ta.R[ia] - tb.R[ib]) ** 2))),
            "V": float(np.sqrt(np.mean((ta.V[ia] - tb.V[ib]) ** 2))),
            "samples": len(ia),
        }
    return out


def rms_per_leaf(a: RunView, b: RunView) -> dict[str, dict[str, float]]:
    """Per leaf port both runs have: the RMS difference of λ, S, R (sent to that leaf) and V."""
    out: dict[str, dict[str, float]] = {}
    for m in sorted(set(a.tracks) & set(b.tracks), key=natural_key):
        p = paired(a, b, m)
        if p is None or not len(p[0]):
            continue
        _, ia, ib = p
        ta, tb = a.tracks[m], b.tracks[m]
        for leaf in range(2):
            out[f"{m}-{leaf + 1}"] = {
                q: float(np.sqrt(np.mean((getattr(ta, attr)[ia, leaf] - getattr(tb, attr)[ib, leaf]) ** 2)))
                for q, attr in (("light", "light"), ("S", "S"), ("R", "R_out"), ("V", "V"))
            }
    return out


# --- output ---------------------------------------------------------------------------------------


def gap_text(gap: RealityGap) -> str:
    """The gap as a few lines and tables for the console."""
    lines = [
        f"A: {gap.a}",
        f"B: {gap.b}",
        f"gap score {gap.score:.3f}  (0: the same advice all along; docs/calibrate.md)",
        f"decisions: {sum(1 for _, x, y in gap.moments if x == y)} of {len(gap.moments)} growth moments suggest the same leaf"
        f" (agreement {gap.agreement:.2f})",
    ]
    for t, x, y in gap.moments:
        lines.append(f"  {t:8.1f} s  A {x or '-':<10} B {y or '-':<10} {'same' if x == y else 'DIFFERENT'}")
    for k, ta, tb, pa, pb in gap.growths:
        apart = "" if ta is None or tb is None else f"  {abs(ta - tb):.1f} s apart"
        lines.append(f"  growth {k}: A {pa or '-'} B {pb or '-'}{apart}")
    rho = "none (never two common free leaves)" if gap.rank_correlation is None else f"{gap.rank_correlation:.3f}"
    lines.append(f"rank correlation of the free leaves' R: {rho} over {gap.rank_samples} samples")
    lines.append(f"shares per phase (mean over the last {SHARE_WINDOW:.0f} s; distance = ½ Σ|A − B|):")
    for ph in gap.phases:
        leaves = sorted(set(ph.a) | set(ph.b), key=lambda p: -max(ph.a.get(p, 0), ph.b.get(p, 0)))
        cells = "  ".join(f"{p} {100 * ph.a.get(p, 0):4.1f}/{100 * ph.b.get(p, 0):4.1f}" for p in leaves)
        lines.append(f"  [{ph.label}] {ph.start:7.0f}-{ph.end:<7.0f} distance {ph.distance:.3f}  {cells}")
    lines.append("RMS per module (A − B):")
    for m, v in gap.rms.items():
        lines.append(f"  {m:<8} R {v['R']:.4f}  V {v['V']:.4f}  ({v['samples']} s)")
    return "\n".join(lines)


def gap_figure(gap: RealityGap, a: RunView, b: RunView) -> Any:
    """A figure of the gap: each phase's shares side by side, and each module's R over time in both runs."""
    # matplotlib (an optional extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.2, 6.4))
    x = 0.0
    ticks: list[float] = []
    names: list[str] = []
    top = 100 * max([v for ph in gap.phases for v in (*ph.a.values(), *ph.b.values())] or [1.0])
    for ph in gap.phases:
        leaves = sorted(set(ph.a) | set(ph.b), key=natural_key)
        first = x
        for p in leaves:
            ax1.bar(x - 0.2, 100 * ph.a.get(p, 0.0), 0.4, color="tab:blue", label="A" if not ticks else None)
            ax1.bar(x + 0.2, 100 * ph.b.get(p, 0.0), 0.4, color="tab:orange", label="B" if not ticks else None)
            ticks.append(x)
            names.append(p)
            x += 1.0
        # the phase's label and its distance above its group of bars
        ax1.text(
            (first + x - 1.0) / 2,
            1.04 * top,
            f"{ph.label}\nd = {ph.distance:.3f}",
            ha="center",
            va="bottom",
            fontsize=7,
        )
        x += 0.6
    ax1.set_ylim(0, 1.22 * top)
    ax1.set_xticks(ticks, names, fontsize=6, rotation=60, ha="right", rotation_mode="anchor")
    ax1.set_ylabel("share of free-leaf R (%)")
    ax1.legend(fontsize=7, loc="upper right", ncol=2, frameon=False, bbox_to_anchor=(1.0, 1.16))
    ax1.set_title(
        f"gap score {gap.score:.3f}: agreement {gap.agreement:.2f}, each phase's shares at its end (d: their distance)",
        fontsize=9,
    )
    both = sorted(set(a.tracks) & set(b.tracks), key=natural_key)
    for k, m in enumerate(both):
        colour = f"C{k % 10}"
        for view, ls in ((a, "-"), (b, "--")):
            tr = view.tracks[m]
            ax2.plot(
                tr.t,
                running_mean(tr.t, tr.R, SMOOTH_SECONDS),
                color=colour,
                lw=0.8,
                ls=ls,
                label=m if ls == "-" else None,
            )
    for t, x_, y_ in gap.moments:
        ax2.axvline(t, color="grey", lw=0.5, ls=":" if x_ == y_ else "-")
    ax2.set_xlabel("time (s) since the run's start (dotted: a growth moment whose decisions agree, solid: differ)")
    ax2.set_ylabel(f"module resource R, {SMOOTH_SECONDS:.0f} s mean\n(A solid, B dashed)")
    ax2.set_ylim(0.0, 1.2)
    ax2.legend(fontsize=6, ncol=min(len(both), 8) or 1, loc="upper center", frameon=False)
    fig.tight_layout()
    return fig
