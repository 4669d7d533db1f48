"""How fast the command starts: ``vmcbraid node run`` to its first iteration and ``vmcbraid --help``.

The same commands run with two versions of the package side by side, alternating run by run:
"before" is the source tree of a git revision (``--before``, by default the last commit before
the start-up work; extracted with ``git archive`` into a temporary folder) and "now" is this
checkout's ``src``. Each is put first on ``PYTHONPATH`` for ``python -m vmcbraid``, with the
same interpreter and installed packages.

Both with the bytecode cache a user has (the modules compiled once, as pip does on install;
here into a temporary ``PYTHONPYCACHEPREFIX``) and without one (``PYTHONDONTWRITEBYTECODE=1``,
every module compiled from source at each start, as in an environment that sets it); one
run of each command per version and mode warms the caches first and is not counted.

For ``node run --mock`` (mock hardware on gpiozero's MockFactory, no station, a fresh state
file each run) the wall time is from starting the process to the line the node prints for
its first iteration; for ``--help`` to the process's end. CPU is the process's user + system
time (``os.wait4``), which a busy machine changes much less than the wall time. Also given:
how many modules the process had loaded, and whether numpy was among them (from a run with
``-X importtime``).

    .venv/bin/python benchmarks/startup.py [--repeat 7] [--before REV] [--json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

from _report import Report, add_json_option  # beside this file

ROOT = Path(__file__).resolve().parents[1]
BEFORE = "e4be8c7"
"""main before the start-up work (model's lazy names, the solver and numpy out of the command line)."""


def extract_src(rev: str, dest: Path) -> Path:
    """``src/`` of ``rev`` (a git revision of this repository) under ``dest``; returns the folder."""
    data = subprocess.run(["git", "archive", rev, "src"], cwd=ROOT, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    return dest / "src"


def env_for(src: Path, pycache: Path | None = None) -> dict[str, str]:
    """The environment that makes ``python -m vmcbraid`` run the package in ``src``: with the
    bytecode cache in ``pycache``, or (None) compiling every module at each start."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src)
    env.pop("VMCBRAID_RUN_FOR", None)
    env.pop("PYTHONPYCACHEPREFIX", None)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if pycache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def timed(cmd: list[str], env: dict[str, str], cwd: Path, until: str | None = None) -> tuple[float, float]:
    """Run ``cmd``; return (wall seconds to the first stdout line containing ``until``, or to
    its end without one; its CPU seconds, user + system). Fails on a non-zero exit."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    wall = None
    for line in proc.stdout:
        if until is not None and wall is None and until in line:
            wall = time.perf_counter() - t0
    _, status, usage = os.wait4(proc.pid, 0)
    end = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited with {proc.returncode}")
    if until is not None and wall is None:
        raise SystemExit(f"{' '.join(cmd)} printed no line with {until!r}")
    return (end if wall is None else wall), usage.ru_utime + usage.ru_stime


def imports(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[int, bool]:
    """(modules the command imported, whether numpy was one) from ``python -X importtime``."""
    out = subprocess.run(
        [cmd[0], "-X", "importtime", *cmd[1:]], env=env, cwd=cwd, capture_output=True, text=True, check=True
    )
    names = [ln.rsplit("|", 1)[1].strip() for ln in out.stderr.splitlines() if ln.startswith("import time:")][1:]
    return len(names), "numpy" in names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="runs of each command per version (default 7)")
    ap.add_argument("--before", default=BEFORE, help=f"the git revision to compare with (default {BEFORE})")
    add_json_option(ap)
    args = ap.parse_args()
    report = Report("startup")
    report.start("vmcbraid benchmark: start-up of `node run` (to its first iteration) and `--help`")
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="vmcbraid-startup-") as tmp:
        work = Path(tmp)
        versions = {"before": extract_src(args.before, work / "before"), "now": ROOT / "src"}
        print(f"before: {args.before} (git archive); now: {ROOT / 'src'}")
        subprocess.run(
            [py, "-m", "vmcbraid", "node", "init", str(work / "config")],
            env=env_for(versions["now"], work / "pyc-now"),
            check=True,
            capture_output=True,
        )
        node = [
            py,
            "-m",
            "vmcbraid",
            "node",
            "run",
            "--mock",
            "--genome",
            str(work / "config" / "genome.toml"),
            "--wiring",
            str(work / "config" / "wiring.toml"),
            "--iterations",
            "1",
        ]
        commands = {"node run": node, "--help": [py, "-m", "vmcbraid", "--help"]}
        modes = {"cached": True, "compiled": False}
        walls: dict[tuple[str, str, str], list[float]] = {}
        cpus: dict[tuple[str, str, str], list[float]] = {}

        def one(what: str, version: str, mode: str, run_dir: Path) -> tuple[float, float]:
            run_dir.mkdir(parents=True, exist_ok=True)
            env = env_for(versions[version], work / f"pyc-{version}" if modes[mode] else None)
            full = commands[what] + (["--state", "state.json", "--log", "log"] if what == "node run" else [])
            return timed(full, env, run_dir, until=" #1 " if what == "node run" else None)

        for i in range(args.repeat + 1):  # the first round warms the caches
            for mode in modes:
                for what in commands:
                    for version in versions:
                        wall, cpu = one(what, version, mode, work / f"{version}-{mode}-{i}")
                        if i:
                            walls.setdefault((what, version, mode), []).append(wall)
                            cpus.setdefault((what, version, mode), []).append(cpu)
        print(f"{args.repeat} runs each, alternating; wall: median (best); CPU: median")
        print(f"{'command':<10} {'bytecode':<9} {'version':<7} {'wall s':>15} {'CPU s':>7} {'modules':>8} {'numpy':>6}")
        for what, cmd in commands.items():
            for mode, cached in modes.items():
                for version, src in versions.items():
                    run_dir = work / f"{version}-imports"
                    run_dir.mkdir(exist_ok=True)
                    full = cmd + (["--state", "state.json", "--log", "log"] if what == "node run" else [])
                    n_mod, numpy = imports(full, env_for(src, work / f"pyc-{version}" if cached else None), run_dir)
                    w, c = walls[(what, version, mode)], cpus[(what, version, mode)]
                    row = {
                        "command": what,
                        "bytecode": mode,
                        "version": version,
                        "wall_median_s": statistics.median(w),
                        "wall_best_s": min(w),
                        "cpu_median_s": statistics.median(c),
                        "modules": n_mod,
                        "numpy": numpy,
                    }
                    report.add("runs", **row)
                    print(
                        f"{what:<10} {mode:<9} {version:<7} {row['wall_median_s']:>7.3f} ({row['wall_best_s']:.3f}) "
                        f"{row['cpu_median_s']:>7.3f} {n_mod:>8} {'yes' if numpy else 'no':>6}"
                    )
    report.finish(args.json)


if __name__ == "__main__":
    main()
