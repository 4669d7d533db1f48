"""CurveZMQ key files: making key pairs and reading them, with clear errors.

Key files are pyzmq's certificate files (``zmq.auth``): ``NAME.key`` holds the public key,
``NAME.key_secret`` the public and the secret key. Give every module and the station its
own pair; copy the modules' ``.key`` files into the station's admitted-keys folder and the
station's ``.key`` file onto every module.

A key admitted as ``RPN1.key`` may publish only as module ``RPN1``: the file name binds the
key to a module id (:func:`key_ids`); the station refuses its messages under any other id.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import zmq
import zmq.auth

from ..model import ConfigError
from ..model.ids import MODULE_ID_RULE, is_module_id

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]*$")


def curve_available() -> bool:
    """True when the installed libzmq supports CURVE."""
    return bool(zmq.has("curve"))


def new_keypair(folder: str | os.PathLike[str], name: str) -> tuple[Path, Path]:
    """Make ``NAME.key`` (public) and ``NAME.key_secret`` (secret, mode 0600) in ``folder``.

    Raises:
        ConfigError: bad name, existing files (never overwritten), or no CURVE support.

    Returns:
        The paths of the public and the secret key file.
    """
    if not _NAME.match(name or ""):
        raise ConfigError(
            f"key name {name!r} is not valid; use a letter then letters, digits, '_', '.' or '-'", key="NAME"
        )
    if not curve_available():
        raise ConfigError("this libzmq has no CURVE support (zmq.has('curve') is False)")
    from ..files import check_output, make_output_folder

    folder = check_output(folder, key="--dir", folder=True)
    public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
    for p in (public, secret):
        if os.path.lexists(p):
            raise ConfigError("exists already; refusing to overwrite a key (remove it first)", source=str(p))
        check_output(p, key="--dir")
    make_output_folder(folder, key="--dir")
    try:
        pub, sec = zmq.auth.create_certificates(str(folder), name)
        os.chmod(sec, 0o600)
    except OSError as exc:
        raise ConfigError(f"cannot write keys: {exc.strerror}", source=str(folder)) from None
    return Path(pub), Path(sec)


def load_public(path: str | os.PathLike[str]) -> bytes:
    """Read the public key (z85) from a ``.key`` or ``.key_secret`` file."""
    public, _ = _load(path)
    return public


def load_secret(path: str | os.PathLike[str]) -> tuple[bytes, bytes]:
    """Read ``(public, secret)`` (z85) from a ``.key_secret`` file."""
    public, secret = _load(path)
    if not secret:
        raise ConfigError("holds no secret key; expected a NAME.key_secret file", source=str(path))
    return public, secret


def _load(path: str | os.PathLike[str]) -> tuple[bytes, bytes | None]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError("key file not found", source=str(p))
    try:
        public, secret = zmq.auth.load_certificate(str(p))
    except (ValueError, OSError, KeyError) as exc:
        raise ConfigError(f"not a ZeroMQ certificate file ({exc})", source=str(p)) from None
    if not public or len(public) != 40:
        raise ConfigError("holds no valid public key", source=str(p))
    return public, secret


def admitted_keys(folder: str | os.PathLike[str]) -> list[Path]:
    """The public key files (``*.key``) in an admitted-keys folder."""
    p = Path(folder)
    if not p.is_dir():
        raise ConfigError("admitted-keys folder not found", source=str(p))
    return sorted(p.glob("*.key"))


def key_ids(folder: str | os.PathLike[str]) -> tuple[dict[str, frozenset[str]], list[str]]:
    """Which module ids each admitted key may publish as: the names of its ``.key`` files.

    ``RPN1.key`` admits its key as module ``RPN1``. The same key under two names may publish
    as both (one Pi carrying two modules); a file whose name is not a module id admits its
    key under no id, so no message with it is accepted.

    Returns:
        ``({z85 public key: frozenset of module ids}, [problems, one line each])``; the keys
        are z85 text, as the station's authenticator gives them (the ZAP User-Id).
    """
    ids: dict[str, set[str]] = {}
    problems: list[str] = []
    try:
        files = sorted(Path(folder).glob("*.key"))
    except OSError as exc:
        return {}, [f"{folder}: cannot list the admitted keys ({exc.strerror})"]
    for f in files:
        try:
            public = load_public(f).decode("ascii")
        except (ConfigError, UnicodeDecodeError) as exc:
            problems.append(f"{f}: {exc}; not admitted")
            continue
        if is_module_id(f.stem):
            ids.setdefault(public, set()).add(f.stem)
        else:
            ids.setdefault(public, set())
            problems.append(
                f"{f}: the file name is not a module id ({MODULE_ID_RULE}); its key gets through the handshake but "
                f"no message with it is accepted (name the file after the module, e.g. RPN1.key)"
            )
    return {k: frozenset(v) for k, v in ids.items()}, problems
