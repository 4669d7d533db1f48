"""The node's state file: what a module needs to resume after a crash, restart or new Pi.

JSON, ``format = "vmcbraid.state"``, ``version = 1``, written atomically (temp file, fsync,
rename, fsync of the folder) after every iteration. Copying it to a replacement Pi resumes
that module there. :class:`StateStore` holds a lock on it while a node runs and keeps a
little space in reserve for it on a full disk.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..files import atomic_write_text, fsync_folder, read_text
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
    def from_json(cls, doc: Any, source: str, text: str | None = None) -> NodeState:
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
    def from_text(cls, text: str, source: str) -> NodeState:
        """Parse and validate the text of a state file (errors name the line)."""
        d = read_json(text, source, "state", (STATE_FORMAT_VERSION,))
        return cls.from_table(d.root)

    @classmethod
    def from_table(cls, t: Table) -> NodeState:
        t.only({"format", "version", *cls.__dataclass_fields__})
        tol = 1e-9

        def values(key: str, n: int, high: float, optional: bool = False) -> list[Any]:
            v = t.get(key)
            if key not in t:
                raise t.error(f"missing key; expected a list of {n} numbers in [0, {high:g}]", key)
            if not isinstance(v, list) or len(v) != n:
                raise t.error(
                    f"expected a list of {n} numbers in [0, {high:g}]{' or null' if optional else ''}, found {found(v)}",
                    key,
                )
            return [
                None
                if (optional and x is None)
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


RESERVE_BYTES = 64 * 1024
"""Space a state store keeps allocated beside its file (``<state>.reserve``) and gives up when
the disk is full, so that the state can still be written."""


class StateLocked(ConfigError):
    """Another process holds the lock of this state file (another node runs on it); the lock
    is :func:`vmcbraid.files.lock_beside`'s."""


class StateStore:
    """Loads and saves a :class:`NodeState` at ``path``.

    Writes are atomic (temp file, fsync, rename, fsync of the folder). While the store is
    open it holds an exclusive lock (``flock``) on ``<path>.lock``, so a second node on the
    same state file refuses to start (:class:`StateLocked`); the kernel drops the lock when
    the process ends, however it ends. It also keeps ``reserve`` bytes allocated in
    ``<path>.reserve``: when the disk is full, the state is written into the blocks of that
    file and the two files are swapped, so the state is still saved after every iteration
    (the reserve is allocated again once the disk has room: :attr:`has_reserve`).

    Args:
        path: the state file.
        fsync: fsync every write (False: still atomic, but a power cut may lose the last write).
        lock: take the lock (False: the caller makes sure no one else writes this file).
        reserve: bytes kept for the state on a full disk (0: none).

    Raises:
        StateLocked: another process holds the lock.
        ConfigError: the lock file cannot be created (e.g. a read-only file system).
    """

    def __init__(
        self, path: str | os.PathLike[str], fsync: bool = True, lock: bool = True, reserve: int = RESERVE_BYTES
    ) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.reserve = max(0, int(reserve))
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self.reserve_path = self.path.with_name(self.path.name + ".reserve")
        self._lock_fd: int | None = None
        self._reserve_ok = self.reserve == 0
        if lock:
            self._acquire()
        if self.reserve:
            self._make_reserve()

    # -- the lock --------------------------------------------------------------------------
    def _acquire(self) -> None:
        from ..files import Locked, lock_beside

        try:
            self._lock_fd = lock_beside(
                self.path, "node", "stop it first, or give this node its own --state", what="state file"
            )
        except Locked as exc:
            raise StateLocked(exc.message, source=exc.source) from None

    @property
    def locked(self) -> bool:
        """Whether this store holds the lock."""
        return self._lock_fd is not None

    def close(self) -> None:
        """Release the lock (the reserve stays allocated for the next start)."""
        if self._lock_fd is not None:
            fd, self._lock_fd = self._lock_fd, None
            with contextlib.suppress(OSError):
                os.close(fd)  # closing the descriptor drops the flock

    # -- the reserve -----------------------------------------------------------------------
    @property
    def has_reserve(self) -> bool:
        """True when the reserve is allocated (always True with ``reserve = 0``): the disk
        had room beyond what the state needs at the last write."""
        return self._reserve_ok

    def _make_reserve(self) -> bool:
        if self._reserve_ok:
            return True
        try:
            if self.reserve_path.exists() and self.reserve_path.stat().st_size >= self.reserve:
                self._reserve_ok = True
                return True
            st = os.statvfs(self.path.parent)
            if st.f_bavail * st.f_frsize < 2 * self.reserve:
                return False  # no room: do not take the last blocks from the state
            fd = os.open(self.reserve_path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                os.posix_fallocate(fd, 0, self.reserve)
            finally:
                os.close(fd)
        except OSError:
            return False
        self._reserve_ok = True
        return True

    def _save_into_reserve(self, text: str) -> None:
        """Write the state on a full disk: into the blocks the reserve file already holds
        (padded with spaces, which JSON ignores, to the file's own size, so nothing new is
        allocated and nothing another process fills the disk with can take that space), then
        swap it with the state file in one step (``renameat2(RENAME_EXCHANGE)``). The old
        state becomes the reserve: the two files take turns while the disk stays full."""
        data = text.encode("utf-8")
        size = self.reserve_path.stat().st_size
        fd = os.open(self.reserve_path, os.O_WRONLY | os.O_CLOEXEC)
        try:
            padded = data + b" " * max(0, size - len(data))
            if os.pwrite(fd, padded, 0) != len(padded):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            if len(padded) > size:
                os.ftruncate(fd, len(padded))
            if self.fsync:
                os.fsync(fd)
        finally:
            os.close(fd)
        if self.path.exists():
            _exchange(self.reserve_path, self.path)
        else:  # the first state of this file
            os.replace(self.reserve_path, self.path)
        if self.fsync:
            fsync_folder(self.path.parent)
        self._reserve_ok = False  # what is left of it is the old state's file

    # -- loading and saving ----------------------------------------------------------------
    def load(self) -> tuple[NodeState | None, list[str]]:
        """The saved state (None: start fresh) and what happened, as event strings.

        A missing file starts fresh. A corrupt file, or one of another format, is moved
        aside to ``<name>.bad-<UTC time>`` and the node starts fresh. Temp files left by a
        crash in the middle of a write are removed.
        """
        for stale in self.path.parent.glob(f".{self.path.name}.*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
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
        """The module id in the state file if it is a valid one, else None (never raises)."""
        return self.peek(self.path)

    @staticmethod
    def peek(path: str | os.PathLike[str]) -> str | None:
        """The module id in the state file at ``path`` if it is a valid one, else None
        (never raises, takes no lock)."""
        try:
            m = read_json(read_text(path, MAX_STATE_BYTES), str(path)).data.get("module")
        except ConfigError:  # missing, not a regular file, too large, not a JSON object
            return None
        return m if is_module_id(m) else None

    def save(self, state: NodeState) -> None:
        """Write atomically; on a full disk write into the reserve's space (see
        :meth:`_save_into_reserve`).

        Raises:
            OSError: the state could not be written (the file keeps its last content).
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = state_text(state)
        try:
            atomic_write_text(self.path, text, fsync=self.fsync)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT) or not self.reserve or not self.reserve_path.exists():
                raise
            try:
                self._save_into_reserve(text)
            except OSError:
                raise exc from None
            return
        if not self._reserve_ok:
            self._make_reserve()


def state_text(state: NodeState) -> str:
    """The state file's text: the one way the state format is written."""
    return json.dumps(state.to_json(), indent=2, sort_keys=True) + "\n"


def _exchange(a: Path, b: Path) -> None:
    """Swap two files in one step (Linux ``renameat2`` with ``RENAME_EXCHANGE``)."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    try:
        renameat2 = libc.renameat2
    except AttributeError:
        raise OSError(errno.ENOSYS, "renameat2 is not available") from None
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    if renameat2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))
