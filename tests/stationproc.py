"""Starting and watching real processes for the station tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PUBLISH = HERE / "helpers" / "publish.py"


class Proc:
    """A child process whose stdout and stderr go to files in ``folder``."""

    def __init__(self, name: str, args: list[str], folder: Path) -> None:
        self.name = name
        self.out = folder / f"{name}.out"
        self.err = folder / f"{name}.err"
        with open(self.out, "ab") as o, open(self.err, "ab") as e:
            self.p = subprocess.Popen(
                args, stdout=o, stderr=e, stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"}
            )

    def text(self) -> str:
        return self.out.read_text(errors="replace") + self.err.read_text(errors="replace")

    def alive(self) -> bool:
        return self.p.poll() is None

    def kill(self) -> None:
        if self.alive():
            self.p.send_signal(signal.SIGKILL)
        self.p.wait(timeout=10)

    def term(self, timeout: float = 10.0) -> int:
        if self.alive():
            self.p.send_signal(signal.SIGTERM)
        return self.p.wait(timeout=timeout)


def publisher(folder: Path, endpoint: str, module: str, *extra: str, name: str | None = None) -> Proc:
    return Proc(
        name or module, [sys.executable, str(PUBLISH), "--endpoint", endpoint, "--module", module, *extra], folder
    )


def last_iteration(proc: Proc) -> int:
    lines = [ln for ln in proc.out.read_text().splitlines() if ln.startswith("iteration ")]
    return int(lines[-1].split()[1]) if lines else -1
