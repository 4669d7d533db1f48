"""``VMCBRAID_RUN_FOR=SECONDS``: a bound on the commands that run until stopped (see :mod:`vmcbraid.cli`).

After that many seconds such a command is stopped as by Ctrl-C (it keeps and writes what it
has) and exits with code 0.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

RUN_FOR = "VMCBRAID_RUN_FOR"
_run_for_expired = threading.Event()


def run_for_expired() -> bool:
    """True once the ``VMCBRAID_RUN_FOR`` bound has stopped this command (its Ctrl-C was expected)."""
    return _run_for_expired.is_set()


def interrupted_code() -> int:
    """Exit code of a command stopped by Ctrl-C: 130, or 0 when ``VMCBRAID_RUN_FOR`` stopped it."""
    return 0 if run_for_expired() else 130


def arm_run_for() -> threading.Timer | None:
    """Start the ``VMCBRAID_RUN_FOR`` timer when the variable is set (a bad value exits with code 2)."""
    text = os.environ.get(RUN_FOR)
    if not text:
        return None
    try:
        seconds = float(text)
        if not 0 < seconds < 1e7:
            raise ValueError
    except ValueError:
        print(f"vmcbraid: error: {RUN_FOR}: expected seconds > 0, found {text!r}", file=sys.stderr)
        raise SystemExit(2) from None

    def expire() -> None:
        _run_for_expired.set()
        print(f"vmcbraid: {RUN_FOR}={text}: stopping as by Ctrl-C", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Timer(seconds, expire)
    timer.daemon = True
    timer.start()
    return timer
