"""What the wheel carries: built-in scenarios and genome by name, installed outside the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from conftest import ROOT, VMCBRAID
from vmcbraid.evolve.builtin import builtin_config_names, resolve_config
from vmcbraid.model import ConfigError, Genome
from vmcbraid.twin.builtin import builtin_genomes, builtin_scenario_names, load_builtin_scenario, resolve_scenario

# the wheel built and run in real processes: left out of make test-fast
pytestmark = pytest.mark.slow

DATA = ROOT / "src" / "vmcbraid" / "data"


def test_examples_are_the_package_data_not_a_copy():
    # examples/scenarios and examples/genome-paper.toml are links into the package data:
    # one copy, so a scenario added to either place is the same file
    assert (ROOT / "examples" / "scenarios").resolve() == (DATA / "scenarios").resolve()
    assert (ROOT / "examples" / "genome-paper.toml").resolve() == (DATA / "genome-paper.toml").resolve()
    assert (ROOT / "examples" / "evolve").resolve() == (DATA / "evolve").resolve()
    for name in ("paper-five-modules", "two-parents", "cycle"):
        assert (ROOT / "examples" / f"{name}.toml").resolve() == (DATA / "structures" / f"{name}.toml").resolve()
    assert builtin_config_names() == sorted(p.stem for p in (ROOT / "examples" / "evolve").glob("*.toml"))
    assert "reach" in builtin_config_names()
    assert {"characterisation", "interactive-growth", "autogrow"} <= set(builtin_scenario_names())
    assert builtin_scenario_names() == sorted(p.stem for p in (ROOT / "examples" / "scenarios").glob("*.toml"))


def test_every_builtin_scenario_loads_and_the_genome_is_the_papers():
    for name in builtin_scenario_names():
        sc = load_builtin_scenario(name)
        assert sc.name == name and sc.duration > 0 and sc.modules
    from vmcbraid.files import load_genome

    [paper] = [g for g in builtin_genomes() if g.name == "paper"]
    assert load_genome(ROOT / "src" / paper.resource) == Genome.PAPER


def test_every_builtin_evolve_config_grows_in_a_builtin_scenario(tmp_path, monkeypatch):
    from vmcbraid.evolve.config import load_evolve_config

    monkeypatch.chdir(tmp_path)  # nothing relative to the checkout
    for name in builtin_config_names():
        cfg = load_evolve_config(resolve_config(name))
        assert cfg.name == name and cfg.scenario.name in builtin_scenario_names()
        assert Path(cfg.scenario.source).resolve().parent == (DATA / "scenarios").resolve()
    assert resolve_config("reach") == Path(str(DATA / "evolve" / "reach.toml"))
    (tmp_path / "reach").write_text("a file wins")
    assert resolve_config("reach") == Path("reach")
    with pytest.raises(ConfigError, match=r"nosuch: file not found; .*built-in one \(reach"):
        resolve_config("nosuch")


def test_evolve_list_and_run_by_name(tmp_path):
    r = subprocess.run(
        VMCBRAID + ["evolve", "list", "--json"], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [c["name"] for c in doc["configs"]] == builtin_config_names()
    [reach] = [c for c in doc["configs"] if c["name"] == "reach"]
    assert reach["environment"] == "shelf" and reach["budget"] == 12
    r = subprocess.run(VMCBRAID + ["evolve", "list"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0 and "reach" in r.stdout and "vmcbraid evolve run NAME" in r.stdout
    r = subprocess.run(
        VMCBRAID + ["evolve", "run", "reac", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "vmcbraid evolve list" in r.stderr and "Traceback" not in r.stderr
    # a config of one's own grows in a built-in scenario by name; a wrong name is one error naming the key
    bad = tmp_path / "mine.toml"
    bad.write_text(
        'format = "vmcbraid.evolve"\nversion = 1\nenvironment = "shelfs"\n[evaluation]\nbudget = 3\n'
        "[objective]\nweights = { height = 1.0 }\n[optimiser]\ngenerations = 1\n"
    )
    r = subprocess.run(
        VMCBRAID + ["evolve", "run", str(bad), "--out", str(tmp_path / "y")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and f"{bad}:3: environment: no scenario file" in r.stderr and "shelf" in r.stderr, r.stderr


def test_a_scenario_added_to_the_folder_is_picked_up(tmp_path, monkeypatch):
    # the folder is read as it is: simulate a later example by pointing the package at a copy
    import vmcbraid.twin.builtin as builtin

    copy = tmp_path / "scenarios"
    shutil.copytree(DATA / "scenarios", copy)
    text = (copy / "autogrow.toml").read_text().replace('name = "autogrow"', 'name = "later"')
    (copy / "later.toml").write_text(text)
    monkeypatch.setattr(builtin, "_scenario_folder", lambda: copy)
    assert "later" in builtin_scenario_names()
    assert resolve_scenario("later").name == "later"


def test_resolve_prefers_an_existing_file_and_names_the_choices(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "characterisation").write_text((DATA / "scenarios" / "autogrow.toml").read_text())
    assert resolve_scenario("characterisation").name == "autogrow"  # the file, not the built-in
    with pytest.raises(
        ConfigError,
        match=r"nosuch: file not found; .*built-in scenario \(autogrow, calibration-room, characterisation, interactive-growth",
    ):
        resolve_scenario("nosuch")
    with pytest.raises(ConfigError, match=r"nosuch.toml: file not found"):
        resolve_scenario("nosuch.toml")


def test_twin_list_and_run_by_name(tmp_path):
    r = subprocess.run(VMCBRAID + ["twin", "list", "--json"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [s["name"] for s in doc["scenarios"]] == builtin_scenario_names()
    assert [g["name"] for g in doc["genomes"]] == ["paper"]
    r = subprocess.run(VMCBRAID + ["twin", "list"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0 and "characterisation" in r.stdout and "states A-J" in r.stdout
    r = subprocess.run(
        VMCBRAID + ["twin", "run", "characterisation", "--until", "610", "--json", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["scenario"] == "characterisation" and [e["label"] for e in summary["events"]][:3] == ["A", "B", "C"]
    r = subprocess.run(
        VMCBRAID + ["twin", "run", "characterisatio"], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert r.returncode == 2 and "vmcbraid twin list" in r.stderr and "Traceback" not in r.stderr


def _copy_project(dest: Path) -> Path:
    dest.mkdir()
    shutil.copy(ROOT / "pyproject.toml", dest)
    shutil.copy(ROOT / "README.md", dest)
    shutil.copytree(ROOT / "src", dest / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    return dest


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_wheel_installed_outside_the_checkout_runs_a_builtin_scenario(tmp_path):
    """Build the wheel, install it in a fresh venv (no checkout on the path), run from there."""
    src = _copy_project(tmp_path / "project")  # the build writes build/ and egg-info: not into the checkout
    dist = tmp_path / "dist"
    pip_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
        env=pip_env,
    )
    assert r.returncode == 0, r.stderr
    [wheel] = dist.glob("vmc_braid-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in builtin_scenario_names():
        assert f"vmcbraid/data/scenarios/{name}.toml" in names
    assert {"vmcbraid/data/genome-paper.toml", "vmcbraid/data/wiring-rn.toml"} <= names
    for name in builtin_config_names():
        assert f"vmcbraid/data/evolve/{name}.toml" in names

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    # the project's dependencies are the ones already installed here (fast, no downloads);
    # a path in a .pth file is added to sys.path but its own .pth files (this checkout's
    # editable install) are not run, so vmcbraid can only come from the wheel
    py = venv / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(site, "vmcbraid-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
        env=pip_env,
    )
    assert r.returncode == 0, r.stderr
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run(
        [str(py), "-c", "import vmcbraid; print(vmcbraid.__file__)"],
        capture_output=True,
        text=True,
        cwd=run_dir,
        env=env,
    )
    assert where.returncode == 0 and Path(where.stdout.strip()).is_relative_to(venv), where.stdout + where.stderr
    exe = str(venv / "bin" / "vmcbraid")
    r = subprocess.run([exe, "twin", "list"], capture_output=True, text=True, cwd=run_dir, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "characterisation" in r.stdout and str(venv) in r.stdout  # the folder inside the venv
    r = subprocess.run(
        [
            exe,
            "twin",
            "run",
            "interactive-growth",
            "--until",
            "400",
            "--json",
            "--no-progress",
            "--out",
            str(run_dir / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=run_dir,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["scenario"] == "interactive-growth" and Path(summary["source"]).is_relative_to(venv)
    assert (run_dir / "run" / "RPN1.csv").exists()
    # the built-in evolution configs, and a tiny search of one's own in a built-in scenario
    r = subprocess.run([exe, "evolve", "list"], capture_output=True, text=True, cwd=run_dir, env=env, timeout=60)
    assert r.returncode == 0 and "reach" in r.stdout and str(venv) in r.stdout, r.stderr
    (run_dir / "tiny.toml").write_text(
        'format = "vmcbraid.evolve"\nversion = 1\nenvironment = "shelf"\n'
        "[evaluation]\nbudget = 3\n[objective]\nweights = { height = 1.0 }\n"
        "[optimiser]\ngenerations = 1\npopulation = 4\n"
    )
    r = subprocess.run(
        [exe, "evolve", "run", "tiny.toml", "--out", "tiny", "--workers", "1", "--no-progress", "--json"],
        capture_output=True,
        text=True,
        cwd=run_dir,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["evaluations"] == 5 and info["failed"] == 0 and (run_dir / "tiny" / "best-genome.toml").exists()


def test_builtin_structures_and_genomes_by_name(tmp_path, monkeypatch):
    from vmcbraid.files import builtin_files, load_genome, load_structure, resolve_file

    monkeypatch.chdir(tmp_path)  # nothing relative to the checkout
    assert list(builtin_files("structure")) == ["cycle", "paper-five-modules", "two-parents"]
    assert list(builtin_files("genome")) == ["paper"]
    st, _ = load_structure("paper-five-modules")
    assert len(st) == 5 and st.free_leaf_count() == 6
    assert load_genome("paper") == Genome.PAPER
    (tmp_path / "paper").write_text("a file wins")
    assert resolve_file("paper", "genome") == Path("paper")
    with pytest.raises(ConfigError, match=r"nosuch: file not found; .*built-in structure \(cycle, paper-five-modules"):
        load_structure("nosuch")
    r = subprocess.run(VMCBRAID + ["solve", "--list", "--json"], capture_output=True, text=True, timeout=60)
    doc = json.loads(r.stdout)
    assert [s["name"] for s in doc["structures"]] == ["cycle", "paper-five-modules", "two-parents"]
    assert doc["structures"][1]["modules"] == 5 and doc["genomes"][0]["name"] == "paper"


def _without(package: str, argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """``vmcbraid ARGV`` in a Python where ``package`` cannot be imported (as without its extra)."""
    code = f"import sys; sys.modules[{package!r}] = None\nfrom vmcbraid.cli import main\nraise SystemExit(main({argv!r}))\n"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize(
    "package, argv, extra",
    [
        ("cma", ["evolve", "run", "reach", "--out", "r"], "evolve"),
        ("astral", ["twin", "run", "window-summer", "--out", "r"], "twin"),
        ("astral", ["demo", "--scenario", "window-winter", "--out", "r", "--no-dashboard"], "twin"),
        ("matplotlib", ["plot", "evolution", "r", "-o", "r/e.png"], "evolve"),
        ("zmq", ["keys", "new", "station", "--dir", "r"], "station"),
        ("dash", ["station", "listen", "--dashboard", "--csv", "r/station.csv"], "station"),
    ],
)
def test_a_command_checks_its_extras_before_it_creates_anything(tmp_path, package, argv, extra):
    r = _without(package, argv, tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line = r.stderr.strip()
    assert line.count("\n") == 0 and f"'{package}'" in line and f"pip install 'vmc-braid[{extra}]'" in line, line
    assert r.stdout == "" and not (tmp_path / "r").exists()


def test_twin_list_marks_the_scenarios_an_extra_is_missing_for(tmp_path):
    r = _without("astral", ["twin", "list", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    doc = {s["name"]: s for s in json.loads(r.stdout)["scenarios"]}
    assert doc["window-summer"]["missing"] == ["astral"] and doc["window-summer"]["extra"] == "twin"
    assert doc["interactive-growth"]["missing"] == [] and doc["interactive-growth"]["extra"] is None
    r = _without("astral", ["twin", "list"], tmp_path)
    marked = [ln.split()[0] for ln in r.stdout.splitlines() if "[needs astral: pip install 'vmc-braid[twin]']" in ln]
    assert marked == ["window-summer", "window-winter"]
