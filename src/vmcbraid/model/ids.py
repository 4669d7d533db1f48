"""Module ids: one pattern for every place an id is read (files, messages, command lines).

A module id names a module in structure, connectivity and scenario files, in telemetry
messages, on the command line (``--module``) and in file names (``LOG/RPN1.csv``). It is a
letter followed by up to 31 letters, digits, ``_`` or ``.``: no ``-`` (a leaf port is
``MODULE-LEAF``, e.g. ``RPN1-2``), no ``/``, no whitespace, so it is always safe as a file name.
"""

from __future__ import annotations

import re
from typing import Any

from .errors import ConfigError

MODULE_ID_MAX_CHARS = 32
"""The longest module id, in characters."""

MODULE_ID_REGEX = rf"\A[A-Za-z][A-Za-z0-9_.]{{0,{MODULE_ID_MAX_CHARS - 1}}}\Z"
"""The module-id pattern as a regular expression anchored at both ends (no trailing newline)."""

MODULE_ID_RULE = f"a letter, then up to {MODULE_ID_MAX_CHARS - 1} letters, digits, '_' or '.'"
"""The pattern in words, for error messages and docs."""

_MODULE_ID = re.compile(MODULE_ID_REGEX)


def is_module_id(value: Any) -> bool:
    """True when ``value`` is a string that is a valid module id."""
    return isinstance(value, str) and _MODULE_ID.match(value) is not None


def check_module_id(value: Any, *, source: str | None = None, key: str | None = None, line: int | None = None) -> str:
    """Return ``value`` if it is a valid module id; raise :class:`ConfigError` otherwise."""
    if isinstance(value, str) and is_module_id(value):
        return value
    shown = repr(value) if not isinstance(value, str) or len(value) <= 40 else repr(value[:40]) + "..."
    raise ConfigError(f"expected a module id ({MODULE_ID_RULE}), found {shown}", source=source, key=key, line=line)
