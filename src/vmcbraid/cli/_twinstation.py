"""Wiring a twin run to a station (used by ``vmcbraid demo`` and ``vmcbraid twin run``).

With the station's aggregator installed (``vmcbraid.station.aggregator``), the twin's modules
publish over real ZeroMQ sockets on loopback to a :class:`Station` running in this process
(its own thread), which merges the connectivity file the twin keeps and serves the
dashboard. Without it, an in-process :class:`~vmcbraid.views.twinview.TwinStationView`
fed directly from the twin's records takes its place.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..clock import Clock, SystemClock


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class TwinStation:
    """What the twin publishes to and the dashboard reads from.

    Attributes:
        view: the StationView for the dashboard.
        kind: ``"station"`` (ZeroMQ on loopback to the real aggregator) or ``"in-process"``.
        publisher_factory: makes each module's publisher (None: records go to ``on_record``).
        on_record: called with every record (in-process view), or None.
        endpoint: the station's endpoint when ``kind == "station"``.
    """

    view: Any
    kind: str
    publisher_factory: Callable[[str], Any] | None = None
    on_record: Callable[[Any], None] | None = None
    endpoint: str | None = None
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _station: Any = None
    _context: Any = None
    run_clock: Clock | None = None
    """The run's clock (the twin's, set once the twin exists): the station's time."""

    def expect_change(self) -> None:
        """The twin made a change itself (an event, an auto-grown module): the station does
        not report the settling values as connectivity disagreements."""
        if self._station is not None:
            self._station.expect_change()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self._station is not None:
            self._station.close()
        if self._context is not None:
            self._context.term()


def open_twin_station(
    stale_after: float,
    out_dir: str | None,
    connectivity_path: Path,
    initial_connectivity: str,
    prefer_station: bool = True,
) -> TwinStation:
    """A real station on loopback when its code is installed, else the in-process view.

    Args:
        stale_after: virtual seconds without a record before the in-process view calls a
            module stale (the real station uses its own default, in wall seconds).
        out_dir: the run's folder (unused: the twin writes its station CSV itself, on the
            run's clock; see :mod:`vmcbraid.twin.stationlog`).
        connectivity_path: the connectivity file the twin keeps (read by the station).
        initial_connectivity: its text before the twin starts (written now).
        prefer_station: False always uses the in-process view.
    """
    if prefer_station:
        try:
            # pyzmq (the station and pi extras) only when there is a station to talk to
            import zmq

            from ..station.aggregator import Station, StationConfig
            from ..telemetry.zmqpub import ZmqPublisher
        except ImportError:
            pass
        else:
            from ..files import atomic_write_text

            connectivity_path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(connectivity_path, initial_connectivity)
            port = free_tcp_port()
            cfg = StationConfig(
                endpoint=f"tcp://127.0.0.1:{port}",
                csv_path=None,  # the twin writes DIR/station.csv itself, on the run's clock
                connectivity_path=connectivity_path,
                # the twin's own modules, faster than real time: no rate limit, no module cap
                max_rate=0.0,
                max_modules=1_000_000,
                # the station's time is the run's (virtual seconds in fast wiring): it runs
                # faster than the wall clock, which is no clock step
                clock_step=float("inf"),
            )
            holder: list[TwinStation] = []
            station = Station(cfg, clock=_RunTime(holder))
            context = zmq.Context()
            endpoint = f"tcp://127.0.0.1:{port}"
            ts = TwinStation(station, "station", endpoint=endpoint)
            holder.append(ts)
            ts._station = station
            ts._context = context
            ts.publisher_factory = lambda module: ZmqPublisher(endpoint, context=context)
            ts._thread = threading.Thread(target=station.run, args=(ts._stop,), name="vmcbraid-station", daemon=True)
            ts._thread.start()
            return ts
    from ..views.twinview import TwinStationView

    view = TwinStationView(stale_after=stale_after)
    return TwinStation(view, "in-process", on_record=view.record)


def sync_view(view: Any, twin: Any) -> None:
    """Tell an in-process view the twin's structure now: who is plugged into which leaf, which modules exist."""
    parents = {m.id: [str(p) for p in m.parents] for m in twin.structure if m.parents}
    view.update(twin.clock.now(), parents, set(twin.modules))


class _RunTime(SystemClock):
    """The clock of a twin run's station: its ``now()`` is the run's time (0 until the twin
    exists), its durations real ones (the station runs in real time beside a faster run)."""

    def __init__(self, holder: list[TwinStation]) -> None:
        self._holder = holder

    def now(self) -> float:
        """The run's time (seconds since its start)."""
        run = self._holder[0].run_clock if self._holder else None
        return run.now() if run is not None else 0.0


class LateWorldLog:
    """The twin's world log for a dashboard started before the twin exists (so that a port
    that cannot be used is an error before the twin writes anything): reads go to
    :attr:`target` (the twin's :class:`~vmcbraid.twin.worldlog.WorldLog`) once it is set."""

    def __init__(self) -> None:
        self.target: Any = None

    def at(self, time: float) -> Any:
        return self.target.at(time) if self.target is not None else None

    def states(self) -> list[Any]:
        return self.target.states() if self.target is not None else []

    def __len__(self) -> int:
        return len(self.target) if self.target is not None else 0

    def __getattr__(self, name: str) -> Any:
        if self.target is None:
            raise AttributeError(name)
        return getattr(self.target, name)
