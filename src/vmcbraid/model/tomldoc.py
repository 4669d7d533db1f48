"""Former home of the TOML helpers; everything now lives in :mod:`vmcbraid.model.reader`.

Kept so that code written against it keeps working: :func:`parse_toml`,
:func:`check_format` and :func:`require_number` are the reader's own; :func:`line_of` finds a
key's line with the reader's one-pass :class:`~vmcbraid.model.reader.Locator`. New code reads
files through :func:`~vmcbraid.model.reader.read_toml` and its
:class:`~vmcbraid.model.reader.Table` accessors instead.
"""

from __future__ import annotations

from .reader import Locator, check_format, parse_toml, require_number

__all__ = ["check_format", "line_of", "parse_toml", "require_number"]


def line_of(text: str | None, key: str | None, table: str | None = None, index: int | None = None) -> int | None:
    """1-based line of top-level ``key``, or of ``key`` in the ``index``-th ``[[table]]``."""
    if not text:
        return None
    path: tuple[str | int, ...] = ()
    if table is not None:
        if index is None:
            return None
        path = (table, index)
    if key is not None:
        path += (key,)
    if not path:
        return None
    try:
        return Locator(text).line(path)
    except Exception:  # a text that is not TOML has no lines to find
        return None
