"""Time as seen by a node: injected so the digital twin can run nodes in virtual time."""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A source of time for the node loop."""

    def now(self) -> float:
        """Current time in seconds (wall clock since the Unix epoch for a real node)."""
        ...

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> None:
        """Wait ``seconds`` (returns at once for 0 or less); a clock that waits in real time
        returns early once ``stop`` is set."""
        ...


class SystemClock:
    """The real clock: ``time.time()``; waits end early when the stop event is set."""

    def now(self) -> float:
        return time.time()

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> None:
        if seconds <= 0:
            return
        if stop is None:
            time.sleep(seconds)
        else:
            stop.wait(seconds)
