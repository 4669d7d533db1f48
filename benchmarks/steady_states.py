"""Every stable steady state, with the default settings, against a brute force (issue figures).

Random families of structures with loops (3–10 modules; ``dag``: each new module on 1–3 free
leaves of those before it; ``roots``: two or three roots, the first child joining two of them;
``chain``: chains of loops), leaf sensors uniform in [0, 1], the paper's genome. Each is solved
by ``steady_states`` with its defaults and by the brute force of ``tests/helpers/bruteforce.py``
(its own equations and iteration; ``--brute-starts`` starts, half with nothing sent and half
with the flows their vessels carry already running, vessels at random scales). Printed: per
family the stable states the brute force found, those the solver missed, the missed ones whose
suggested leaf no reported state suggests, claims the brute force contradicts
(``suggestion_same_in_all``, ``unique``, ``history_dependent``), how many lists are proved
complete, and the solver's time (median and largest, by size).

    python benchmarks/steady_states.py [--structures 60] [--brute-starts 600] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from _report import Report, add_json_option  # beside this file
from vmcbraid.model import CompiledStructure, Genome, RunConstants
from vmcbraid.model.multistart import steady_states

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "helpers"))
from bruteforce import brute_force, compare, random_family

PAPER = Genome.PAPER
REPORT = Report("steady_states")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--structures", type=int, default=60, help="structures per family")
    ap.add_argument("--brute-starts", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--families", default="dag,roots,chain")
    ap.add_argument("--verbose", action="store_true", help="one line per structure")
    add_json_option(ap)
    args = ap.parse_args()
    REPORT.start("# every stable steady state with the default settings, against a brute force")
    head = (
        f"{'family':>7} {'structures':>10} {'brute states':>12} {'missed':>7} {'missed %':>8} "
        f"{'new suggestion':>14} {'claims wrong':>12} {'complete':>8} {'≤6 complete':>10} {'time median':>11} "
        f"{'time max':>9} {'CPU max':>9}"
    )
    print(head)
    by_size: dict[int, list[float]] = {}
    why: dict[str, int] = {}
    cpu_by_size: dict[int, list[float]] = {}
    total = [0, 0, 0, 0]
    for i, fam in enumerate(args.families.split(",")):
        rng = np.random.default_rng([args.seed, i])
        brute_n = missed = changes = wrong = complete = small = small_complete = 0
        times: list[float] = []
        cpu: list[float] = []
        done = 0
        while done < args.structures:
            s = random_family(rng, fam)
            cs = CompiledStructure.from_structure(s)
            if cs.is_forest():
                continue
            done += 1
            c = RunConstants.for_max_leaves(max(1, s.free_leaf_count()))
            t0, c0 = time.perf_counter(), time.process_time()
            res = steady_states(cs, PAPER, c)
            dt = time.perf_counter() - t0
            times.append(dt)
            cpu.append(time.process_time() - c0)
            by_size.setdefault(cs.n, []).append(dt)
            cpu_by_size.setdefault(cs.n, []).append(cpu[-1])
            net, brute, unsettled = brute_force(s, PAPER, c, starts=args.brute_starts, seed=done)
            cmp = compare(res, net, brute)
            brute_n += cmp.brute
            missed += len(cmp.missed)
            changes += len(cmp.changes_suggestion)
            wrong += bool(cmp.claims_wrong)
            complete += res.complete
            if cs.n <= 6:
                small += 1
                small_complete += res.complete
                if not res.complete:
                    why[str(res.coverage.why_not).split(" within ")[0]] = (
                        why.get(str(res.coverage.why_not).split(" within ")[0], 0) + 1
                    )
            if args.verbose or cmp.missed or cmp.claims_wrong:
                print(
                    f"   {fam} #{done}: {cs.n} modules, {len(cs.multi_parent())} on several parents; brute "
                    f"{cmp.brute} (unsettled starts {unsettled}), reported {cmp.reported} "
                    f"(+{len(res.unstable)} unstable, {len(res.cycles)} cycles), missed {len(cmp.missed)}, "
                    f"new suggestion {len(cmp.changes_suggestion)}, wrong {cmp.claims_wrong}, complete {res.complete}, "
                    f"{dt:.2f} s ({cpu[-1]:.2f} s CPU)"
                )
        total = [total[0] + brute_n, total[1] + missed, total[2] + changes, total[3] + wrong]
        pct = 100.0 * missed / max(brute_n, 1)
        print(
            f"{fam:>7} {done:>10} {brute_n:>12} {missed:>7} {pct:>7.1f}% {changes:>14} {wrong:>12} "
            f"{complete:>8} {f'{small_complete}/{small}':>10} {np.median(times):>10.2f}s {max(times):>8.2f}s "
            f"{max(cpu):>8.2f}s"
        )
        REPORT.add(
            "families",
            family=fam,
            structures=done,
            brute_states=brute_n,
            missed=missed,
            missed_percent=pct,
            new_suggestion=changes,
            claims_wrong=wrong,
            complete=complete,
            small=small,
            small_complete=small_complete,
            seconds_median=float(np.median(times)),
            seconds_max=max(times),
            cpu_seconds_max=max(cpu),
        )
    print(
        f"{'all':>7} {'':>10} {total[0]:>12} {total[1]:>7} {100.0 * total[1] / max(total[0], 1):>7.1f}% "
        f"{total[2]:>14} {total[3]:>12}"
    )
    print("solver time by modules: " + ", ".join(f"{n}: max {max(t):.2f} s" for n, t in sorted(by_size.items())))
    print(
        "solver CPU time by modules: " + ", ".join(f"{n}: max {max(t):.2f} s" for n, t in sorted(cpu_by_size.items()))
    )
    for reason, k in why.items():
        print(f"not complete at <= 6 modules ({k}): {reason}")
    REPORT.set("not_complete_small", why)
    REPORT.set("seconds_max_by_modules", {n: max(t) for n, t in sorted(by_size.items())})
    REPORT.set("cpu_seconds_max_by_modules", {n: max(t) for n, t in sorted(cpu_by_size.items())})
    REPORT.set(
        "total", {"brute_states": total[0], "missed": total[1], "new_suggestion": total[2], "claims_wrong": total[3]}
    )
    REPORT.finish(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
