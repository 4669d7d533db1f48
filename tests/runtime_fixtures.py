"""Shared fixtures of the runtime tests: wiring, mock boards (closed after each test).

Registered for every test file by conftest.py (``pytest_plugins``).
"""

from __future__ import annotations

import pytest

from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring


@pytest.fixture
def wiring():
    return parse_wiring(default_wiring_text(), "wiring-rn.toml")


@pytest.fixture
def mock_boards():
    """Factory of simulated boards; every board made is closed at the end of the test."""
    from vmcbraid.hardware.mock import open_mock_board

    made = []

    def make(wiring, **kw):
        b = open_mock_board(wiring, **kw)
        made.append(b)
        return b

    yield make
    for b in reversed(made):
        b.close()
