"""``vmcbraid solve``: the steady states of a structure and where to grow next."""

from __future__ import annotations

import argparse
import json
import re
import sys
from typing import TYPE_CHECKING, Any

from ..files import load_genome, load_structure
from ..model import ConfigError
from ..model.defaults import DEFAULT_STARTS, DEFAULT_STARTS_LARGE, LARGE
from ..model.words import count
from ._args import integer, number

if TYPE_CHECKING:  # the solver (numpy) loads when solve runs, not when the command line is built
    from ..model import CompiledStructure
    from ..model.multistart import FoundCycle, FoundState, SteadyStates

#: exit codes: settled; not settled within --max-iterations (no period found); bad input; a cycle
#: (3 is taken by hardware errors, see vmcbraid.cli)
EXIT_SETTLED, EXIT_NOT_SETTLED, EXIT_BAD_INPUT, EXIT_CYCLE = 0, 1, 2, 4
#: states shown side by side in the table (the rest are summarised)
SIDE_BY_SIDE = 4
#: states listed one per line (the rest are counted)
LISTED = 12


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "solve",
        help="steady states of a structure: free leaves ranked by resource, and the suggestion",
        description=(
            "The steady state of the VMC on STRUCTURE, with the leaf sensor values (light, tilt) "
            "written in the structure file: the free leaves ranked by resource R with their shares "
            "and the suggested leaf to braid the next module onto. On a tree (no module with "
            "several parents) the steady state is unique and computed exactly. With several "
            "parents there can be several stable steady states (which one a plant is in depends on "
            "its history) or cycles: solve solves every pattern of flowing parent links exactly, "
            "iterates from --starts starts (V0, extremes, seeded random vessels with nothing sent "
            "and with their flows running, the extremes of every loop, every face, pushes around the "
            "states found), reports every distinct stable steady state with the share of starts "
            "that reached it and whether the list is complete, and with --from the state the "
            "plant's own vessels are in or lead to."
        ),
        epilog=(
            "exit status: 0 settled; 1 did not settle within --max-iterations (no period found); "
            "2 bad input; 4 the iteration cycles (no suggestion is settled). The status is that of "
            "the start from V0, or from the plant's state with --from."
        ),
    )
    p.add_argument(
        "structure",
        metavar="STRUCTURE",
        nargs="?",
        help="structure file (format vmcbraid.structure), or the name of a built-in structure, e.g. "
        "paper-five-modules (see --list)",
    )
    p.add_argument(
        "--list", action="store_true", help="list the built-in structures and genomes (shipped in the package)"
    )
    p.add_argument(
        "--genome", metavar="G.toml", help="genome file, or a built-in genome's name (default: paper, the paper's)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (documented in docs/model.md)")
    p.add_argument(
        "--from",
        dest="from_",
        metavar="STATE",
        action="append",
        help=(
            "start from the plant's current vessels: a node state file, a folder of them (the twin's "
            "output folder) or a module/station CSV log (last row per module); may be repeated"
        ),
    )
    p.add_argument(
        "--starts",
        type=integer(1, 1_000_000),
        default=None,
        metavar="K",
        help=(
            "starts for structures with several parents, 1..1e6: V0, one extreme per parent port, the rest "
            f"random, running, loop extremes and faces, and a fifth as many pushes (default {DEFAULT_STARTS}, "
            f"{DEFAULT_STARTS_LARGE} above {LARGE} modules)"
        ),
    )
    p.add_argument(
        "--seed", type=integer(0, 2**63 - 1), default=0, help="seed of the random starts, 0..2**63-1 (default 0)"
    )
    p.add_argument(
        "--tolerance",
        type=number(0.0, 1.0),
        default=1e-12,
        help="settled when no value changes by more, in [0, 1] (default 1e-12)",
    )
    p.add_argument(
        "--max-iterations",
        type=integer(1, 100_000_000),
        default=10_000,
        help="give up after this many iterations, 1..1e8 (default 10000)",
    )
    p.set_defaults(handler=run)


def list_builtin(as_json: bool = False) -> int:
    """``solve --list``: the built-in structures (name, modules, free leaves, what the file's
    first comment says) and genomes, as ``twin list`` shows the scenarios."""
    from ..files import builtin_files, package_folder

    structures: list[dict[str, Any]] = []
    for name, file in builtin_files("structure").items():
        st, _ = load_structure(str(file))  # the built-in file itself (a file of that name here would win)
        head = []
        for line in file.read_text(encoding="utf-8").splitlines():
            if not line.startswith("#") or not line[1:].strip():
                break
            head.append(line[1:].strip())
        first = re.split(r"(?<=\.)\s", " ".join(head), maxsplit=1)[0]  # the file's first sentence
        structures.append({"name": name, "modules": len(st), "free_leaves": st.free_leaf_count(), "description": first})
    genomes = [{"name": n, "checksum": load_genome(str(f)).checksum()} for n, f in builtin_files("genome").items()]
    folder = str(package_folder("data", "structures"))
    if as_json:
        print(json.dumps({"structures": structures, "genomes": genomes, "folder": folder}, indent=2))
        return 0
    width = max([len(s["name"]) for s in structures + genomes] + [4])
    print("built-in structures (solve one with 'vmcbraid solve NAME'):")
    for s in structures:
        size = f"{count(s['modules'], 'module')}, {count(s['free_leaves'], 'free leaf', 'free leaves')}"
        print(f"  {s['name']:<{width}}  {size:<24}  {s['description']}")
    print("built-in genomes ('vmcbraid solve NAME --genome GENOME', 'twin run --genome GENOME'):")
    for g in genomes:
        print(f"  {g['name']:<{width}}  checksum {g['checksum']}")
    print(f"folder: {folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    """``vmcbraid solve``: the steady states of a structure, or the built-in files."""
    # the solver and numpy, only for this command (every other one starts without them)
    import numpy as np

    from ..model import CompiledStructure, Genome
    from ..model.genome import leaves_warning
    from ..model.multistart import steady_states
    from ..node.plantstate import initial_from_state

    if args.list:
        return list_builtin(args.json)
    if args.structure is None:
        raise ConfigError("expected a structure file or a built-in structure's name (vmcbraid solve --list)")
    structure, constants = load_structure(args.structure)
    warning = leaves_warning(structure.free_leaf_count(), constants.sigma)
    if warning:
        print(f"vmcbraid: warning: {args.structure}: {warning}", file=sys.stderr)
    genome = load_genome(args.genome) if args.genome else Genome.PAPER
    cs = CompiledStructure.from_structure(structure)
    initial = None
    notes: list[str] = []
    if args.from_:
        initial, notes = initial_from_state(args.from_, cs, constants, genome, args.structure)
    res = steady_states(
        cs,
        genome,
        constants,
        starts=args.starts,
        rng=np.random.default_rng(args.seed),
        seed=args.seed,
        initial=initial,
        tolerance=args.tolerance,
        max_iterations=args.max_iterations,
    )
    code = _exit_code(res)
    if args.json:
        doc = res.to_json()
        doc["genome_checksum"] = genome.checksum()
        doc["notes"] = notes
        print(json.dumps(doc, indent=2))
        return code
    for line in report_lines(res, cs, args.structure, notes):
        print(line)
    return code


def _exit_code(res: SteadyStates) -> int:
    from ..model.multistart import FoundState  # loaded by the solve that made res

    r = res.reached
    if isinstance(r, FoundState):
        return EXIT_SETTLED
    return EXIT_CYCLE if r.cycle.period is not None else EXIT_NOT_SETTLED


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _starts_text(res: SteadyStates, members: list[int]) -> str:
    K = len(res.start_kinds)
    text = f"{len(members)} of {K} starts ({_pct(len(members) / K)})"
    if 0 in members:
        text += ", including V0"
    return text


def _origin(res: SteadyStates) -> str:
    return "the plant's vessels" if res.reached_from == "plant" else "V0"


def report_lines(res: SteadyStates, cs: CompiledStructure, name: str, notes: list[str]) -> list[str]:
    from ..model.multistart import FoundState  # loaded by the solve that made res

    """The table ``vmcbraid solve`` prints."""
    sol = res.reached.solution
    multi = cs.multi_parent()
    head = f"structure {name}: {cs.n} modules, {len(sol.free_leaf_R)} free leaves"
    if multi:
        parts = []
        for m in multi:
            ports = [f"{cs.ids[int(cs.e_parent[e])]}-{int(cs.e_leaf[e]) + 1}" for e in cs.in_edges[m]]
            parts.append(f"{cs.ids[m]} hangs from {len(ports)} parents ({', '.join(ports)})")
        head += "; " + "; ".join(parts)
    out = [head]
    if res.initial is not None:
        out.append(f"from the plant's state: {res.initial.source}")
    out += [f"note: {n}" for n in notes]
    if res.method == "exact":
        out.append("exact steady state: a tree has exactly one, computed in two passes (no iteration)")
        if res.initial is not None:
            out.append("the plant's vessels do not change it: on a tree every history ends in this state")
        assert isinstance(res.reached, FoundState)  # a tree's one steady state
        out += ["", *_ranking_table([res.reached])]
        out += ["", _advice(res.states)]
        return out
    out.append(_found_line(res))
    out.append(_coverage_line(res))
    sug = [s for s in dict.fromkeys(res.suggestions) if s]
    same = res.suggestion_same_in_all
    if res.history_dependent:
        n_out = len(res.states) + len(res.cycles)
        what = "stable steady states" if not res.cycles else "outcomes (steady states and cycles)"
        if same is False:
            tail = "The suggested leaf is not the same in all of them."
        elif res.cycles:
            tail = f"{sug[0]} has the most R in all of them (at every iteration of the cycles)."
        else:
            tail = f"The suggested leaf is {sug[0]} in all of them."
        if same is None:
            tail = tail[:-1] + " found; more states may exist (the list is not proved complete)."
        out.append(
            f"WARNING: {n_out} {what}: the next growth depends on which one the plant is in (its history). " + tail
        )
    elif res.uniqueness == "sampled":
        out.append(
            "one steady state found, not proved unique: more may exist (the list is not proved complete; "
            "more starts with --starts)"
        )
    elif res.uniqueness == "proved":
        out.append("one stable steady state: the list is complete, so the suggestion does not depend on history")
    out.append("")
    reached = res.reached
    out.append(f"{_outcome_name(reached)} is where the iteration from {_origin(res)} ends")
    listed = res.states + res.unstable
    shown_lines = [s for s in listed if s is reached or listed.index(s) < LISTED]
    for s in shown_lines:
        out.append(_state_line(res, s))
    if len(shown_lines) < len(listed):
        out.append(f"… {len(listed) - len(shown_lines)} more states (see --json)")
    for c in res.cycles:
        out.append(_cycle_line(res, c))
    out.append("")
    if isinstance(reached, FoundState):
        shown = [reached] + [s for s in res.states if s is not reached][: SIDE_BY_SIDE - 1]
        if len(shown) > 1:
            out.append("free leaves by R in " + ", then ".join(_outcome_name(s) for s in shown) + ":")
        out += _ranking_table(shown)
        rest = [s for s in res.states if s not in shown]
        if rest:
            counts: dict[str, int] = {}
            for s in rest:
                counts[s.suggestion or "none"] = counts.get(s.suggestion or "none", 0) + 1
            out.append(
                f"{len(rest)} more states ({rest[0].label}–{rest[-1].label}, see --json) suggest "
                + ", ".join(f"{p} ({k})" for p, k in counts.items())
            )
        out.append("")
        if not reached.stable:
            out.append(
                f"the iteration from {_origin(res)} settled on {reached.label}, which a small push leaves: "
                "a real plant does not stay there"
            )
        out.append(_advice([reached] + [s for s in res.states if s is not reached]))
        return out
    out += _cycle_table(reached)
    out.append("")
    cyc = reached.cycle
    if cyc.period is None:
        text = (
            f"NOT settled: no steady state after {res.max_iterations} iterations and no period found; "
            f"the figures are over the next {cyc.iterations} iterations"
        )
    else:
        text = f"NOT settled: the iteration cycles with period {cyc.period}"
    if len(cyc.leaders) == 1:
        text += f"; {cyc.leaders[0]} has the most R at every iteration"
    elif cyc.leaders:
        text += f"; the leaf with the most R changes between {', '.join(cyc.leaders)}"
    if cyc.rank_changes:
        text += f"; {', '.join(cyc.rank_changes)} change places"
    out.append(text + ". No suggestion is settled.")
    return out


def _outcome_name(o: FoundState | FoundCycle) -> str:
    from ..model.multistart import FoundState  # loaded by the solve that made o

    return f"state {o.label}" if isinstance(o, FoundState) and o.stable else o.label


def _coverage_line(res: SteadyStates) -> str:
    cov = res.coverage
    pats = f"{cov.patterns_solved} of {cov.patterns} patterns of flowing parent links solved exactly"
    faces = f"{cov.faces_started} of {cov.faces} faces started"
    if cov.complete:
        return f"{pats}, {faces}: the list of stable steady states is complete"
    return (
        f"{pats}, {faces}; {cov.new_in_last_half} state{'s' if cov.new_in_last_half != 1 else ''} first found "
        f"in the last half of the starts: not proved complete ({cov.why_not})"
    )


def _found_line(res: SteadyStates) -> str:
    kinds: dict[str, int] = {}
    for k in res.start_kinds:
        kinds[k] = kinds.get(k, 0) + 1
    starts = ", ".join(f"{v} {k}" if k != "V0" else "V0" for k, v in kinds.items())
    found = [f"{len(res.states)} stable steady state{'s' if len(res.states) != 1 else ''}"]
    if res.cycles:
        found.append(f"{len(res.cycles)} cycle{'s' if len(res.cycles) != 1 else ''}")
    if res.unstable:
        found.append(f"{len(res.unstable)} unstable steady state{'s' if len(res.unstable) != 1 else ''}")
    return f"{len(res.start_kinds)} starts ({starts}, seed {res.seed}): " + ", ".join(found)


def _state_line(res: SteadyStates, s: FoundState) -> str:
    name = f"state {s.label}" if s.stable else f"{s.label} (not stable)"
    if s.starts:
        text = f"{name}: {_starts_text(res, s.starts)}; after {s.solution.iterations} iterations"
    else:
        text = f"{name}: no start ended here (solved exactly from its pattern)"
    if len(s.parent_split) <= 3:
        feeds = []
        for child, split in s.parent_split.items():
            fed = [f"{p} {_pct(v)}" for p, v in split.items() if p not in s.starved]
            starved = [p for p in split if p in s.starved]
            piece = f"{child} fed through {', '.join(fed)}" if fed else f"{child} gets no resource"
            if starved and fed:
                piece += f" (no flow from {', '.join(starved)})"
            feeds.append(piece)
        if feeds:
            text += "; " + "; ".join(feeds)
    elif s.starved:
        text += f"; no flow on {len(s.starved)} links: {', '.join(s.starved)}"
    if s.suggestion:
        text += f"; suggests {s.suggestion}"
    return text


def _cycle_line(res: SteadyStates, c: FoundCycle) -> str:
    cyc = c.cycle
    what = f"period {cyc.period}" if cyc.period is not None else f"no period within {res.max_iterations} iterations"
    swing = sorted(((hi - lo, p) for p, (lo, hi) in cyc.R_range.items()), reverse=True)
    text = f"{c.label}: {_starts_text(res, c.starts)}; {what}"
    moving = [(d, p) for d, p in swing if d > 1e-9]
    if moving:
        text += f"; R swings by up to {moving[0][0]:.4f} ({moving[0][1]})"
    else:
        text += "; the free leaves' R stay constant (inner vessels swing)"
    if cyc.rank_changes:
        text += f"; rank changes: {', '.join(cyc.rank_changes)}"
    if cyc.leaders:
        text += f"; leading: {', '.join(cyc.leaders)}"
    return text


def _ranking_table(states: list[FoundState]) -> list[str]:
    """``rank leaf R share`` of the first state, then the same of the others side by side."""
    first = states[0].solution
    head = f"{'rank':>4}  {'leaf':<12} {'R':>8}  {'share':>6}"
    for s in states[1:]:
        head += f"   {s.label + ':':>3}{'rank':>5} {'R':>8} {'share':>6}"
    lines = [head]
    others = [({r.port: (i, r) for i, r in enumerate(s.solution.ranking, 1)}) for s in states[1:]]
    for i, r in enumerate(first.ranking, 1):
        line = f"{i:>4}  {r.port:<12} {r.R:8.4f}  {100 * r.share:5.1f}%"
        for o in others:
            j, q = o[r.port]
            line += f"   {'':>3}{j:>5} {q.R:8.4f} {100 * q.share:5.1f}%"
        lines.append(line)
    return lines


def _cycle_table(c: FoundCycle) -> list[str]:
    lines = [f"{'leaf':<12} {'R min':>8} {'R max':>8}  rank changes"]
    order = sorted(c.cycle.R_range.items(), key=lambda kv: -kv[1][1])
    for port, (lo, hi) in order:
        lines.append(f"{port:<12} {lo:8.4f} {hi:8.4f}  {'yes' if port in c.cycle.rank_changes else ''}")
    return lines


def _advice(states: list[FoundState]) -> str:
    """Where to add the next module: in the first state, and how the others agree."""
    first = states[0]
    sug = first.solution.suggestion
    if sug is None:
        return "no free leaf: nowhere to add a module"
    text = f"add the next module at {sug.port} ({100 * sug.share:.1f}% of the resource"
    if len(states) == 1:
        return text + ")"
    name = f"state {first.label}" if first.stable else first.label
    same = [
        s.solution.suggestion.share
        for s in states[1:]
        if s.solution.suggestion and s.solution.suggestion.port == sug.port
    ]
    text += f" in {name}"
    if same:
        lo, hi = min(same), max(same)
        share = f"{100 * lo:.1f}%" if abs(hi - lo) < 5e-4 else f"{100 * lo:.1f}–{100 * hi:.1f}%"
        text += f"; {share} in {len(same)} other state{'s' if len(same) != 1 else ''}"
    text += ")"
    other: dict[str, list[str]] = {}
    for s in states[1:]:
        q = s.solution.suggestion
        if q is not None and q.port != sug.port:
            other.setdefault(q.port, []).append(s.label)
    if other:
        text += "; but " + "; ".join(
            f"{', '.join(labels)} suggest{'s' if len(labels) == 1 else ''} {port}" for port, labels in other.items()
        )
    return text
