"""What the tests share: the repository's paths, the command line, waiting for a condition,
and free loopback ports.

Import the helpers with ``from conftest import ROOT, wait_for`` (the tests folder is on the
path). A test waits for what it needs to see (a file, a record, an edge on a pin) with
:func:`wait_for`, never for a fixed time: how fast the machine is must not change what a test
sees, only how long it takes.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest

from vmcbraid.clock import VirtualClock

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

ROOT = HERE.parent
"""The repository (the folder of pyproject.toml)."""
EXAMPLES = ROOT / "examples"
ARTIFACTS = ROOT / "test-artifacts"
"""Where tests leave what a person looks at after a run (screenshots, exported files)."""
VMCBRAID = [sys.executable, "-m", "vmcbraid"]
"""The command line of the package, for subprocesses (the same interpreter as the tests)."""

# the fixtures of the node runtime (a wiring file, mock boards), for every test file that names them
pytest_plugins = ["runtime_fixtures"]

T = TypeVar("T")

WAIT_TIMEOUT = 60.0
"""Seconds :func:`wait_for` waits by default: a bound for a test that would hang, many times
what the slowest machine needs; never a measure of speed."""


BROWSER_WAIT_MS = 120_000
"""Milliseconds a browser test waits for a page to show what it checks (Playwright's
``timeout=``): as :data:`WAIT_TIMEOUT`, a bound for a page that never shows it. A busy machine
takes seconds to serve the page's scripts and lay it out."""


def _whole_file_slow(item: pytest.Item) -> bool:
    marks = getattr(getattr(item, "module", None), "pytestmark", [])
    return any(m.name == "slow" for m in (marks if isinstance(marks, list) else [marks]))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The files marked slow as a whole run first, the other files after them (each file's tests
    in their order). ``make test`` runs the files in three processes: a long file started last
    would run alone at the end. (It passes ``--no-loadscope-reorder``: by default pytest-xdist
    starts the files with the most tests first, and the longest files have few.)"""
    items.sort(key=lambda item: not _whole_file_slow(item))


class StepClock(VirtualClock):
    """A :class:`vmcbraid.clock.Clock` whose seconds pass only when the test says so
    (:meth:`sleep`, :meth:`advance_to`), however long the machine takes meanwhile. Its
    ``monotonic()`` starts at 1000 s; its ``now()`` is near today's wall clock (for records
    stamped with ``time.time()``) and steps with it."""

    def __init__(self) -> None:
        super().__init__(1000.0)
        self._wall0 = time.time() - 1000.0

    def now(self) -> float:
        """Wall-clock seconds: today's at the start, then moved as :meth:`monotonic` is."""
        return self._wall0 + self._now


def wait_for(
    condition: Callable[[], T],
    what: str = "the condition",
    timeout: float = WAIT_TIMEOUT,
    check: Callable[[], object] | None = None,
    interval: float = 0.01,
) -> T:
    """Call ``condition`` until it returns something true and return that.

    Args:
        condition: what the test waits for (returns a false value while it is not there).
        what: what is waited for, for the failure message.
        timeout: seconds after which the test fails (see :data:`WAIT_TIMEOUT`).
        check: called before every try; raise (e.g. ``AssertionError`` for a process that
            exited) to stop waiting at once.
        interval: seconds between tries.
    """
    end = time.monotonic() + timeout
    while True:
        if check is not None:
            check()
        value = condition()
        if value:
            return value
        if time.monotonic() >= end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def pwm_periods(edges: Sequence[tuple[Any, ...]]) -> list[tuple[float, float]]:
    """``(period, duty)`` of each complete PWM period (rise, fall, next rise) of a recorded edge
    history: ``(time, level, ...)`` tuples, oldest first, as ``WirePin.edge_history()`` gives them."""
    out = []
    for (t0, s0, *_), (t1, s1, *_), (t2, s2, *_) in zip(edges, edges[1:], edges[2:]):
        if s0 and not s1 and s2:
            out.append((t2 - t0, (t1 - t0) / (t2 - t0)))
    return out


def quiet_for(pin: Any, seconds: float) -> bool:
    """Whether ``pin`` (a ``WirePin``) has delivered no edge for more than ``seconds`` (the
    last edge counts from when its decoder had it), e.g. a decoder's timeout."""
    return time.monotonic() - pin.quiet_since() > seconds


def fresh_periods(pins: Sequence[Any], periods: int = 15, period: float = 0.01) -> None:
    """Forget what ``pins`` (``WirePin``s) recorded, then wait until each has carried ``periods``
    complete PWM periods since, or held one level for as long (a duty of 1, or no neighbour):
    what an edge decoder on them needs to read values sent from now on (a step of the value
    leaves its window within 10 periods; a step too small to tell from the jitter's noise is
    read within that noise: docs/pi.md, "The links")."""
    for pin in pins:
        pin.clear_states()

    def carried(pin: Any) -> bool:
        return len(pwm_periods(pin.edge_history())) >= periods or quiet_for(pin, periods * period)

    for pin in pins:
        wait_for(lambda pin=pin: carried(pin), what=f"{periods} periods on {pin.info.name}")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    """A tcp endpoint on 127.0.0.1 with a port that was free a moment ago."""
    return f"tcp://127.0.0.1:{free_port()}"


@pytest.fixture(scope="session")
def dask_client():
    """ONE real Dask cluster (2 worker processes) per test process, shared by every test file
    (a cluster per test can hang pytest)."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="session")
def builtin_run(tmp_path_factory) -> Callable[[str], Path]:
    """``builtin_run(name)``: the folder ``vmcbraid twin run NAME --out DIR --no-progress --json``
    writes for a built-in scenario, run once for the whole suite: the test processes of
    ``make test`` share it (the first that needs it runs it, the others wait for it and read
    it). Tests read it and write elsewhere."""
    from vmcbraid.cli import main

    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "builtin-runs"
    shared.mkdir(exist_ok=True)

    def run(name: str) -> Path:
        out = shared / name
        with open(shared / f"{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            if not (shared / f"{name}.done").exists():
                shutil.rmtree(out, ignore_errors=True)  # a run cut short by a crashed process
                assert main(["twin", "run", name, "--out", str(out), "--no-progress", "--json"]) == 0
                (shared / f"{name}.done").touch()
        return out

    return run
