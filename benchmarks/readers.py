"""Reading big files: the structure loader (and connectivity file) at 1k, 4k and 20k modules.

Each structure is a random tree (seeded): module k hangs from a random free leaf of the
modules before it, with light and tilt on every module, as `vmcbraid solve` reads it.
Times are wall seconds of `files.load_structure` (read, parse, validate, build) and of
`station.connectivity.parse_connectivity` on the same modules, best of --repeat; the
standard library's TOML parser alone is timed on the same text for comparison.

    .venv/bin/python benchmarks/readers.py [--sizes 1000 4000 20000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _report import Report, add_json_option  # beside this file
from vmcbraid.files import load_structure
from vmcbraid.station.connectivity import parse_connectivity


def tree_text(n: int, kind: str = "structure") -> str:
    rng = random.Random(n)
    out = [f'format = "vmcbraid.{kind}"', "version = 1", ""]
    free = ["RPN1-1", "RPN1-2"]
    extra = "light = [0.5, 0.25]\ntilt = [0.83, 0.83]\n" if kind == "structure" else ""
    out.append(f'[[module]]\nid = "RPN1"\n{extra}')
    for k in range(2, n + 1):
        port = free.pop(rng.randrange(len(free)))
        out.append(f'[[module]]\nid = "RPN{k}"\nparent = ["{port}"]\n{extra}')
        free += [f"RPN{k}-1", f"RPN{k}-2"]
    return "\n".join(out)


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 20000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--limit", type=float, default=120.0, help="skip larger sizes once one takes longer (s)")
    add_json_option(ap)
    args = ap.parse_args()
    report = Report("readers")
    report.start("vmcbraid benchmark: reading structure and connectivity files")
    print(f"{'modules':>8} {'bytes':>10} {'load_structure s':>17} {'of which tomllib s':>19} {'connectivity s':>15}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            path = Path(tmp) / f"s{n}.toml"
            path.write_text(tree_text(n))
            conn = tree_text(n, "connectivity")
            t_s = best(lambda path=path: load_structure(path), args.repeat)
            t_c = best(lambda conn=conn: parse_connectivity(conn, "c.toml"), args.repeat)
            text = path.read_text()
            t_t = best(lambda text=text: tomllib.loads(text), args.repeat)
            print(f"{n:>8} {path.stat().st_size:>10} {t_s:>17.3f} {t_t:>19.3f} {t_c:>15.3f}", flush=True)
            report.add(
                "sizes",
                modules=n,
                bytes=path.stat().st_size,
                load_structure_s=t_s,
                tomllib_s=t_t,
                connectivity_s=t_c,
            )
            if max(t_s, t_c) > args.limit:
                print("(larger sizes skipped)")
                break
    report.finish(args.json)


if __name__ == "__main__":
    main()
