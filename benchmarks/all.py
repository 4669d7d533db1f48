"""Every benchmark in a bounded form, one after another, their figures into one JSON file.

``make bench`` runs this. Each benchmark runs as its own process with smaller sizes and
fewer repetitions than its defaults (the table ``BOUNDED`` below: the same measurements,
side by side with the former way where the benchmark has one, in minutes rather than tens
of minutes) and ``--json``; its output is shown as it comes, and the JSON object it prints
as its last line goes into the file under its name, with the command, how long it took and
its exit status. The file also holds the machine, the load average before and after, and
when it ran. A benchmark that fails, prints no JSON or runs past ``--timeout`` (stopped, with
the processes it started) is recorded as such, the others run on, and the exit status is 1;
so are the benchmarks left when ``--budget`` (10 minutes) is used up.

    .venv/bin/python benchmarks/all.py [--out runs/bench.json] [--only evolve solver ...]
        [--timeout 300] [--budget 600]
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _report import load, machine  # beside this file
from vmcbraid.files import atomic_write_text

HERE = Path(__file__).resolve().parent

BOUNDED: dict[str, list[str]] = {
    "solver": [
        "--sizes",
        "1000,10000",
        "--exact-sizes",
        "10000,100000",
        "--loop-seconds",
        "1",
        "--small-calls",
        "500",
        "--multi-size",
        "2000",
        "--several",
        "0.01,0.05",
        "--batch-sizes",
        "20,200,2000",
    ],
    "evolve": ["--genomes", "12", "--repeat", "1", "--batch", "64"],
    "link": ["--quick"],
    "station": ["--publishers", "500", "--duration", "5", "--backlog", "20"],
    "twin": ["--sizes", "5", "50", "--seconds", "30", "--repeat", "1"],
    "readers": ["--sizes", "1000", "4000", "--repeat", "2"],
    "dashboard": ["--sizes", "5", "50", "500"],
    "calibrate": ["--sizes", "8", "--seconds", "900"],
    "plant3d": ["--quick"],
    "startup": ["--repeat", "3"],
}
"""Each benchmark's bounded form: the arguments ``make bench`` gives it (besides ``--json``)."""


def run_one(name: str, args: list[str], timeout: float) -> dict:
    """Run ``benchmarks/NAME.py ARGS --json``, echo its output, return its record."""
    cmd = [sys.executable, str(HERE / f"{name}.py"), *args, "--json"]
    shown = " ".join([Path(sys.executable).name, f"benchmarks/{name}.py", *args, "--json"])
    print(f"\n===== {shown}", flush=True)
    t0 = time.perf_counter()
    lines: list[str] = []
    status: int | str
    # its own process group: a benchmark stopped at the timeout takes its helpers along
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=HERE.parent, start_new_session=True)

    def echo() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if not line.startswith("{"):
                print(line, end="", flush=True)

    reader = threading.Thread(target=echo, daemon=True)
    reader.start()
    try:
        status = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        status = "timeout"
    reader.join(timeout=10)
    seconds = time.perf_counter() - t0
    figures = None
    if lines and lines[-1].startswith("{"):
        try:
            figures = json.loads(lines[-1])
        except json.JSONDecodeError:
            figures = None
    print(f"===== {name}: {seconds:.0f} s, exit {status}", flush=True)
    return {"command": shown, "seconds": seconds, "exit": status, "figures": figures}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/bench.json", help="the JSON file of every figure (default runs/bench.json)")
    ap.add_argument("--only", nargs="+", choices=list(BOUNDED), help="run only these benchmarks")
    ap.add_argument(
        "--timeout", type=float, default=300.0, help="seconds one benchmark may take before it is stopped (default 300)"
    )
    ap.add_argument(
        "--budget", type=float, default=600.0, help="seconds for all of them (default 600); the rest are not run"
    )
    args = ap.parse_args()
    names = args.only or list(BOUNDED)
    started = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    before = load()
    print("vmcbraid benchmarks, bounded forms:", ", ".join(names))
    print("machine:", machine())
    print("load average before:", before)
    t0 = time.perf_counter()
    results = {}
    for name in names:
        left = args.budget - (time.perf_counter() - t0)
        if left <= 0:
            results[name] = {
                "command": None,
                "seconds": 0.0,
                "exit": "not run: the budget was used up",
                "figures": None,
            }
            continue
        results[name] = run_one(name, BOUNDED[name], min(args.timeout, left))
    total = time.perf_counter() - t0
    out = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine(),
        "started": started,
        "seconds": total,
        "load_before": before,
        "load_after": load(),
        "benchmarks": results,
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(out, indent=1) + "\n")
    failed = [n for n, r in results.items() if r["exit"] != 0 or r["figures"] is None]
    print(f"\n{len(names)} benchmarks in {total:.0f} s; figures in {path}")
    for n, r in results.items():
        print(f"   {n:10} {r['seconds']:6.0f} s  {'ok' if n not in failed else 'FAILED (exit ' + str(r['exit']) + ')'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
