"""Optional packages: which extra of the installation brings each, and one check before a
command creates anything.

The extras are the ``[project.optional-dependencies]`` of ``pyproject.toml``; they are read
here from the installed package's own metadata (``importlib.metadata``), so the messages
always name what ``pip install 'vmc-braid[EXTRA]'`` really installs. A command states the
Python packages it imports (by their import names: ``zmq``, ``pandas``, ``cma``, ...);
:func:`require` checks them without importing anything and raises one
:class:`~vmcbraid.model.ConfigError` naming the missing packages and the extra to install.
"""

from __future__ import annotations

import importlib.util
import re
from collections.abc import Iterable
from functools import cache

from .model.errors import ConfigError

__all__ = ["DISTRIBUTION", "extra_for", "extra_packages", "missing", "require"]

DISTRIBUTION = "vmc-braid"
"""The name this project is installed under."""

_IMPORT_NAME = {"pyzmq": "zmq", "dash-cytoscape": "dash_cytoscape", "pyyaml": "yaml"}
"""Distributions whose import name is not their name with ``-`` as ``_``."""

_ORDER = ("twin", "pi", "calibrate", "station", "evolve", "notebook", "dev")
"""The extra named first when several bring the missing packages (the smallest first)."""


def _import_name(requirement: str) -> str:
    name = re.split(r"[\s<>=!~;\[(]", requirement.strip(), maxsplit=1)[0].lower()
    return _IMPORT_NAME.get(name, name.replace("-", "_"))


@cache
def extra_packages() -> dict[str, frozenset[str]]:
    """Per extra, the import names of the packages it brings (an extra that names another
    extra of this project, e.g. ``vmc-braid[twin]``, brings that one's too). Empty when the
    metadata cannot be read (the source tree on ``sys.path`` without an installation)."""
    from importlib import metadata  # read only when a message names an extra: it costs a command's start

    try:
        requirements = metadata.requires(DISTRIBUTION) or []
    except metadata.PackageNotFoundError:
        return {}
    direct: dict[str, set[str]] = {}
    nested: dict[str, set[str]] = {}
    for req in requirements:
        m = re.search(r"""extra\s*==\s*["']([\w-]+)["']""", req)
        if m is None:
            continue
        extra = m.group(1)
        head = req.split(";", 1)[0].strip()
        own = re.fullmatch(r"vmc[-_]braid\[([\w,\s-]+)\]", head)
        if own:
            nested.setdefault(extra, set()).update(x.strip() for x in own.group(1).split(","))
        elif not re.search(r"platform_machine|sys_platform|python_version", req):
            direct.setdefault(extra, set()).add(_import_name(head))

    def closure(extra: str, seen: frozenset[str] = frozenset()) -> set[str]:
        out = set(direct.get(extra, set()))
        for other in nested.get(extra, set()) - seen:
            out |= closure(other, seen | {extra})
        return out

    return {e: frozenset(closure(e)) for e in sorted(set(direct) | set(nested))}


def missing(packages: Iterable[str]) -> list[str]:
    """The import names among ``packages`` that cannot be imported here (none is imported)."""
    out = []
    for name in packages:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(name)
    return out


def extra_for(packages: Iterable[str]) -> str | None:
    """The extra that brings all of ``packages`` (the smallest such), or None."""
    want = set(packages)
    extras = extra_packages()
    fits = [e for e, have in extras.items() if want <= have]
    if not fits:
        return None
    return min(fits, key=lambda e: (len(extras[e]), _ORDER.index(e) if e in _ORDER else len(_ORDER), e))


def require(packages: Iterable[str], what: str, prefer: str | None = None) -> None:
    """Check that ``what`` (e.g. ``"plot growth"``) can import ``packages``.

    Args:
        prefer: the extra to name when it brings the missing packages (e.g. ``station`` for
            the station's commands, though ``pi`` brings pyzmq too); else the smallest that does.

    Raises:
        ConfigError: ``WHAT needs the Python package(s) A, B, which are not installed:
            pip install 'vmc-braid[EXTRA]'``.
    """
    gone = missing(dict.fromkeys(packages))
    if not gone:
        return
    brings = extra_packages().get(prefer or "", frozenset())
    extra = prefer if prefer and set(gone) <= brings else extra_for(gone)
    names = ", ".join(f"'{g}'" for g in gone)
    how = f"pip install '{DISTRIBUTION}[{extra}]'" if extra else f"pip install {' '.join(gone)}"
    noun = "package" if len(gone) == 1 else "packages"
    raise ConfigError(
        f"{what} needs the Python {noun} {names}, which {'is' if len(gone) == 1 else 'are'} not installed: {how}"
    )
