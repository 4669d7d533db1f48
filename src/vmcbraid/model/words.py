"""How a count reads in a message: ``1 module``, ``2 modules`` (one rule for every command and view)."""

from __future__ import annotations

__all__ = ["count"]


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` and ``noun``, the noun in the plural unless ``n`` is 1 (``plural`` if it is not noun + "s").

    >>> count(1, "module"), count(3, "module"), count(0, "free leaf", "free leaves")
    ('1 module', '3 modules', '0 free leaves')
    """
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"
