"""File access for configuration and state: reading with clear errors, atomic writes.

This sits just above the pure model: it turns paths into text for the model's parsers
and writes state files atomically (temp file, fsync, rename, fsync of the folder).
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from pathlib import Path
from typing import Any

from .model import ConfigError, Genome, RunConstants, Structure
from .model.tomldoc import parse_toml


def read_text(path: str | os.PathLike[str]) -> str:
    """Read a UTF-8 text file; raise :class:`ConfigError` naming the file on any problem."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(p)) from None
    except IsADirectoryError:
        raise ConfigError("is a folder, expected a file", source=str(p)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not a UTF-8 text file ({exc.reason} at byte {exc.start})", source=str(p)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", source=str(p)) from None


def load_genome(path: str | os.PathLike[str]) -> Genome:
    """Load a genome TOML file (format ``vmcbraid.genome``)."""
    return Genome.from_toml(read_text(path), source=str(path))


def load_structure(path: str | os.PathLike[str]) -> tuple[Structure, RunConstants]:
    """Load a structure TOML file and its optional ``[constants]`` table.

    Without ``l_max`` or ``sigma`` in ``[constants]``, σ is 1 / (number of free leaves),
    the largest σ that keeps every summed success in [0, 1] for this structure.
    """
    text = read_text(path)
    source = str(path)
    structure = Structure.from_toml(text, source=source)
    doc = parse_toml(text, source)
    table = doc.get("constants", {})
    if not isinstance(table, dict):
        raise ConfigError("expected a [constants] table", source=source, key="constants")
    constants = RunConstants.from_mapping(table, source=f"{source} [constants]", text=text)
    if "l_max" not in table and "sigma" not in table:
        n_free = max(1, len(structure.free_leaves()))
        constants = RunConstants(
            R0=constants.R0, sigma=1.0 / n_free, V0=constants.V0, wait_min=constants.wait_min, wait_max=constants.wait_max
        )
    return structure, constants


def _create_temp(folder: Path, name: str) -> tuple[int, str]:
    """A new temporary file beside the target, created with mode 0666 less the umask (the
    kernel applies it, as for any new file; ``tempfile.mkstemp`` would make it 0600)."""
    for _ in range(100):
        tmp = str(folder / f".{name}.{secrets.token_hex(6)}.tmp")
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
        try:
            os.fchmod(fd, stat.S_IMODE(os.stat(p).st_mode))  # a replaced file keeps its mode
        except FileNotFoundError:
            pass
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if not fsync:
        return
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_json(path: str | os.PathLike[str], data: Any, fsync: bool = True) -> None:
    """Atomically write ``data`` as indented JSON (see :func:`atomic_write_text`)."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n", fsync=fsync)
