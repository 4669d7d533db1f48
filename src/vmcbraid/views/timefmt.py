"""One way to show a run's time, for the dashboard, the figures and the console.

A run has one time axis. A twin run's records, station rows and events carry **run time**:
seconds since the run's start (virtual seconds in fast wiring, real ones in faithful
wiring). A hardware run's carry **wall time**: seconds since the Unix epoch. The two are
told apart by size: no wall-clock time of this project is before 2001-09-09 (10⁹ s), and no
run lasts 30 years, so a time below :data:`RUN_TIME_LIMIT` is run time.

* run time is shown as ``mm:ss`` (``h:mm:ss`` past an hour) or in seconds since the run's
  start (time 0 of the axis is the run's start, whatever the log's first row);
* wall time is shown as local time, and axes count seconds since the log's first record.
"""

from __future__ import annotations

import math
import time as _time

from ..model.errors import ConfigError

RUN_TIME_LIMIT = 1e9
"""Times below this (seconds) are run time (since the run's start), above it wall time."""


def is_run_time(t: float) -> bool:
    """True when ``t`` is a run's time (seconds since its start), not a wall-clock time."""
    return t < RUN_TIME_LIMIT


def clock_text(t: float) -> str:
    """``12:05`` (run time, mm:ss; ``1:02:05`` past an hour) or ``2026-05-01 14:02:07`` (local wall time)."""
    if is_run_time(t):
        s = int(max(t, 0.0))
        h, rest = divmod(s, 3600)
        return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60:02d}:{rest % 60:02d}"
    return _time.strftime("%Y-%m-%d %H:%M:%S", _time.localtime(t))


def header_text(t: float) -> str:
    """The dashboard header's clock: ``run time 12:05`` or ``station time 2026-05-01 14:02:07``."""
    return f"run time {clock_text(t)}" if is_run_time(t) else f"station time {clock_text(t)}"


def mark_text(t: float) -> str:
    """A short clock for a slider's or an axis's marks: ``12:05`` (run time) or ``14:02:07``
    (local wall time, without the date)."""
    return clock_text(t) if is_run_time(t) else _time.strftime("%H:%M:%S", _time.localtime(t))


def seconds_text(t: float, origin: float) -> str:
    """The seconds behind a clock, for a tooltip: ``1685.1 s since the run's start`` or
    ``35.0 s since 2026-05-01 14:02:07`` (``origin`` from :func:`axis_origin`)."""
    since = "the run's start" if is_run_time(origin) else clock_text(origin)
    return f"{t - origin:.1f} s since {since}"


def clock_ticks(lo: float, hi: float, origin: float, count: int = 5) -> tuple[list[float], list[str]]:
    """About ``count`` ticks on a time axis counting seconds from ``origin`` over ``lo``..``hi``:
    their positions (whole steps of 1, 2, 5, 10, 15, 30 s, 1, 2, 5, 10, 15, 30 min or hours) and
    their labels (:func:`mark_text` of the time they stand for)."""
    span = max(hi - lo, 1e-9)
    steps = (1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800, 21600, 43200, 86400)
    step = next((s for s in steps if span / s <= count), steps[-1] * max(1, int(span / (steps[-1] * count)) + 1))
    first = math.ceil((origin + lo) / step - 1e-9) * step - origin
    vals = []
    v = first
    while v <= hi + 1e-9 * step:
        vals.append(round(v, 6))
        v += step
    return vals, [mark_text(origin + v) for v in vals]


def axis_origin(first: float) -> float:
    """Time 0 of a time axis whose first record is at ``first``: the run's start (0) for run
    time, the first record for wall time."""
    return 0.0 if is_run_time(first) else first


def axis_label(origin: float) -> str:
    """The label of a time axis counting from ``origin`` (see :func:`axis_origin`)."""
    if is_run_time(origin):
        return "time (s) since the run's start"
    zone = _time.strftime("%Z", _time.localtime(origin))
    return f"time (s) since {clock_text(origin)}{' ' + zone if zone else ''}"


def clock_axis_label(origin: float) -> str:
    """The label of a time axis whose ticks read as the header's clock (:func:`clock_ticks`)
    while the values (shown on hover) count seconds from ``origin``."""
    if is_run_time(origin):
        return "run time (hover: seconds since the run's start)"
    return f"station time (hover: seconds {axis_label(origin).removeprefix('time (s) ')})"


_TIME_EXAMPLE = "e.g. 600, 20:00 or 1:05:00"


def parse_time(text: str, key: str = "--at") -> float:
    """One run time as seconds: ``600`` (seconds, may be fractional), ``mm:ss`` or ``h:mm:ss``.

    Minutes and seconds after a colon must be below 60 (``99:99`` is no time); only the
    last part may be fractional.

    Raises:
        ConfigError: naming ``key`` and what was expected.
    """
    item = text.strip()
    parts = item.split(":")
    if len(parts) > 3 or not all(parts):
        raise ConfigError(f"expected seconds, mm:ss or h:mm:ss ({_TIME_EXAMPLE}); found {item!r}", key=key)
    try:
        last = float(parts[-1])
        whole = [int(p) for p in parts[:-1]]
    except ValueError:
        raise ConfigError(f"expected seconds, mm:ss or h:mm:ss ({_TIME_EXAMPLE}); found {item!r}", key=key) from None
    if not (last >= 0.0) or last == float("inf") or any(p < 0 for p in whole):
        raise ConfigError(f"expected a time of 0 or more ({_TIME_EXAMPLE}); found {item!r}", key=key)
    if whole and last >= 60:
        raise ConfigError(f"the seconds of {item!r} must be below 60 ({_TIME_EXAMPLE})", key=key)
    if len(whole) == 2 and whole[1] >= 60:
        raise ConfigError(f"the minutes of {item!r} must be below 60 ({_TIME_EXAMPLE})", key=key)
    value = 0.0
    for p in whole:
        value = value * 60 + p
    return value * 60 + last if whole else last


def parse_times(text: str, key: str = "--at") -> list[float]:
    """``600,1200,20:00`` as seconds: 1 to 100 times, each as :func:`parse_time` reads it."""
    out = [parse_time(item, key) for item in text.split(",") if item.strip()]
    if not out or len(out) > 100 or not all(t <= 1e11 for t in out):
        raise ConfigError(
            f"expected 1 to 100 times (seconds or mm:ss, 0..1e11) separated by commas, e.g. 600,1200; "
            f"found {text[:60]!r}",
            key=key,
        )
    return out
