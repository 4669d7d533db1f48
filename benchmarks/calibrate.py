"""`twin fit` on a one-hour recording: 8 modules and 50 modules, wall time per step.

A twin whose room differs from the nominal one (the lamp 20 cm off and 25 % brighter, one
photoresistor 20 % low, three times the link noise) records one hour: a random tree of N
modules (seeded) whose lamp goes off for ten minutes twice (so gains and the room light can
be told apart). The fit then starts from the nominal room, as `vmcbraid twin fit RUN
--scenario NOMINAL --report DIR` does: reading the recording, the story, the noise and the
light fit, and the three re-enactments (the scenario's room, the fitted one, the fitted one
again for the noise floor). Prints the wall and CPU time of each step, the machine and its load (the
recording itself is made first and not timed).

    .venv/bin/python benchmarks/calibrate.py [--sizes 8 50] [--seconds 3600] [--keep DIR] [--workers N]
"""

from __future__ import annotations

import argparse
import math
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _report import Report, add_json_option, load  # beside this file
from vmcbraid.calibrate.fit import fit_run, write_report
from vmcbraid.calibrate.recording import load_recording
from vmcbraid.calibrate.replay import mapper, reenactment_executor
from vmcbraid.twin.run import run_to_end
from vmcbraid.twin.scenario import parse_scenario

HEADER = """
format = "vmcbraid.scenario"
version = 1
duration = {duration}
seed = {seed}
[constants]
l_max = {l_max}
wait_min = 0.5
wait_max = 1.5
[link]
latency = 0.05
noise = {noise}
quantisation = 0.001
{sensors}
[environment]
ambient = 0.25
[[environment.lamp]]
id = "left"
position = {position}
direction = [1.0, 0.0, -0.2]
intensity = {intensity}
beam_width = 70.0
"""


def scenario_text(n: int, duration: float, truth: bool) -> str:
    rng = random.Random(n)
    text = HEADER.format(
        duration=duration,
        seed=7 if truth else 2018,
        l_max=n + 1,
        noise=0.009 if truth else 0.003,
        position="[-1.35, 0.1, 1.1]" if truth else "[-1.5, 0.0, 1.2]",
        intensity=1.0 if truth else 0.8,
        sensors="[sensors.photoresistor.RPN2-1]\ngain = [1.0, 0.8, 1.0, 1.0]" if truth else "",
    )
    text += '[[module]]\nid = "RPN1"\nlevel = "L0"\n'
    free = ["RPN1-1", "RPN1-2"]
    for k in range(2, n + 1):
        port = free.pop(rng.randrange(len(free)))
        level = "L1" if port.startswith("RPN1-") else "L2"
        text += f'[[module]]\nid = "RPN{k}"\nlevel = "{level}"\nparent = "{port}"\n'
        free += [f"RPN{k}-1", f"RPN{k}-2"]
    for off, on in ((0.25, 0.42), (0.6, 0.77)):
        text += f'[[event]]\nat = {off * duration:.1f}\naction = "lamp"\nid = "left"\non = false\n'
        text += f'[[event]]\nat = {on * duration:.1f}\naction = "lamp"\nid = "left"\non = true\n'
    return text


def cpu_seconds() -> float:
    """CPU seconds used so far by this process (with --workers 1 that is all of the fit's)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 50])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--keep", help="keep the recordings and reports in this folder")
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes for the re-enactments, 1..64 (default 1: every CPU second is this process's and counted; "
        "`twin fit` itself uses a pool of up to 3)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    report = Report("calibrate")
    report.start("vmcbraid benchmark: twin fit on a recording")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep or tmp)
        for n in args.sizes:
            run = base / f"rec-{n}"
            t = time.perf_counter()
            if (run / "summary.json").is_file():  # kept from an earlier run of the benchmark (--keep)
                made = "kept from before"
            else:
                sc = parse_scenario(scenario_text(n, args.seconds, truth=True), "truth.toml")
                tw = run_to_end(sc, run, connectivity_path=run / "connectivity.toml").twin
                made = f"{tw.iterations} iterations; made in {time.perf_counter() - t:.0f} s"
            nominal = parse_scenario(scenario_text(n, args.seconds, truth=False), "nominal.toml")
            print(f"\n{n} modules, {args.seconds:.0f} s recorded ({made})")
            print(f"  load before: {load()}")
            steps: list[tuple[str, float, float]] = []  # (step, wall, CPU)
            t0, c0 = time.perf_counter(), cpu_seconds()
            rec = load_recording(run)
            steps.append(("read the recording", time.perf_counter() - t0, cpu_seconds() - c0))
            marks: list[tuple[float, float]] = []

            def mark(line: str, marks: list[tuple[float, float]] = marks) -> None:
                marks.append((time.perf_counter(), cpu_seconds()))

            pool = reenactment_executor(args.workers, None, jobs=3)
            try:
                res = fit_run(rec, nominal, progress=mark, map_runs=mapper(pool))
            finally:
                pool.close()
            # fit_run says a line after the story, before the light fit and before the re-enactments
            edges = [(t0 + steps[0][1], c0 + steps[0][2]), *marks, (time.perf_counter(), cpu_seconds())]
            names = ["story", "noise (moments)", "light fit", "re-enactments, gaps"]
            for name, a, b in zip(names, edges, edges[1:]):
                steps.append((name, b[0] - a[0], b[1] - a[1]))
            w, cw = time.perf_counter(), cpu_seconds()
            write_report(res, base / f"report-{n}")
            steps.append(("report files", time.perf_counter() - w, cpu_seconds() - cw))
            total, cpu = time.perf_counter() - t0, cpu_seconds() - c0
            print(f"  {'step':<22} {'wall':>8} {'CPU':>8}")
            for name, s_wall, s_cpu in steps:
                print(f"  {name:<22} {s_wall:7.1f}s {s_cpu:7.1f}s")
            whose = "this process" if args.workers == 1 else f"this process only, not its {args.workers} workers"
            print(f"  {'total':<22} {total:7.1f}s {cpu:7.1f}s  (CPU: {whose}; load after: {load()})")
            pos = next(r for r in res.reported if r.key == "environment.lamp[left].position")
            err = math.dist(pos.after, (-1.35, 0.1, 1.1))
            print(
                f"  lamp position {pos.after} ({100 * err:.1f} cm from the truth); gap after {res.gaps['after'].score:.3f}"
            )
            report.add(
                "sizes",
                modules=n,
                recorded_s=args.seconds,
                workers=args.workers,
                steps_s={name: s_wall for name, s_wall, _ in steps},
                steps_cpu_s={name: s_cpu for name, _, s_cpu in steps},
                total_s=total,
                total_cpu_s=cpu,
                lamp_error_cm=100 * err,
                gap_after=res.gaps["after"].score,
            )
    report.finish(args.json)


if __name__ == "__main__":
    main()
