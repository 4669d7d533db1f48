"""Inferred connectivity: match what modules receive with what their neighbours send.

Beyond the paper. The resource a module receives on a parent port, ``R_in[p]``, is what
some module sends on one of its occupied leaf ports, ``R_out[i]``; the success the module
sends to that parent, ``S_out[p]``, is what the parent reads at that leaf, ``S[i]``. Both
pass through the PWM wires (about ±0.01) and arrive a little later, so the match is made
over a window of recent records aligned by time: the error of a candidate is the mean,
over the child's records, of the larger of the two differences against the parent's
records around the child's (the best of them for each value, see :func:`_mismatch`). Candidates are paired one to one, best first, up to a tolerance.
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
    # candidates: leaves sending about what the child receives now. A leaf's R changes from one
    # iteration to the next (its vessel follows a noisy S), and the parent may have iterated
    # since the child read it: the band is wide, in proportion to R (few leaves carry a large R)
    wide = 3 * tolerance
    scored: list[tuple[float, str, int, str, int, int]] = []  # error, child, p, parent module, leaf, samples
    for m, r in latest.items():
        for p, connected in enumerate(r.parent_connected):
            r_in = r.R_in[p]
            if not connected or r_in is None:
                continue
            lo = bisect.bisect_left(values, min(r_in - wide, r_in / 2))
            hi = bisect.bisect_right(values, max(r_in + wide, 2 * r_in))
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
    """Mean mismatch of the child's parent port ``p`` against the parent's leaf ``i``.

    A module reads its inputs and sends its outputs at its record's time, and a value takes a
    moment to cross the wire (the PWM receiver's averaging). So the R the child read is what
    the parent sent at one of its last records before the child's time, and the S the child
    sent is what the parent read at one of its first records after it. Each child record is
    compared with the parent's records around its time (two before and one after for R, one
    before and two after for S, as the clocks of separate Pis are only roughly aligned) and
    the best match of each value is taken: values change at every iteration (a vessel follows
    a noisy small S), so the record merely nearest in time is often the wrong one. Child
    records older than the parent's window are not compared.
    """
    total, k = 0.0, 0
    n = len(parent)
    for rc in child:
        r_in = rc.R_in[p]
        if r_in is None:
            continue
        j = bisect.bisect_right(parent_times, rc.time)  # parent[j - 1] is the last at or before
        if j == 0:
            continue  # older than the parent's window: what it was sent then is not known
        # a leaf sends its R whether or not a child is plugged in (the child just plugged in
        # reads what went to the free tip); the S it reads is the child's only once it sees it
        e = min(abs(r_in - parent[x].R_out[i]) for x in (j - 2, j - 1, j) if 0 <= x < n)
        s_out = rc.S_out[p]
        read = [parent[x].S[i] for x in (j - 1, j, j + 1) if x < n and parent[x].child_connected[i]]
        if s_out is not None and read:
            e = max(e, min(abs(s_out - v) for v in read))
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
