"""Words for a twin run's events and decisions, shared by ``vmcbraid demo`` and ``vmcbraid twin run``.

Also the commands' common handling of Ctrl-C and of the documented bound on commands that
run until stopped (``VMCBRAID_RUN_FOR``, see :mod:`vmcbraid.cli`).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from ..views.timefmt import clock_text


def describe_event(action: str, params: Mapping[str, Any], result: dict[str, Any] | None = None) -> str:
    """One line for an event: ``tilt RPN3 by 120°``, ``lamp left on``, ``add L1 module RPN2 at RPN1-1 (suggested)``."""
    p, res = params, result or {}
    if action == "add_module":
        how = " (suggested)" if p.get("parent") == ["suggested"] else ""
        at = res.get("port") or ";".join(p.get("parent", []))
        return f"add {p.get('level', 'L2')} module {p.get('id')} at {at}{how}"
    if action == "tilt":
        turn = f", turned {p['turn']:g}°" if p.get("turn") else ""
        return f"tilt {p['module']} by {p.get('lean', 0):g}°{turn}"
    if action == "mark":
        return "mark"
    if action == "start":
        return "start"
    if action == "ambient":
        return f"room light {p['value']:g}"
    if action == "lamp":
        parts = ["lamp" if p["id"] == "lamp" else f"lamp {p['id']}"]
        if "on" in p:
            parts.append("on" if p["on"] else "off")
        if "position" in p:
            parts.append("moved")
        if "intensity" in p:
            parts.append(f"intensity {p['intensity']:g}")
        return " ".join(parts)
    if action == "remove_lamp":
        return f"lamp {p['id']} removed"
    if action == "shade":
        return f"shade {p['id']}" + (" placed" if "center" in p else " changed")
    if action == "remove_shade":
        return f"shade {p['id']} removed"
    if action == "remove_module":
        return f"remove {p['module']}"
    if action == "unplug":
        return f"unplug {p['module']} from {', '.join(res.get('ports', [])) or p.get('port', 'all')}"
    if action == "replug":
        return f"replug {p['module']} into {res.get('port') or p.get('port', '?')}"
    if action == "crash":
        down = f", back after {p['down']:g} s" if p.get("down") is not None else ""
        return f"crash {p['module']}{down}"
    if action == "restart":
        return f"restart {p['module']}" + (
            f" (resumes at iteration {res['resumed_iteration']})" if "resumed_iteration" in res else ""
        )
    return action.replace("_", " ")


def print_table(summary: dict[str, Any], scenario: Any, interrupted: bool = False) -> None:
    """The run summary as a table: per event, when, what, the suggestion and the shares —
    taken at the end of the event's phase (the "shares at" column), largest first; then, with
    modules on several parents, what ``station next`` says about the plant's history at the end."""
    faithful = summary["wiring"] == "faithful"
    print(
        f"scenario {summary['scenario']} · seed {summary['seed']} · {summary['wiring']} wiring · "
        f"{summary['time']:.0f} s {'real time' if faithful else 'virtual'} · {summary['iterations']} iterations"
        + (f" · {summary['wall_seconds']:.1f} s wall" if summary.get("wall_seconds") else "")
        + (" · INTERRUPTED" if interrupted else "")
    )
    events = {ev.index: ev for ev in getattr(scenario, "events", [])}
    rows = []
    for ev in summary["events"]:
        src = events.get(ev["index"])
        what = describe_event(ev["action"], src.params if src is not None else {}, ev.get("result"))
        label = f"[{ev['label']}] " if ev.get("label") else ""
        shares = "  ".join(f"{p} {s * 100:4.1f}%" for p, s in list(ev["shares"].items())[:6])
        rows.append((clock_text(ev["at"]), clock_text(ev["end"]), label + what, ev["suggestion"] or "-", shares))
    head = ("at", "shares at", "event", "suggestion", "free-leaf shares, largest first")
    widths = [max([len(head[i])] + [len(r[i]) for r in rows]) for i in range(4)]
    fmt = f"{{:>{widths[0]}}}  {{:>{widths[1]}}}  {{:<{widths[2]}}}  {{:<{widths[3]}}}  {{}}"
    print(fmt.format(*head))
    for r in rows:
        print(fmt.format(*r).rstrip())
    for g in summary.get("grown", []):
        print(f"auto-grow: {g['module']} at {g['port']} ({clock_text(g['time'])})")
    from ..views.plant import history_lines  # the words station next uses

    last = summary["events"][-1].get("history") if summary["events"] else None
    for line in history_lines(last):
        print(line)


def decisions_line(summary: dict[str, Any], scenario: Any) -> str:
    """One line of what the run decided: the modules braided on (where, when), the tilts,
    the final suggestion."""
    events = {ev.index: ev for ev in getattr(scenario, "events", [])}
    parts = []
    for ev in summary["events"]:
        src = events.get(ev["index"])
        if ev["action"] == "add_module":
            res = ev.get("result") or {}
            how = " (suggested)" if src is not None and src.params.get("parent") == ["suggested"] else ""
            parts.append(f"{res.get('module')} at {res.get('port')}{how} {clock_text(ev['at'])}")
        elif ev["action"] in ("tilt", "crash", "remove_module", "unplug", "replug") and src is not None:
            parts.append(f"{describe_event(ev['action'], src.params, ev.get('result'))} {clock_text(ev['at'])}")
    for g in summary.get("grown", []):
        parts.append(f"{g['module']} grown at {g['port']} {clock_text(g['time'])}")
    last = summary["events"][-1] if summary["events"] else None
    final = ""
    if last and last.get("suggestion"):
        final = f"; final suggestion {last['suggestion']} ({100 * last['shares'].get(last['suggestion'], 0):.0f}%)"
    return (", ".join(parts) or "no module braided on") + final


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[list[int]]:
    """While inside: the first Ctrl-C (SIGINT) or SIGTERM sets ``stop`` (the run ends
    cleanly at its next step and keeps what it has); a second Ctrl-C interrupts at once.
    Yields a list that collects the signals received."""
    got: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        got.append(signum)
        if signum == signal.SIGINT and len([s for s in got if s == signal.SIGINT]) > 1:
            raise KeyboardInterrupt
        stop.set()

    old_int = signal.signal(signal.SIGINT, handler)
    old_term = signal.signal(signal.SIGTERM, handler)
    try:
        yield got
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
