"""State slots for the single-module figure: ``--slots 'A=0:300,B=300:600'`` or a slots file.

A slots file is TOML, ``format = "vmcbraid.slots"``, ``version = 1``, with ``[[slot]]``
tables of ``name``, ``start`` and ``end`` (seconds since the log's first record). Reading one
needs no plotting library, so ``vmcbraid check`` reads it too.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from ..files import read_text
from ..model.errors import ConfigError
from ..model.reader import read_toml, short

SLOTS_FORMAT_VERSION = 1


@dataclass(frozen=True, slots=True)
class Slot:
    """A labelled state slot of an experiment (e.g. "lamp left").

    Attributes:
        name: label shown on the figure.
        start, end: seconds since the log's first entry.
    """

    name: str
    start: float
    end: float


def parse_slots(spec: str, source: str = "--slots") -> list[Slot]:
    """Parse ``"A=0:300,B=300:600"`` (name = start : end, seconds since the log's start).

    Raises:
        ConfigError: naming the item that is not ``NAME=START:END`` with START < END.
    """
    slots = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        name, eq, span = item.rpartition("=")
        a, colon, b = span.partition(":")
        try:
            if not eq or not colon or not name.strip():
                raise ValueError
            start, end = float(a), float(b)
            if not (math.isfinite(start) and math.isfinite(end)):
                raise ValueError
        except ValueError:
            raise ConfigError(
                f"slot {short(item)}: expected NAME=START:END in finite seconds, e.g. A=0:300", source=source
            ) from None
        if not start < end:
            raise ConfigError(f"slot {short(item)}: start must be before end", source=source)
        slots.append(Slot(name.strip(), start, end))
    return slots


def load_slots(path: str | os.PathLike[str]) -> list[Slot]:
    """Read a slots TOML file (``format = "vmcbraid.slots"``, ``version = 1``).

    Each ``[[slot]]`` table has ``name``, ``start`` and ``end`` (seconds since the log's start).
    """
    return parse_slots_file(read_text(path), str(path))


def parse_slots_file(text: str, source: str = "slots") -> list[Slot]:
    """Parse the text of a slots file (see :func:`load_slots`)."""
    root = read_toml(text, source, "slots", (SLOTS_FORMAT_VERSION,)).root
    root.only({"format", "version", "description", "slot"})
    root.text("description", None)
    out = []
    for t in root.tables("slot", low=1, high=1000, what="each with name, start, end"):
        t.only({"name", "start", "end"})
        name = t.text("name", max_len=100)
        start = t.number("start", low=-1e11, high=1e11, unit=" s")
        end = t.number("end", low=start, high=1e11, low_open=True, unit=" s")
        out.append(Slot(name, start, end))
    return out
