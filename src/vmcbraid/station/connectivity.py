"""The hand-kept connectivity file: which module's root is plugged into which leaf port.

Modules do not know who their neighbours are, so (as in the paper) a person keeps this file
up to date while braiding. Format (TOML)::

    format = "vmcbraid.connectivity"
    version = 1

    [[module]]
    id = "RPN1"                 # the base: no parent

    [[module]]
    id = "RPN2"
    parent = ["RPN1-1"]         # leaf ports its root is plugged into (up to 3)

Validation uses the model's :class:`~vmcbraid.model.Structure`: an unknown module, a leaf
port used twice, a cycle or a fourth parent is one :class:`ConfigError` naming the line.
:class:`ConnectivityWatcher` re-reads the file when it changes and keeps the last good
version when an edit is bad.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from ..files import read_text
from ..model import ConfigError, Structure
from ..model.reader import read_toml

CONNECTIVITY_FORMAT_VERSION = 1
_MODULE_KEYS = ("id", "parent", "note")

log = logging.getLogger("vmcbraid.station")


@dataclass(frozen=True, slots=True)
class Connectivity:
    """A validated connectivity file.

    Attributes:
        structure: the modules and connections (sensor values unset).
        source: where it was read from.
    """

    structure: Structure
    source: str

    def parents(self) -> dict[str, list[str]]:
        """Per module, the leaf ports its root is plugged into (parent-port order)."""
        return {m.id: [str(p) for p in m.parents] for m in self.structure}

    @property
    def modules(self) -> list[str]:
        return self.structure.ids

    def summary(self) -> str:
        n_links = sum(len(m.parents) for m in self.structure)
        return f"{len(self.structure)} modules, {n_links} connections"


def parse_connectivity(text: str, source: str = "connectivity") -> Connectivity:
    """Parse and validate a connectivity document.

    Raises:
        ConfigError: with the source, key and line of the first problem.
    """
    doc = read_toml(text, source, "connectivity", (CONNECTIVITY_FORMAT_VERSION,))
    root = doc.root
    root.only(("format", "version", "module", "note"), hint="format, version, note and [[module]] tables")
    root.text("note", None)
    structure = Structure.from_tables(root, _MODULE_KEYS)
    return Connectivity(structure, source)


class ConnectivityWatcher:
    """Re-reads a connectivity file when it changes; keeps the last good version.

    Args:
        path: the file.

    Attributes:
        current: the last good connectivity (None until one was read).
        error: the problem with the file as it is now (None when it is good).
        loads: how many times a new good version was taken.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.current: Connectivity | None = None
        self.error: ConfigError | None = None
        self.loads = 0
        self._stat: tuple[int, int, int] | None = None
        self._text: str | None = None

    def check(self) -> bool:
        """Look at the file; re-read it if it changed. Never raises.

        Returns:
            True when a new good connectivity was taken.
        """
        try:
            st = self.path.stat()
            stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        except OSError:
            stamp = None
        if stamp == self._stat and self._stat is not None:
            return False
        self._stat = stamp
        try:
            text = read_text(self.path)
        except ConfigError as exc:
            return self._bad(exc)
        except Exception as exc:
            return self._bad(ConfigError(f"cannot read ({type(exc).__name__}: {exc})", source=str(self.path)))
        if text == self._text:
            return False
        self._text = text
        try:
            new = parse_connectivity(text, source=str(self.path))
        except ConfigError as exc:
            return self._bad(exc)
        except Exception as exc:  # a reader bug must never stop the station: keep the last good file
            return self._bad(
                ConfigError(f"cannot read the connectivity ({type(exc).__name__}: {exc})", source=str(self.path))
            )
        self.current = new
        self.error = None
        self.loads += 1
        log.info("connectivity: loaded %s (%s)", self.path, new.summary())
        return True

    def _bad(self, exc: ConfigError) -> bool:
        if self.error is None or str(self.error) != str(exc):
            if self.current is None:
                log.error("connectivity: %s; no good connectivity yet, using none until the file is fixed", exc)
            else:
                log.error("connectivity: %s; keeping the last good connectivity (%s)", exc, self.current.summary())
        self.error = exc
        self._text = None
        return False
