"""Network addresses: one rule for every port and ``SCHEME://HOST:PORT`` vmcbraid takes.

Used by the station's ZeroMQ endpoint (``--endpoint tcp://*:5556``, bound), a node's or the
twin's ``--station tcp://HOST:5556`` (connected to), ``evolve run --scheduler
tcp://HOST:8786`` (a Dask scheduler) and every ``--port``. A port is an integer in
:data:`PORT_RANGE` (1..65535: port 0 would let the system pick one nobody else knows, and
libzmq quietly binds another port for a number above 65535); a host is ``*`` (binding only:
every interface), an IPv4 address, an IPv6 address in brackets, or a host name of the DNS
rules (labels of letters, digits and ``-``, 1 to 63 characters, 253 in all). Anything else
is one :class:`ConfigError` saying what was expected, before any socket is made.

Pure: this parses text; nothing here resolves a name or opens a socket.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

PORT_RANGE = (1, 65535)
"""The ports every vmcbraid address and ``--port`` option takes."""
MAX_ADDRESS_CHARS = 300
"""The longest address text looked at (a host name is at most 253 characters)."""

_LABEL = re.compile(r"\A(?!-)[A-Za-z0-9-]{1,63}(?<!-)\Z")
_ADDRESS = re.compile(r"\A(?:([a-z][a-z0-9+.-]*)://)?(\[[^\]]*\]|[^:/\[\]]*)(?::([^:/]*))?\Z")


@dataclass(frozen=True, slots=True)
class Address:
    """A checked ``SCHEME://HOST:PORT`` (``host`` without IPv6 brackets)."""

    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def check_port(value: Any, fail: Callable[[str], Exception] | None = None) -> int:
    """``value`` (an integer or its digits) as a port in :data:`PORT_RANGE`, else ``fail(message)``."""
    low, high = PORT_RANGE

    def error(message: str) -> Exception:
        return fail(message) if fail is not None else ConfigError(message)

    if isinstance(value, str):
        if not re.fullmatch(r"\d{1,10}", value):
            raise error(f"expected a port, an integer in [{low}, {high}], found {_shown(value)}")
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise error(f"expected a port, an integer in [{low}, {high}], found {_shown(value)}")
    if not low <= value <= high:
        raise error(f"port {value} is out of range; expected an integer in [{low}, {high}]")
    return value


def check_host(host: str, *, bind: bool = False) -> str:
    """A host as :func:`parse_address` takes it (``*`` only when ``bind``); raise ConfigError otherwise."""
    if bind and host == "*":
        return host
    if host.startswith("[") and host.endswith("]"):
        try:
            return str(ipaddress.IPv6Address(host[1:-1]))
        except ValueError:
            raise ConfigError(f"expected an IPv6 address inside [ ], found {_shown(host)}") from None
    if re.fullmatch(r"[0-9.]+", host):
        try:
            return str(ipaddress.IPv4Address(host))
        except ValueError:
            raise ConfigError(f"expected an IPv4 address such as 192.168.1.10, found {_shown(host)}") from None
    labels = host[:-1].split(".") if host.endswith(".") else host.split(".")
    if not host or len(host) > 253 or not all(_LABEL.match(x) for x in labels):
        star = "'*' (every interface), " if bind else ""
        raise ConfigError(
            f"expected a host: {star}an IPv4 address, an IPv6 address in [ ], or a host name "
            f"(letters, digits and '-', dot-separated), found {_shown(host)}"
        )
    return host


def parse_address(
    text: Any,
    *,
    schemes: tuple[str, ...] = ("tcp",),
    bind: bool = False,
    default_scheme: str | None = None,
    example: str = "tcp://HOST:PORT",
) -> Address:
    """``text`` as an :class:`Address` of one of ``schemes``, with a host and a port in
    :data:`PORT_RANGE`; ``bind`` allows the host ``*``; ``default_scheme`` is taken when the
    text has none. Raise :class:`ConfigError` (no key: the caller adds its own) otherwise."""
    expected = f"expected an address {example}"
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"{expected}, found {_shown(text)}")
    if len(text) > MAX_ADDRESS_CHARS:
        raise ConfigError(f"{expected} of at most {MAX_ADDRESS_CHARS} characters, found {len(text)} characters")
    m = _ADDRESS.match(text)
    if m is None:
        raise ConfigError(f"{expected}, found {_shown(text)}")
    scheme, host, port = m.group(1) or default_scheme, m.group(2), m.group(3)
    if scheme is None:
        raise ConfigError(
            f"{expected} (with its scheme, {' or '.join(s + '://' for s in schemes)}), found {_shown(text)}"
        )
    if scheme not in schemes:
        raise ConfigError(f"unsupported scheme {scheme}://; {expected} ({', '.join(schemes)})")
    if port is None:
        raise ConfigError(f"{expected}: the port is missing in {_shown(text)}")
    try:
        host = check_host(host, bind=bind)
        number = check_port(port)
    except ConfigError as exc:
        raise ConfigError(f"{exc.message} (in {_shown(text)})") from None
    return Address(scheme, host, number)


def _shown(value: Any) -> str:
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:40] + "...")
    return type(value).__name__ if not isinstance(value, (int, float)) or isinstance(value, bool) else repr(value)
