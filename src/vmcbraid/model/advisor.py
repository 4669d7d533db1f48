"""Growth advice: rank the free leaves by the resource they receive."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class LeafRank:
    """One free leaf in the ranking.

    Attributes:
        port: leaf port name, e.g. ``RPN2-1``.
        R: resource arriving at that growing tip (0..1).
        share: ``R`` divided by the summed R of all free leaves (0..1).
    """

    port: str
    R: float
    share: float


def rank_free_leaves(free_leaf_R: Mapping[str, float], port_key: Callable[[str], Any] | None = None) -> list[LeafRank]:
    """Free leaves from most to least resource; ties keep port-name order.

    The first entry is the suggestion: the place to braid on the next module. ``port_key``
    orders port names (default :func:`natural_key`; a caller that ranks the same names
    again and again may pass a cached version of it).
    """
    total = sum(free_leaf_R.values())
    n = len(free_leaf_R)
    ranks = [LeafRank(port, float(r), float(r) / total if total > 0 else (1.0 / n)) for port, r in free_leaf_R.items()]
    key = natural_key if port_key is None else port_key
    ranks.sort(key=lambda x: (-x.R, key(x.port)))
    return ranks


def suggestion(free_leaf_R: Mapping[str, float]) -> LeafRank | None:
    """The free leaf with the highest R, or None when there is no free leaf: the first of
    :func:`rank_free_leaves`, without ranking the others (the station asks every second for
    thousands of leaves)."""
    if not free_leaf_R:
        return None
    top = max(float(r) for r in free_leaf_R.values())
    port = min((p for p, r in free_leaf_R.items() if float(r) == top), key=natural_key)
    total = sum(free_leaf_R.values())
    return LeafRank(port, top, top / total if total > 0 else (1.0 / len(free_leaf_R)))


_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> list[object]:
    """Sort key of a port name in natural order (``RPN2-1`` before ``RPN10-1``)."""
    return [int(t) if t.isdigit() else t for t in _DIGITS.split(name)]
