"""Command-line values with documented ranges and one-line errors.

Every numeric option of ``vmcbraid`` is parsed by one of the ``type=`` functions here, so a
value outside its range (or ``inf``, ``nan``, ``1e400``, a port of 70000) is refused before
anything runs with exactly one line on stderr::

    vmcbraid: error: --port: 70000 is out of range; expected an integer in [1, 65535]

and exit code 2. :class:`Parser` gives every argparse error that form (argparse's own, e.g.
a missing required option, too).

Usage in a command module::

    from ._args import integer, number, port, seconds
    p.add_argument("--port", type=port(), default=8050, help="TCP port 1..65535 (default 8050)")
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from ..model import ConfigError
from ..model.addresses import PORT_RANGE, parse_address
from ..model.ids import check_module_id
from ..model.limits import MAX_SPEED, MIN_PERIOD, MIN_SPEED, SECONDS_LIMIT
from ..model.reader import MAX_INT, check_integer, check_number, short


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, except that a paragraph starting with ``examples:`` keeps its lines
    (one command per line, see :func:`examples`); every other paragraph is wrapped as usual."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        parts = []
        for paragraph in text.split("\n\n"):
            if paragraph.startswith("examples:"):
                parts.append("\n".join(indent + line for line in paragraph.splitlines()))
            else:
                parts.append(super()._fill_text(paragraph, width, indent))
        return "\n\n".join(parts)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``vmcbraid: error: OPTION: message``, exit 2;
    its help ends with the command's examples as typed (:class:`HelpFormatter`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        message = re.sub(r"^argument ([^:]+): ", r"\1: ", message)
        self.exit(2, f"vmcbraid: error: {message}\n")

    def exit(self, status: int = 0, message: str | None = None) -> NoReturn:
        if message:
            sys.stderr.write(message)
        raise SystemExit(status)


def _fail(message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(message)


def _parse_float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        raise _fail(f"expected a number, found {short(text)}") from None


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> Callable[[str], float]:
    """A ``type=`` for a finite number in the range (``inf`` and ``nan`` are refused)."""

    def parse(text: str) -> float:
        value = _parse_float(text)
        return check_number(value, low=low, high=high, low_open=low_open, high_open=high_open, unit=unit, fail=_fail)

    parse.__name__ = "number"
    return parse


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """A ``type=`` for an integer in ``[low, high]`` (within ±2**53 when unbounded)."""

    def parse(text: str) -> int:
        s = str(text).strip()
        if not re.fullmatch(r"[+-]?\d{1,30}", s):
            raise _fail(f"expected an integer, found {short(text)}")
        return check_integer(
            int(s), low=low if low is not None else -MAX_INT, high=high if high is not None else MAX_INT, fail=_fail
        )

    parse.__name__ = "integer"
    return parse


def seconds(low: float = 0.0, high: float = SECONDS_LIMIT, *, low_open: bool = True) -> Callable[[str], float]:
    """A ``type=`` for a duration in seconds, by default in (0, 1e9]."""
    return number(low, high, low_open=low_open, unit=" s")


def port() -> Callable[[str], int]:
    """A ``type=`` for a TCP port, 1..65535 (:data:`vmcbraid.model.addresses.PORT_RANGE`)."""
    return integer(*PORT_RANGE)


def address(*, bind: bool = False, example: str = "tcp://HOST:PORT") -> Callable[[str], str]:
    """A ``type=`` for a ``tcp://HOST:PORT`` address (:func:`vmcbraid.model.addresses.parse_address`;
    ``bind``: the host may be ``*``, every interface); the checked address as text."""

    def parse(text: str) -> str:
        try:
            return str(parse_address(text, bind=bind, example=example))
        except ConfigError as exc:
            raise _fail(exc.message) from None

    parse.__name__ = "address"
    return parse


def module_id(text: str) -> str:
    """A ``type=`` for a module id (the pattern of :mod:`vmcbraid.model.ids`)."""
    try:
        return check_module_id(text)
    except ConfigError as exc:
        raise _fail(exc.message) from None


def positive_speed() -> Callable[[str], float]:
    """Virtual (or recorded) seconds per real second: a number in [1e-3, 1e6]
    (:data:`vmcbraid.model.limits.MIN_SPEED`, :data:`~vmcbraid.model.limits.MAX_SPEED`)."""
    return number(MIN_SPEED, MAX_SPEED)


def period(high: float = SECONDS_LIMIT) -> Callable[[str], float]:
    """A ``type=`` for the period of a repeating action: seconds in [0.01, ``high``]
    (:data:`vmcbraid.model.limits.MIN_PERIOD`)."""
    return seconds(MIN_PERIOD, high, low_open=False)


def warn_all(warnings: list[str]) -> None:
    """Print each warning as ``vmcbraid: warning: ...`` on stderr."""
    for w in warnings:
        print(f"vmcbraid: warning: {w}", file=sys.stderr)


def parse_args(parser: argparse.ArgumentParser, argv: Any) -> argparse.Namespace | int:
    """``parser.parse_args(argv)``, or the exit code when argparse stops (``--help``, an error)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)


def examples(*commands: str, before: str = "") -> str:
    """A ``--help`` epilog: ``before`` (wrapped as usual), then ``commands``, one per line, as typed."""
    block = "examples:\n" + "\n".join(f"  {c}" for c in commands)
    return f"{before}\n\n{block}" if before else block
