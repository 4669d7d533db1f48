"""Node-updates per second of the reference solver: vectorised engine vs per-module loop.

A node-update is one module computing one iteration (R in, S in, V, R out, S out).
Random trees are grown by attaching each module to a uniformly chosen free leaf.
Both engines run the same trees in this one run; the loop engine calls the per-module
``step`` that the Pi runtime calls, and runs only as many iterations as fit its time budget.

    python benchmarks/solver.py [--sizes 1000,10000,100000,1000000] [--loop-seconds 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from vmcbraid.model import CompiledStructure, Genome, RunConstants, solve_arrays


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def rate(cs: CompiledStructure, c: RunConstants, engine: str, iterations: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    a = solve_arrays(cs, Genome.PAPER, c, engine=engine, max_iterations=iterations, tolerance=0.0)
    dt = time.perf_counter() - t0
    return cs.n * a.iterations / dt, a.iterations


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000,1000000")
    ap.add_argument("--vector-iterations", type=int, default=50)
    ap.add_argument("--loop-seconds", type=float, default=3.0, help="time budget per size for the loop engine")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"machine: {machine()}")
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print()
    print(f"{'modules':>10} {'depth':>6} {'vector upd/s':>14} {'loop upd/s':>12} {'ratio':>8} {'converged in':>13}")
    for n in sizes:
        rng = np.random.default_rng(args.seed)
        cs = CompiledStructure.random_tree(n, rng)
        c = RunConstants.for_max_leaves(n + 1)
        depth = _depth(cs)
        # warm-up, then timed
        rate(cs, c, "vector", 2)
        v_rate, _ = rate(cs, c, "vector", args.vector_iterations)
        # the loop engine: estimate one iteration, then run what fits in the budget
        one, _ = rate(cs, c, "step", 1)
        loop_its = max(1, min(args.vector_iterations, int(args.loop_seconds * one / n)))
        l_rate, _ = rate(cs, c, "step", loop_its) if loop_its > 1 else (one, 1)
        conv = solve_arrays(cs, Genome.PAPER, c, engine="vector", max_iterations=100_000)
        print(
            f"{n:>10} {depth:>6} {v_rate:>14.3e} {l_rate:>12.3e} {v_rate / l_rate:>7.0f}x {conv.iterations:>8} its"
        )
    return 0


def _depth(cs: CompiledStructure) -> int:
    depth = np.zeros(cs.n, dtype=np.int64)
    for p, ch in zip(cs.e_parent.tolist(), cs.e_child.tolist()):  # parents come first
        depth[ch] = depth[p] + 1
    return int(depth.max())


if __name__ == "__main__":
    raise SystemExit(main())
