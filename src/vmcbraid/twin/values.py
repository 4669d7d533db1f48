"""A read-only mapping for the twin's values (environments, scenarios).

A :class:`FrozenMap` is what a frozen dataclass keeps where it would keep a dict (or what an
object shows of a dict only it may change, :meth:`FrozenMap.view`): it reads like one (``m[k]``, ``get``, ``in``, ``items``, iteration in insertion order, equality with
any mapping), cannot be changed, and pickles (a process pool or Dask sends scenarios and
environments to its workers).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class FrozenMap(Mapping[K, V]):
    """A mapping that cannot be changed (see the module docstring)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[K, V] | None = None) -> None:
        self._data: dict[K, V] = dict(data) if data is not None else {}

    @classmethod
    def view(cls, data: dict[K, V]) -> FrozenMap[K, V]:
        """A read-only view of ``data`` (not a copy: it shows what ``data`` holds now)."""
        m = cls.__new__(cls)
        m._data = data
        return m

    def __getitem__(self, key: K) -> V:
        return self._data[key]

    def __iter__(self) -> Iterator[K]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"FrozenMap({self._data!r})"

    def __hash__(self) -> int:
        return hash(tuple(self._data.items()))

    def __reduce__(self) -> tuple[Any, ...]:
        return (FrozenMap, (self._data,))


def frozen(data: Mapping[K, V] | None) -> FrozenMap[K, V]:
    """``data`` as a :class:`FrozenMap` (itself when it is one)."""
    return data if isinstance(data, FrozenMap) else FrozenMap(data)
