"""What every benchmark prints about its run, and its figures as one JSON object.

Each benchmark prints its command, the machine and the load average before it starts
(:meth:`Report.start`), records each figure it prints as a row of a section
(:meth:`Report.add`), and at its end prints the load average again and, with ``--json``
(:func:`add_json_option`), one JSON object of all its figures as its last line
(:meth:`Report.finish`). ``benchmarks/all.py`` (``make bench``) collects those lines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any


def machine() -> str:
    """The host, CPU model, cores (and those this process may use), Python and numpy versions."""
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 1
    try:
        import numpy as np

        numpy = f" · numpy {np.__version__}"
    except ImportError:
        numpy = ""
    return (
        f"{platform.node()} · {cpu} · {os.cpu_count()} cores ({usable} usable) · "
        f"Python {platform.python_version()}{numpy}"
    )


def load() -> str:
    """The load averages over 1, 5 and 15 minutes ("?" where the system has none)."""
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def add_json_option(ap: argparse.ArgumentParser) -> None:
    """``--json``: print one JSON object of the figures as the last line."""
    ap.add_argument("--json", action="store_true", help="print one JSON object of the figures as the last line")


class Report:
    """The figures of one benchmark run: sections of rows, each row a dict of named values."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.command = " ".join([Path(sys.executable).name, *sys.argv])
        self.machine = machine()
        self.load_before = load()
        self.figures: dict[str, Any] = {}

    def start(self, title: str) -> None:
        """Print the benchmark's title, command, machine and the load average now."""
        print(title)
        print("command:", self.command)
        print("machine:", self.machine)
        print("load average before:", self.load_before)

    def add(self, section: str, **row: Any) -> None:
        """Record one row of figures (what a line of a printed table says) under ``section``."""
        self.figures.setdefault(section, []).append(row)

    def set(self, key: str, value: Any) -> None:
        """Record one figure by itself."""
        self.figures[key] = value

    def finish(self, as_json: bool) -> dict[str, Any]:
        """Print the load average after; with ``as_json`` the JSON object as the last line. Returns it."""
        after = load()
        print("load average after:", after)
        out = {
            "benchmark": self.name,
            "command": self.command,
            "machine": self.machine,
            "load_before": self.load_before,
            "load_after": after,
            **self.figures,
        }
        if as_json:
            sys.stdout.flush()
            print(json.dumps(out, default=_plain))
        return out


def _plain(x: Any) -> Any:
    """numpy numbers (and anything else, as text) as JSON takes them."""
    item = getattr(x, "item", None)
    return item() if callable(item) else str(x)
