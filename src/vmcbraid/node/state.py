"""The node's state file: what a module needs to resume after a crash, restart or new Pi.

JSON, ``format = "vmcbraid.state"``, ``version = 1``, written atomically (temp file, fsync,
rename, fsync of the folder) after every iteration. Copying it to a replacement Pi resumes
that module there.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..files import atomic_write_json, read_text
from ..model import ConfigError
from ..model.ids import check_module_id, is_module_id
from ..model.reader import MAX_INT, Document, Table, check_number, found, read_json

MAX_STATE_BYTES = 1024 * 1024
"""Largest state file read (a real one is about 1 KB)."""

STATE_FORMAT = "vmcbraid.state"
STATE_FORMAT_VERSION = 1


@dataclass(slots=True)
class NodeState:
    """The resumable state of one module.

    Attributes:
        module: module id.
        iteration: iterations done so far (never goes backwards).
        boot_count: how many times the node has started with this state.
        boot_id: id of the boot that wrote the state.
        genome_checksum: checksum of the genome in use.
        time: time of the last iteration (seconds since the epoch, or virtual time).
        V: vessel per leaf port.
        R: the module's last resource.
        R_in: last R received per parent port (None: not connected).
        S: last success per leaf port.
        R_out: last resource sent per leaf port.
        S_m: last success of the module.
        S_out: last success sent per parent port (None: not connected).
    """

    module: str
    iteration: int = 0
    boot_count: int = 0
    boot_id: str = ""
    genome_checksum: str = ""
    time: float = 0.0
    V: list[float] = field(default_factory=lambda: [1.0, 1.0])
    R: float = 0.0
    R_in: list[float | None] = field(default_factory=lambda: [None, None, None])
    S: list[float] = field(default_factory=lambda: [0.0, 0.0])
    R_out: list[float] = field(default_factory=lambda: [0.0, 0.0])
    S_m: float = 0.0
    S_out: list[float | None] = field(default_factory=lambda: [None, None, None])

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {"format": STATE_FORMAT, "version": STATE_FORMAT_VERSION, **d}

    @classmethod
    def from_json(cls, doc: Any, source: str, text: str | None = None) -> "NodeState":
        """Validate a parsed state document; raise :class:`ConfigError` naming the key.

        Every value must be one the node can write: ``iteration`` and ``boot_count``
        integers in [0, 2**53], ``module`` a module id, ``R`` and ``R_out`` in [0, 3] (up to
        three parents' resource), ``R_in``, ``S`` and ``V`` in [0, 1], ``S_m`` and ``S_out``
        in [0, 2] (two leaves' success), ``time`` in [0, 1e11] s.
        """
        if not isinstance(doc, Mapping):
            raise ConfigError(f"expected a JSON object, found {found(doc)}", source=source)
        d = Document(doc, source, text, "json")
        d.check_format("state", (STATE_FORMAT_VERSION,))
        return cls.from_table(d.root)

    @classmethod
    def from_text(cls, text: str, source: str) -> "NodeState":
        """Parse and validate the text of a state file (errors name the line)."""
        d = read_json(text, source, "state", (STATE_FORMAT_VERSION,))
        return cls.from_table(d.root)

    @classmethod
    def from_table(cls, t: Table) -> "NodeState":
        t.only({"format", "version", *cls.__dataclass_fields__})
        tol = 1e-9

        def values(key: str, n: int, high: float, optional: bool = False) -> list[Any]:
            v = t.get(key)
            if key not in t:
                raise t.error(f"missing key; expected a list of {n} numbers in [0, {high:g}]", key)
            if not isinstance(v, list) or len(v) != n:
                raise t.error(f"expected a list of {n} numbers in [0, {high:g}]{' or null' if optional else ''}, found {found(v)}", key)
            return [
                None if (optional and x is None)
                else check_number(x, low=0.0, high=high + tol, fail=lambda m, i=i: t.error(m, f"{key}[{i}]"))
                for i, x in enumerate(v)
            ]

        if "module" not in t:
            raise t.error("missing key; expected the module id", "module")
        return cls(
            module=check_module_id(t.get("module"), source=t.source, key="module", line=t.line("module")),
            iteration=t.integer("iteration", low=0, high=MAX_INT),
            boot_count=t.integer("boot_count", low=0, high=MAX_INT),
            boot_id=_token(t, "boot_id", _BOOT_ID, "letters, digits, '_' or '-'"),
            genome_checksum=_token(t, "genome_checksum", _CHECKSUM, "hex digits"),
            time=t.number("time", low=0.0, high=1e11, unit=" s"),
            V=values("V", 2, 1.0),
            R=t.number("R", low=0.0, high=3.0 + tol),
            R_in=values("R_in", 3, 1.0, optional=True),
            S=values("S", 2, 1.0),
            R_out=values("R_out", 2, 3.0),
            S_m=t.number("S_m", low=0.0, high=2.0 + tol),
            S_out=values("S_out", 3, 2.0, optional=True),
        )


_BOOT_ID = re.compile(r"[A-Za-z0-9_-]{0,64}")
_CHECKSUM = re.compile(r"[0-9a-f]{0,64}")


def _token(t: Table, key: str, pattern: re.Pattern[str], what: str) -> str:
    v = t.text(key, max_len=64)
    if not pattern.fullmatch(v):
        raise t.error(f"expected up to 64 {what}, found {found(v)}", key)
    return v


class StateStore:
    """Loads and saves a :class:`NodeState` at ``path``."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> tuple[NodeState | None, list[str]]:
        """The saved state (None: start fresh) and what happened, as event strings.

        A missing file starts fresh. A corrupt file, or one of another format, is moved
        aside to ``<name>.bad-<UTC time>`` and the node starts fresh. Temp files left by a
        crash in the middle of a write are removed.
        """
        for stale in self.path.parent.glob(f".{self.path.name}.*.tmp"):
            try:
                stale.unlink()
            except OSError:
                pass
        if not self.path.exists():
            return None, [f"state file {self.path} not found: starting fresh"]
        try:
            text = read_text(self.path, MAX_STATE_BYTES)
            return NodeState.from_text(text, str(self.path)), []
        except (ConfigError, ValueError, RecursionError) as exc:
            reason = str(exc) if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
            aside = self.move_aside()
            return None, [f"state file {self.path} unreadable ({reason}): moved aside to {aside.name}, starting fresh"]

    def move_aside(self) -> Path:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        aside = self.path.with_name(f"{self.path.name}.bad-{stamp}")
        n = 1
        while aside.exists():
            n += 1
            aside = self.path.with_name(f"{self.path.name}.bad-{stamp}-{n}")
        os.replace(self.path, aside)
        return aside

    def peek_module(self) -> str | None:
        """The module id in the state file, or None (never raises)."""
        try:
            doc = json.loads(read_text(self.path, MAX_STATE_BYTES))
            m = doc.get("module")
            return m if is_module_id(m) else None
        except Exception:
            return None

    def save(self, state: NodeState) -> None:
        """Write atomically."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.path, state.to_json())
