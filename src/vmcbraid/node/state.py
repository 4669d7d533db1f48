"""The node's state file: what a module needs to resume after a crash, restart or new Pi.

JSON, ``format = "vmcbraid.state"``, ``version = 1``, written atomically (temp file, fsync,
rename, fsync of the folder) after every iteration. Copying it to a replacement Pi resumes
that module there.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..files import atomic_write_json
from ..model import ConfigError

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
    def from_json(cls, doc: Any, source: str) -> "NodeState":
        """Validate a parsed state document; raise :class:`ConfigError` naming the key."""
        if not isinstance(doc, dict):
            raise ConfigError("expected a JSON object", source=source)
        if doc.get("format") != STATE_FORMAT:
            raise ConfigError(f"expected format = {STATE_FORMAT!r}, found {doc.get('format')!r}", source=source, key="format")
        if doc.get("version") != STATE_FORMAT_VERSION:
            raise ConfigError(f"unsupported version {doc.get('version')!r}; this vmcbraid reads version {STATE_FORMAT_VERSION}", source=source, key="version")

        def need(key: str, kind: type | tuple[type, ...]) -> Any:
            if key not in doc:
                raise ConfigError("missing key", source=source, key=key)
            v = doc[key]
            if isinstance(v, bool) and kind is not bool or not isinstance(v, kind):
                raise ConfigError(f"expected {getattr(kind, '__name__', kind)}, found {v!r}", source=source, key=key)
            return v

        def num(v: Any, key: str, low: float = 0.0, high: float | None = 1.0) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < low or (high is not None and v > high + 1e-9):
                rng = f">= {low:g}" if high is None else f"in [{low:g}, {high:g}]"
                raise ConfigError(f"expected a number {rng}, found {v!r}", source=source, key=key)
            return float(v)

        def nums(key: str, n: int, optional: bool = False, high: float | None = 1.0) -> list[Any]:
            v = need(key, list)
            if len(v) != n:
                raise ConfigError(f"expected a list of {n} values, found {len(v)}", source=source, key=key)
            return [None if (optional and x is None) else num(x, f"{key}[{i}]", high=high) for i, x in enumerate(v)]

        iteration = need("iteration", int)
        boot_count = need("boot_count", int)
        if iteration < 0 or boot_count < 0:
            raise ConfigError("iteration and boot_count must be >= 0", source=source, key="iteration")
        return cls(
            module=need("module", str),
            iteration=iteration,
            boot_count=boot_count,
            boot_id=need("boot_id", str),
            genome_checksum=need("genome_checksum", str),
            time=num(need("time", (int, float)), "time", high=None),
            V=nums("V", 2, high=None),
            R=num(need("R", (int, float)), "R"),
            R_in=nums("R_in", 3, optional=True),
            S=nums("S", 2),
            R_out=nums("R_out", 2),
            S_m=num(need("S_m", (int, float)), "S_m", high=None),
            S_out=nums("S_out", 3, optional=True, high=None),
        )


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
            text = self.path.read_text(encoding="utf-8")
            doc = json.loads(text)
            return NodeState.from_json(doc, str(self.path)), []
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, ConfigError) as exc:
            reason = exc.msg if isinstance(exc, json.JSONDecodeError) else str(exc)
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
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            m = doc.get("module")
            return m if isinstance(m, str) and m else None
        except Exception:
            return None

    def save(self, state: NodeState) -> None:
        """Write atomically."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.path, state.to_json())
