"""What the tests share: the repository's paths, the command line, waiting for a condition,
and free loopback ports.

Import the helpers with ``from conftest import ROOT, wait_for`` (the tests folder is on the
path). A test waits for what it needs to see (a file, a record, an edge on a pin) with
:func:`wait_for`, never for a fixed time: how fast the machine is must not change what a test
sees, only how long it takes.
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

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


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    """A tcp endpoint on 127.0.0.1 with a port that was free a moment ago."""
    return f"tcp://127.0.0.1:{free_port()}"
