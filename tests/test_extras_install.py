"""Each extra alone: the wheel installed by pip in a fresh virtual environment with one extra
(or none), then what that extra promises is run from there, and what it does not bring is
refused with one line naming the extra, before anything is created.

pip resolves the wheel's own metadata against the package index (its cache is warm here);
``--no-compile`` and the test's own pip (``pip --python``) keep an install to tens of seconds.
Each install is bounded; a pip that cannot reach the index skips the case instead of failing.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, free_port

pytestmark = [pytest.mark.slow]

ENV = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "VMCBRAID_RUN_FOR")}

EVOLVE_TINY = """format = "vmcbraid.evolve"
version = 1
name = "tiny"
seed = 1
environment = "shelf"
[evaluation]
budget = 4
[objective]
weights = { height = 1.0 }
[optimiser]
generations = 1
population = 3
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built from a copy of the sources (the build writes beside them)."""
    work = tmp_path_factory.mktemp("wheel")
    src = work / "project"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src)
    shutil.copytree(ROOT / "src", src / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(work / "dist"), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
        env=ENV,
    )
    assert r.returncode == 0, r.stderr
    [found] = (work / "dist").glob("vmc_braid-*.whl")
    return found


def _install(tmp_path: Path, wheel: Path, extra: str | None) -> Path:
    """A fresh venv (no pip of its own) with the wheel and one extra; its bin folder."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    spec = f"{wheel}[{extra}]" if extra else str(wheel)
    r = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q", "--no-compile", spec],
        capture_output=True,
        text=True,
        timeout=900,
        env=ENV,
    )
    if r.returncode != 0 and ("Could not find a version" in r.stderr or "No matching distribution" in r.stderr):
        pytest.skip(f"pip cannot reach the package index: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    return venv / "bin"


def _run(bin_: Path, cwd: Path, *args: str, timeout: float = 300, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_ / "vmcbraid"), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env={**ENV, **env},
    )


def _ok(r: subprocess.CompletedProcess[str]) -> str:
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    return r.stdout


def _refused(r: subprocess.CompletedProcess[str], package: str, extra: str) -> None:
    """One error line naming the package and the extra that brings it, exit status 2."""
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vmcbraid: error: "), r.stderr
    assert f"'{package}'" in lines[0] and f"pip install 'vmc-braid[{extra}]'" in lines[0], lines[0]


def _installed(bin_: Path, *names: str) -> dict[str, bool]:
    code = "import importlib.util, json, sys; print(json.dumps({n: importlib.util.find_spec(n) is not None for n in sys.argv[1:]}))"
    r = subprocess.run([str(bin_ / "python"), "-c", code, *names], capture_output=True, text=True, env=ENV, check=True)
    return json.loads(r.stdout)


@pytest.mark.timeout(1200)
def test_the_core_alone_solves_runs_the_twin_and_names_the_extra_for_the_rest(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, None)
    assert not any(_installed(bin_, "zmq", "pandas", "matplotlib", "astral", "cma", "gpiozero").values())
    work = tmp_path / "work"
    work.mkdir()
    # the built-in structures and genomes ship in the wheel
    out = _ok(_run(bin_, work, "solve", "paper-five-modules", "--genome", "paper"))
    assert "structure paper-five-modules: 5 modules, 6 free leaves" in out and "RPN5-1" in out
    assert "paper-five-modules" in _ok(_run(bin_, work, "solve", "--list"))
    assert _run(bin_, work, "solve", "cycle").returncode == 4
    _ok(_run(bin_, work, "twin", "run", "interactive-growth", "--until", "900", "--out", "run", "--no-progress"))
    assert (work / "run" / "station.csv").is_file()
    # the twin list marks what this installation cannot run, and names the extra
    listed = _ok(_run(bin_, work, "twin", "list"))
    summer = next(ln for ln in listed.splitlines() if ln.strip().startswith("window-summer"))
    assert "[needs astral: pip install 'vmc-braid[twin]']" in summer
    assert "needs" not in next(ln for ln in listed.splitlines() if ln.strip().startswith("interactive-growth"))
    # every command that needs more is one line naming the extra, and creates nothing first
    _refused(_run(bin_, work, "twin", "run", "window-summer", "--out", "ws"), "astral", "twin")
    _refused(_run(bin_, work, "evolve", "run", "reach", "--out", "r"), "cma", "evolve")
    _refused(_run(bin_, work, "plot", "growth", "run", "-o", "g.png"), "matplotlib", "station")
    _refused(_run(bin_, work, "export", "run", "-o", "p.glb"), "trimesh", "station")
    _refused(_run(bin_, work, "station", "dashboard", "--replay", "run"), "dash", "station")
    _refused(_run(bin_, work, "keys", "new", "station", "--dir", "keys"), "zmq", "station")
    node = ("--genome", "g.toml", "--wiring", "w.toml", "--state", "n/s.json", "--log", "n", "--iterations", "1")
    _refused(_run(bin_, work, "node", "run", "--mock", *node), "gpiozero", "pi")
    assert sorted(p.name for p in work.iterdir()) == ["run"]
    # the demo needs nothing more: without the station's packages it runs in-process, no dashboard
    r = _run(bin_, work, "demo", "--speed", "2000", "--duration", "120", "--out", "demo")
    assert "the dashboard reads the twin's records in-process" in _ok(r)
    assert "running without the dashboard" in r.stderr and "pip install 'vmc-braid[station]'" in r.stderr
    assert (work / "demo" / "summary.json").is_file()


@pytest.mark.timeout(1200)
def test_the_pi_extra_runs_a_module_on_the_mock_board(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "pi")
    work = tmp_path / "work"
    work.mkdir()
    _ok(_run(bin_, work, "node", "init", "config"))
    out = _ok(
        _run(
            bin_,
            work,
            *("node", "run", "--mock", "--genome", "config/genome.toml", "--wiring", "config/wiring.toml"),
            *("--state", "node/state.json", "--log", "node/log", "--module", "RPN1", "--iterations", "3"),
            *("--wait-max", "0.1"),
        )
    )
    assert (work / "node" / "log").exists() and (work / "node" / "state.json").is_file(), out
    _ok(_run(bin_, work, "node", "selftest", "--mock", "--no-ask"))
    _refused(_run(bin_, work, "station", "dashboard", "--replay", "node/log"), "dash", "station")


@pytest.mark.timeout(1200)
def test_the_station_extra_listens_replays_plots_and_exports(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "station")
    work = tmp_path / "work"
    work.mkdir()
    _ok(_run(bin_, work, "twin", "run", "interactive-growth", "--until", "900", "--out", "run", "--no-progress"))
    _ok(_run(bin_, work, "plot", "growth", "run", "-o", "growth.png"))
    _ok(_run(bin_, work, "plot", "module", "run", "--module", "RPN1", "-o", "rpn1.png"))
    assert "poses from the twin" in _ok(_run(bin_, work, "export", "run", "-o", "plant.glb"))
    assert (work / "growth.png").stat().st_size > 10_000 and (work / "plant.glb").stat().st_size > 1000
    out = _ok(
        _run(bin_, work, "station", "dashboard", "--replay", "run", "--port", str(free_port()), "--duration", "3")
    )
    assert "replaying 1 file" in out and "stopped at" in out
    _ok(
        _run(
            bin_,
            work,
            "station",
            "listen",
            "--endpoint",
            f"tcp://127.0.0.1:{free_port()}",
            "--csv",
            "st.csv",
            "--duration",
            "2",
        )
    )
    _ok(_run(bin_, work, "keys", "new", "station", "--dir", "keys"))
    _refused(_run(bin_, work, "evolve", "run", "reach", "--out", "r"), "cma", "evolve")
    assert not (work / "r").exists()


@pytest.mark.timeout(1200)
def test_the_twin_extra_runs_the_sun_scenarios(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "twin")
    work = tmp_path / "work"
    work.mkdir()
    assert "needs" not in _ok(_run(bin_, work, "twin", "list"))
    out = _ok(_run(bin_, work, "twin", "run", "window-summer", "--until", "600", "--json", "--no-progress"))
    assert json.loads(out)["scenario"] == "window-summer"


@pytest.mark.timeout(1200)
def test_the_notebook_extra_runs_the_python_api(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "notebook")
    code = (
        "import vmcbraid\n"
        "run = vmcbraid.run_scenario('window-winter', out='run', until=600)\n"
        "df = vmcbraid.read_log(run.station_csv)\n"
        "print(len(df), sorted(df['module'].unique()))\n"
        "vmcbraid.growth_figure(run.out).savefig('growth.png', dpi=80)\n"
    )
    r = subprocess.run([str(bin_ / "python"), "-c", code], capture_output=True, text=True, cwd=tmp_path, env=ENV)
    assert r.returncode == 0, r.stderr
    assert "'RPN1'" in r.stdout and (tmp_path / "growth.png").stat().st_size > 5000


@pytest.mark.timeout(1200)
def test_the_evolve_extra_evolves_and_draws_the_search(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "evolve")
    work = tmp_path / "work"
    work.mkdir()
    (work / "tiny.toml").write_text(EVOLVE_TINY)
    _ok(_run(bin_, work, "evolve", "run", "tiny.toml", "--out", "r", "--workers", "1", "--no-progress"))
    assert (work / "r" / "best-genome.toml").is_file()
    _ok(_run(bin_, work, "plot", "evolution", "r", "-o", "evolution.png"))
    assert (work / "evolution.png").stat().st_size > 10_000
    _refused(_run(bin_, work, "station", "dashboard", "--replay", "r"), "dash", "station")


@pytest.mark.timeout(1200)
def test_the_calibrate_extra_compares_two_runs_with_its_figure(wheel, tmp_path):
    bin_ = _install(tmp_path, wheel, "calibrate")
    work = tmp_path / "work"
    work.mkdir()
    for name, until in (("a", "900"), ("b", "1100")):
        _ok(_run(bin_, work, "twin", "run", "interactive-growth", "--until", until, "--out", name, "--no-progress"))
    _ok(_run(bin_, work, "twin", "compare", "a", "b", "-o", "gap.png"))
    assert (work / "gap.png").stat().st_size > 10_000
    _refused(_run(bin_, work, "export", "a", "-o", "p.glb"), "trimesh", "station")
