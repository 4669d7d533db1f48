"""Bounds that guarantee progress: the shortest period and the slowest speed vmcbraid takes.

A repeating action scheduled every 1e-9 s (an auto-grow check, a station interval) or a clock
run at 1e-300 times real time passes every range check and then never gets anywhere: the
schedule spends all its time on itself, or the time added per step vanishes in the rounding
of the time it is added to. Every period, interval and wait that repeats is therefore at
least :data:`MIN_PERIOD`, and every speed (virtual or recorded seconds per real second) is in
[:data:`MIN_SPEED`, :data:`MAX_SPEED`]. One place for both: the command line
(:mod:`vmcbraid.cli._args`), the scenario reader and the station read them from here.
"""

from __future__ import annotations

MIN_PERIOD = 0.01
"""The shortest period of a repeating action, in seconds (a station interval, an inference,
an auto-grow check, the twin's longest wait between iterations)."""

MIN_SPEED = 1e-3
"""The slowest speed, virtual (or recorded) seconds per real second: at 1e-3 the time a 10 ms
real step adds, 1e-5 s, still counts against times up to 1e9 s (float64 resolves 2e-7 s there)."""

SECONDS_LIMIT = 1e9
"""The longest duration any option takes (seconds, about 31 years)."""

MAX_SPEED = 1e6
"""The fastest speed asked for (a fast twin runs as fast as it can without one)."""
