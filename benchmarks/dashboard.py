#!/usr/bin/env python3
"""Server-side cost of one dashboard refresh, by structure size, against the 1 s budget.

Per refresh the dashboard takes a snapshot, builds the plant drawing (layout, colours,
widths, suggestion) and serialises the cytoscape elements. Values come from the reference
solver's steady state of random trees (S per leaf from V = S^β). Prints one table; asserts
nothing.

Usage: .venv/bin/python benchmarks/dashboard.py
"""

from __future__ import annotations

import argparse
import json
import random
import time

from _report import Report, add_json_option  # beside this file
from vmcbraid.model import Genome, RunConstants, Structure, solve
from vmcbraid.telemetry.health import ModuleStatus
from vmcbraid.telemetry.schema import IterationRecord
from vmcbraid.views.dashboard import plant_elements
from vmcbraid.views.plant import build_plant
from vmcbraid.views.view import StationSnapshot


def snapshot_of(n: int, seed: int = 1) -> StationSnapshot:
    rng = random.Random(seed)
    st = Structure()
    st.add_module("RPN1", light=(rng.random(), rng.random()))
    for k in range(2, n + 1):
        port = rng.choice(st.free_leaves())
        st.add_module(f"RPN{k}", "L1", light=(rng.random(), rng.random()))
        st.attach(f"RPN{k}", port)
    sol = solve(st, Genome.PAPER, RunConstants.for_max_leaves(n + 1))
    snap = StationSnapshot(time=1000.0)
    for m in st:
        V = [sol.V[f"{m.id}-{i}"] for i in (1, 2)]
        snap.records[m.id] = IterationRecord(
            module=m.id,
            boot_id="b",
            iteration=1,
            time=999.0,
            genome_checksum="x",
            R_in=[None if not m.parents else sol.R[m.id], None, None],
            R=sol.R[m.id],
            generated=not m.parents,
            S=[v**0.5 for v in V],
            V=V,
            R_out=[sol.R_port[f"{m.id}-{i}"] for i in (1, 2)],
            S_m=sol.S[m.id],
            S_out=[sol.S[m.id] if m.parents else None, None, None],
            parent_connected=[bool(m.parents), False, False],
            child_connected=[st.child_at(f"{m.id}-{i}") is not None for i in (1, 2)],
        )
        snap.status[m.id] = ModuleStatus(m.id, last_seen=999.0)
        snap.parents[m.id] = [str(p) for p in m.parents]
    return snap


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 50, 500, 2000], help="modules (default 5 50 500 2000)")
    add_json_option(ap)
    args = ap.parse_args()
    report = Report("dashboard")
    report.start("vmcbraid benchmark: one dashboard refresh, server side")
    print(f"{'modules':>8} {'build_plant ms':>15} {'elements+json ms':>17} {'JSON kB':>8} {'share of 1 s':>13}")
    for n in args.sizes:
        snap = snapshot_of(n)
        t_plant = best_of(lambda snap=snap: build_plant(snap))
        plant = build_plant(snap)
        t_json = best_of(lambda plant=plant: json.dumps(plant_elements(plant)))
        size = len(json.dumps(plant_elements(plant))) / 1000
        print(f"{n:>8} {1000 * t_plant:>15.2f} {1000 * t_json:>17.2f} {size:>8.0f} {100 * (t_plant + t_json):>12.1f}%")
        report.add(
            "sizes",
            modules=n,
            build_plant_ms=1000 * t_plant,
            elements_json_ms=1000 * t_json,
            json_kB=size,
            share_of_1s=t_plant + t_json,
        )
    report.finish(args.json)


if __name__ == "__main__":
    main()
