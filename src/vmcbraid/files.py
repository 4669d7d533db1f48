"""File access for configuration and state: reading with clear errors, atomic writes.

This sits just above the pure model: it turns paths into text for the model's parsers
and writes state files atomically (temp file, fsync, rename, fsync of the folder).

Every reader refuses, with one :class:`~vmcbraid.model.ConfigError` naming the file, what
is not a regular file (a FIFO, a device, a socket: reading one could block forever or never
end) and files larger than a bound (:data:`MAX_CONFIG_BYTES` for configuration and state,
:data:`MAX_LOG_BYTES` for logs), before reading anything.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import stat
from importlib import resources
from importlib.abc import Traversable
from pathlib import Path
from typing import Any

from .model import ConfigError, Genome, RunConstants, Structure
from .model.genome import Experiment
from .model.reader import format_of, read_toml
from .model.structure import parse_structure

MAX_CONFIG_BYTES = 64 * 1024 * 1024
"""Largest configuration or state file read (64 MiB: a structure of 500,000 modules)."""
MAX_LOG_BYTES = 4 * 1024 * 1024 * 1024
"""Largest log (CSV or recording) read into memory (4 GiB)."""

_KINDS = {
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


def _describe(mode: int) -> str:
    return _KINDS.get(stat.S_IFMT(mode), "not a regular file")


def check_input_file(path: str | os.PathLike[str], what: str = "file") -> Path:
    """Refuse, before opening it, a path that does not exist or is not a regular file."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(f"{what} not found", source=str(p)) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read: {getattr(exc, 'strerror', None) or exc}", source=str(p)) from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"is a folder, expected a {what}", source=str(p))
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"is {_describe(st.st_mode)}; expected a regular {what}", source=str(p))
    return p


def read_bytes(path: str | os.PathLike[str], max_bytes: int = MAX_CONFIG_BYTES) -> bytes:
    """Read a regular file of at most ``max_bytes``; raise :class:`ConfigError` naming the file otherwise.

    The file is opened without blocking and checked with ``fstat`` before anything is read,
    so a FIFO or a device is refused at once instead of hanging.
    """
    p = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(p)) from None
    except IsADirectoryError:
        raise ConfigError("is a folder, expected a file", source=str(p)) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read: {getattr(exc, 'strerror', None) or exc}", source=str(p)) from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError("is a folder, expected a file", source=str(p))
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"is {_describe(st.st_mode)}; expected a regular file", source=str(p))
        if st.st_size > max_bytes:
            raise ConfigError(
                f"is {st.st_size} bytes; this reader takes files of at most {max_bytes} bytes", source=str(p)
            )
        chunks = []
        total = 0
        while True:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise ConfigError(f"grew beyond {max_bytes} bytes while being read", source=str(p))
        return b"".join(chunks)
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source=str(p)) from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike[str], max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """Read a UTF-8 text file (a regular file of at most ``max_bytes``); raise :class:`ConfigError` naming the file on any problem."""
    data = read_bytes(path, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"not a UTF-8 text file ({exc.reason} at byte {exc.start})", source=str(path), line=line
        ) from None


BUILTIN_FILES = {
    "structure": (("data", "structures"), "", "vmcbraid solve --list"),
    "genome": (("data",), "genome-", "vmcbraid solve --list"),
}
"""Built-in files by kind: their package folder, the prefix of their file names and the
command that lists them (``data/structures/NAME.toml``, ``data/genome-NAME.toml``)."""


def builtin_files(kind: str) -> dict[str, Traversable]:
    """The built-in files of ``kind`` (``structure``, ``genome``) by name, sorted."""
    folder_parts, prefix, _ = BUILTIN_FILES[kind]
    folder = package_folder(*folder_parts)
    if not folder.is_dir():
        return {}
    found = {
        p.name[len(prefix) : -len(".toml")]: p
        for p in folder.iterdir()
        if p.name.startswith(prefix) and p.name.endswith(".toml") and p.is_file()
    }
    return dict(sorted(found.items()))


def resolve_file(arg: str | os.PathLike[str], kind: str) -> Path:
    """The file ``arg`` names: an existing file (a file always wins), else the built-in
    ``kind`` file of that plain name (no folder, no ``.toml``), e.g. ``paper-five-modules``.

    Raises:
        ConfigError: neither; the message lists the built-in names.
    """
    files = builtin_files(kind)
    path, name, names = builtin_choice(arg, _Names(files))
    if path is not None:
        return path
    if name is not None:
        return Path(str(files[name]))
    listing = BUILTIN_FILES[kind][2]
    raise ConfigError(
        f"file not found; expected a {kind} file or the name of a built-in {kind} "
        f"({', '.join(names) or 'none'}; see '{listing}')",
        source=os.fspath(arg),
    )


def load_genome(path: str | os.PathLike[str]) -> Genome:
    """Load a genome TOML file (format ``vmcbraid.genome``), or a built-in genome by name (``paper``)."""
    p = resolve_file(path, "genome")
    return Genome.from_toml(read_text(p), source=str(p))


def load_structure(path: str | os.PathLike[str]) -> tuple[Structure, RunConstants]:
    """Load a structure TOML file and its optional ``[constants]`` table, or a built-in
    structure by name (``paper-five-modules``, ``two-parents``, ``cycle``).

    What ``[constants]`` does not give follows the one default rule of docs/model.md
    (σ = 1/16, from L_max = 16); :func:`vmcbraid.model.genome.leaves_warning` says when the
    structure has more free leaves than that.
    """
    p = resolve_file(path, "structure")
    return parse_structure(read_text(p), source=str(p))


def load_experiment(path: str | os.PathLike[str]) -> Experiment:
    """Load the run constants of an experiment file (``vmcbraid.experiment``) or of a
    structure file's ``[constants]`` table; either is checked completely."""
    source = str(path)
    text = read_text(path)
    doc = read_toml(text, source)
    if format_of(doc.data) == "structure":
        parse_structure(text, source)
        return Experiment.from_constants_table(doc.root.table("constants"), name=Path(source).stem)
    return Experiment.from_toml(text, source)


def _create_temp(folder: Path, name: str) -> tuple[int, str]:
    """A new temporary file beside the target, created with mode 0666 less the umask (the
    kernel applies it, as for any new file; ``tempfile.mkstemp`` would make it 0600)."""
    for _ in range(100):
        # at most 218 characters: a target of the longest name (255) still has a temporary one
        tmp = str(folder / f".{name[:200]}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {folder / name}")  # pragma: no cover


def atomic_write_text(path: str | os.PathLike[str], text: str, fsync: bool = True) -> None:
    """Write ``text`` so that ``path`` holds either the old or the new content, never a mix.

    Temp file in the same folder, fsync, rename over the target, fsync of the folder
    (``fsync=False`` skips both fsyncs: still never a mix, but a power cut may lose the write;
    the digital twin uses it, since a twin crash never cuts the power).

    A new file gets the user's umask (0644 under umask 022), as ``open()`` would give it; a
    replaced file keeps its mode.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    fd, tmp = _create_temp(folder, p.name)
    try:
        with contextlib.suppress(FileNotFoundError):  # a new file: nothing to keep
            os.fchmod(fd, stat.S_IMODE(os.stat(p).st_mode))  # a replaced file keeps its mode
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if fsync:
        fsync_folder(folder)


def fsync_folder(folder: str | os.PathLike[str]) -> None:
    """fsync a folder, so that a rename or a new file in it survives a power cut."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_json(path: str | os.PathLike[str], data: Any, fsync: bool = True) -> None:
    """Atomically write ``data`` as indented JSON (see :func:`atomic_write_text`)."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n", fsync=fsync)


# --- locks -----------------------------------------------------------------------------------
class Locked(ConfigError):
    """Another process holds the lock of a file this one would write (a second node or station)."""


def lock_beside(path: str | os.PathLike[str], who: str, hint: str, what: str = "file") -> int:
    """Take the lock ``PATH.lock`` (``flock``, exclusive, not waiting) for the file ``path``;
    return its descriptor (closing it drops the lock; the kernel drops it when the process
    dies, even by ``kill -9``). The lock file holds the holder's pid, for the message of a
    second one: :class:`Locked` names ``path`` (a ``what``), the holder and ``hint`` (what to do)."""
    import errno
    import fcntl

    p = Path(path)
    lock = p.with_name(p.name + ".lock")
    try:
        if str(p.parent):
            p.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | getattr(os, "O_NONBLOCK", 0), 0o644)
    except OSError as exc:
        raise ConfigError(
            f"cannot create the lock file {lock.name} ({exc.strerror or exc}); the {who} needs a folder it can write in",
            source=str(p),
        ) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ConfigError(f"the lock file {lock.name} is {_describe(os.fstat(fd).st_mode)}", source=str(p))
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = ""
        with contextlib.suppress(OSError):
            pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            holder = f" (pid {pid})" if pid.isdigit() else ""
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise Locked(
                f"another {who}{holder} is running on this {what} (it holds {lock.name}); {hint}", source=str(p)
            ) from None
        raise ConfigError(f"cannot lock {lock.name} ({exc.strerror or exc})", source=str(p)) from None
    except BaseException:
        os.close(fd)
        raise
    with contextlib.suppress(OSError):  # the pid is only for a second one's message; a full disk may refuse it
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
    return fd


# --- outputs ---------------------------------------------------------------------------------
MAX_NAME_BYTES = 255
"""The longest file or folder name (Linux's NAME_MAX)."""
MAX_PATH_BYTES = 4096
"""The longest path (Linux's PATH_MAX)."""


def check_output(path: str | os.PathLike[str], *, key: str | None = None, folder: bool = False) -> Path:
    """Refuse, before anything is made or opened, an output that cannot be written: one
    :class:`ConfigError` naming the path (and the option ``key``) for an empty name, a NUL, a
    name longer than :data:`MAX_NAME_BYTES` or a path longer than :data:`MAX_PATH_BYTES`, a
    dangling symbolic link, a special file (FIFO, device, socket: refused, never opened), a
    folder where a file goes (or a file where a folder goes, ``folder=True``), and a nearest
    existing folder that is not a folder or that cannot be written in (permissions, a
    read-only file system). Returns the path (a symbolic link to a file: its target)."""
    text = os.fspath(path)

    def fail(message: str, where: str | None = None) -> ConfigError:
        shown = where if where is not None else text
        return ConfigError(message, source=shown if len(shown) <= 300 else shown[:300] + "...", key=key)

    if not text:
        raise ConfigError("expected a file name, found an empty one", key=key)
    if "\0" in text:
        raise fail("a file name cannot hold a NUL character")
    raw = os.fsencode(text)
    if len(raw) > MAX_PATH_BYTES:
        raise fail(f"the path is {len(raw)} bytes; a path has at most {MAX_PATH_BYTES}")
    p = Path(text)
    long = [part for part in p.parts if len(os.fsencode(part)) > MAX_NAME_BYTES]
    if long:
        raise fail(f"a name of {len(os.fsencode(long[0]))} bytes; a file or folder name has at most {MAX_NAME_BYTES}")
    try:
        st = os.lstat(p)
    except (FileNotFoundError, NotADirectoryError):  # the folders are looked at below
        st = None
    except OSError as exc:
        raise fail(f"cannot be written: {exc.strerror or exc}") from None
    if st is not None and stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(p)
        except FileNotFoundError:
            raise fail(f"is a symbolic link to {short_path(os.readlink(p))}, which does not exist") from None
        except OSError as exc:
            raise fail(f"is a symbolic link that cannot be followed: {exc.strerror or exc}") from None
        p = Path(os.path.realpath(p))
    if st is not None:
        if stat.S_ISDIR(st.st_mode) and not folder:
            raise fail("is a folder; expected a file name")
        if folder and not stat.S_ISDIR(st.st_mode):
            raise fail(f"is {'a file' if stat.S_ISREG(st.st_mode) else _describe(st.st_mode)}; expected a folder")
        if not folder and not stat.S_ISREG(st.st_mode):
            raise fail(f"is {_describe(st.st_mode)}; only a regular file is written (it is not opened)")
    here = p if (folder and st is not None) else p.parent
    while True:
        try:
            hst = os.stat(here)
            break
        except (FileNotFoundError, NotADirectoryError):
            if os.path.islink(here):
                raise fail(
                    f"{short_path(str(here))} is a symbolic link to {short_path(os.readlink(here))}, which does not exist"
                ) from None
            if here == here.parent:
                break
            here = here.parent
        except OSError as exc:
            raise fail(f"cannot be written: {here} {exc.strerror or exc}") from None
    if not stat.S_ISDIR(hst.st_mode):
        raise fail(f"cannot be written: {short_path(str(here))} is not a folder")
    if not os.access(here, os.W_OK | os.X_OK):
        ro = _read_only(here)
        raise fail(
            f"cannot be written: {'read-only file system' if ro else 'permission denied'} in {short_path(str(here))}"
        )
    return p


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def short_path(text: str, limit: int = 120) -> str:
    """A path cut for an error message."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def make_output_folder(path: str | os.PathLike[str], *, key: str | None = None) -> Path:
    """:func:`check_output` for a folder, then create it (and its parents); a located error
    instead of an ``OSError``."""
    p = check_output(path, key=key, folder=True)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"cannot be written: cannot create the folder ({exc.strerror or exc})", source=str(p), key=key
        ) from None
    return p


def write_output(path: str | os.PathLike[str], data: bytes | str, *, key: str | None = None) -> Path:
    """Write an output file atomically (temp file beside it, rename) after :func:`check_output`;
    its folders are created. Every failure is one :class:`ConfigError` naming the path."""
    p = check_output(path, key=key)
    try:
        if str(p.parent):
            p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            atomic_write_text(p, data)
        else:
            atomic_write_bytes(p, data)
    except OSError as exc:
        raise ConfigError(f"cannot be written: {exc.strerror or exc}", source=str(p), key=key) from None
    return p


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, fsync: bool = True) -> None:
    """Write ``data`` as :func:`atomic_write_text` writes text."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    fd, tmp = _create_temp(folder, p.name)
    try:
        with contextlib.suppress(FileNotFoundError):
            os.fchmod(fd, stat.S_IMODE(os.stat(p).st_mode))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if fsync:
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


# --- built-in files (package data) ------------------------------------------------------------
def package_folder(*parts: str) -> Traversable:
    """A folder of the package's data, e.g. ``package_folder("data", "scenarios")``."""
    return resources.files("vmcbraid").joinpath(*parts)


def builtin_names(folder: Traversable) -> list[str]:
    """The names of the ``*.toml`` files in a package folder, sorted, without the suffix."""
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml") and p.is_file())


class _Names:
    """The names of built-in files already listed (for :func:`builtin_choice`)."""

    def __init__(self, files: dict[str, Traversable]) -> None:
        self.names = list(files)


def builtin_choice(
    arg: str | os.PathLike[str], folder: Traversable | _Names
) -> tuple[Path | None, str | None, list[str]]:
    """How a command-line argument names a file: ``(path, None, names)`` when it is an
    existing file (a file always wins), ``(None, name, names)`` when it is a plain name (no
    folder, no ``.toml``) of a built-in file in ``folder``, else ``(None, None, names)``;
    ``names`` are the built-in ones, for the error."""
    text = os.fspath(arg)
    names = folder.names if isinstance(folder, _Names) else builtin_names(folder)
    try:
        exists = Path(text).exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte: no such file
        exists = False
    if exists:
        return Path(text), None, names
    plain = os.sep not in text and "/" not in text and not text.endswith(".toml")
    return None, (text if plain and text in names else None), names
