"""``vmcbraid evolve map`` (pyribs), ``evolve front`` (pymoo NSGA-II) and ``evolve explain``:
reproducible for a seed on every executor, a map killed with SIGKILL and resumed equals an
uninterrupted one, bad tables are located errors, the outputs read back (pandas, genome
files, glTF)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from conftest import VMCBRAID
from vmcbraid.cli import main
from vmcbraid.evolve.config import load_evolve_config, parse_evolve_config
from vmcbraid.evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor
from vmcbraid.evolve.front import run_front
from vmcbraid.evolve.problem import Problem
from vmcbraid.evolve.qd import run_map
from vmcbraid.files import load_genome
from vmcbraid.model import ConfigError, Genome

ROOT = Path(__file__).resolve().parents[1]
SHELF = ROOT / "examples" / "scenarios" / "shelf.toml"
MAP_OUT = ("archive.csv", "history.csv")
FRONT_OUT = ("front.csv", "history.csv", "evaluations.csv")


def config(tmp_path: Path, iterations: int = 3, generations: int = 3, name: str = "qd.toml") -> Path:
    p = tmp_path / name
    p.write_text(f'''format = "vmcbraid.evolve"
version = 1
name = "qd"
seed = 3
environment = "{SHELF}"
[evaluation]
budget = 4
[objective]
weights = {{ light = 1.0 }}
target = [2.4, 0.0, 2.0]
[variants]
count = 1
heldout = 2
[[variants.lamp]]
id = "window"
position = [[1.8, 2.2], "keep", [2.4, 2.8]]
[map]
iterations = {iterations}
emitters = 2
batch = 4
[[map.descriptor]]
name = "height"
range = [0.0, 3.0]
cells = 6
[[map.descriptor]]
name = "spread"
range = [0.0, 2.0]
cells = 5
[front]
objectives = ["reach", "light"]
population = 6
generations = {generations}
[optimiser.fixed]
alpha = 0.9
''')
    return p


def files(d: Path, names: tuple[str, ...]) -> dict[str, str]:
    out = {n: (d / n).read_text() for n in names}
    out.update({f"genomes/{p.name}": p.read_text() for p in sorted((d / "genomes").glob("*.toml"))})
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("qd")
    cfg = load_evolve_config(config(tmp))
    ex = SerialExecutor(Problem.from_config(cfg))
    _, minfo = run_map(cfg, tmp / "map", ex, progress=False)
    _, finfo = run_front(cfg, tmp / "front", ex, progress=False)
    return tmp, cfg, minfo, finfo, files(tmp / "map", MAP_OUT), files(tmp / "front", FRONT_OUT)


@pytest.mark.slow
def test_the_map_fills_cells_with_their_best_genome_and_writes_what_pandas_reads(reference):
    tmp, _cfg, info, _, _, _ = reference
    d = tmp / "map"
    df = pd.read_csv(d / "archive.csv")
    assert len(df) == info["filled"] >= 2 and info["evaluations"] == 3 * 2 * 4
    assert list(df.columns[:5]) == ["cell", "height_cell", "height", "spread_cell", "spread"]
    # every elite sits in the cell its descriptors fall in, and its genome file is its genome
    for _, row in df.iterrows():
        assert int(row["height"] // 0.5) == row["height_cell"] or row["height"] >= 3.0
        assert int(row["spread"] // 0.4) == row["spread_cell"] or row["spread"] >= 2.0
        g = load_genome(d / row["genome"])
        assert g.to_dict() == pytest.approx({k: row[k] for k in Genome.KEYS}) and g.alpha == 0.9
    assert len(set(df["cell"])) == len(df)
    # the best of each cell: no evaluation the map was told beats its cell's elite
    assert df["fitness"].max() == pytest.approx(info["best"]["fitness"])
    assert info["heldout"]["paper"]["fitness"] is not None and len(info["heldout"]["rooms"]) == 2
    assert df["heldout_fitness"].notna().all()
    assert info["paper"]["measures"][0] > 0  # the paper's plant has a height
    hist = pd.read_csv(d / "history.csv")
    assert list(hist["iteration"]) == [1, 2, 3] and hist["cells"].is_monotonic_increasing
    assert (d / "map.png").stat().st_size > 20000


@pytest.mark.slow
def test_map_and_front_are_reproducible_for_a_seed_on_the_pool_and_on_dask(reference, tmp_path, dask_client):
    _tmp, cfg, _, _, want_map, want_front = reference
    problem = Problem.from_config(cfg)
    for name, ex in (("pool", PoolExecutor(problem, 2)), ("dask", DaskExecutor(problem, dask_client))):
        try:
            run_map(cfg, tmp_path / name / "map", ex, progress=False)
            run_front(cfg, tmp_path / name / "front", ex, progress=False)
        finally:
            ex.close()
        assert files(tmp_path / name / "map", MAP_OUT) == want_map, name
        assert files(tmp_path / name / "front", FRONT_OUT) == want_front, name


@pytest.mark.slow
def test_the_front_is_non_dominated_and_marks_the_paper_genome(reference):
    tmp, _cfg, _, info, _, _ = reference
    d = tmp / "front"
    front = pd.read_csv(d / "front.csv")
    every = pd.read_csv(d / "evaluations.csv").dropna(subset=["reach", "light"])
    assert len(front) == len(info["front"]) >= 1 and len(every) == 3 * 6
    # nobody evaluated beats a front genome on both objectives (reach lower, light higher)
    for _, f in front.iterrows():
        beaten = every[(every["reach"] <= f["reach"]) & (every["light"] >= f["light"])]
        assert ((beaten["reach"] < f["reach"]) | (beaten["light"] > f["light"])).sum() == 0
    # and every evaluated genome off the front is beaten by one on it (or equals one)
    for _, e in every.iterrows():
        assert ((front["reach"] <= e["reach"]) & (front["light"] >= e["light"])).any()
    for _, f in front.iterrows():
        assert load_genome(d / f["genome"]).to_dict() == pytest.approx({k: f[k] for k in Genome.KEYS})
    assert set(info["paper"]["values"]) == {"reach", "light"}
    assert front["heldout_reach"].notna().all()
    assert (d / "front.png").stat().st_size > 20000


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_map_killed_with_sigkill_and_resumed_equals_an_uninterrupted_one(tmp_path):
    cfg_path = config(tmp_path, iterations=8)
    cfg = load_evolve_config(cfg_path)
    run_map(cfg, tmp_path / "whole", SerialExecutor(Problem.from_config(cfg)), progress=False)
    want = files(tmp_path / "whole", MAP_OUT)

    def start(out: Path) -> subprocess.Popen:
        return subprocess.Popen(
            [*VMCBRAID, "evolve", "map", str(cfg_path), "--out", str(out), "--workers", "2", "--no-progress"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )

    # kill it once some iterations are saved and before the last: a real process, killed with its workers
    p = start(tmp_path / "o")
    hist = tmp_path / "o" / "history.csv"
    deadline = time.monotonic() + 300
    target = random.randint(2, 6)
    while time.monotonic() < deadline and p.poll() is None:
        if hist.exists() and len(hist.read_text().splitlines()) - 1 >= target:
            break
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    checkpoint = json.loads((tmp_path / "o" / "checkpoint.json").read_text())
    assert checkpoint["kind"] == "map-elites"
    # the checkpoint is written last: a kill between the outputs and it leaves one iteration more in history.csv
    saved = len(checkpoint["iterations"])
    assert saved <= len(hist.read_text().splitlines()) - 1 <= saved + 1
    p = start(tmp_path / "o")
    assert p.wait(timeout=300) == 0, p.stderr.read()
    assert files(tmp_path / "o", MAP_OUT) == want, f"killed after {saved} iterations"
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["resumed_from"] == saved and summary["iteration"] == 8


@pytest.mark.slow
def test_a_finished_map_extends_and_another_config_is_refused(reference, tmp_path, capsys):
    tmp, _cfg, _, _, want, _ = reference
    out = tmp_path / "m"
    assert (
        main(
            [
                "evolve",
                "map",
                str(config(tmp, iterations=2, name="two.toml")),
                "--out",
                str(out),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "iteration 2/2" in capsys.readouterr().out
    # the same config with more iterations carries on from the checkpoint to the reference's map
    assert (
        main(
            [
                "evolve",
                "map",
                str(config(tmp, iterations=3, name="three.toml")),
                "--out",
                str(out),
                "--workers",
                "1",
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    info = json.loads(capsys.readouterr().out)
    assert info["resumed_from"] == 2 and files(out, MAP_OUT) == want
    other = config(tmp_path, name="other.toml")
    other.write_text(other.read_text().replace("cells = 5", "cells = 4"))
    assert main(["evolve", "map", str(other), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    assert "another config" in capsys.readouterr().err
    # a map's folder is not a CMA-ES run's
    assert (
        main(
            [
                "evolve",
                "front",
                str(config(tmp, name="three.toml")),
                "--out",
                str(out),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "'map-elites' search" in capsys.readouterr().err


@pytest.mark.parametrize(
    "old, new, key, words",
    [
        ('name = "height"', 'name = "colour"', "map.descriptor[0].name", "expected one of 'light'"),
        ("cells = 6", "cells = 0", "map.descriptor[0].cells", "expected an integer in [1, 10000]"),
        ("range = [0.0, 3.0]", "range = [3.0, 0.0]", "map.descriptor[0].range", "low < high"),
        ("cells = 6", "cells = 3000", "map.descriptor", "15000 cells; expected at most"),
        ('name = "spread"', 'name = "height"', "map.descriptor", "must differ"),
        ("emitters = 2", "emitters = 2\nlearning_rate = 0.1", "map.threshold_min", "CMA-MAE"),
        ('objectives = ["reach", "light"]', 'objectives = ["reach"]', "front.objectives", "2 or 3 different"),
        ('objectives = ["reach", "light"]', 'objectives = ["reach", "shine"]', "front.objectives", "unknown objective"),
        ("population = 6", "population = 2", "front.population", "in [4, 10000]"),
    ],
)
def test_bad_map_and_front_tables_are_located(tmp_path, old, new, key, words):
    text = config(tmp_path).read_text()
    assert old in text
    with pytest.raises(ConfigError) as e:
        parse_evolve_config(text.replace(old, new, 1), "qd.toml")
    assert e.value.key == key and words in str(e.value) and e.value.line is not None


def test_a_config_without_map_or_front_says_so(tmp_path, capsys):
    p = tmp_path / "plain.toml"
    p.write_text(config(tmp_path).read_text().split("[map]")[0] + "[optimiser]\ngenerations = 1\n")
    assert main(["evolve", "map", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "no [map] table" in capsys.readouterr().err
    q = tmp_path / "front-only.toml"
    text = config(tmp_path).read_text()
    q.write_text(text.replace("weights = { light = 1.0 }\n", ""))
    assert main(["evolve", "run", str(q), "--out", str(tmp_path / "r")]) == 2
    assert "objective.weights" in capsys.readouterr().err


@pytest.mark.slow
def test_explain_compares_the_winner_with_the_paper_on_held_out_rooms(tmp_path, capsys):
    import trimesh

    from test_evolve import small_config

    cfg_path = small_config(tmp_path, generations=2, population=4, budget=4)
    out = tmp_path / "run"
    assert main(["evolve", "run", str(cfg_path), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evolve", "explain", str(out), "--workers", "1", "--points", "3", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    # the same held-out numbers as the run's own report
    assert info["fitness"]["best"]["fitness"] == pytest.approx(summary["report"]["heldout"]["best"]["fitness"])
    assert info["fitness"]["paper"]["fitness"] == pytest.approx(summary["report"]["heldout"]["paper"]["fitness"])
    cfg = load_evolve_config(cfg_path)
    assert [s["parameter"] for s in info["sensitivity"]] == list(cfg.searched)
    for s in info["sensitivity"]:
        assert s["paper"] == getattr(Genome.PAPER, s["parameter"]) and len(s["sweep"]) == 3
        lo, hi = cfg.bounds[s["parameter"]]
        assert [p["value"] for p in s["sweep"]] == pytest.approx([lo, (lo + hi) / 2, hi])
        assert s["change"] == pytest.approx(s["fitness_with_paper_value"] - info["fitness"]["best"]["fitness"])
    d = out / "explain"
    sens = pd.read_csv(d / "sensitivity.csv")
    assert set(sens["kind"]) == {"paper value", "sweep"} and len(sens) == len(cfg.searched) * 4
    for name in ("best", "paper"):
        scene = trimesh.load(d / f"{name}.glb")
        mods = [n for n in scene.graph.nodes_geometry if n.startswith("RPN")]
        assert len(mods) == info["plants"][name]["modules"] == 4
        assert any(n.startswith("lamp") for n in scene.graph.nodes_geometry)
    assert (d / "explain.png").stat().st_size > 30000
    assert main(["evolve", "explain", str(out), "--workers", "1", "--points", "2", "--out", str(tmp_path / "e")]) == 0
    text = capsys.readouterr().out
    assert "held-out rooms (2)" in text or "held-out rooms (10)" in text
    assert "reach = distance from the nearest tip to the target (reach, m, lower is better)" in text
