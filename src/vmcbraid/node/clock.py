"""Time as seen by a node: injected so the digital twin can run nodes in virtual time."""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A source of time for the node loop."""

    def now(self) -> float:
        """Current time in seconds (wall clock since the Unix epoch for a real node)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` (returns at once for 0 or less)."""
        ...


class SystemClock:
    """The real clock: ``time.time()`` and ``time.sleep()``."""

    def now(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
