"""Time, injected: the one clock protocol of the node, the station, the twin and its evaluator.

Everything that reads the time or waits takes a :class:`Clock` object (never a bare function,
never ``time.time`` called inside), so the twin runs nodes in virtual time and tests move time
by hand:

* :class:`SystemClock` — the real one: the wall clock, the monotonic clock, waits that end
  early when a stop event is set (a node on a Pi, the station, faithful twin runs);
* :class:`VirtualClock` — time that moves only when told to (the fast twin's one clock, the
  growth evaluator's, tests').

What each user reads: a node ``now()`` (the records' ``time``) and ``sleep(seconds, stop)``
between iterations; the station ``now()`` for what it shows and saves (``station_time``,
``last_seen``) and ``monotonic()`` for every duration (intervals, stale, rate limits), so a
step of the wall clock changes no duration; the twin and the growth evaluator ``now()`` for
the run's time (the sun stands where it stands then).
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "SystemClock", "VirtualClock"]


@runtime_checkable
class Clock(Protocol):
    """A source of time (seconds) and a way to wait on it."""

    def now(self) -> float:
        """The current time in seconds: the wall clock (since the Unix epoch) for a real node
        or station, the run's time in the twin. It may step (NTP, a person)."""
        ...

    def monotonic(self) -> float:
        """Seconds on a clock that never steps, for durations only (its origin means nothing)."""
        ...

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> None:
        """Wait ``seconds`` (returns at once for 0 or less); a clock that waits in real time
        returns early once ``stop`` is set."""
        ...


class SystemClock:
    """The real clock: ``time.time()``, ``time.monotonic()``; waits end early when the stop event is set."""

    def now(self) -> float:
        """The wall clock (seconds since the Unix epoch)."""
        return time.time()

    def monotonic(self) -> float:
        """``time.monotonic()`` (seconds)."""
        return time.monotonic()

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> None:
        """Wait in real time; with ``stop``, until it is set at the latest."""
        if seconds <= 0:
            return
        if stop is None:
            time.sleep(seconds)
        else:
            stop.wait(seconds)


class VirtualClock:
    """Time that only moves when told to (seconds, starting at ``start``).

    The fast twin's scheduler moves it from event to event with :meth:`advance_to` and never lets
    a node sleep; :meth:`sleep` advances it (for code that sleeps on it directly: nothing else
    runs meanwhile, so a stop event has nothing to interrupt). Its :meth:`monotonic` is its
    :meth:`now`: virtual time never steps.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        """Current virtual time (seconds)."""
        return self._now

    def monotonic(self) -> float:
        """The same as :meth:`now`."""
        return self._now

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> None:
        """Advance the clock by ``seconds`` (not when ``stop`` is already set)."""
        if seconds > 0 and not (stop is not None and stop.is_set()):
            self._now += seconds

    def advance_to(self, t: float) -> None:
        """Move the clock to ``t`` (never backwards)."""
        if t > self._now:
            self._now = float(t)
