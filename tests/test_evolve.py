"""``vmcbraid evolve``: config, objectives, the search on every executor (this process, a
process pool, a real Dask LocalCluster), a killed pool worker, SIGKILL and Ctrl-C with
resume, failed evaluations, the outputs and the check in the asynchronous twin."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT, VMCBRAID, wait_for
from vmcbraid.cli import main
from vmcbraid.evolve.config import load_evolve_config, parse_evolve_config
from vmcbraid.evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor
from vmcbraid.evolve.objectives import OBJECTIVES, evaluate_objectives, fitness, tips
from vmcbraid.evolve.problem import FAILED, Problem, evaluate
from vmcbraid.evolve.run import run_search
from vmcbraid.files import load_genome
from vmcbraid.model import ConfigError, Genome, Structure
from vmcbraid.model.geometry import Placement
from vmcbraid.twin.world import World

SHELF = ROOT / "examples" / "scenarios" / "shelf.toml"
OUTPUTS = ("history.csv", "evaluations.csv", "best-genome.toml")


def small_config(
    tmp_path: Path,
    name: str = "small.toml",
    generations: int = 3,
    population: int = 6,
    budget: int = 5,
    extra: str = "",
) -> Path:
    p = tmp_path / name
    p.write_text(f'''format = "vmcbraid.evolve"
version = 1
name = "small"
seed = 4
environment = "{SHELF}"
[evaluation]
budget = {budget}
[objective]
weights = {{ reach = 1.0, height = 0.1 }}
target = [2.4, 0.0, 2.0]
[variants]
count = 1
[[variants.lamp]]
id = "window"
position = [[1.8, 2.2], "keep", [2.4, 2.8]]
[optimiser]
generations = {generations}
population = {population}
[optimiser.fixed]
alpha = 0.9
{extra}''')
    return p


def outputs(d: Path) -> dict[str, str]:
    return {f: (d / f).read_text() for f in OUTPUTS}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small search run in this process: what every other executor must reproduce."""
    tmp = tmp_path_factory.mktemp("reference")
    cfg = load_evolve_config(small_config(tmp))
    ex = SerialExecutor(Problem.from_config(cfg))
    state, info = run_search(cfg, tmp / "out", ex, progress=False)
    return tmp, state, info, outputs(tmp / "out")


# --- config ------------------------------------------------------------------------------
RICH = """\
format = "vmcbraid.evolve"
version = 1
name = "rich"
seed = 4
environment = "{shelf}"

[evaluation]
budget = 5
repeats = 1
noise = 0.0

[objective]
weights = {{ reach = 1.0, height = 0.1 }}
target = [2.4, 0.0, 2.0]

[variants]
count = 2
aggregate = "mean"

[[variants.lamp]]
id = "window"
position = [[1.8, 2.2], "keep", [2.4, 2.8]]

[[variants.lamp]]
id = "window"
intensity = [1.2, 1.5]

[[variants.shade]]
id = "shelf"
center = [[0.7, 0.9], "keep", 2.0]
opacity = [0.8, 1.0]

[optimiser]
generations = 3
population = 6
sigma0 = 0.3
fixed = {{ alpha = 0.9 }}

[optimiser.bounds]
beta = [0.5, 4.0]
"""
"""A config with every kind of table: the line numbers below are this text's (after the edit)."""

BAD_CONFIGS = [
    # (edits: (old, new) pairs, line, key, part of the message)
    ([('name = "rich"\n', 'name = "rich"\ncolour = 1\n')], 4, "colour", "unknown key 'colour'"),
    ([('format = "vmcbraid.evolve"', 'format = "vmcbraid.genome"')], 1, "format", "this is not an evolve file"),
    ([("version = 1", "version = 2")], 2, "version", "unsupported version 2"),
    ([("seed = 4", "seed = -1")], 4, "seed", "expected an integer in [0, "),
    ([("environment = ", 'environment = "nowhere/shelf.toml"\n#')], 5, "environment", "no scenario file"),
    ([("environment = ", 'environment = "garden"\n#')], 5, "environment", "no built-in scenario 'garden'"),
    ([("budget = 5", "budget = 0")], 8, "evaluation.budget", "0 is out of range; expected an integer in [1, 10000]"),
    (
        [("repeats = 1", "repeats = 1\nseed = 3")],
        10,
        "evaluation.seed",
        "unknown key 'seed'",
    ),  # seed is a top-level key
    ([("noise = 0.0", "noise = 0.9")], 10, "evaluation.noise", "0.9 is out of range; expected a number in [0, 0.5]"),
    ([("height = 0.1", "shine = 0.1")], 13, "objective.weights.shine", "unknown objective 'shine'"),
    (
        [("height = 0.1", "height = 1e7")],
        13,
        "objective.weights.height",
        "1e+07 is out of range; expected a number in [-1000000, 1000000]",
    ),
    (
        [("weights = { reach = 1.0, height = 0.1 }", "weights = {}")],
        13,
        "objective.weights",
        "at least one objective weight",
    ),
    ([("target = [2.4, 0.0, 2.0]\n", "")], 12, "objective.target", "the reach objective needs target"),
    ([("target = [2.4, 0.0, 2.0]", "target = [2.4, 0.0]")], 14, "objective.target", "expected a list of 3 numbers"),
    ([("count = 2", "count = -1")], 17, "variants.count", "out of range"),
    ([('aggregate = "mean"', 'aggregate = "median"')], 18, "variants.aggregate", "expected one of 'mean', 'worst'"),
    ([('"keep", [2.4, 2.8]]', '"keep"]')], 22, "variants.lamp[0].position", "one per coordinate"),
    ([("[2.4, 2.8]]", "[2.8, 2.4]]")], 22, "variants.lamp[0].position", "(item 3 of 3, the z coordinate)"),
    ([('id = "window"\nintensity', 'id = "sun"\nintensity')], 25, "variants.lamp[1].id", "unknown lamp 'sun'"),
    ([("intensity = [1.2, 1.5]", "intensity = [1.5, 1.2]")], 26, "variants.lamp[1].intensity", "(low > high)"),
    ([("intensity = [1.2, 1.5]", "intensity = -1")], 26, "variants.lamp[1].intensity", "is out of range"),
    ([("[2.4, 2.8]]", "[2.4, 2000]]")], 22, "variants.lamp[0].position", "[2.4, 2000] is out of range"),
    (
        [('id = "shelf"', 'id = "shelf"\nposition = [0, 0, 0]')],
        30,
        "variants.shade[0].position",
        "unknown key 'position'",
    ),
    (
        [('"keep", 2.0]', '"keep", "up"]')],
        30,
        "variants.shade[0].center",
        "in [-1000, 1000] metres, or \"keep\", found the string 'up' (item 3 of 3, the z coordinate)",
    ),
    ([("opacity = [0.8, 1.0]", "opacity = [0.8, 1.5]")], 31, "variants.shade[0].opacity", "each in [0, 1]"),
    ([("generations = 3", "generations = 2.5")], 34, "optimiser.generations", "expected an integer"),
    ([("sigma0 = 0.3", 'sigma0 = 0.3\nstart = "nowhere.toml"')], 37, "optimiser.start", "no genome file"),
    ([("alpha = 0.9", "alpha = 1.5")], 37, "optimiser.fixed.alpha", "1.5 is out of range; expected a number in (0, 1]"),
    ([("alpha = 0.9", "alpha = 0.9, zeta = 1")], 37, "optimiser.fixed.zeta", "not a genome parameter"),
    (
        [("alpha = 0.9", "alpha = 0.9, " + ", ".join(f"{k} = 0.5" for k in Genome.KEYS[:6]))],
        37,
        "optimiser.fixed",
        "CMA-ES searches at least 2 parameters; 1 left",
    ),
    (
        [("beta = [0.5, 4.0]", "beta = [-1.0, 4.0]")],
        40,
        "optimiser.bounds.beta",
        "leaves the genome's range for beta (in (0, 1000])",
    ),
    ([("beta = [0.5, 4.0]", "beta = [4.0, 0.5]")], 40, "optimiser.bounds.beta", "expected [low, high] with low < high"),
    (
        [("beta = [0.5, 4.0]", "beta = [0.5, 4.0]\nalpha = [0.1, 0.5]")],
        41,
        "optimiser.bounds.alpha",
        "a fixed parameter has no bounds",
    ),
    (
        [("beta = [0.5, 4.0]", "beta = [0.5, 4.0]\nzeta = [0.0, 1.0]")],
        41,
        "optimiser.bounds.zeta",
        "not a genome parameter",
    ),
    # a table written inline: its keys are on the line of the table's key
    (
        [
            ("[evaluation]\nbudget = 5\nrepeats = 1\nnoise = 0.0\n", ""),
            ("seed = 4", "seed = 4\nevaluation = { budget = 5, noise = 0.9 }"),
        ],
        5,
        "evaluation.noise",
        "out of range",
    ),
    # the nesting bound every file has, before any key is read
    ([("seed = 4", "seed = 4\nx = " + "[" * 20 + "]" * 20)], 5, None, "nested deeper than 16 levels"),
]


@pytest.mark.parametrize("edits, line, key, message", BAD_CONFIGS, ids=[f"{c[2]}:{c[1]}" for c in BAD_CONFIGS])
def test_a_bad_config_names_its_file_the_line_of_the_key_in_its_own_table_and_the_key(
    tmp_path, capsys, edits, line, key, message
):
    text = RICH.format(shelf=SHELF)
    parse_evolve_config(text, "rich.toml")  # the config itself is good
    for old, new in edits:
        assert text.count(old) >= 1, old
        text = text.replace(old, new, 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_evolve_config(p)
    e = exc.value
    assert (e.source, e.line, e.key) == (str(p), line, key), str(e)
    assert message in e.message, str(e)
    if key is not None:  # the line named is the key's own, or its table's when the key is missing
        written = text.splitlines()[line - 1]
        assert any(part.split("[")[0] in written for part in key.split(".")), (written, key)
    if 'format = "vmcbraid.evolve"' not in text:
        return  # vmcbraid check reads a file by its format: this one is checked as a genome
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert err == f"vmcbraid: error: {e}\n" and err.startswith(
        f"vmcbraid: error: {p}:{line}: " + (f"{key}: " if key else "")
    )


def test_evolve_run_and_check_refuse_a_bad_config_with_the_same_line(tmp_path, capsys):
    p = small_config(tmp_path, extra="[optimiser.bounds]\nbeta = [-1.0, 2.0]\n")
    for argv in (["evolve", "run", str(p), "--out", str(tmp_path / "o"), "--workers", "1"], ["check", str(p)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert (
            err.startswith(f"vmcbraid: error: {p}:22: optimiser.bounds.beta: [-1, 2] leaves the genome's range")
            and "Traceback" not in err
        )
    assert not (tmp_path / "o").exists()


def test_a_path_the_file_system_refuses_is_a_located_error(tmp_path):
    """Regression: a 300-character environment name raised OSError (name too long) from the
    file-existence test instead of an error at the key."""
    text = small_config(tmp_path).read_text()
    for bad in ("A" * 300, "a\\u0000b"):
        p = tmp_path / "long.toml"
        p.write_text(
            "\n".join(f'environment = "{bad}"' if ln.startswith("environment") else ln for ln in text.splitlines())
        )
        with pytest.raises(ConfigError) as exc:
            load_evolve_config(p)
        assert (exc.value.line, exc.value.key) == (5, "environment") and "no scenario file" in exc.value.message


def test_a_fifo_as_environment_or_start_is_refused_at_once(tmp_path):
    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    for edit in (
        ("environment = ", f'environment = "{fifo}"\n#'),
        ("population = 6", f'population = 6\nstart = "{fifo}"'),
    ):
        p = small_config(tmp_path)
        p.write_text(p.read_text().replace(*edit, 1))
        with pytest.raises(ConfigError) as exc:
            load_evolve_config(p)
        assert exc.value.source == str(fifo) and "FIFO" in exc.value.message


def test_config_fixes_parameters_and_takes_bounds(tmp_path):
    p = small_config(tmp_path, extra="omega_c = 0.0\n[optimiser.bounds]\nbeta = [1.0, 3.0]\n")
    cfg = load_evolve_config(p)
    assert cfg.searched == ("omega_phi", "omega_lambda", "rho_c", "rho_phi", "rho_lambda", "beta")
    assert cfg.bounds["beta"] == (1.0, 3.0) and cfg.bounds["rho_c"] == (-1.0, 1.0)
    g = cfg.genome({k: 0.25 for k in cfg.searched} | {"beta": 2.5})
    assert g.alpha == 0.9 and g.omega_c == 0.0 and g.beta == 2.5 and g.rho_phi == 0.25
    too_few = "\n".join(f"{k} = 0.5" for k in Genome.KEYS if k not in ("alpha", "beta"))
    with pytest.raises(ConfigError, match="at least 2 parameters"):
        parse_evolve_config(small_config(tmp_path, "few.toml", extra=too_few).read_text(), "few.toml", tmp_path)


# --- objectives --------------------------------------------------------------------------
def test_objectives_of_one_upright_module():
    st = Structure()
    st.add_module("RPN1", "L0")
    world = World()
    world.place(Placement("RPN1", "L0"))
    t = tips(st, world)
    x = 0.45 * np.sin(np.radians(30.0))
    z = 0.45 + 0.45 * np.cos(np.radians(30.0))
    assert np.allclose(sorted(t[:, 0]), [-x, x]) and np.allclose(t[:, 2], z)
    v = evaluate_objectives(st, world, list(OBJECTIVES), target=(1.0, 0.0, z))
    assert v["height"] == pytest.approx(z)
    assert v["spread"] == pytest.approx(2 * x)
    assert v["reach"] == pytest.approx(1.0 - x)
    assert v["light"] == 0.0 and v["light_per_module"] == 0.0  # a dark world
    world.environment = dataclasses.replace(world.environment, ambient=0.5)
    lit = evaluate_objectives(st, world, ["light", "light_per_module"])
    assert lit["light"] > 0.3 and lit["light_per_module"] == lit["light"]
    assert fitness(v, {"reach": 2.0, "height": 1.0}) == pytest.approx(-2.0 * (1.0 - x) + z)
    assert np.isnan(fitness({"reach": float("nan")}, {"reach": 1.0}))


# --- the search on every executor ---------------------------------------------------------
def test_search_improves_on_the_start_and_writes_its_outputs(reference):
    tmp, _state, info, _out = reference
    hist = pd.read_csv(tmp / "out" / "history.csv")
    assert list(hist["generation"]) == [1, 2, 3]
    assert list(hist["evaluations"]) == [7, 13, 19]
    assert (hist["best_fitness"] >= hist["median_fitness"]).all() and (
        hist["median_fitness"] >= hist["worst_fitness"]
    ).all()
    assert hist["best_so_far"].is_monotonic_increasing and (hist["sigma"] > 0).all()
    assert info["best"]["fitness"] > info["start"]["fitness"]
    best = load_genome(tmp / "out" / "best-genome.toml")
    assert best.to_dict() == info["best"]["genome"] and best.alpha == 0.9
    evals = pd.read_csv(tmp / "out" / "evaluations.csv")
    assert len(evals) == 19 and list(evals["generation"].unique()) == [0, 1, 2, 3]
    assert evals["fitness"].max() == pytest.approx(info["best"]["fitness"])


@pytest.mark.slow
def test_same_seed_same_search_on_a_pool_and_on_dask(reference, dask_client, tmp_path):
    ref_tmp, _, _, want = reference
    cfg = load_evolve_config(small_config(ref_tmp))
    problem = Problem.from_config(cfg)
    for name, ex in (("pool", PoolExecutor(problem, 2)), ("dask", DaskExecutor(problem, dask_client))):
        try:
            run_search(cfg, tmp_path / name, ex, progress=False)
        finally:
            ex.close()
        assert outputs(tmp_path / name) == want, name


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_cli_runs_on_a_dask_scheduler(reference, dask_client, tmp_path):
    ref_tmp, _, info, want = reference
    r = subprocess.run(
        VMCBRAID
        + [
            "evolve",
            str(small_config(ref_tmp)),
            "--out",
            str(tmp_path / "o"),
            "--scheduler",
            dask_client.scheduler.address,
            "--json",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["executor"].startswith("Dask cluster") and summary["workers"] == 2
    assert summary["best"] == info["best"]
    assert outputs(tmp_path / "o") == want


@pytest.mark.slow
def test_a_killed_pool_worker_is_replaced_and_its_evaluations_redone(reference, tmp_path):
    ref_tmp, _, _, want = reference
    cfg = load_evolve_config(small_config(ref_tmp))
    ex = PoolExecutor(Problem.from_config(cfg), 2)
    killed: list[int] = []
    real_map = ex.map

    def map_and_kill(batch):
        if batch.generation == 2 and not killed:  # generation 2: kill a worker while it evaluates

            def kill():
                time.sleep(0.02)
                pid = ex.pids()[0]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

            t = threading.Thread(target=kill)
            t.start()
            try:
                return real_map(batch)
            finally:
                t.join()
        return real_map(batch)

    ex.map = map_and_kill  # type: ignore[method-assign]  # this executor kills a worker mid-batch
    try:
        run_search(cfg, tmp_path / "o", ex, progress=False)
    finally:
        ex.close()
    assert killed and ex.restarts >= 1
    assert killed[0] not in ex.pids()
    assert outputs(tmp_path / "o") == want


@pytest.mark.slow
def test_failed_growths_get_the_worst_fitness_and_are_counted(tmp_path):
    env = tmp_path / "two-parents.toml"
    env.write_text(
        SHELF.read_text().replace(
            '[[module]]\nid = "RPN1"\nlevel = "L0"\n',
            """[[module]]
id = "RPN1"
level = "L0"
[[module]]
id = "RPN2"
level = "L0"
position = [1.0, 0.0, 0.0]
[[module]]
id = "RPN3"
level = "L1"
parent = ["RPN1-2", "RPN2-1"]
""",
        )
    )
    fixed = "\n".join(f"{k} = {getattr(Genome.PAPER, k)}" for k in Genome.KEYS if k not in ("alpha", "beta"))
    # each failed growth runs the solver to its iteration limit: the smallest population
    p = small_config(
        tmp_path, generations=2, population=2, extra=f"{fixed}\n[optimiser.bounds]\nalpha = [0.000001, 0.00001]\n"
    ).read_text()
    p = p.replace("alpha = 0.9\n", "").replace(str(SHELF), str(env)).replace("budget = 5", "budget = 4")
    (tmp_path / "fail.toml").write_text(p)
    cfg = load_evolve_config(tmp_path / "fail.toml")
    _state, info = run_search(cfg, tmp_path / "o", SerialExecutor(Problem.from_config(cfg)), progress=False)
    hist = pd.read_csv(tmp_path / "o" / "history.csv")
    assert list(hist["failed"]) == [2, 2] and info["failed"] == 4
    assert np.isneginf(hist["worst_fitness"]).all() and np.isneginf(hist["best_fitness"]).all()
    assert info["best"]["fitness"] == info["start"]["fitness"] is not None  # the start genome grows
    evals = pd.read_csv(tmp_path / "o" / "evaluations.csv")
    assert evals["error"].iloc[1:].str.contains("did not settle").all()
    assert evaluate(Problem.from_config(cfg), {"alpha": 0.5, "beta": 2.0}).fitness > FAILED


# --- the command line, resume, kill --------------------------------------------------------
@pytest.mark.slow
def test_cli_outputs_plot_check_and_the_genome_loads_everywhere(reference, tmp_path, capsys):
    ref_tmp, _, info, want = reference
    out = tmp_path / "o"
    assert (
        main(
            [
                "evolve",
                "run",
                str(small_config(ref_tmp)),
                "--out",
                str(out),
                "--workers",
                "1",
                "--json",
                "--no-progress",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["format"] == "vmcbraid.evolve-summary" and summary["best"] == info["best"]
    assert outputs(out) == want
    # the same command again: nothing left to do, the same result
    assert (
        main(["evolve", "run", str(small_config(ref_tmp)), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    )
    assert "generation 3/3" in capsys.readouterr().out and outputs(out) == want
    # another config into the same folder is refused
    other = small_config(tmp_path, "other.toml", extra="[optimiser.bounds]\nbeta = [1.0, 3.0]\n")
    assert main(["evolve", "run", str(other), "--out", str(out), "--workers", "1"]) == 2
    assert "another config" in capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["config"] == str(small_config(ref_tmp).resolve())
    for suffix in (".png", ".svg", ".pdf"):
        assert main(["plot", "evolution", str(out), "-o", str(tmp_path / f"evo{suffix}")]) == 0
        assert (tmp_path / f"evo{suffix}").stat().st_size > 5000
    assert (tmp_path / "evo.png").read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    assert main(["evolve", "check", str(out), "--json", "--heldout", "2"]) == 0
    check = json.loads(capsys.readouterr().out)
    names = [g["name"] for g in check["genomes"]]
    assert names == ["paper", "best"]
    heldout = {r["seed"] for r in summary["report"]["rooms"]["heldout"][:2]}
    for g in check["genomes"]:
        assert len(g["twin"]) == 1 and g["twin"][0]["modules"] == 5 and len(g["fast"]["ports"]) == 4
        assert 0 <= g["twin"][0]["same_decisions_from_start"] <= 4
        # the run's first two held-out rooms, grown both ways, and their spread
        assert {h["room"]["seed"] for h in g["heldout"]} == heldout
        assert all(len(h["twin"]) == 1 and h["twin"][0]["modules"] <= 5 for h in g["heldout"])
        fast = [h["fast"]["fitness"] for h in g["heldout"]]
        assert g["heldout_fitness"]["fast"]["spread"]["min"] == min(fast)
        assert g["heldout_fitness"]["twin"]["spread"]["n"] == 2
    assert check["genomes"][1]["genome"] == info["best"]["genome"]
    # twin run --genome, a twin scenario and a node load the best genome as it is
    assert (
        main(
            [
                "twin",
                "run",
                str(SHELF),
                "--genome",
                str(out / "best-genome.toml"),
                "--until",
                "150",
                "--json",
                "--no-progress",
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert load_genome(out / "best-genome.toml").checksum() in captured.err
    assert json.loads(captured.out)["grown"][0]["port"] == check["genomes"][1]["twin"][0]["ports"][0]
    scen = tmp_path / "scenario.toml"
    scen.write_text(
        SHELF.read_text().replace('wiring = "fast"', f'wiring = "fast"\ngenome = "{out / "best-genome.toml"}"')
    )
    assert main(["twin", "run", str(scen), "--until", "20", "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["time"] == 20.0
    r = subprocess.run(
        VMCBRAID
        + [
            "node",
            "run",
            "--genome",
            str(out / "best-genome.toml"),
            "--state",
            str(tmp_path / "s.json"),
            "--log",
            str(tmp_path / "log"),
            "--mock",
            "--module",
            "RPN1",
            "--iterations",
            "2",
            "--wait-min",
            "0",
            "--wait-max",
            "0.002",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr


def _run_cli(cfg: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        VMCBRAID + ["evolve", "run", str(cfg), "--out", str(out), "--no-progress", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_sigkill_at_a_random_moment_then_resume_ends_as_an_uninterrupted_run(tmp_path):
    cfg_path = small_config(tmp_path, generations=8, population=8, budget=6)
    cfg = load_evolve_config(cfg_path)
    run_search(cfg, tmp_path / "whole", SerialExecutor(Problem.from_config(cfg)), progress=False)
    want = outputs(tmp_path / "whole")
    p = _run_cli(cfg_path, tmp_path / "full", "--workers", "2")
    assert p.wait(timeout=240) == 0, p.stderr.read()
    assert outputs(tmp_path / "full") == want
    # killed in the generation after a random number of saved ones (wherever it is then:
    # evaluating, or writing the checkpoint), not after a time: what is killed does not depend
    # on how fast the machine is
    saved = random.randint(0, 6)
    p = _run_cli(cfg_path, tmp_path / "o", "--workers", "2")
    wait_for(
        lambda: _generations_saved(tmp_path / "o") >= saved,
        what=f"{saved} generations saved",
        timeout=240,
        check=lambda: p.poll() in (None, 0) or pytest.fail(p.stderr.read()),
    )
    os.killpg(p.pid, signal.SIGKILL)  # the run and its pool workers, at once
    p.wait(timeout=30)
    done = _generations_saved(tmp_path / "o")
    p = _run_cli(cfg_path, tmp_path / "o", "--workers", "2")
    assert p.wait(timeout=240) == 0, p.stderr.read()
    assert outputs(tmp_path / "o") == want, f"killed after {saved} generations were saved ({done} at the kill)"


def _generations_saved(out: Path) -> int:
    """Rows of the run's history.csv so far (0 before it exists)."""
    try:
        return max(0, len((out / "history.csv").read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_ctrl_c_stops_after_saving_and_the_same_command_resumes(tmp_path):
    cfg_path = small_config(tmp_path, generations=15, population=6, budget=5)
    cfg = load_evolve_config(cfg_path)
    run_search(cfg, tmp_path / "whole", SerialExecutor(Problem.from_config(cfg)), progress=False)
    want = outputs(tmp_path / "whole")
    p = _run_cli(cfg_path, tmp_path / "o", "--workers", "2")
    wait_for(
        lambda: _generations_saved(tmp_path / "o") >= 2,
        what="2 generations saved",
        timeout=120,
        check=lambda: p.poll() is None or pytest.fail(p.stderr.read()),
    )
    os.killpg(p.pid, signal.SIGINT)  # as a terminal does: the run and its workers
    assert p.wait(timeout=60) == 130
    err = p.stderr.read()
    assert "stopping after this generation is saved" in err and "run the same command to resume" in err
    saved = pd.read_csv(tmp_path / "o" / "history.csv")
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert 2 <= len(saved) < 15 and summary["generation"] == len(saved) and summary["stopped"] == "interrupted"
    p = _run_cli(cfg_path, tmp_path / "o", "--workers", "2")
    assert p.wait(timeout=240) == 0, p.stderr.read()
    assert outputs(tmp_path / "o") == want


def test_the_template_in_docs_runs(tmp_path):
    """docs/evolve.md's config template loads from the repository's root and runs."""
    import dataclasses
    import re

    text = (ROOT / "docs" / "evolve.md").read_text()
    block = next(b for b in re.findall(r"```toml\n(.*?)```", text, re.S) if 'format = "vmcbraid.evolve"' in b)
    cfg = parse_evolve_config(block, "docs/evolve.md", base_dir=ROOT)
    assert cfg.variants == 2 and cfg.searched == (
        "omega_c",
        "omega_phi",
        "omega_lambda",
        "rho_c",
        "rho_phi",
        "rho_lambda",
        "beta",
    )
    cfg = dataclasses.replace(cfg, generations=1, population=3, budget=4)
    state, info = run_search(cfg, tmp_path / "o", SerialExecutor(Problem.from_config(cfg)), progress=False)
    assert state.generation == 1 and info["evaluations"] == 4 and info["failed"] == 0


def test_an_evaluation_without_noise_depends_on_the_genome_alone(reference):
    ref_tmp, state, _, _ = reference
    cfg = load_evolve_config(small_config(ref_tmp))
    problem = Problem.from_config(cfg)
    values = state.best_values
    a, b = evaluate(problem, values, generation=1), evaluate(problem, values, generation=7)
    assert a.fitness == b.fitness and a.ports == b.ports and a.objectives == b.objectives


def test_an_environment_with_a_sun_keeps_it_in_every_variant(tmp_path):
    """The window examples: the evaluation grows under the moving sun, in the scenario's own
    environment and in the variants (which move the shades, not the sun)."""
    winter = ROOT / "examples" / "scenarios" / "window-winter.toml"
    p = tmp_path / "sun.toml"
    p.write_text(f'''format = "vmcbraid.evolve"
version = 1
environment = "{winter}"
[evaluation]
budget = 5
[objective]
weights = {{ light = 1.0 }}
[variants]
count = 1
[[variants.shade]]
id = "glass"
center = ["keep", "keep", [1.45, 1.55]]
[optimiser]
generations = 1
''')
    cfg = load_evolve_config(p)
    problem = Problem.from_config(cfg)
    assert all(env.sun is cfg.scenario.environment.sun for env in problem.environments)
    paper = {k: v for k, v in cfg.start.to_dict().items() if k in cfg.searched}
    ev = evaluate(problem, paper)
    assert not ev.failed and np.isfinite(ev.fitness)
    from vmcbraid.twin.grow import grow

    assert ev.ports == grow(cfg.scenario, cfg.start, max_modules=5, stability_seed=[cfg.seed, 0, 0]).ports
    assert ev.ports[0] == "RPN1-2"  # towards the window, once the sun reaches it


def test_check_names_the_population_cma_es_will_use(tmp_path, capsys):
    import cma
    import numpy as np

    text = (ROOT / "src/vmcbraid/data/evolve/reach.toml").read_text()
    bare = "\n".join(line for line in text.splitlines() if not line.startswith("population")) + "\n"
    p = tmp_path / "reach.toml"
    p.write_text(bare)  # its environment is the built-in scenario 'shelf'
    assert main(["check", str(p)]) == 0
    out = capsys.readouterr().out
    n = load_evolve_config(p).searched
    default = cma.CMAEvolutionStrategy(np.zeros(len(n)), 0.3, {"verbose": -9}).popsize
    assert f"generations of {default} (CMA-ES's default)" in out, out
