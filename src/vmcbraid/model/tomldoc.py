"""Pure helpers to read versioned TOML documents with precise error messages.

Nothing here touches the file system: callers pass the text and a ``source`` name
(usually the file path) that appears in every error.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from typing import Any

from .errors import ConfigError

_TOML_LINE = re.compile(r"at line (\d+)")


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text, turning a syntax error into a :class:`ConfigError` with the line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = _TOML_LINE.search(str(exc))
        line = int(match.group(1)) if match else None
        raise ConfigError(f"not valid TOML ({exc})", source=source, line=line) from None


def check_format(doc: Mapping[str, Any], kind: str, versions: tuple[int, ...], source: str) -> int:
    """Check the ``format`` and ``version`` keys that every vmcbraid file carries.

    Returns the version found.
    """
    expected = f"vmcbraid.{kind}"
    fmt = doc.get("format")
    if fmt is None:
        raise ConfigError(
            f'missing key; expected format = "{expected}" at the top of the file',
            source=source,
            key="format",
        )
    if fmt != expected:
        raise ConfigError(
            f'this is not a {kind} file: expected format = "{expected}", found {fmt!r}',
            source=source,
            key="format",
        )
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ConfigError(
            f"missing or not an integer; expected version = {versions[-1]}",
            source=source,
            key="version",
        )
    if version not in versions:
        allowed = ", ".join(str(v) for v in versions)
        raise ConfigError(
            f"unsupported version {version}; this vmcbraid reads version {allowed}",
            source=source,
            key="version",
        )
    return version


def line_of(text: str | None, key: str | None, table: str | None = None, index: int | None = None) -> int | None:
    """Best-effort 1-based line of ``key`` (inside the ``index``-th ``[[table]]`` if given)."""
    if not text:
        return None
    lines = text.splitlines()
    start, stop = 0, len(lines)
    if table is not None:
        header = re.compile(r"^\s*\[\[\s*" + re.escape(table) + r"\s*\]\]")
        any_header = re.compile(r"^\s*\[")
        starts = [i for i, ln in enumerate(lines) if header.match(ln)]
        if index is None or index >= len(starts):
            return None
        start = starts[index]
        stop = next((i for i in range(start + 1, len(lines)) if any_header.match(lines[i])), len(lines))
        if key is None:
            return start + 1
    if key is None:
        return None
    pattern = re.compile(r"^\s*" + re.escape(key) + r"\s*=")
    for i in range(start, stop):
        if pattern.match(lines[i]):
            return i + 1
    return start + 1 if table is not None else None


def require_number(
    value: Any,
    *,
    key: str,
    source: str,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    line: int | None = None,
) -> float:
    """Return ``value`` as a finite float inside the given range or raise a ConfigError."""
    rng = _range_text(low, high, low_open, high_open)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(
            f"expected a number{rng}, found {type(value).__name__} {value!r}",
            source=source,
            key=key,
            line=line,
        )
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"expected a finite number{rng}, found {value!r}", source=source, key=key, line=line)
    too_low = low is not None and (x <= low if low_open else x < low)
    too_high = high is not None and (x >= high if high_open else x > high)
    if too_low or too_high:
        raise ConfigError(f"{x:g} is out of range; expected a number{rng}", source=source, key=key, line=line)
    return x


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
