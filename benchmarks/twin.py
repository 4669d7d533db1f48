"""Twin fast mode: simulated seconds per wall second for 5, 50 and 500 modules.

Each structure is a random tree (seeded) under the interactive-growth environment; modules
wait 0.5–1.5 s (virtual) between iterations, so a module does about one iteration per
simulated second. Measured side by side in one run: without files, and with every module
writing its CSV log and state file (as ``vmcbraid twin run --out DIR`` does). The set-up
(geometry, light with self-shading, nodes) is timed apart.

    .venv/bin/python benchmarks/twin.py [--sizes 5 50 500] [--seconds 120] [--repeat 3]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _report import Report, add_json_option  # beside this file
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.runfiles import open_run_files
from vmcbraid.twin.scenario import parse_scenario

HEADER = """
format = "vmcbraid.scenario"
version = 1
duration = {duration}
seed = 1
[constants]
l_max = {l_max}
wait_min = 0.5
wait_max = 1.5
[link]
latency = 0.05
noise = 0.003
quantisation = 0.001
[environment]
ambient = 0.25
[[environment.lamp]]
id = "left"
position = [-1.5, 0.0, 1.2]
direction = [1.0, 0.0, -0.2]
intensity = 0.8
beam_width = 70.0
"""


def tree_text(n: int, duration: float) -> str:
    rng = random.Random(n)
    text = HEADER.format(duration=duration, l_max=n + 1)
    text += '[[module]]\nid = "RPN1"\nlevel = "L0"\n'
    free = ["RPN1-1", "RPN1-2"]
    for k in range(2, n + 1):
        port = free.pop(rng.randrange(len(free)))
        text += f'[[module]]\nid = "RPN{k}"\nlevel = "L2"\nparent = "{port}"\n'
        free += [f"RPN{k}-1", f"RPN{k}-2"]
    return text


def measure(n: int, seconds: float, files: bool) -> tuple[float, float, int]:
    sc = parse_scenario(tree_text(n, seconds), f"tree-{n}.toml")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        twin = Twin(sc, open_run_files(sc, tmp if files else None))
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        twin.run()
        wall = time.perf_counter() - t0
        iterations = twin.iterations
        twin.close()
    return setup, seconds / wall, iterations


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 50, 500])
    ap.add_argument("--seconds", type=float, default=120.0, help="simulated seconds per run (default 120)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure; the best is shown (default 3)")
    add_json_option(ap)
    args = ap.parse_args()
    report = Report("twin")
    report.start("vmcbraid benchmark: the asynchronous twin's speed")
    print(f"simulated {args.seconds:g} s per run, best of {args.repeat}; ratio = simulated seconds per wall second")
    print(
        f"{'modules':>8} {'set-up s':>9} {'iterations':>11} {'no files':>10} {'CSV+state':>10} {'files/no files':>15}"
    )
    for n in args.sizes:
        runs = [measure(n, args.seconds, files=False) for _ in range(args.repeat)]
        setup = min(r[0] for r in runs)
        fast = max(r[1] for r in runs)
        iters = runs[0][2]
        slow = max(measure(n, args.seconds, files=True)[1] for _ in range(args.repeat))
        print(f"{n:>8} {setup:>9.2f} {iters:>11} {fast:>9.0f}x {slow:>9.0f}x {slow / fast:>15.2f}")
        report.add(
            "sizes",
            modules=n,
            setup_s=setup,
            iterations=iters,
            realtime_ratio_no_files=fast,
            realtime_ratio_files=slow,
        )
    report.finish(args.json)


if __name__ == "__main__":
    main()
