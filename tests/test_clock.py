"""The one clock protocol: the system clock, the virtual clock, and the clocks built on them."""

from __future__ import annotations

import inspect
import threading

import pytest

from vmcbraid.clock import Clock, SystemClock, VirtualClock

pytestmark = pytest.mark.timeout(60)


def test_the_virtual_clock_moves_only_when_told_and_never_back() -> None:
    c = VirtualClock(5.0)
    assert c.now() == c.monotonic() == 5.0
    c.sleep(2.5)
    c.sleep(-1.0)
    assert c.now() == 7.5
    c.advance_to(3.0)  # never backwards
    assert c.now() == 7.5
    c.advance_to(10.0)
    assert c.now() == c.monotonic() == 10.0
    stop = threading.Event()
    stop.set()
    c.sleep(100.0, stop)  # a stop already set: nothing waits, time does not move
    assert c.now() == 10.0


def test_a_system_clock_wait_ends_when_its_stop_event_is_set() -> None:
    stop = threading.Event()
    stop.set()
    SystemClock().sleep(3600.0, stop)  # returns at once (the test's timeout would catch a wait)
    stopper = threading.Event()
    t = threading.Thread(target=SystemClock().sleep, args=(3600.0, stopper), daemon=True)
    t.start()
    stopper.set()  # in the middle of the wait (or before it began)
    t.join(30)
    assert not t.is_alive()


def test_every_clock_of_the_package_has_the_whole_protocol() -> None:
    """The node, the station, the publisher, the replay and the twin take one Clock: every
    clock the package makes has now(), monotonic() and sleep(seconds, stop)."""
    from vmcbraid.cli._twinstation import _RunTime
    from vmcbraid.twin.faithful import RunClock

    want = inspect.signature(Clock.sleep).parameters
    for cls in (SystemClock, VirtualClock, RunClock, _RunTime):
        assert callable(cls.now) and callable(cls.monotonic), cls
        assert list(inspect.signature(cls.sleep).parameters) == list(want), cls
    assert isinstance(VirtualClock(), Clock) and isinstance(RunClock(), Clock)
    run = RunClock()
    assert 0.0 <= run.now() <= run.monotonic()  # run time since its start; durations real
