"""The node's state file: what a module needs to resume after a crash, restart or new Pi.

JSON, ``format = "vmcbraid.state"``, ``version = 1``, written atomically (temp file, fsync,
rename, fsync of the folder) after every iteration. Copying it to a replacement Pi resumes
that module there. :class:`StateStore` holds a lock on it while a node runs and keeps a
little space in reserve for it on a full disk.
"""

from __future__ import annotations

import errno
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..files import atomic_write_text
from ..model import ConfigError, check_module_id, is_module_id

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


RESERVE_BYTES = 64 * 1024
"""Space a state store keeps allocated beside its file (``<state>.reserve``) and gives up when
the disk is full, so that the state can still be written."""


class StateLocked(ConfigError):
    """Another process holds the lock of this state file (another node runs on it)."""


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

    def __init__(self, path: str | os.PathLike[str], fsync: bool = True, lock: bool = True, reserve: int = RESERVE_BYTES) -> None:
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
        import fcntl

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise ConfigError(
                f"cannot create the lock file {self.lock_path.name} ({exc.strerror or exc}); "
                "the node needs a folder it can write its state in",
                source=str(self.path),
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = ""
            try:
                pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                holder = f" (pid {pid})" if pid.isdigit() else ""
            except OSError:
                pass
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise StateLocked(
                    f"another node{holder} is running on this state file (it holds {self.lock_path.name}); "
                    "stop it first, or give this node its own --state",
                    source=str(self.path),
                ) from None
            raise ConfigError(f"cannot lock {self.lock_path.name} ({exc.strerror or exc})", source=str(self.path)) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        except OSError:
            pass  # the pid is only for the message of a second node; a full disk may refuse it
        self._lock_fd = fd

    @property
    def locked(self) -> bool:
        """Whether this store holds the lock."""
        return self._lock_fd is not None

    def close(self) -> None:
        """Release the lock (the reserve stays allocated for the next start)."""
        if self._lock_fd is not None:
            fd, self._lock_fd = self._lock_fd, None
            try:
                os.close(fd)  # closing the descriptor drops the flock
            except OSError:
                pass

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
            _fsync_folder(self.path.parent)
        self._reserve_ok = False  # what is left of it is the old state's file

    # -- loading and saving ----------------------------------------------------------------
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
            state = NodeState.from_json(doc, str(self.path))
            check_module_id(state.module, source=str(self.path), key="module")
            return state, []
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
        """The module id in the state file if it is a valid one, else None (never raises)."""
        return self.peek(self.path)

    @staticmethod
    def peek(path: str | os.PathLike[str]) -> str | None:
        """The module id in the state file at ``path`` if it is a valid one, else None
        (never raises, takes no lock)."""
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
            m = doc.get("module")
            return m if is_module_id(m) else None
        except Exception:
            return None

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


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
