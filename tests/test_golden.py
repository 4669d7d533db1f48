"""Golden outputs: every built-in scenario, the fast growth evaluator, the evolve example and
the figures give what they gave when the outputs in ``tests/golden/`` were recorded.

A change inside the twin, the growth policy, the geometry or the views that is meant to keep
behaviour (a refactoring) must keep these outputs: the same seeds give the same decisions,
the same module, station and world files, the same evolution and the same drawn figures.

* **Twin runs** — each built-in scenario in fast wiring with its own seed (bounded by
  :data:`UNTIL` to keep the test short): the summary, the decisions, and every file of
  ``twin run --out`` (module CSVs, state files, ``station.csv``, ``world.jsonl``,
  ``structure.toml``, ``connectivity.toml``), each by its SHA-256 and, to say *what* changed
  when one differs, a fingerprint of every column of the station CSV (every module's values).
* **The fast growth evaluator** — :func:`vmcbraid.twin.grow.grow` on each built-in scenario:
  decisions, steps, stability estimates, the final structure.
* **Evolution** — the ``reach`` example, bounded (:data:`EVOLVE_BOUND`), in this process:
  history, evaluations and best genome.
* **Figures** — the single-module figure, the growth figure (explicit ``at`` times and an
  explicit style: the figures' defaults may change) and the 3D figure (twin poses and poses
  from the accelerometers), compared by what they draw: each artist's data summarised as
  numbers (count, sums, extremes, ends) and its texts, not by the bytes of an image.

Re-record (only after a change that is meant to change behaviour; say why in the commit)::

    .venv/bin/python tests/test_golden.py record
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import hashlib
import io
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# every built-in scenario run in the twin and the evolve example searched: left out of make test-fast
pytestmark = pytest.mark.slow

GOLDEN = Path(__file__).resolve().parent / "golden"
UNTIL: dict[str, float] = {
    "autogrow": 1200.0,
    "calibration-room": 300.0,
    "characterisation": 3000.0,
    "interactive-growth": 3000.0,
    "interactive-growth-fitted": 3000.0,
    "shelf": 900.0,
    "window-summer": 2500.0,
    "window-winter": 2000.0,
}
"""Run time (seconds) each built-in scenario runs to here: past its events and its last growth
(the shorter ones to their end), short enough for a test."""
EVOLVE_BOUND = {"generations": 2, "population": 4, "budget": 6}
"""The ``reach`` example, bounded: two generations of four, growths to six modules."""
GROWTH_FIGURE_AT = (60.0, 500.0, 1150.0)
"""Seconds since the run's start of the growth figure's panels (of the autogrow run)."""
STYLE = {"width": 7.2, "height": 6.0, "dpi": 100.0, "font_size": 8.0}
"""The figures' style, given in full: the defaults may change."""
RTOL = 1e-7


# --- summaries of numbers, files and figures -------------------------------------------------------
def numbers(values: Any) -> dict[str, Any]:
    """A compact, order-sensitive summary of an array of numbers (NaNs counted apart)."""
    a = np.asarray(values, dtype=float).ravel()
    nan = np.isnan(a)
    b = a[~nan]
    if b.size == 0:
        return {"n": int(a.size), "nan": int(nan.sum())}
    w = np.arange(1, b.size + 1, dtype=float) / b.size  # weights by position: a reordering shows
    return {
        "n": int(a.size),
        "nan": int(nan.sum()),
        "sum": float(b.sum()),
        "abs": float(np.abs(b).sum()),
        "sq": float((b * b).sum()),
        "weighted": float((w * b).sum()),
        "min": float(b.min()),
        "max": float(b.max()),
        "first": float(b[0]),
        "last": float(b[-1]),
    }


def csv_columns(text: str) -> dict[str, Any]:
    """Per column of a CSV: a :func:`numbers` summary of its numeric cells, or a digest of its text."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return {}
    out: dict[str, Any] = {}
    for j, name in enumerate(rows[0]):
        cells = [r[j] if j < len(r) else "" for r in rows[1:]]
        try:
            out[name] = numbers([float(c) if c != "" else math.nan for c in cells])
        except ValueError:
            out[name] = hashlib.sha256("\n".join(cells).encode()).hexdigest()[:16]
    return out


def file_summary(path: Path, folder: Path) -> dict[str, Any]:
    """A file's digest and line count (the run's folder in its text written as ``OUT``); a
    summary by its content without the wall time it took."""
    data = path.read_bytes().replace(str(folder).encode(), b"OUT")
    if path.name == "summary.json":
        content = json.loads(data)
        for k in ("wall_seconds", "source"):
            content.pop(k, None)
        return {"content": content}
    if path.name == "summary.json":  # where the checkout lies and how long the run took are no output of the twin
        doc = json.loads(data)
        for k in ("wall_seconds", "source"):
            doc.pop(k, None)
        data = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
    out: dict[str, Any] = {"sha256": hashlib.sha256(data).hexdigest(), "lines": data.count(b"\n")}
    if path.name == "station.csv":  # it holds every module's columns: what moved, when the digests differ
        out["columns"] = csv_columns(data.decode())
    return out


def _drawn(artist: Any) -> dict[str, Any]:
    """What a matplotlib artist draws, as numbers and texts."""
    from matplotlib.collections import Collection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.text import Text

    kind = type(artist).__name__
    if isinstance(artist, Line2D):
        xy = np.asarray(artist.get_xydata(), dtype=float)
        return {"kind": kind, "x": numbers(xy[:, 0]), "y": numbers(xy[:, 1]), "lw": artist.get_linewidth()}
    if isinstance(artist, Collection):
        out: dict[str, Any] = {"kind": kind, "offsets": numbers(artist.get_offsets())}
        arr = artist.get_array()
        if arr is not None:
            out["array"] = numbers(np.ma.filled(np.ma.asarray(arr, dtype=float), np.nan))
        out["paths"] = numbers(
            np.concatenate([p.vertices.ravel() for p in artist.get_paths()]) if artist.get_paths() else []
        )
        out["linewidths"] = numbers(artist.get_linewidths())
        out["sizes"] = numbers(artist.get_sizes()) if hasattr(artist, "get_sizes") else None
        return out
    if isinstance(artist, Text):
        return {"kind": "Text", "text": artist.get_text()}
    if isinstance(artist, Patch):
        return {"kind": kind, "path": numbers(artist.get_path().vertices), "data": numbers(_patch_data(artist))}
    return {"kind": kind}


def _patch_data(p: Any) -> list[float]:
    for get in ("get_xy", "get_center", "get_bbox"):
        if hasattr(p, get):
            v = getattr(p, get)()
            if get == "get_bbox":
                return [v.x0, v.y0, v.x1, v.y1]
            return list(np.asarray(v, dtype=float).ravel())
    return []


def matplotlib_figure(fig: Any) -> dict[str, Any]:
    """Per axes: scales, labels, the limits of the data's axes, and every artist drawn."""
    axes = []
    for ax in fig.axes:
        artists = [_drawn(a) for a in ax.get_children() if a.get_visible() and _is_content(a, ax)]
        axes.append(
            {
                "title": ax.get_title(),
                "xlabel": ax.get_xlabel(),
                "ylabel": ax.get_ylabel(),
                "xscale": ax.get_xscale(),
                "yscale": ax.get_yscale(),
                "artists": artists,
            }
        )
    texts = sorted(t.get_text() for t in fig.texts if t.get_text())
    return {"axes": axes, "figure_texts": texts, "suptitle": fig._suptitle.get_text() if fig._suptitle else None}


def _is_content(a: Any, ax: Any) -> bool:
    """Artists that carry the figure's content (not the axes' own spines, background, axis objects)."""
    from matplotlib.axis import Axis
    from matplotlib.spines import Spine

    if isinstance(a, (Axis, Spine)) or a is ax.patch:
        return False
    if a in (ax.title, ax._left_title, ax._right_title):
        return False
    return not (type(a).__name__ == "Text" and not a.get_text())


def plotly_figure(fig: dict[str, Any]) -> list[dict[str, Any]]:
    """Per trace of a plotly figure dict: its name, type and every array it draws."""

    def arrays(d: Any, path: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        if isinstance(d, dict) and "bdata" in d and "dtype" in d:
            return {path: numbers(np.frombuffer(base64.b64decode(d["bdata"]), dtype=np.dtype(d["dtype"])))}
        if isinstance(d, dict):
            for k in sorted(d):
                out.update(arrays(d[k], f"{path}.{k}" if path else k))
        elif isinstance(d, (list, tuple)) and d and all(isinstance(x, (int, float)) or x is None for x in d):
            out[path] = numbers([math.nan if x is None else x for x in d])
        elif isinstance(d, (list, tuple)):
            if all(isinstance(x, str) for x in d):
                out[path] = hashlib.sha256("\n".join(d).encode()).hexdigest()[:16]
            else:
                for i, x in enumerate(d):
                    out.update(arrays(x, f"{path}[{i}]"))
        elif isinstance(d, (int, float)) and not isinstance(d, bool):
            out[path] = float(d)
        elif isinstance(d, (str, bool)) or d is None:
            out[path] = d
        return out

    return [arrays(t) for t in fig["data"]]


# --- the outputs --------------------------------------------------------------------------------
def builtin_names() -> list[str]:
    from vmcbraid.twin.builtin import builtin_scenario_names

    return list(builtin_scenario_names())


def twin_outputs(name: str, out: Path) -> dict[str, Any]:
    """A built-in scenario run in fast wiring to :data:`UNTIL` into ``out``, summarised."""
    from vmcbraid.api import run_scenario
    from vmcbraid.twin.grow import twin_decisions

    run = run_scenario(name, out=out, until=UNTIL[name])
    summary = dict(run.summary)
    for k in ("wall_seconds", "source"):
        summary.pop(k, None)
    files = {p.name: file_summary(p, out) for p in sorted(out.iterdir()) if p.is_file()}
    return {
        "summary": summary,
        "decisions": [list(d) for d in twin_decisions(run.twin)],
        "files": files,
    }


def growth_outputs(name: str) -> dict[str, Any]:
    """The fast growth evaluator on a built-in scenario, summarised."""
    from vmcbraid.twin.builtin import load_builtin_scenario
    from vmcbraid.twin.grow import grow

    g = grow(load_builtin_scenario(name))
    return {
        "decisions": [d.to_json() for d in g.decisions],
        "time": g.time,
        "steps": g.steps,
        "stability": numbers(g.stability),
        "structure": g.structure.to_toml(),
        "levels": g.levels,
    }


def evolve_outputs(out: Path) -> dict[str, Any]:
    """The ``reach`` example, bounded (:data:`EVOLVE_BOUND`), in this process."""
    from vmcbraid.evolve.builtin import resolve_config
    from vmcbraid.evolve.config import load_evolve_config
    from vmcbraid.evolve.executors import SerialExecutor
    from vmcbraid.evolve.problem import Problem
    from vmcbraid.evolve.run import run_search

    cfg = dataclasses.replace(load_evolve_config(resolve_config("reach")), **EVOLVE_BOUND)
    ex = SerialExecutor(Problem.from_config(cfg))
    try:
        _, info = run_search(cfg, out, ex, progress=False)
    finally:
        ex.close()
    return {
        "history": csv_columns((out / "history.csv").read_text()),
        "evaluations": csv_columns((out / "evaluations.csv").read_text()),
        "best_genome": (out / "best-genome.toml").read_text(),
        "best": {k: info["best"][k] for k in ("fitness", "genome")},
    }


def figure_outputs(runs: Path) -> dict[str, Any]:
    """The module figure of the characterisation run, the growth figure of the autogrow run,
    and the 3D figure of the interactive-growth run at its end (twin poses and sensors' poses)."""
    from matplotlib.figure import Figure

    from vmcbraid.views.figures import FigureStyle, growth_figure, module_figure, module_records, slots_for
    from vmcbraid.views.logs import load_log
    from vmcbraid.views.plant3d import figure_dict
    from vmcbraid.views.run import load_run

    style = FigureStyle(**STYLE)
    out: dict[str, Any] = {}
    log_path = runs / "characterisation" / "RPN1.csv"
    log = load_log(log_path)
    slots, _ = slots_for(None, log_path)
    fig: Figure = module_figure(module_records(log), slots, start_time=log.run_start, style=style)
    out["module"] = matplotlib_figure(fig)
    fig = growth_figure(load_log(runs / "autogrow" / "station.csv"), at=GROWTH_FIGURE_AT, style=style)
    out["growth"] = matplotlib_figure(fig)
    run = load_run(runs / "interactive-growth")
    for poses in ("world", "sensors"):
        out[f"3d-{poses}"] = plotly_figure(figure_dict(run.scene(run.end, poses)))
    return out


def all_outputs(tmp: Path) -> dict[str, Any]:
    runs = tmp / "runs"
    out: dict[str, Any] = {"twin": {}, "grow": {}}
    for name in builtin_names():
        out["twin"][name] = twin_outputs(name, runs / name)
        out["grow"][name] = growth_outputs(name)
    out["evolve"] = evolve_outputs(tmp / "evolve")
    out["figures"] = figure_outputs(runs)
    return out


# --- comparing ------------------------------------------------------------------------------------
def differences(want: Any, got: Any, path: str = "", rtol: float = RTOL) -> list[str]:
    """Where ``got`` differs from ``want``: floats within ``rtol`` (and 1e-12 absolute), the rest exactly."""
    if isinstance(want, dict) and isinstance(got, dict):
        out = []
        for k in sorted(set(want) | set(got), key=str):
            if k not in got:
                out.append(f"{path}.{k}: missing")
            elif k not in want:
                out.append(f"{path}.{k}: new")
            else:
                out += differences(want[k], got[k], f"{path}.{k}", rtol)
        return out
    if isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            return [f"{path}: {len(got)} items, recorded {len(want)}"]
        return [d for i, (a, b) in enumerate(zip(want, got)) for d in differences(a, b, f"{path}[{i}]", rtol)]
    if isinstance(want, float) or isinstance(got, float):
        numeric = isinstance(want, (int, float)) and isinstance(got, (int, float)) and not isinstance(got, bool)
        if numeric and (math.isclose(want, got, rel_tol=rtol, abs_tol=1e-12) or (math.isnan(want) and math.isnan(got))):
            return []
        return [f"{path}: {got!r}, recorded {want!r}"]
    return [] if want == got else [f"{path}: {_short(got)}, recorded {_short(want)}"]


def _short(x: Any) -> str:
    s = repr(x)
    return s if len(s) < 120 else s[:117] + "..."


def _normal(x: Any) -> Any:
    """``x`` as it reads back from JSON (tuples as lists, keys as texts)."""
    return json.loads(json.dumps(x))


def load_golden(part: str) -> Any:
    return json.loads((GOLDEN / f"{part}.json").read_text(encoding="utf-8"))


def record(tmp: Path) -> None:
    GOLDEN.mkdir(exist_ok=True)
    for part, value in all_outputs(tmp).items():
        (GOLDEN / f"{part}.json").write_text(json.dumps(_normal(value), indent=1, sort_keys=True) + "\n")


# --- the tests ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("golden")
    out = {name: _normal(twin_outputs(name, tmp / "runs" / name)) for name in builtin_names()}
    return {"folder": tmp / "runs", "twin": out}


def test_every_builtin_scenario_is_recorded():
    assert sorted(load_golden("twin")) == sorted(builtin_names())


@pytest.mark.parametrize("name", sorted(UNTIL))
def test_twin_runs_give_the_recorded_decisions_and_files(runs, name):
    want, got = load_golden("twin")[name], runs["twin"][name]
    assert got["decisions"] == want["decisions"]
    bad = differences(want, got, name)
    # name the columns that moved when a file's digest differs (the digest alone says only "changed")
    assert bad == [], "\n".join(bad[:40])


@pytest.mark.parametrize("name", sorted(UNTIL))
def test_the_growth_evaluator_gives_the_recorded_growth(name):
    bad = differences(load_golden("grow")[name], _normal(growth_outputs(name)), name)
    assert bad == [], "\n".join(bad[:40])


def test_the_evolve_example_gives_the_recorded_search(tmp_path):
    bad = differences(load_golden("evolve"), _normal(evolve_outputs(tmp_path / "evolve")), "evolve")
    assert bad == [], "\n".join(bad[:40])


def test_figures_draw_the_recorded_data(runs):
    bad = differences(load_golden("figures"), _normal(figure_outputs(runs["folder"])), "figures", rtol=1e-6)
    assert bad == [], "\n".join(bad[:40])


def test_the_comparison_sees_a_change():
    """The checks above can fail: a moved number, a reordered column, a changed text are differences."""
    a = {"x": numbers([1.0, 2.0, 3.0]), "t": "A"}
    assert differences(_normal(a), _normal(a)) == []
    assert differences(_normal(a), _normal({"x": numbers([1.0, 2.0, 3.0 + 1e-5]), "t": "A"}))
    assert differences(_normal(a), _normal({"x": numbers([3.0, 2.0, 1.0]), "t": "A"}))
    assert differences(_normal(a), _normal({"x": numbers([1.0, 2.0, 3.0]), "t": "B"})) == [".t: 'B', recorded 'A'"]


if __name__ == "__main__":
    if sys.argv[1:] == ["record"]:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            record(Path(d))
        print(f"recorded into {GOLDEN}")
    else:
        print(__doc__)
