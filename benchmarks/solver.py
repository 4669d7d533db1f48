"""The reference solver, side by side in one run (figures in docs/performance.md).

Sections (``--sections``, default all):

* ``rate``  — node-updates per second of the synchronous iteration: vectorised engine vs the
  per-module loop that calls the ``step()`` a Pi runs. A node-update is one module computing
  one iteration. The loop engine runs only as many iterations as fit ``--loop-seconds``.
* ``exact`` — time to the steady state on random trees: the exact two-pass engine vs
  iterating (the vector engine to tolerance 1e-12), the ratio, and how far apart they are.
* ``small`` — one steady state of a 20-module tree, per call: the exact engine on a compiled
  structure reused with new sensors each call (as a growth evaluator calls it), the same
  compiling the structure every call, and iterating.
* ``multi`` — ``steady_states`` with 16 starts on structures with loops (modules with 2–3
  parents): time, states and cycles found, vectorised across the starts vs the 16 starts
  one after another; and on a tree of the same size (one exact pass: multi-start costs
  nothing there).

Random trees attach each module to a uniformly chosen free leaf; structures with loops
also plug a module into one or two more free leaves with probability ``--several``.

    python benchmarks/solver.py [--sections rate,exact,small,multi] [--sizes ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _report import Report, add_json_option  # beside this file
from vmcbraid.model import CompiledStructure, Genome, RunConstants, solve, solve_arrays, steady_state
from vmcbraid.model.multistart import steady_states

PAPER = Genome.PAPER
REPORT = Report("solver")


def best_of(f, repeat: int) -> float:
    """The fastest of ``repeat`` runs of ``f()`` in seconds (the least disturbed by others)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def _constants(cs: CompiledStructure) -> RunConstants:
    return RunConstants.for_max_leaves(max(1, int((cs.leaf_edge < 0).sum())))


# --- rate -------------------------------------------------------------------------------------
def rate(cs: CompiledStructure, c: RunConstants, engine: str, iterations: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    a = solve_arrays(cs, PAPER, c, engine=engine, max_iterations=iterations, tolerance=0.0)
    dt = time.perf_counter() - t0
    return cs.n * a.iterations / dt, a.iterations


def section_rate(sizes: list[int], args: argparse.Namespace) -> None:
    print("## node-updates per second: vector engine vs per-module loop (iterating)")
    print(f"{'modules':>10} {'depth':>6} {'vector upd/s':>14} {'loop upd/s':>12} {'ratio':>8} {'converged in':>13}")
    for n in sizes:
        cs = CompiledStructure.random_tree(n, np.random.default_rng(args.seed))
        c = _constants(cs)
        rate(cs, c, "vector", 2)
        v_rate, _ = rate(cs, c, "vector", args.vector_iterations)
        one, _ = rate(cs, c, "step", 1)
        loop_its = max(1, min(args.vector_iterations, int(args.loop_seconds * one / n)))
        l_rate, _ = rate(cs, c, "step", loop_its) if loop_its > 1 else (one, 1)
        conv = solve_arrays(cs, PAPER, c, engine="vector", max_iterations=100_000)
        depth = cs.tree_plan().levels - 1
        print(f"{n:>10} {depth:>6} {v_rate:>14.3e} {l_rate:>12.3e} {v_rate / l_rate:>7.0f}x {conv.iterations:>8} its")
        REPORT.add(
            "rate",
            modules=n,
            depth=depth,
            vector_updates_per_s=v_rate,
            loop_updates_per_s=l_rate,
            ratio=v_rate / l_rate,
            iterations=conv.iterations,
        )
    print()


# --- exact ------------------------------------------------------------------------------------
def section_exact(sizes: list[int], args: argparse.Namespace) -> None:
    print("## time to the steady state on random trees: exact two passes vs iterating to 1e-12")
    print("   numbering 'created': modules in the order they were attached (random_tree);")
    print("   'breadth-first': the same tree renumbered level by level (CompiledStructure.breadth_first)")
    print(
        f"{'modules':>10} {'depth':>6} {'numbering':>14} {'exact':>10} {'iterating':>10} {'its':>5} {'ratio':>7} "
        f"{'max |dR|':>9} {'plan':>9}"
    )
    for n in sizes:
        created = CompiledStructure.random_tree(n, np.random.default_rng(args.seed))
        c = _constants(created)
        for label, cs in (("created", created), ("breadth-first", created.breadth_first())):
            t_plan = best_of(lambda cs=cs: cs._cache.clear() or cs.tree_plan(), 1)
            repeat = 5 if n <= 100_000 else 3
            t_exact = best_of(lambda cs=cs, c=c: solve_arrays(cs, PAPER, c, engine="exact"), repeat)
            it = solve_arrays(cs, PAPER, c, engine="vector")
            t_iter = best_of(lambda cs=cs, c=c: solve_arrays(cs, PAPER, c, engine="vector"), max(1, repeat - 2))
            ex = solve_arrays(cs, PAPER, c, engine="exact")
            dR = float(np.abs(ex.R_out - it.R_out).max())
            print(
                f"{n:>10} {cs.tree_plan().levels - 1:>6} {label:>14} {1e3 * t_exact:>8.2f}ms {1e3 * t_iter:>8.1f}ms "
                f"{it.iterations:>5} {t_iter / t_exact:>6.0f}x {dR:>9.1e} {1e3 * t_plan:>7.1f}ms"
            )
            REPORT.add(
                "exact",
                modules=n,
                numbering=label,
                exact_s=t_exact,
                iterating_s=t_iter,
                iterations=it.iterations,
                ratio=t_iter / t_exact,
                max_dR=dR,
                plan_s=t_plan,
            )
    print("(exact: best of several calls, the breadth-first plan cached on the compiled structure;")
    print(" 'plan': building that plan once; iterating: the vector engine's forest path from V0)")
    print()


# --- small ------------------------------------------------------------------------------------
def section_small(args: argparse.Namespace) -> None:
    n = 20
    rng = np.random.default_rng(args.seed)
    cs = CompiledStructure.random_tree(n, rng)
    c = _constants(cs)
    sensors = [(rng.random((n, 2)), rng.random((n, 2))) for _ in range(64)]
    calls = args.small_calls

    def exact_reused() -> None:
        for i in range(calls):
            t, lt = sensors[i % 64]
            steady_state(cs, PAPER, c, tilt=t, light=lt)

    def exact_compiled_each() -> None:
        for i in range(calls):
            t, lt = sensors[i % 64]
            fresh = CompiledStructure(cs.ids, cs.e_parent, cs.e_leaf, cs.e_child, cs.leaf_edge, t, lt, cs.in_edges)
            steady_state(fresh, PAPER, c)

    def iterating() -> None:
        for i in range(calls // 10):
            t, lt = sensors[i % 64]
            fresh = CompiledStructure(cs.ids, cs.e_parent, cs.e_leaf, cs.e_child, cs.leaf_edge, t, lt, cs.in_edges)
            solve_arrays(fresh, PAPER, c, engine="vector")

    exact_reused()
    a = best_of(exact_reused, 3) / calls
    b = best_of(exact_compiled_each, 3) / calls
    it = best_of(iterating, 3) / (calls // 10)
    its = solve_arrays(cs, PAPER, c, engine="vector").iterations
    print(f"## one steady state of a {n}-module tree (depth {cs.tree_plan().levels - 1}), per call")
    print(
        f"exact, compiled structure reused, new sensors each call : {1e6 * a:8.1f} us  (Solution with names and ranking)"
    )
    print(f"exact, structure compiled again each call               : {1e6 * b:8.1f} us")
    print(f"iterating to 1e-12 ({its} iterations, vector engine)       : {1e6 * it:8.1f} us   ratio {it / a:.0f}x")
    REPORT.add("small", modules=n, exact_reused_s=a, exact_compiled_each_s=b, iterating_s=it, iterations=its)
    print()


# --- multi ------------------------------------------------------------------------------------
def section_multi(args: argparse.Namespace) -> None:
    from vmcbraid.model.iterate import CHUNK_MODULES, iterate, iterate_chunked
    from vmcbraid.model.multistart import make_starts

    n = args.multi_size
    K = 16
    print(f"## steady_states: {K} starts on {n} modules (the default kinds: V0, extremes, random, running, loop, ...)")
    print(
        f"{'several':>8} {'2-3 parents':>12} {'time':>8} {'CPU':>8} {'states':>7} {'cycles':>7} {'unstable':>9} "
        f"{'iterations':>11}"
    )
    for p in args.several:
        cs = CompiledStructure.random_braided(n, np.random.default_rng(args.seed), p)
        c = _constants(cs)
        steady_states(cs, PAPER, c, starts=2)  # warm the plan
        t0, c0 = time.perf_counter(), time.process_time()
        r = steady_states(cs, PAPER, c, starts=K, rng=np.random.default_rng(0))
        t_batch, cpu = time.perf_counter() - t0, time.process_time() - c0
        its = [s.solution.iterations for s in r.states]
        its_s = f"{min(its)}-{max(its)}" if its else "-"
        print(
            f"{p:>8} {len(cs.multi_parent()):>12} {t_batch:>7.2f}s {cpu:>7.2f}s {len(r.states):>7} {len(r.cycles):>7} "
            f"{len(r.unstable):>9} {its_s:>11}"
        )
        REPORT.add(
            "multi",
            modules=n,
            several=p,
            multi_parent=len(cs.multi_parent()),
            seconds=t_batch,
            cpu_seconds=cpu,
            states=len(r.states),
            cycles=len(r.cycles),
            unstable=len(r.unstable),
        )
    tree = CompiledStructure.random_tree(n, np.random.default_rng(args.seed))
    c = _constants(tree)
    t_multi = best_of(lambda: steady_states(tree, PAPER, c, starts=K), 5)
    t_exact = best_of(lambda: solve_arrays(tree, PAPER, c, engine="exact"), 5)
    t_iter = best_of(lambda: solve(tree, PAPER, c, engine="vector"), 3)
    print(
        f"tree of {n} modules: steady_states(starts={K}) {1e3 * t_multi:.1f} ms (the exact pass {1e3 * t_exact:.2f} ms, "
        f"the rest naming the result); solve() iterating from V0, named too: {1e3 * t_iter:.1f} ms"
    )
    REPORT.add("multi_tree", modules=n, steady_states_s=t_multi, exact_s=t_exact, solve_iterating_s=t_iter)
    print()
    print(f"## the same {K} starts iterated one by one, all in one batch, and in batches of K*n <= {CHUNK_MODULES}")
    print(f"{'modules':>8} {'one by one':>11} {'one batch':>10} {'chunked':>9} {'one by one / chunked':>21}")
    for m in args.batch_sizes:
        cs = CompiledStructure.random_braided(m, np.random.default_rng(args.seed), 0.01 if m >= 1000 else 0.1)
        c = _constants(cs)
        st, _ = make_starts(cs, c, K, np.random.default_rng(0))
        V, R, S = st.V, st.R_out, st.S_out
        bp = cs.batch_plan(PAPER, c)
        kw = dict(free_slots=cs.free_slots(), share_tolerance=1e-12, max_iterations=2000)
        rep = 3 if m <= 1000 else 1

        def one_by_one(bp=bp, V=V, R=R, S=S, kw=kw):
            return [iterate(bp, PAPER, V[k : k + 1], R[k : k + 1], S[k : k + 1], **kw) for k in range(K)]

        t_one = best_of(one_by_one, rep)
        t_all = best_of(lambda bp=bp, V=V, R=R, S=S, kw=kw: iterate(bp, PAPER, V, R, S, **kw), rep)
        t_chunk = best_of(lambda bp=bp, V=V, R=R, S=S, kw=kw: iterate_chunked(bp, PAPER, V, R, S, **kw), rep)
        print(f"{m:>8} {t_one:>10.3f}s {t_all:>9.3f}s {t_chunk:>8.3f}s {t_one / t_chunk:>20.1f}x")
        REPORT.add("batch", modules=m, one_by_one_s=t_one, one_batch_s=t_all, chunked_s=t_chunk)
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default="rate,exact,small,multi")
    ap.add_argument("--sizes", default="1000,10000,100000,1000000", help="tree sizes for 'rate'")
    ap.add_argument("--exact-sizes", default="10000,1000000", help="tree sizes for 'exact'")
    ap.add_argument("--vector-iterations", type=int, default=50)
    ap.add_argument("--loop-seconds", type=float, default=3.0, help="time budget per size for the loop engine")
    ap.add_argument("--small-calls", type=int, default=2000)
    ap.add_argument("--multi-size", type=int, default=10_000)
    ap.add_argument("--several", type=lambda s: [float(x) for x in s.split(",")], default=[0.002, 0.01, 0.05])
    ap.add_argument("--batch-sizes", type=lambda s: [int(x) for x in s.split(",")], default=[20, 200, 2000, 10_000])
    ap.add_argument("--seed", type=int, default=1)
    add_json_option(ap)
    args = ap.parse_args()
    sections = args.sections.split(",")
    REPORT.start("vmcbraid benchmark: the reference solver")
    print()
    if "rate" in sections:
        section_rate([int(s) for s in args.sizes.split(",")], args)
    if "exact" in sections:
        section_exact([int(s) for s in args.exact_sizes.split(",")], args)
    if "small" in sections:
        section_small(args)
    if "multi" in sections:
        section_multi(args)
    REPORT.finish(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
