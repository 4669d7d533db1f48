"""Inferred connectivity: match what modules receive with what their neighbours send.

Beyond the paper. The resource a module receives on a parent port, ``R_in[p]``, is what
some module sends on one of its occupied leaf ports, ``R_out[i]``; the success the module
sends to that parent, ``S_out[p]``, is what the parent reads at that leaf, ``S[i]``. Both
pass through the PWM wires (about ±0.01) and arrive a little later, so the match is made
over a window of recent records aligned by time: the error of a candidate is the mean,
over the child's records, of the larger of the two differences against the parent's
record nearest in time. Candidates are paired one to one, best first, up to a tolerance.
Pure: no I/O.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ..telemetry.schema import IterationRecord


@dataclass(frozen=True, slots=True)
class InferredLink:
    """One suggested connection.

    Attributes:
        child: the module whose root is plugged in.
        parent_port: the child's parent port (1..3).
        leaf: the leaf port it is plugged into, e.g. ``RPN1-2``.
        error: mean mismatch of R and S over the window (0..1).
        samples: child records compared.
        ambiguous: another leaf port matched within the tolerance too.
    """

    child: str
    parent_port: int
    leaf: str
    error: float
    samples: int
    ambiguous: bool = False


def infer_links(
    histories: Mapping[str, Sequence[IterationRecord]],
    tolerance: float = 0.02,
    window: int = 30,
    exclude: set[str] | frozenset[str] = frozenset(),
    latest: Mapping[str, IterationRecord] | None = None,
) -> list[InferredLink]:
    """Suggest which leaf port each connected parent port of each module is plugged into.

    Args:
        histories: per module, its records oldest first.
        tolerance: largest mean mismatch accepted (values 0..1).
        window: most recent records of the child compared.
        exclude: modules to leave out (e.g. stale ones).
        latest: the latest record per module to consider (default: the last of each
            history); histories are then only read for the modules actually compared.

    Returns:
        Links sorted by child and parent port.
    """
    if latest is None:
        latest = {m: h[-1] for m, h in histories.items() if h}
    latest = {m: r for m, r in latest.items() if m not in exclude}
    times: dict[str, list[float]] = {}

    def times_of(m: str) -> list[float]:
        if m not in times:
            times[m] = [r.time for r in histories[m]]
        return times[m]

    # occupied leaf ports sorted by the R they send now
    leaves = sorted((r.R_out[i], m, i) for m, r in latest.items() for i in range(len(r.R_out)) if r.child_connected[i])
    values = [v for v, _, _ in leaves]
    wide = 3 * tolerance
    scored: list[tuple[float, str, int, str, int, int]] = []  # error, child, p, parent module, leaf, samples
    for m, r in latest.items():
        for p, connected in enumerate(r.parent_connected):
            if not connected or r.R_in[p] is None:
                continue
            lo = bisect.bisect_left(values, r.R_in[p] - wide)
            hi = bisect.bisect_right(values, r.R_in[p] + wide)
            for _, n, i in leaves[lo:hi]:
                if n == m:
                    continue
                err, k = _mismatch(histories[m][-window:], p, histories[n], times_of(n), i)
                if k:
                    scored.append((err, m, p, n, i, k))
    scored.sort(key=lambda t: (t[0], t[1], t[2], t[3], t[4]))
    within: dict[tuple[str, int], int] = {}
    for err, m, p, _, _, _ in scored:
        if err <= tolerance:
            within[(m, p)] = within.get((m, p), 0) + 1
    taken_child: set[tuple[str, int]] = set()
    taken_leaf: set[tuple[str, int]] = set()
    links: list[InferredLink] = []
    for err, m, p, n, i, k in scored:
        if err > tolerance:
            break
        if (m, p) in taken_child or (n, i) in taken_leaf:
            continue
        taken_child.add((m, p))
        taken_leaf.add((n, i))
        links.append(InferredLink(m, p + 1, f"{n}-{i + 1}", err, k, within[(m, p)] > 1))
    links.sort(key=lambda link: (link.child, link.parent_port))
    return links


def _mismatch(
    child: Sequence[IterationRecord], p: int, parent: Sequence[IterationRecord], parent_times: list[float], i: int
) -> tuple[float, int]:
    total, k = 0.0, 0
    for rc in child:
        r_in = rc.R_in[p]
        if r_in is None:
            continue
        j = bisect.bisect_left(parent_times, rc.time)
        # the parent record nearest in time
        if j == len(parent_times) or (j > 0 and rc.time - parent_times[j - 1] <= parent_times[j] - rc.time):
            j -= 1
        rp = parent[j]
        if not rp.child_connected[i]:
            continue
        e = abs(r_in - rp.R_out[i])
        s_out = rc.S_out[p]
        if s_out is not None:
            e = max(e, abs(s_out - rp.S[i]))
        total += e
        k += 1
    return (total / k if k else 1.0), k


def inferred_parents(links: Sequence[InferredLink]) -> dict[str, list[str]]:
    """Per child module, the inferred leaf ports in parent-port order."""
    out: dict[str, list[str]] = {}
    for link in sorted(links, key=lambda x: (x.child, x.parent_port)):
        out.setdefault(link.child, []).append(link.leaf)
    return out


def compare_connectivity(
    file_parents: Mapping[str, Sequence[str]],
    links: Sequence[InferredLink],
    latest: Mapping[str, IterationRecord],
) -> list[str]:
    """Where the connectivity file disagrees with what the modules report.

    Args:
        file_parents: per module, the leaf ports from the connectivity file.
        links: the inferred links.
        latest: the latest record per live module.

    Returns:
        One sentence per disagreement (empty when they agree).
    """
    out: list[str] = []
    inferred = inferred_parents(links)
    ambiguous = {(x.child, x.leaf) for x in links if x.ambiguous}
    for m in sorted(latest):
        rec = latest[m]
        in_file = list(file_parents.get(m, []))
        n_connected = sum(1 for c in rec.parent_connected if c)
        if m not in file_parents and file_parents:
            out.append(f"{m} publishes but is not in the connectivity file")
        if n_connected != len(in_file) and (m in file_parents or not file_parents):
            out.append(f"{m} reports {n_connected} parent port(s) connected, the file lists {len(in_file)}")
        got = set(inferred.get(m, []))
        want = set(in_file)
        if got - want:
            extra = ", ".join(p + (" (ambiguous)" if (m, p) in ambiguous else "") for p in sorted(got - want))
            out.append(f"{m}: inferred plugged into {extra}, not in the file")
        for port in in_file:
            parent, _, leaf = port.rpartition("-")
            prec = latest.get(parent)
            if prec is not None and not prec.child_connected[int(leaf) - 1]:
                out.append(f"the file has {m} on {port}, but {parent} reports leaf {leaf} free")
            elif prec is not None and port not in got and n_connected:
                out.append(f"the file has {m} on {port}, but the values sent there do not match {m}'s")
    return out


class DisagreementFilter:
    """Confirms a disagreement only when two inference rounds in a row report it.

    Just after a module is plugged in, its values are still settling and the match can
    fail for one round; such a transient is not reported.
    """

    def __init__(self) -> None:
        self._last_round: set[str] = set()
        self._confirmed: list[str] = []

    def update(self, round_: Sequence[str]) -> tuple[list[str], list[str]]:
        """Feed one round's disagreements; return (confirmed now, newly confirmed)."""
        confirmed = [d for d in round_ if d in self._last_round]
        new = [d for d in confirmed if d not in self._confirmed]
        self._last_round = set(round_)
        self._confirmed = confirmed
        return confirmed, new
