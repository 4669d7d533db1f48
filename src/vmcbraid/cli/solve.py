"""``vmcbraid solve``: the steady state of a structure and where to grow next."""

from __future__ import annotations

import argparse
import json
import sys

from ..files import load_genome, load_structure
from ..model import Genome, solve
from ..model.genome import leaves_warning
from ._args import integer, number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "solve",
        help="steady state of a structure: free leaves ranked by resource, and the suggestion",
        description=(
            "Iterate the VMC synchronously on every module of STRUCTURE until it converges, "
            "with the leaf sensor values (light, tilt) written in the structure file. Prints "
            "the free leaves ranked by resource R with their shares and the suggested leaf to "
            "braid the next module onto."
        ),
    )
    p.add_argument("structure", metavar="STRUCTURE.toml", help="structure file (format vmcbraid.structure)")
    p.add_argument("--genome", metavar="G.toml", help="genome file (default: the paper's preset)")
    p.add_argument("--json", action="store_true", help="print one JSON object (documented in docs/model.md)")
    p.add_argument("--tolerance", type=number(0.0, 1.0), default=1e-12, help="stop when no value changes by more, in [0, 1] (default 1e-12)")
    p.add_argument("--max-iterations", type=integer(1, 100_000_000), default=10_000, help="give up after this many iterations, 1..1e8 (default 10000)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    structure, constants = load_structure(args.structure)
    warning = leaves_warning(structure.free_leaf_count(), constants.sigma)
    if warning:
        print(f"vmcbraid: warning: {args.structure}: {warning}", file=sys.stderr)
    genome = load_genome(args.genome) if args.genome else Genome.PAPER
    sol = solve(structure, genome, constants, tolerance=args.tolerance, max_iterations=args.max_iterations)
    if args.json:
        doc = sol.to_json()
        doc["genome_checksum"] = genome.checksum()
        print(json.dumps(doc, indent=2))
        return 0 if sol.converged else 1
    print(f"structure {args.structure}: {len(structure)} modules, {len(sol.free_leaf_R)} free leaves")
    state = "converged" if sol.converged else "NOT converged"
    print(f"{state} after {sol.iterations} iterations (largest last change {sol.residual:.2e}, tolerance {sol.tolerance:.0e})")
    print()
    print(f"{'rank':>4}  {'leaf':<12} {'R':>8}  {'share':>6}")
    for i, r in enumerate(sol.ranking, 1):
        print(f"{i:>4}  {r.port:<12} {r.R:8.4f}  {100 * r.share:5.1f}%")
    print()
    if sol.suggestion:
        print(f"add the next module at {sol.suggestion.port} ({100 * sol.suggestion.share:.1f}% of the resource)")
    return 0 if sol.converged else 1
