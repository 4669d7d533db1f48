"""A seeded stream of standard normal numbers, drawn ahead and read in order.

The growth evaluator draws the snapshots of its link-aware steady states
(:func:`~vmcbraid.twin.linkstate.forest_link_state`) from a stream seeded by the growth's
``stability_seed``. numpy's generators give the same numbers however the draws are cut
(``standard_normal(a)`` then ``standard_normal(b)`` are the first ``a + b`` numbers of the
stream; ``tests/test_grow.py`` holds this), so a :class:`NormalTape` hands out exactly what
``numpy.random.default_rng(seed).standard_normal(shape)`` would, draw after draw, while the
numbers themselves are drawn in large chunks and **shared between every tape of the same
seed** in the process. Growths that share a seed — every genome of a generation in one room,
as evolve grows them (common random numbers) — draw their snapshots once. A tape can also
:meth:`~NormalTape.peek` ahead without moving on, which lets a growth compute several steps of
the sun at once and use only those it reaches.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

SHARED_STREAMS = 8
"""Streams kept for sharing in a process (the most recently used; a tape keeps its own alive)."""
FIRST_CHUNK = 1 << 14
"""Numbers drawn when a stream is first read (then doubled as it is read further)."""


class _Stream:
    """The numbers of one seed drawn so far (read-only), extended on demand."""

    __slots__ = ("_lock", "data", "rng")

    def __init__(self, seed: tuple[int, ...]) -> None:
        self.rng = np.random.default_rng(list(seed))
        self.data = np.empty(0)
        self._lock = threading.Lock()

    def upto(self, end: int) -> np.ndarray:
        """The stream's numbers, at least ``end`` of them."""
        data = self.data
        if end <= len(data):
            return data
        with self._lock:
            data = self.data
            if end > len(data):
                more = max(end - len(data), len(data), FIRST_CHUNK)
                data = np.concatenate([data, self.rng.standard_normal(more)])
                data.flags.writeable = False
                self.data = data
        return data


_streams: OrderedDict[tuple[int, ...], _Stream] = OrderedDict()
_streams_lock = threading.Lock()


def _stream(seed: tuple[int, ...]) -> _Stream:
    with _streams_lock:
        s = _streams.get(seed)
        if s is None:
            s = _streams[seed] = _Stream(seed)
            while len(_streams) > SHARED_STREAMS:
                _streams.popitem(last=False)
        else:
            _streams.move_to_end(seed)
        return s


class NormalTape:
    """The standard normals of ``numpy.random.default_rng(seed)``, read in order.

    :meth:`standard_normal` returns what the generator's own method would at this point of
    the stream (a read-only array); :attr:`position` counts the numbers read.

    Args:
        seed: the generator's seed words.
    """

    __slots__ = ("_stream", "position")

    def __init__(self, seed: Sequence[int]) -> None:
        self._stream = _stream(tuple(int(x) for x in seed))
        self.position = 0

    def standard_normal(self, size: int | tuple[int, ...]) -> np.ndarray:
        """The next ``size`` numbers (a shape, as numpy's ``standard_normal``)."""
        shape = (size,) if isinstance(size, int) else tuple(size)
        out = self.peek(math.prod(shape)).reshape(shape)
        self.position += out.size
        return out

    def peek(self, count: int, offset: int = 0) -> np.ndarray:
        """The ``count`` numbers ``offset`` after the position, without moving on."""
        start = self.position + offset
        return self._stream.upto(start + count)[start : start + count]

    @property
    def stream_id(self) -> int:
        """The same for tapes that read the same stream (the same seed, shared in this process)."""
        return id(self._stream)

    def skip(self, count: int) -> None:
        """Move on by ``count`` numbers (those :meth:`peek` showed)."""
        self.position += count
