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


NAME_MAX_CHARS = 64
"""The longest name of a run (an evolution config's ``name``), in characters."""

NAME_RULE = f"1 to {NAME_MAX_CHARS} letters, digits, '_', '-' or '.', the first a letter or a digit"
"""The name pattern in words: safe in a file name, a comment line and a TOML string."""

_NAME = re.compile(rf"\A[A-Za-z0-9][A-Za-z0-9_.-]{{0,{NAME_MAX_CHARS - 1}}}\Z")


def is_name(value: Any) -> bool:
    """True when ``value`` is a string that follows :data:`NAME_RULE`."""
    return isinstance(value, str) and _NAME.match(value) is not None


def name_from(text: str) -> str:
    """A name that follows :data:`NAME_RULE` made from ``text`` (a file name's stem): every
    other character becomes ``-``, at most :data:`NAME_MAX_CHARS` kept; ``run`` if none is left."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "-", text).lstrip("._-")[:NAME_MAX_CHARS]
    return name if is_name(name) else "run"


def is_module_id(value: Any) -> bool:
    """True when ``value`` is a string that is a valid module id."""
    return isinstance(value, str) and _MODULE_ID.match(value) is not None


def check_module_id(value: Any, *, source: str | None = None, key: str | None = None, line: int | None = None) -> str:
    """Return ``value`` if it is a valid module id; raise :class:`ConfigError` otherwise."""
    if isinstance(value, str) and is_module_id(value):
        return value
    shown = repr(value) if not isinstance(value, str) or len(value) <= 40 else repr(value[:40]) + "..."
    raise ConfigError(f"expected a module id ({MODULE_ID_RULE}), found {shown}", source=source, key=key, line=line)
