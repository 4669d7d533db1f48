"""The one reader behind every vmcbraid file: TOML or JSON text in, checked values out.

Every file the project reads (genome, structure, wiring, scenario, connectivity, experiment,
node state, slots, ...) goes through this module, so every file gets the same checks and the
same error: one :class:`~vmcbraid.model.ConfigError` that reads
``FILE:LINE: KEY: what is wrong and what was expected``.

* :func:`read_toml` / :func:`read_json` parse the text (a syntax error names its line), bound
  the nesting depth, and check ``format = "vmcbraid.<kind>"`` and ``version``;
  :func:`read_json_lines` does the same per line for JSON lines (recordings, world logs).
* :class:`Table` is a view of one table of the document. Its accessors (:meth:`Table.number`,
  :meth:`Table.integer`, :meth:`Table.text`, :meth:`Table.choice`, :meth:`Table.boolean`,
  :meth:`Table.numbers`, :meth:`Table.integers`, :meth:`Table.interval`, :meth:`Table.strings`,
  :meth:`Table.table`, :meth:`Table.tables`) check type and range, and :meth:`Table.only` rejects unknown keys.
  An error names the key by its full path in the file (``decoder.edge.threshold``,
  ``module[2].parent``) and the line where *that* key is written: keys are looked up in their
  own table, never by name alone.
* Lines come from a :class:`Locator`: one pass over the text, done only when an error needs
  a line, so reading stays linear in the size of the file.

A new file format is a parse function that takes ``(text, source)``, calls :func:`read_toml`
with its kind and versions, and reads its tables through :class:`Table`; ``vmcbraid check``
finds it through the registry in ``vmcbraid.cli.check``.

Pure: nothing here touches the file system (``vmcbraid.files`` reads files, bounded in size
and refusing anything that is not a regular file).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from typing import Any, TypeVar

from .errors import ConfigError

MAX_DEPTH = 16
"""Deepest nesting of tables and arrays any vmcbraid file may have (the deepest real one has 5)."""

MAX_INT = 2**53
"""Integers beyond this are out of every range vmcbraid reads (and would lose precision as floats)."""

REQUIRED: Any = object()
"""Default of an accessor whose key must be present."""

D = TypeVar("D")
"""The type of an accessor's default when the key is missing (``None``, or a value of the key's type)."""

_TOML_LINE = re.compile(r"at line (\d+)")


# --- documents -------------------------------------------------------------------------------
class Document:
    """A parsed file: its data, where it came from, and a way to find the line of any key.

    Attributes:
        data: the parsed top-level table.
        source: the file name used in errors.
        text: the text it was parsed from (None when built from data).
        kind, version: the file's ``format`` (without ``vmcbraid.``) and ``version`` once checked.
    """

    def __init__(self, data: Mapping[str, Any], source: str, text: str | None = None, syntax: str = "toml") -> None:
        self.data = data
        self.source = source
        self.text = text
        self.syntax = syntax
        self.kind: str | None = None
        self.version: int | None = None
        self._locator: Locator | None = None

    @property
    def root(self) -> Table:
        """The top-level table."""
        return Table(self, self.data, (), "")

    def line(self, path: tuple[str | int, ...]) -> int | None:
        """The 1-based line of the key at ``path`` (or of its nearest enclosing table)."""
        if not self.text:
            return None
        if self._locator is None:
            self._locator = Locator(self.text, self.syntax)
        return self._locator.line(path)

    def error(self, message: str, key: str | None = None, path: tuple[str | int, ...] = ()) -> ConfigError:
        """A :class:`ConfigError` in this document, located at ``path``."""
        return ConfigError(message, source=self.source, key=key or None, line=self.line(path) if path else None)

    def check_format(self, kind: str, versions: Iterable[int]) -> int:
        """Check ``format = "vmcbraid.<kind>"`` and ``version``; return the version."""
        self.version = check_format(self.data, kind, tuple(versions), self.source, self)
        self.kind = kind
        return self.version


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text; a syntax error, or nesting deeper than :data:`MAX_DEPTH`, is a ConfigError."""
    if not isinstance(text, str):
        raise ConfigError(f"expected text, found {type(text).__name__}", source=source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = _TOML_LINE.search(str(exc))
        line = int(match.group(1)) if match else None
        if line is None and "end of document" in str(exc):
            line = max(1, text.count("\n") + (0 if text.endswith("\n") else 1))
        raise ConfigError(f"not valid TOML ({exc})", source=source, line=line) from None
    except RecursionError:
        raise _too_deep(text, source) from None
    except (ValueError, OverflowError) as exc:  # e.g. an integer of more digits than Python converts
        raise ConfigError(f"not valid TOML ({exc})", source=source) from None
    _check_depth(data, text, source)
    return data


def read_toml(text: str, source: str, kind: str | None = None, versions: Iterable[int] | None = None) -> Document:
    """Parse TOML text into a :class:`Document`; with ``kind``, check its format and version."""
    doc = Document(parse_toml(text, source), source, text, "toml")
    if kind is not None:
        doc.check_format(kind, versions or (1,))
    return doc


def read_json(text: str, source: str, kind: str | None = None, versions: Iterable[int] | None = None) -> Document:
    """Parse a JSON object into a :class:`Document`; with ``kind``, check its format and version."""
    if not isinstance(text, str):
        raise ConfigError(f"expected text, found {type(text).__name__}", source=source)
    try:
        data = json.loads(text)  # NaN and Infinity parse; every number accessor refuses them, located
    except json.JSONDecodeError as exc:
        raise ConfigError(f"not valid JSON ({exc.msg})", source=source, line=exc.lineno) from None
    except RecursionError:
        raise _too_deep(text, source) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        m = re.search(r"\d{1000,}", text)
        line = text.count("\n", 0, m.start()) + 1 if m else None
        raise ConfigError(f"not valid JSON ({exc})", source=source, line=line) from None
    if not isinstance(data, dict):
        raise ConfigError(f"expected a JSON object {{...}}, found {_found(data)}", source=source, line=1)
    _check_depth(data, text, source)
    doc = Document(data, source, text, "json")
    if kind is not None:
        doc.check_format(kind, versions or (1,))
    return doc


def read_json_lines(text: str, source: str, *, constants: bool = True) -> Iterator[tuple[int, dict[str, Any]]]:
    """The JSON objects of JSON-lines text (a recording, a world log), one per non-blank line,
    each with its 1-based line; ``constants=False`` refuses ``NaN`` and ``Infinity``.

    Raises:
        ConfigError: at the line that is not a JSON object, is nested deeper than
            :data:`MAX_DEPTH`, or holds an integer of more digits than Python converts.
    """
    if not isinstance(text, str):
        raise ConfigError(f"expected text, found {type(text).__name__}", source=source)
    hook = None if constants else _no_constant
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            data = json.loads(line) if hook is None else json.loads(line, parse_constant=hook)
        except json.JSONDecodeError as exc:
            raise ConfigError(
                f"truncated or malformed JSON line ({exc.msg}); expected one JSON object per line",
                source=source,
                line=n,
            ) from None
        except (ValueError, RecursionError) as exc:  # nested too deep, an integer of too many digits, NaN
            what = "nested too deep" if isinstance(exc, RecursionError) else str(exc)[:80]
            raise ConfigError(f"malformed JSON line ({what})", source=source, line=n) from None
        if not isinstance(data, dict):
            raise ConfigError(f"expected one JSON object per line, found {_found(data)}", source=source, line=n)
        try:
            _check_depth(data, line, source)
        except ConfigError:
            raise ConfigError(
                f"malformed JSON line (nested deeper than {MAX_DEPTH} levels)", source=source, line=n
            ) from None
        yield n, data


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def document(data: Mapping[str, Any], source: str, text: str | None = None) -> Document:
    """A :class:`Document` for data parsed elsewhere (lines found in ``text`` when given)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"expected a table, found {_found(data)}", source=source)
    return Document(data, source, text)


def check_format(
    doc: Mapping[str, Any], kind: str, versions: tuple[int, ...], source: str, document: Document | None = None
) -> int:
    """Check the ``format`` and ``version`` keys that every vmcbraid file carries; return the version."""
    expected = f"vmcbraid.{kind}"

    def fail(message: str, key: str) -> ConfigError:
        line = document.line((key,)) if document is not None else None
        return ConfigError(message, source=source, key=key, line=line)

    fmt = doc.get("format")
    if fmt is None:
        raise fail(f'missing key; expected format = "{expected}" at the top of the file', "format")
    if fmt != expected:
        article = "an" if kind[:1] in "aeiou" else "a"
        raise fail(f'this is not {article} {kind} file: expected format = "{expected}", found {_found(fmt)}', "format")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise fail(f"missing or not an integer; expected version = {versions[-1]}", "version")
    if version not in versions:
        allowed = ", ".join(str(v) for v in versions)
        raise fail(f"unsupported version {_short(version)}; this vmcbraid reads version {allowed}", "version")
    return version


_PATH_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def path_of(key: str | None, base: int = 0) -> tuple[str | int, ...]:
    """The document path of an error key: ``"module[2].parent"`` → ``("module", 2, "parent")``.

    ``base`` is subtracted from indices (1 for the ports of a wiring file, ``parent[1]``).
    """
    if not key:
        return ()
    out: list[str | int] = []
    for m in _PATH_PART.finditer(key):
        if m.group(1) is not None:
            out.append(m.group(1))
        else:
            out.append(int(m.group(2)) - base)
    return tuple(out)


def format_of(data: Mapping[str, Any]) -> str | None:
    """The kind named by a parsed file's ``format`` key (``"wiring"`` for ``vmcbraid.wiring``), or None."""
    fmt = data.get("format") if isinstance(data, Mapping) else None
    if isinstance(fmt, str) and fmt.startswith("vmcbraid."):
        return fmt[len("vmcbraid.") :]
    return None


def _check_depth(data: Any, text: str, source: str) -> None:
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise _too_deep(text, source)
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for v in value.values() if isinstance(v, (dict, list)))
        elif isinstance(value, list):
            stack.extend((v, depth + 1) for v in value if isinstance(v, (dict, list)))


def _too_deep(text: str, source: str) -> ConfigError:
    line = None
    depth = 0
    for i, ln in enumerate(text.splitlines(), 1):
        code = _STRINGS.sub("", ln).split("#", 1)[0]
        for c in code:
            if c in "[{":
                depth += 1
                if depth > MAX_DEPTH:
                    line = i
                    break
            elif c in "]}":
                depth -= 1
        if line is not None:
            break
    return ConfigError(
        f"arrays or tables nested deeper than {MAX_DEPTH} levels; no vmcbraid file nests that deep",
        source=source,
        line=line,
    )


# --- tables ------------------------------------------------------------------------------------
class Table:
    """One table of a :class:`Document`, with typed, range-checked access to its keys.

    Args:
        doc: the document.
        data: the table's mapping.
        path: where it is in the document: keys and array indices (``("leaf", 0)``).
        name: its name in errors (``leaf[1]`` for wiring ports, ``module[0]``).
    """

    __slots__ = ("data", "doc", "name", "path")

    def __init__(self, doc: Document, data: Mapping[str, Any], path: tuple[str | int, ...], name: str) -> None:
        self.doc = doc
        self.data = data
        self.path = path
        self.name = name

    # where
    def key(self, k: str | None = None) -> str:
        """The full name of key ``k`` of this table in errors (``decoder.edge.threshold``)."""
        if k is None:
            return self.name
        return f"{self.name}.{k}" if self.name else k

    def line(self, k: str | None = None) -> int | None:
        """The line where key ``k`` is written (this table's header line when ``k`` is absent)."""
        return self.doc.line(self.path + ((k,) if k is not None else ()))

    def error(self, message: str, k: str | None = None) -> ConfigError:
        """A :class:`ConfigError` at key ``k`` of this table (or at the table itself)."""
        return ConfigError(message, source=self.doc.source, key=self.key(k) or None, line=self.line(k))

    @property
    def source(self) -> str:
        return self.doc.source

    # mapping-like
    def __contains__(self, k: object) -> bool:
        return k in self.data

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)

    def get(self, k: str, default: Any = None) -> Any:
        """The raw value of ``k`` (unchecked)."""
        return self.data.get(k, default)

    # checks
    def only(self, allowed: Iterable[str], hint: str | None = None) -> None:
        """Reject any key that is not in ``allowed`` (the first one, at its own line)."""
        if not isinstance(allowed, (set, frozenset)):
            allowed = set(allowed)
        for k in self.data:
            if k not in allowed:
                expected = hint or ", ".join(sorted(allowed))
                raise self.error(f"unknown key {_short(k)}; expected one of {expected}", k)

    def require(self, k: str, what: str) -> Any:
        if k not in self.data:
            raise self.error(f"missing key; expected {what}", k)
        return self.data[k]

    # scalars
    def number(
        self,
        k: str,
        default: float | D = REQUIRED,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        high_open: bool = False,
        unit: str = "",
    ) -> float | D:
        """A finite number (an integer is taken as a float) in the given range."""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(
                    f"missing key; expected a number{_range_text(low, high, low_open, high_open)}{unit}", k
                )
            return default
        return check_number(
            self.data[k],
            low=low,
            high=high,
            low_open=low_open,
            high_open=high_open,
            unit=unit,
            fail=lambda m: self.error(m, k),
        )

    def integer(
        self, k: str, default: int | D = REQUIRED, *, low: int | None = None, high: int | None = None
    ) -> int | D:
        """An integer (not a boolean, not a float) in ``[low, high]``."""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(f"missing key; expected an integer{_range_text(low, high)}", k)
            return default
        return check_integer(self.data[k], low=low, high=high, fail=lambda m: self.error(m, k))

    def text(self, k: str, default: str | D = REQUIRED, *, max_len: int = 10_000, nonempty: bool = False) -> str | D:
        """A string of at most ``max_len`` characters."""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error("missing key; expected a string", k)
            return default
        v = self.data[k]
        if not isinstance(v, str):
            raise self.error(f"expected a string, found {_found(v)}", k)
        if len(v) > max_len:
            raise self.error(f"expected a string of at most {max_len} characters, found {len(v)}", k)
        if nonempty and not v:
            raise self.error("expected a non-empty string", k)
        return v

    def choice(self, k: str, options: Iterable[Any], default: Any = REQUIRED) -> Any:
        """One of ``options`` (strings or integers; a boolean never matches an integer)."""
        options = tuple(options)
        shown = ", ".join(repr(o) if isinstance(o, str) else str(o) for o in options)
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(f"missing key; expected one of {shown}", k)
            return default
        v = self.data[k]
        if isinstance(v, bool) or not any(type(v) is type(o) and v == o for o in options):
            raise self.error(f"expected one of {shown}, found {_found(v)}", k)
        return v

    def boolean(self, k: str, default: bool | D = REQUIRED) -> bool | D:
        """``true`` or ``false``."""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error("missing key; expected true or false", k)
            return default
        v = self.data[k]
        if not isinstance(v, bool):
            raise self.error(f"expected true or false, found {_found(v)}", k)
        return v

    # lists
    def numbers(
        self,
        k: str,
        n: int,
        default: tuple[float, ...] | D = REQUIRED,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        what: str | None = None,
    ) -> tuple[float, ...] | D:
        """A list of exactly ``n`` finite numbers, each in the range (``what`` describes it in errors)."""
        what = what or f"a list of {n} numbers{_range_text(low, high, low_open)}"
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(f"missing key; expected {what}", k)
            return default
        v = self.data[k]
        if not isinstance(v, list) or len(v) != n:
            raise self.error(f"expected {what}, found {_found(v)}", k)
        return tuple(
            check_number(
                x,
                low=low,
                high=high,
                low_open=low_open,
                fail=lambda m, i=i: self.error(f"{m} (item {i + 1} of {n})", k),
            )
            for i, x in enumerate(v)
        )

    def integers(
        self,
        k: str,
        n: int,
        default: tuple[int, ...] | D = REQUIRED,
        *,
        low: int | None = None,
        high: int | None = None,
        what: str | None = None,
    ) -> tuple[int, ...] | D:
        """A list of exactly ``n`` integers, each in ``[low, high]``."""
        if what is None:
            what = f"a list of {n} integers" + (
                f" {low}..{high}" if low is not None and high is not None else _range_text(low, high)
            )
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(f"missing key; expected {what}", k)
            return default
        v = self.data[k]
        if not isinstance(v, list) or len(v) != n:
            raise self.error(f"expected {what}, found {_found(v)}", k)
        return tuple(
            check_integer(x, low=low, high=high, fail=lambda m: self.error(f"expected {what}, found {_found(v)}", k))
            for x in v
        )

    def interval(
        self,
        k: str,
        default: tuple[float, float] | D = REQUIRED,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        high_open: bool = False,
        strict: bool = False,
        single: bool = False,
        what: str | None = None,
    ) -> tuple[float, float] | D:
        """``[low, high]``: two finite numbers in order, both in the range (:func:`check_interval`)."""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(
                    f"missing key; expected {_interval_what(low, high, low_open, high_open, strict, single, what)}", k
                )
            return default
        return check_interval(
            self.data[k],
            low=low,
            high=high,
            low_open=low_open,
            high_open=high_open,
            strict=strict,
            single=single,
            what=what,
            fail=lambda m: self.error(m, k),
        )

    def strings(
        self,
        k: str,
        default: list[str] | D = REQUIRED,
        *,
        max_items: int | None = None,
        single: bool = False,
        what: str = "strings",
    ) -> list[str] | D:
        """A list of strings (with ``single``, one string is taken as a list of one)."""
        most = f" (at most {max_items})" if max_items is not None else ""
        if k not in self.data:
            if default is REQUIRED:
                raise self.error(f"missing key; expected a list of {what}{most}", k)
            return default
        v = self.data[k]
        if single and isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise self.error(f"expected a list of {what}{most}, found {_found(v)}", k)
        if max_items is not None and len(v) > max_items:
            raise self.error(f"expected at most {max_items} {what}, found {len(v)}", k)
        return list(v)

    # sub-tables
    def table(self, k: str, *, required: bool = False) -> Table:
        """The sub-table ``[k]`` (an empty one when it is absent and not ``required``)."""
        if k not in self.data:
            if required:
                raise self.error(f"missing table; expected a [{self.key(k)}] table", k)
            return Table(self.doc, {}, self.path + (k,), self.key(k))
        v = self.data[k]
        if not isinstance(v, dict):
            raise self.error(f"expected a [{self.key(k)}] table, found {_found(v)}", k)
        return Table(self.doc, v, self.path + (k,), self.key(k))

    def tables(
        self,
        k: str,
        *,
        low: int = 0,
        high: int | None = None,
        base: int = 0,
        what: str | None = None,
    ) -> list[Table]:
        """The array of tables ``[[k]]``: between ``low`` and ``high`` of them.

        ``base`` is the number of the first one in errors: 0 for ``module[0]``, 1 for the
        ports of a wiring file (``parent[1]`` is parent port 1).
        """
        header = f"[[{self.key(k)}]]"
        if high is not None and low == high:
            count = f"exactly {low} {header} tables"
        elif high is not None:
            count = f"{low} to {high} {header} tables"
        else:
            count = (
                (f"at least one {header} table" if low == 1 else f"at least {low} {header} tables")
                if low
                else f"{header} tables"
            )
        what = f" ({what})" if what else ""
        v = self.data.get(k, [])
        if not isinstance(v, list):
            raise self.error(f"expected {count}{what}, found {_found(v)}", k)
        if len(v) < low or (high is not None and len(v) > high):
            raise self.error(f"expected {count}{what}, found {len(v)}", k)
        out = []
        for i, t in enumerate(v):
            name = f"{self.key(k)}[{i + base}]"
            if not isinstance(t, dict):
                raise Table(self.doc, {}, self.path + (k, i), name).error(f"expected a table, found {_found(t)}")
            out.append(Table(self.doc, t, self.path + (k, i), name))
        return out


# --- value checks (also for values that do not come from a file) -------------------------------
def check_number(
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
    fail: Any = None,
) -> float:
    """``value`` as a finite float in the range, else ``fail(message)`` is raised."""
    rng = _range_text(low, high, low_open, high_open) + unit
    if fail is None:
        fail = ConfigError
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(f"expected a number{rng}, found {_found(value)}")
    if isinstance(value, int) and abs(value) > 1e300:
        raise fail(f"{_short(value)} is out of range; expected a number{rng}")
    x = float(value)
    if not math.isfinite(x):
        raise fail(f"expected a finite number{rng}, found {value!r}")
    too_low = low is not None and (x <= low if low_open else x < low)
    too_high = high is not None and (x >= high if high_open else x > high)
    if too_low or too_high:
        raise fail(f"{x:g} is out of range; expected a number{rng}")
    return x


def check_integer(value: Any, *, low: int | None = None, high: int | None = None, fail: Any = None) -> int:
    """``value`` as an int in ``[low, high]`` (and within ±2**53), else ``fail(message)`` is raised."""
    if fail is None:
        fail = ConfigError
    rng = _range_text(low, high)
    if isinstance(value, bool) or not isinstance(value, int):
        raise fail(f"expected an integer{rng}, found {_found(value)}")
    lo = -MAX_INT if low is None else low
    hi = MAX_INT if high is None else high
    if value < lo or value > hi:
        if not rng:
            rng = _range_text(-MAX_INT, MAX_INT)
        raise fail(f"{_short(value)} is out of range; expected an integer{rng}")
    return value


def check_interval(
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    strict: bool = False,
    single: bool = False,
    what: str | None = None,
    fail: Any = None,
) -> tuple[float, float]:
    """``value`` as ``(lo, hi)``: a list of two finite numbers with ``lo <= hi`` (``lo < hi``
    when ``strict``), both ends in the range; with ``single`` one number ``x`` is ``(x, x)``.
    Else ``fail(message)`` is raised. ``what`` replaces the description of the expected value
    in the message (range included: it is not added)."""
    if fail is None:
        fail = ConfigError
    expected = _interval_what(low, high, low_open, high_open, strict, single, what)
    if single and _is_finite(value):
        ends = [value, value]
    elif isinstance(value, list) and len(value) == 2 and all(_is_finite(x) for x in value):
        ends = list(value)
    else:
        raise fail(f"expected {expected}, found {_found(value)}")
    lo, hi = float(ends[0]), float(ends[1])
    if lo > hi or (strict and lo == hi):
        raise fail(f"expected {expected}, found {_found(value)} (low {'>=' if strict else '>'} high)")
    for x in (lo, hi):
        if (low is not None and (x <= low if low_open else x < low)) or (
            high is not None and (x >= high if high_open else x > high)
        ):
            raise fail(f"{_found(value)} is out of range; expected {expected}")
    return lo, hi


def _is_finite(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, (int, float)) and abs(x) <= 1e300 and math.isfinite(x)


def _interval_what(
    low: float | None, high: float | None, low_open: bool, high_open: bool, strict: bool, single: bool, what: str | None
) -> str:
    if what is not None:
        return what
    rng = _range_text(low, high, low_open, high_open)
    what = f"[low, high] with low {'<' if strict else '<='} high"
    if single:
        what = "a number or " + what
    return what + (f", each{rng}" if rng else "")


def require_number(
    value: Any,
    *,
    key: str,
    source: str | None,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    line: int | None = None,
) -> float:
    """Return ``value`` as a finite float inside the given range or raise a ConfigError at ``key``."""
    return check_number(
        value,
        low=low,
        high=high,
        low_open=low_open,
        high_open=high_open,
        fail=lambda m: ConfigError(m, source=source, key=key, line=line),
    )


def _range_text(low: float | None, high: float | None, low_open: bool = False, high_open: bool = False) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {_num(low)}"
    if low is None:
        return f" {'<' if high_open else '<='} {_num(high)}"
    return f" in {'(' if low_open else '['}{_num(low)}, {_num(high)}{')' if high_open else ']'}"


def _num(x: float | None) -> str:
    if isinstance(x, int) and not isinstance(x, bool) and abs(x) < 10**16:
        return str(x)
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e16:
        return str(int(x))
    return f"{x:g}"


def _short(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters (a hostile value never makes a long error line)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**20:
        digits = len(str(abs(value)))
        return f"{'-' if value < 0 else ''}an integer of {digits} digits"
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _found(value: Any) -> str:
    """What a value is, for 'expected X, found Y' (short, one line)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}" if len(value) > 8 else _short(value, 60)
    if isinstance(value, str):
        return f"the string {_short(value)}"
    if isinstance(value, (int, float)):
        return _short(value)
    if value is None:
        return "null"
    return f"a {type(value).__name__}"


def found(value: Any) -> str:
    """Public form of the 'found ...' text used in every error (for readers outside this module)."""
    return _found(value)


def short(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters, for values quoted in errors."""
    return _short(value, limit)


# --- lines ---------------------------------------------------------------------------------------
_BARE = r"[A-Za-z0-9_-]+"
_BASIC = r'"(?:[^"\\\n]|\\.)*"'
_LITERAL = r"'[^'\n]*'"
_SIMPLE_KEY = rf"(?:{_BARE}|{_BASIC}|{_LITERAL})"
_DOTTED_KEY = rf"{_SIMPLE_KEY}(?:[ \t]*\.[ \t]*{_SIMPLE_KEY})*"
_KEY_PART = re.compile(rf"[ \t]*({_BARE}|{_BASIC}|{_LITERAL})[ \t]*\.?")
_ARRAY_HEADER = re.compile(rf"[ \t]*\[\[[ \t]*({_DOTTED_KEY})[ \t]*\]\]")
_TABLE_HEADER = re.compile(rf"[ \t]*\[[ \t]*({_DOTTED_KEY})[ \t]*\]")
_KEY_VALUE = re.compile(rf"[ \t]*({_DOTTED_KEY})[ \t]*=")
_STRINGS = re.compile(rf"{_BASIC}|{_LITERAL}")
_JSON_TOKENS = re.compile(r'"(?:[^"\\\n]|\\.)*"|[\[\]{}:,\n]')


def _key_parts(dotted: str) -> tuple[str, ...]:
    parts = []
    for m in _KEY_PART.finditer(dotted):
        p = m.group(1)
        if p.startswith('"'):
            try:
                p = json.loads(p)
            except ValueError:
                p = p[1:-1]
        elif p.startswith("'"):
            p = p[1:-1]
        parts.append(p)
    return tuple(parts)


class Locator:
    """The line of every key of a parsed TOML (or JSON) text, found in one pass.

    Paths are tuples of keys and array-of-tables indices: ``("decoder", "edge", "threshold")``,
    ``("module", 2, "parent")``. A path that is not written in the file (a missing key, a key
    of an inline table) is located at its nearest enclosing table or key.
    """

    def __init__(self, text: str, syntax: str = "toml") -> None:
        self._index: dict[tuple[str | int, ...], int] = {}
        if syntax == "json":
            self._scan_json(text)
        else:
            self._scan_toml(text)

    def line(self, path: tuple[str | int, ...]) -> int | None:
        while path:
            found = self._index.get(path)
            if found is not None:
                return found
            path = path[:-1]
        return None

    def _scan_toml(self, text: str) -> None:
        index = self._index
        arrays: dict[tuple[str | int, ...], int] = {}
        table: tuple[str | int, ...] = ()
        depth = 0
        ml: str | None = None
        for no, line in enumerate(text.splitlines(), 1):
            if depth > 0 or ml is not None:
                depth, ml = _scan_value(line, depth, ml)
                continue
            stripped = line.lstrip()
            if not stripped or stripped[0] == "#":
                continue
            if stripped[0] == "[":
                m = _ARRAY_HEADER.match(line)
                if m:
                    parts = _key_parts(m.group(1))
                    base = _resolve(parts[:-1], arrays)
                    key = base + (parts[-1],)
                    n = arrays.get(key, 0)
                    arrays[key] = n + 1
                    index.setdefault(key, no)
                    table = key + (n,)
                    index.setdefault(table, no)
                    continue
                m = _TABLE_HEADER.match(line)
                if m:
                    table = _resolve(_key_parts(m.group(1)), arrays)
                    for j in range(1, len(table) + 1):
                        index.setdefault(table[:j], no)
                    continue
            m = _KEY_VALUE.match(line)
            if m:
                parts = _key_parts(m.group(1))
                for j in range(1, len(parts) + 1):
                    index.setdefault(table + parts[:j], no)
                depth, ml = _scan_value(line[m.end() :], 0, None)

    def _scan_json(self, text: str) -> None:
        # a stack of [kind, current key or index] per open container
        index = self._index
        stack: list[list[Any]] = []
        line = 1
        last: str | None = None
        for m in _JSON_TOKENS.finditer(text):
            tok = m.group()
            if tok == "\n":
                line += 1
            elif tok[0] == '"':
                last = tok
            elif tok == ":" and stack and stack[-1][0] == "{" and last is not None:
                try:
                    key = json.loads(last)
                except ValueError:
                    key = last[1:-1]
                stack[-1][1] = key
                index.setdefault(tuple(s[1] for s in stack), line)
            elif tok in "[{":
                stack.append([tok, 0 if tok == "[" else None])
            elif tok in "]}":
                if stack:
                    stack.pop()
            elif tok == "," and stack and stack[-1][0] == "[":
                stack[-1][1] += 1


def _resolve(parts: tuple[str, ...], arrays: dict[tuple[str | int, ...], int]) -> tuple[str | int, ...]:
    """The path of a table header's keys, with the current index of every array of tables on it."""
    out: tuple[str | int, ...] = ()
    for p in parts:
        out = out + (p,)
        n = arrays.get(out)
        if n:
            out = out + (n - 1,)
    return out


def _scan_value(s: str, depth: int, ml: str | None) -> tuple[int, str | None]:
    """Bracket depth and open multi-line string after the value text ``s`` (one line)."""
    if ml is None and '"""' not in s and "'''" not in s:
        code = _STRINGS.sub("", s).split("#", 1)[0]
        return depth + code.count("[") + code.count("{") - code.count("]") - code.count("}"), None
    i, n = 0, len(s)
    while i < n:
        if ml is not None:
            j = s.find(ml, i)
            if ml == '"""':
                while j > 0 and _escaped(s, j):
                    j = s.find(ml, j + 1)
            if j < 0:
                return depth, ml
            i = j + 3
            while i < n and s[i] == ml[0]:  # up to two quotes of the content may touch the end
                i += 1
            ml = None
            continue
        c = s[i]
        if c == "#":
            break
        if s.startswith('"""', i) or s.startswith("'''", i):
            ml = s[i : i + 3]
            i += 3
            continue
        if c == '"' or c == "'":
            m = _STRINGS.match(s, i)
            i = m.end() if m else n
            continue
        if c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        i += 1
    return depth, ml


def _escaped(s: str, j: int) -> bool:
    k = j - 1
    n = 0
    while k >= 0 and s[k] == "\\":
        n += 1
        k -= 1
    return n % 2 == 1
