"""A search's checkpoint: a JSON file of what the optimiser asked and was told, never code.

A checkpoint holds no Python object. A resumed search builds its optimiser afresh from the
config (which seeds it), then *replays* every saved generation: it asks the optimiser again,
checks that the points asked are the very ones saved (their digest, bit for bit), and tells
it the saved results. Seeded ask/tell optimisers (pycma's CMA-ES, pyribs' schedulers,
pymoo's algorithms) end the replay in the state the interrupted run had, so nothing needs
unpickling and a crafted file cannot run code; at worst it changes the numbers a search is
told, which is what an edited ``evaluations.csv`` could do too.

Reading one, in this order, each step a :class:`~vmcbraid.model.ConfigError` naming the
file: a file that is not regular (a FIFO, a device) is refused without blocking, one larger
than :data:`MAX_CHECKPOINT_BYTES` too; then the JSON syntax and depth, ``format``/``version``,
the ``kind`` of search and the config's ``fingerprint`` — before any other field is looked
at. The caller then checks its own fields through the :class:`~vmcbraid.model.reader.Table`
it gets back (every number finite and in range, every text bounded), and checks each
replayed generation with :func:`check_replay`.

The API, for every search of ``vmcbraid evolve``::

    write_checkpoint(out, kind, fingerprint, body)          # atomic, after every generation
    root = read_checkpoint(out, kind, fingerprint, config)  # None when there is none
    check_replay(root.tables("generations")[i], points)      # after each replayed ask
    points_digest(points)                                     # what write_checkpoint's body saves
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ..model import ConfigError
from ..model.reader import Table, read_json

CHECKPOINT = "checkpoint.json"
"""The checkpoint's file name in a search's ``--out`` folder."""
FORMAT_KIND = "evolve-checkpoint"
FORMAT_VERSION = 1
MAX_CHECKPOINT_BYTES = 256 * 1024 * 1024
"""Largest checkpoint read (256 MiB: about 2 million evaluations of a CMA-ES search)."""
LEGACY_CHECKPOINTS = ("checkpoint.pickle",)
"""Checkpoints of earlier versions (pickles): refused, never opened."""
DIGEST_KEY = "asked"
"""The key of a generation's table that holds :func:`points_digest` of what was asked."""


def points_digest(points: Iterable[Sequence[float]]) -> str:
    """A digest of the points an optimiser asked (float64 bits, in order): equal exactly when
    every coordinate of every point is the same number."""
    h = hashlib.sha256()
    for p in points:
        row = [float(x) for x in p]
        h.update(struct.pack(f"<I{len(row)}d", len(row), *row))
    return h.hexdigest()[:32]


def write_checkpoint(out: Path, kind: str, fingerprint: str, body: dict[str, Any]) -> None:
    """Write ``out/checkpoint.json`` atomically: the format, ``kind``, ``fingerprint`` and the
    caller's ``body`` (JSON values only; floats must be finite)."""
    from ..files import atomic_write_text

    doc = {"format": f"vmcbraid.{FORMAT_KIND}", "version": FORMAT_VERSION, "kind": kind, "fingerprint": fingerprint}
    text = json.dumps({**doc, **body}, allow_nan=False, separators=(",", ":"))
    atomic_write_text(out / CHECKPOINT, text + "\n")


def read_checkpoint(out: Path, kind: str, fingerprint: str, config: str) -> Table | None:
    """The checkpoint of ``out`` as a checked table, or None when ``out`` holds none.

    Refused (one :class:`ConfigError` each): a checkpoint of an earlier version (a pickle,
    which is never opened), anything but a regular file of at most
    :data:`MAX_CHECKPOINT_BYTES`, text that is not a JSON checkpoint, another kind of search,
    and a run of another config (``fingerprint``; the error names ``config``).
    """
    from ..files import read_text

    p = out / CHECKPOINT
    if not os.path.lexists(p):
        for name in LEGACY_CHECKPOINTS:
            if os.path.lexists(out / name):
                raise ConfigError(
                    "a checkpoint of an earlier vmcbraid version (a Python pickle, which could run code when "
                    "loaded; it is not opened); use another --out, or delete the folder to start afresh",
                    source=str(out / name),
                )
        return None
    doc = read_json(read_text(p, MAX_CHECKPOINT_BYTES), str(p), FORMAT_KIND, (FORMAT_VERSION,))
    root = doc.root
    found = root.text("kind", max_len=100)
    if found != kind:
        raise root.error(f"a checkpoint of a {found!r} search; this is a {kind!r} search: use another --out", "kind")
    if root.text("fingerprint", max_len=100) != fingerprint:
        raise ConfigError(
            f"{out} holds a run of another config (or the config or its environment changed since); "
            "use another --out, or delete the folder to start afresh",
            source=config,
        )
    return root


def check_replay(generation: Table, points: Iterable[Sequence[float]]) -> None:
    """Refuse a replayed generation whose asked points differ from the saved digest (the
    checkpoint was edited, or pycma or numpy changed since it was written)."""
    saved = generation.text(DIGEST_KEY, max_len=64)
    if points_digest(points) != saved:
        raise generation.error(
            "the optimiser, replayed from the config, asks other points than this checkpoint saved "
            "(the checkpoint was changed, or the optimiser's library or numpy changed since); "
            "use another --out, or delete the folder to start afresh",
            DIGEST_KEY,
        )
