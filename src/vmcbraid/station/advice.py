"""Growth advice from live module states: the free leaves ranked by the R they receive."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from ..model.advisor import LeafRank, rank_free_leaves
from ..telemetry.schema import IterationRecord


def rank_from_records(records: Mapping[str, IterationRecord], exclude: Iterable[str] = ()) -> list[LeafRank]:
    """Free leaves (no child connected, as each module reports) from most to least R.

    Args:
        records: latest record per module.
        exclude: modules left out (e.g. stale ones).
    """
    skip = set(exclude)
    free: dict[str, float] = {}
    for m, r in records.items():
        if m not in skip:
            free.update(r.free_leaf_R())
    return rank_free_leaves(free)


def advice_lines(ranking: list[LeafRank], stale: Iterable[str] = ()) -> list[str]:
    """The ranking as a printable table with the suggestion last."""
    lines = [f"{'rank':>4}  {'leaf':<12} {'R':>8}  {'share':>6}"]
    for i, r in enumerate(ranking, 1):
        lines.append(f"{i:>4}  {r.port:<12} {r.R:8.4f}  {100 * r.share:5.1f}%")
    stale = sorted(stale)
    if stale:
        lines.append(f"left out (stale): {', '.join(stale)}")
    lines.append("")
    if ranking:
        lines.append(f"add the next module at {ranking[0].port} ({100 * ranking[0].share:.1f}% of the resource)")
    else:
        lines.append("no free leaf reported")
    return lines
