"""The station's aggregator: one SUB socket that every module's publisher connects to.

:class:`Station` keeps the latest record and a bounded history per module, their health
(last seen, gaps, restarts, stale), the connectivity file (re-read on change) and the
inferred connectivity; it writes the station CSV at a fixed interval. It implements
:class:`~vmcbraid.views.view.StationView`, so a dashboard in the same process reads it
through :meth:`Station.snapshot` and :meth:`Station.history` while another thread runs
:meth:`Station.run`.

Input is never trusted: malformed, oversized, foreign, unknown-version and out-of-range
messages are counted by reason and dropped with a (rate-limited) log line. Its resources are
bounded (:class:`StationConfig`, docs/security.md "Bounds"): the modules it tracks, the rows
of stale ones, each module's message rate, each peer's queue and frame size. With CURVE, a
key may publish only under the module id it was admitted as. Interval work runs on the
monotonic clock; steps of the wall clock are logged and written into the CSV.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import logging
import os
import queue
import threading
import time as _time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq

from ..clock import Clock, SystemClock
from ..files import atomic_write_text, check_output, lock_beside, read_text
from ..model import ConfigError
from ..model.addresses import parse_address
from ..model.advisor import LeafRank, suggestion
from ..model.genome import leaves_warning
from ..model.limits import MIN_PERIOD, SECONDS_LIMIT
from ..model.reader import read_json, require_number
from ..telemetry.codec import MAX_MESSAGE_BYTES, MAX_TIME, REASONS, DecodeError, Envelope, decode
from ..telemetry.health import ModuleHealth
from ..telemetry.schema import IterationRecord, format_rows, station_row
from ..telemetry.stationcsv import StationCsv
from ..views.view import StationSnapshot
from . import bounds
from .admission import Probation, follows
from .advice import rank_from_records
from .connectivity import ConnectivityWatcher
from .inference import DisagreementFilter, InferredLink, compare_connectivity, infer_links, inferred_parents

log = logging.getLogger("vmcbraid.station")

STATE_FORMAT = "vmcbraid.station-state"
STATE_VERSION = 1
DEFAULT_ENDPOINT = "tcp://*:5556"

_LOG_FIRST = 5  # log lines of a kind before they are summed up per interval


@dataclass(slots=True)
class StationConfig:
    """How the station runs.

    Attributes:
        endpoint: where the SUB socket binds, e.g. ``tcp://*:5556``.
        csv_path: the station CSV (None: no CSV).
        state_path: the station state file (last sequence number per module, to report
            gaps across a station restart); default: next to the CSV, ``.state.json``.
        interval: seconds between CSV rows (and health checks).
        stale_after: seconds without a message after which a module is stale.
        history: records kept per module for :meth:`Station.history`.
        connectivity_path: the hand-kept connectivity file (None: none).
        infer_every: seconds between inferences of the connectivity (0: never).
        infer_tolerance: largest mean mismatch (0..1) accepted when matching R and S.
        curve_secret: the station's ``.key_secret`` file; turns CURVE on.
        curve_admit: folder of admitted module public keys, one ``MODULE.key`` per module:
            the file name is the module id the key may publish as. Needed with CURVE.
        rcvhwm: messages libzmq queues per connected peer; then it stops reading that peer
            (which then queues, and drops what it cannot: gaps).
        rcvbuf: bytes of the kernel's receive buffer per connection (``SO_RCVBUF``).
        max_message_bytes: larger messages are counted as oversized and dropped; libzmq
            disconnects a peer whose frame is larger than twice this.
        max_modules: modules tracked at most (records, history, health); beyond this a new
            module id gets a slot by the policy of :mod:`~vmcbraid.station.admission` (a
            retired module forgotten; the connectivity file's modules always, other ids once
            they show a consistent sequence, by evicting an id that never did), else its
            message is dropped (``rejected_max_modules``).
        stale_rows_for: seconds a stale module still gets CSV rows; then it is retired (no
            more rows until it sends again; one summary line in the log).
        max_rate, max_burst: per module id, messages per second and the burst above that
            (a token bucket; 0: no limit); more are dropped (``rejected_rate``).
        clock_step: a difference of more than this many seconds between the wall and the
            monotonic clock's progress is logged as a wall-clock step and written into the
            CSV's ``clock_step`` column.
    """

    endpoint: str = DEFAULT_ENDPOINT
    csv_path: Path | None = None
    state_path: Path | None = None
    interval: float = 1.0
    stale_after: float = 5.0
    history: int = bounds.HISTORY
    connectivity_path: Path | None = None
    infer_every: float = 10.0
    infer_tolerance: float = 0.02
    curve_secret: Path | None = None
    curve_admit: Path | None = None
    rcvhwm: int = bounds.RCVHWM
    rcvbuf: int = bounds.RCVBUF
    max_message_bytes: int = MAX_MESSAGE_BYTES
    max_modules: int = bounds.MAX_MODULES
    stale_rows_for: float = bounds.STALE_ROWS_FOR
    max_rate: float = bounds.MAX_RATE
    max_burst: float = bounds.MAX_BURST
    clock_step: float = bounds.CLOCK_STEP


def _check_periods(c: StationConfig) -> None:
    """Every schedule of the station makes progress: its periods are at least MIN_PERIOD
    (``infer_every`` may be 0: no inference)."""
    for key, value, off in (
        ("interval", c.interval, False),
        ("stale_after", c.stale_after, False),
        ("infer_every", c.infer_every, True),
    ):
        if not (off and value == 0):
            require_number(value, key=key, source="station config", low=MIN_PERIOD, high=SECONDS_LIMIT)


_ZERO_COPY_RECV = 10  # libzmq's context option ZMQ_ZERO_COPY_RECV (zmq.h; pyzmq names it only in draft builds)


def _copy_small_messages(context: zmq.Context[Any]) -> None:
    """Make the context's sockets copy each received message into its own allocation.

    By default libzmq's decoder reads a connection in 8 kB buffers and a message keeps the
    buffer it was read into: a publisher sending one 0.75 kB message at a time makes every
    queued message hold 8 kB (measured: 30,000 queued messages of 300 publishers, 224 MB
    resident against 48 MB copied). The copy costs a memcpy per message.
    """
    try:
        context.set(_ZERO_COPY_RECV, 0)
    except zmq.ZMQError:  # a libzmq without the option: the queues hold more, as they always did
        log.debug("this libzmq has no ZMQ_ZERO_COPY_RECV; queued messages keep their 8 kB read buffers")


Observer = Callable[[Envelope, float], None]
_ROWS_PER_SLICE = 100  # CSV rows formatted between two drains of the socket (a few ms)


def _record_of(data: bytes) -> IterationRecord | None:
    """The record of message bytes the station checked and kept (None: cannot be, they passed)."""
    try:
        return decode(data, max(len(data), MAX_MESSAGE_BYTES)).record
    except DecodeError:  # pragma: no cover - the bytes were checked once already
        return None


def _records_of(raw: Iterable[bytes]) -> list[IterationRecord]:
    return [rec for data in raw if (rec := _record_of(data)) is not None]


def _latest_of(raw: Mapping[str, bytes]) -> dict[str, IterationRecord]:
    """Each module's record from the bytes of its latest message."""
    return {m: rec for m, data in raw.items() if (rec := _record_of(data)) is not None}


class _LazyHistories(Mapping[str, list[IterationRecord]]):
    """Histories decoded only for the modules the inference actually compares."""

    def __init__(self, raw: dict[str, list[bytes]]) -> None:
        self._raw = raw
        self._done: dict[str, list[IterationRecord]] = {}

    def __getitem__(self, module: str) -> list[IterationRecord]:
        if module not in self._done:
            self._done[module] = _records_of(self._raw[module])
        return self._done[module]

    def __iter__(self) -> Iterator[str]:
        return iter(self._raw)

    def __len__(self) -> int:
        return len(self._raw)


class Station:
    """The aggregator (a :class:`~vmcbraid.views.view.StationView`).

    Args:
        config: see :class:`StationConfig`.
        context: ZeroMQ context (default: a new one, terminated by :meth:`close`).
        clock: the station's clock (default the system's): its ``now()`` (seconds since the
            Unix epoch) gives ``station_time``, ``last_seen`` and the state file's times, its
            ``monotonic()`` every duration and schedule (intervals, stale, rate limits).
        observer: called with every accepted envelope and its receive time (wall clock; benchmarks).

    Attributes:
        counters: messages received, accepted, heartbeats and rejected by reason.

    Raises:
        ConfigError: the endpoint cannot be bound, a file cannot be used, bad CURVE keys.
    """

    def __init__(
        self,
        config: StationConfig,
        *,
        context: zmq.Context[Any] | None = None,
        clock: Clock | None = None,
        observer: Observer | None = None,
    ) -> None:
        _check_periods(config)
        self.config = config
        clock = clock if clock is not None else SystemClock()
        self._clock = clock.now
        self._mono = clock.monotonic
        self._offset = clock.now() - clock.monotonic()  # wall minus monotonic: a change is a wall-clock step
        self._clock_step = 0.0  # steps seen since the last interval (seconds)
        self.clock_steps: list[tuple[float, float]] = []  # (wall time after, step), the latest 100
        self._retired: dict[str, None] = {}  # retired modules, oldest first (forgotten first)
        # tracked ids that never showed a consistent sequence, oldest first (evicted first, admission.py)
        self._unverified: dict[str, None] = {}
        self._probation = Probation()
        self._reserved: tuple[int, frozenset[str]] = (-1, frozenset())  # the connectivity file's ids
        self._key_ids: dict[str, frozenset[str]] | None = None  # CURVE key (z85) -> module ids
        self._identity_logged: set[tuple[str | None, str]] = set()
        self._state_failing = False
        self._bound_notes: collections.Counter[str] = collections.Counter()  # per interval
        self._refused_fields: collections.Counter[str] = collections.Counter()  # range/id per field
        self._observer = observer
        self._lock = threading.RLock()
        # history as the messages' bytes: not tracked by Python's cyclic GC (a million small
        # lists of decoded records made every full collection stall the station for 0.3 s).
        # A module's latest record is the last of them, decoded when it is read (each message
        # is checked in full as it arrives): 2,000 modules' decoded records, replaced 10 times
        # a second, kept Python's full collections running (a quarter of the receiving
        # thread's time at 20,000 messages/s)
        self._history: dict[str, collections.deque[bytes]] = {}
        self._history_bytes: dict[str, int] = {}
        self._health: dict[str, ModuleHealth] = {}
        self._links: list[InferredLink] = []
        self.disagreements: list[str] = []
        self._confirm = DisagreementFilter()
        self._quiet_until = float("-inf")  # monotonic time until which disagreements are expected
        self.counters: collections.Counter[str] = collections.Counter()
        self._bad_logged: collections.Counter[str] = collections.Counter()
        self._bad_since_tick: collections.Counter[str] = collections.Counter()
        self._last_advice: str | None = None
        self._leaves_warning: str | None = None
        self._closed = False
        self._started = self._clock()
        self._since_tick = 0
        self._ticked = False
        self._job: Iterator[None] | None = None
        self._own_context = context is None
        self._context = context if context is not None else zmq.Context()
        if self._own_context:
            _copy_small_messages(self._context)
        self._auth: Any = None
        self._monitor: zmq.Socket[Any] | None = None
        self._keys_stamp: list[tuple[str, int]] | None = None
        self._csv: StationCsv | None = None
        self._watcher: ConnectivityWatcher | None = None
        self._locks: list[int] = []
        try:
            self._setup_files()
            self._sub = self._make_socket()
        except BaseException:
            self._teardown()
            raise
        self._jobs: queue.Queue[Any] = queue.Queue(maxsize=4)
        self._writer = threading.Thread(target=self._write_loop, name="station-writer", daemon=True)
        self._writer.start()
        self._poller = zmq.Poller()
        self._poller.register(self._sub, zmq.POLLIN)
        mono = self._mono()
        self._next_tick = mono + config.interval
        self._next_infer = (
            mono + min(config.infer_every, 3 * config.interval) if config.infer_every > 0 else float("inf")
        )

    # --- setup ------------------------------------------------------------------------------
    def _setup_files(self) -> None:
        c = self.config
        if c.connectivity_path is not None:
            if not Path(c.connectivity_path).is_file():
                raise ConfigError(
                    "connectivity file not found; start one with 'vmcbraid station connectivity init "
                    f"{c.connectivity_path}' (or leave out --connectivity: the station then shows the "
                    "inferred connectivity)",
                    source=str(c.connectivity_path),
                )
            self._watcher = ConnectivityWatcher(c.connectivity_path)
            self._watcher.check()
        if c.state_path is None and c.csv_path is not None:
            c.state_path = Path(c.csv_path).with_suffix(".state.json")
        hint = "stop it first, or give this station its own --csv and --state"
        for key, path, what in (("csv_path", c.csv_path, "station CSV"), ("state_path", c.state_path, "state file")):
            if path is not None:  # a special file refused, then one station per CSV and per state file
                check_output(path, key=key)
                self._locks.append(lock_beside(path, "station", hint, what=what))
        if c.state_path is not None:
            self._load_state(Path(c.state_path))
        if c.csv_path is not None:
            self._csv = StationCsv(c.csv_path)

    def _make_socket(self) -> zmq.Socket[Any]:
        c = self.config
        try:
            parse_address(c.endpoint, bind=True, example="tcp://*:5556")
        except ConfigError as exc:
            raise ConfigError(exc.message, key="endpoint") from None
        sub = self._context.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.RCVHWM, c.rcvhwm)
        sub.setsockopt(zmq.RCVBUF, c.rcvbuf)
        # libzmq cuts the connection of a peer that sends a frame larger than this (a memory
        # guard: at most rcvhwm frames of this size queue per peer); frames between
        # max_message_bytes and this are counted as oversized.
        sub.setsockopt(zmq.MAXMSGSIZE, 2 * c.max_message_bytes)
        try:
            if c.curve_secret is not None:
                self._setup_curve(sub, c.curve_secret)
            elif c.curve_admit is not None:
                raise ConfigError("--curve-admit needs the station's secret key (--curve-secret) too")
            sub.setsockopt(zmq.SUBSCRIBE, b"")
            try:
                sub.bind(c.endpoint)
            except zmq.ZMQError as exc:
                hint = " (is another station running on it?)" if exc.errno == zmq.EADDRINUSE else ""
                raise ConfigError(f"cannot listen on {c.endpoint}: {exc.strerror}{hint}", key="endpoint") from None
        except BaseException:
            if self._monitor is not None:
                sub.disable_monitor()
                self._monitor.close(linger=0)
                self._monitor = None
            sub.close(linger=0)
            raise
        return sub

    def _setup_curve(self, sub: zmq.Socket[Any], secret_file: Path) -> None:
        # pyzmq (the station and pi extras) only when there is a station to talk to
        from zmq.auth.thread import ThreadAuthenticator

        from ..telemetry.curve import admitted_keys, curve_available, load_secret

        c = self.config
        if not curve_available():
            raise ConfigError("CURVE was asked for but this libzmq has no CURVE support")
        if c.curve_admit is None:
            raise ConfigError("CURVE needs a folder of admitted module keys (--curve-admit)")
        keys = admitted_keys(c.curve_admit)
        public, secret = load_secret(secret_file)
        self._load_key_ids(c.curve_admit)
        self._auth = ThreadAuthenticator(self._context, log=logging.getLogger("vmcbraid.station.auth"))
        self._auth.start()
        self._auth.configure_curve(domain="*", location=str(c.curve_admit))
        self._keys_stamp = self._keys_state(c.curve_admit)
        sub.curve_secretkey = secret
        sub.curve_publickey = public
        sub.curve_server = True
        self._monitor = sub.get_monitor_socket(
            zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        )
        log.info(
            "CURVE on: %d admitted module key(s) in %s; each key publishes only as the module its file is named after",
            len(keys),
            c.curve_admit,
        )

    def _load_key_ids(self, folder: Path) -> None:
        """Read which module id each admitted key may publish as (its file name: ``RPN1.key``)."""
        from ..telemetry.curve import key_ids

        ids, problems = key_ids(folder)
        for line in problems:
            log.warning("CURVE: %s", line)
        self._key_ids = ids

    @staticmethod
    def _keys_state(folder: Path) -> list[tuple[str, int]] | None:
        """The admitted keys' names and modification times (None: the folder cannot be read)."""
        try:
            return sorted((p.name, p.stat().st_mtime_ns) for p in folder.glob("*.key"))
        except OSError:
            return None

    def _load_state(self, path: Path) -> None:
        """Resume from the state file; a file that cannot be used is moved aside (never fatal)."""
        if not path.exists():
            return
        now, mono = self._clock(), self._mono()
        try:
            # the one reader: a regular file of at most 64 MiB, JSON, format and version checked
            doc = read_json(read_text(path), str(path), STATE_FORMAT.removeprefix("vmcbraid."), (STATE_VERSION,))
            saved = doc.root.number("saved", low=0.0, high=MAX_TIME)
            mods = doc.root.table("modules", required=True).data
            modules = {m: ModuleHealth.from_state(m, d, mono, now) for m, d in mods.items()}
        except (ConfigError, ValueError, KeyError, TypeError, AttributeError) as exc:
            aside = self._move_aside(path)
            where = f"moved aside to {aside.name}" if aside is not None else "left in place (cannot be moved)"
            log.warning(
                "station state %s cannot be used (%s: %s); %s; starting without it",
                path,
                type(exc).__name__,
                str(exc)[:200],
                where,
            )
            return
        if len(modules) > self.config.max_modules:  # keep the most recently seen ones
            keep = sorted(modules, key=lambda m: modules[m].status.last_seen)[-self.config.max_modules :]
            log.warning(
                "station state %s: %d modules, more than --max-modules %d; resuming the %d seen last",
                path,
                len(modules),
                self.config.max_modules,
                len(keep),
            )
            modules = {m: modules[m] for m in keep}
        self._health.update(modules)
        # resumed ones prove themselves again by continuing their saved sequence
        self._unverified.update((m, None) for m in sorted(modules, key=lambda m: modules[m].status.last_seen))
        log.info(
            "resumed from %s: %d module(s); the station was down for %.1f s (last interval at %s). Messages the "
            "modules queued meanwhile arrive now; lost ones show as gaps",
            path,
            len(modules),
            now - saved,
            _time.strftime("%Y-%m-%d %H:%M:%S", _time.localtime(saved)),
        )

    @staticmethod
    def _move_aside(path: Path) -> Path | None:
        stamp = _time.strftime("%Y%m%dT%H%M%SZ", _time.gmtime())
        aside = path.with_name(f"{path.name}.bad-{stamp}")
        n = 1
        while aside.exists():
            n += 1
            aside = path.with_name(f"{path.name}.bad-{stamp}-{n}")
        try:
            os.replace(path, aside)
        except OSError:
            return None
        return aside

    # --- StationView -------------------------------------------------------------------------
    def snapshot(self) -> StationSnapshot:
        """A consistent copy of the latest records, health and parents."""
        with self._lock:
            t = self._clock()
            raw = self._latest_raw()
            status = {m: dataclasses.replace(h.status) for m, h in self._health.items()}
            parents = {m: list(p) for m, p in self.parents().items()}
        return StationSnapshot(time=t, records=_latest_of(raw), status=status, parents=parents)

    def _latest_raw(self, skip: Iterable[str] = ()) -> dict[str, bytes]:
        """The bytes of each module's latest message with a record (call with the lock held)."""
        skip = set(skip)
        return {m: h[-1] for m, h in self._history.items() if m not in skip}

    def history(self, module: str, limit: int = 600) -> list[IterationRecord]:
        """The module's latest records, oldest first (at most ``limit``)."""
        if limit <= 0:
            return []
        with self._lock:
            h = self._history.get(module)
            if not h:
                return []
            raw = list(h)[-limit:]
        return _records_of(raw)

    # --- more reading -------------------------------------------------------------------------
    def parents(self) -> dict[str, list[str]]:
        """Parents from the connectivity file; inferred ones when no file is configured."""
        if self._watcher is not None:
            cur = self._watcher.current
            return cur.parents() if cur is not None else {}
        return inferred_parents(self._links)

    def inferred_links(self) -> list[InferredLink]:
        with self._lock:
            return list(self._links)

    def advice(self) -> list[LeafRank]:
        """Free leaves of the live (not stale) modules ranked by R."""
        with self._lock:
            stale = {m for m, h in self._health.items() if h.status.stale}
            raw = self._latest_raw(stale)
        return rank_from_records(_latest_of(raw))

    def health(self, module: str) -> ModuleHealth | None:
        with self._lock:
            return self._health.get(module)

    # --- running ---------------------------------------------------------------------------
    def run(self, stop: threading.Event, timeout: float = 0.1) -> None:
        """Receive until ``stop`` is set, then write a last interval and close."""
        try:
            while not stop.is_set():
                self.poll(timeout)
        finally:
            self.close()

    def poll(self, timeout: float = 0.1) -> int:
        """Receive for up to ``timeout`` seconds; do the interval's work when it is due.

        Returns:
            The number of messages taken from the socket.
        """
        wait = 0.0 if self._job is not None else max(0.0, min(timeout, self._next_tick - self._mono()))
        n = 0
        if self._poller.poll(int(wait * 1000)):
            n = self._drain()
        if self._job is not None:
            self._step()
        if self._monitor is not None:
            self._check_monitor()
        self._check_clock()
        if self._mono() >= self._next_tick:
            self.tick()
        return n

    def _check_clock(self) -> None:
        """Notice a step of the wall clock (NTP after a boot without RTC, a hand-set clock)."""
        wall, mono = self._clock(), self._mono()
        offset = wall - mono
        step = offset - self._offset  # since the last poll, a fraction of a second ago
        self._offset = offset  # (so slow drift and NTP's slewing are followed without a report)
        if abs(step) <= self.config.clock_step:
            return
        self._clock_step += step
        self.counters["clock_steps"] += 1
        self.clock_steps = (self.clock_steps + [(wall, step)])[-100:]
        log.warning(
            "the wall clock stepped by %+.3f s (now %s); intervals, stale and rate limits follow the monotonic clock, "
            "station_time and last_seen the wall clock (the step is in the CSV's clock_step column)",
            step,
            _time.strftime("%Y-%m-%d %H:%M:%S", _time.localtime(wall)),
        )

    def _step(self) -> None:
        """One slice of the interval's formatting work (a few milliseconds), between drains."""
        try:
            if self._job is not None:
                next(self._job)
        except StopIteration:
            self._job = None
        except Exception as exc:  # never let one interval stop the station
            self._job = None
            log.error("interval not written (%s: %s)", type(exc).__name__, exc)

    def _finish_job(self) -> None:
        while self._job is not None:
            self._step()

    def _drain(self, limit: int = 5000) -> int:
        """Take up to ``limit`` waiting messages: receive all, decode all, apply under one lock."""
        frames: list[tuple[bytes, float, str | None]] = []
        sub, mono, recv, append = self._sub, self._mono, self._sub.recv, frames.append
        more, RCVMORE = sub.getsockopt, zmq.RCVMORE
        curve = self._key_ids is not None
        multipart = 0
        for _ in range(limit):
            try:
                # a frame, not bytes: its .more is a field (getsockopt(RCVMORE) costs 1 µs a message)
                frame = recv(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            if frame.more:  # not one of ours: drain and count the whole multipart message
                while more(RCVMORE):
                    recv(zmq.NOBLOCK)
                multipart += 1
                continue
            data, user = frame.bytes, None
            if curve:  # the frame carries the peer's CURVE key (its ZAP User-Id)
                key = frame.get("User-Id")
                user = key if isinstance(key, str) else None
            append((data, mono(), user))
        n = len(frames) + multipart
        self.counters["received"] += n
        for _ in range(multipart):
            self._bad("multipart", "more than one frame, expected 1")
        decoded: list[tuple[Envelope, float, bytes]] = []
        max_bytes = self.config.max_message_bytes
        key_ids = self._key_ids
        for data, t, user in frames:
            try:
                env = decode(data, max_bytes, build_record=False)  # checked in full; built when read
            except DecodeError as exc:
                if exc.field and exc.reason in ("range", "id"):
                    self._refused_fields[f"{exc.reason} {exc.field}"] += 1
                self._bad(exc.reason, str(exc))
                continue
            if key_ids is not None and env.module not in key_ids.get(user or "", ()):
                self._refuse_identity(env.module, user)
                continue
            decoded.append((env, t, data))
        if decoded:
            offset = self._offset  # receive times on the wall clock, as shown and logged
            accepted: list[tuple[Envelope, float]] = []
            keep = accepted.append
            with self._lock:
                apply = self._apply
                for env, t, raw in decoded:
                    if apply(env, t, t + offset, raw):
                        keep((env, t + offset))
                self.counters["accepted"] += len(accepted)
                self._since_tick += len(accepted)
            if self._observer is not None:
                for env, t in accepted:
                    self._observer(env, t)
        return n

    def _refuse_identity(self, module: str, user: str | None) -> None:
        assert self._key_ids is not None
        pair = (user, module)
        if pair not in self._identity_logged and len(self._identity_logged) < 100:
            # the first refusal of each key and id is logged (then summed up per interval)
            self._identity_logged.add(pair)
            self._bad_logged["identity"] = 0
        may = sorted(self._key_ids.get(user or "", ()))
        as_ = f"admitted as {', '.join(may)}" if may else "admitted under no module id (or since removed)"
        self._bad("identity", f"a CURVE key {as_} (public key {(user or '?')[:8]}...) sent a message as {module}")
        self._bad_logged["identity"] = _LOG_FIRST

    def _apply(self, env: Envelope, mono: float, now: float, raw: bytes) -> bool:
        """Take one decoded message; False when a bound refused it."""
        c = self.config
        m = env.module
        h = self._health.get(m)
        if h is None:
            proven = self._make_room(env)
            if proven is None:
                return False
            h = self._health[m] = ModuleHealth.new(m, now, mono, burst=c.max_burst)
            if not proven:
                self._unverified[m] = None
        elif h.retired:
            self._retired.pop(m, None)
        if not h.allow(mono, c.max_rate, c.max_burst):
            self.counters["rejected_rate"] += 1
            self.counters["rejected"] += 1
            self._bound_notes[f"rate {m}"] += 1
            return False
        if m in self._unverified and env.boot_id == h.status.boot_id and follows(h.seq, env.seq):
            del self._unverified[m]
        if env.sent < self._started:
            h.late += 1
        lines = h.observe(env, now, mono)
        if lines:
            for line in lines:
                (log.info if "first message" in line or "back after" in line else log.warning)(line)
        if env.kind == "heartbeat":
            self.counters["heartbeats"] += 1
            return True
        hist = self._history.get(m)
        if hist is None:
            hist = self._history[m] = collections.deque()
            self._history_bytes[m] = 0
        hist.append(raw)
        size = self._history_bytes[m] + len(raw)
        # at most `history` messages, and at most HISTORY_BYTES_EACH bytes a message on average
        # (a real one is 0.7-0.8 kB; a module sending bigger ones keeps fewer)
        limit, budget = max(1, c.history), max(1, c.history) * bounds.HISTORY_BYTES_EACH
        while len(hist) > limit or (size > budget and len(hist) > 1):
            size -= len(hist.popleft())
        self._history_bytes[m] = size
        return True

    def _make_room(self, env: Envelope) -> bool | None:
        """Room for one more module (the policy of :mod:`.admission`).

        Returns:
            None when the new id is refused; else whether it arrives having shown a
            consistent sequence already.
        """
        c, module = self.config, env.module
        if len(self._health) < c.max_modules:
            return False
        if self._retired:
            old = next(iter(self._retired))
            self._forget(old)
            self.counters["forgotten"] += 1
            self._bound_notes["forgotten"] += 1
            if self.counters["forgotten"] <= _LOG_FIRST:
                log.warning(
                    "bound: %d modules tracked (--max-modules); forgot %s (retired) to make room for %s",
                    c.max_modules,
                    old,
                    module,
                )
            return False
        reserved = self._connectivity_ids()
        if module in reserved:
            victim = self._victim(reserved, any_unreserved=True)
            if victim is not None:
                self._evict(victim, module, "it is in the connectivity file", always=True)
            return False
        if self._probation.shows_sequence(module, env.boot_id, env.seq):
            victim = self._victim(reserved)
            if victim is not None:
                self._evict(victim, module, "its message numbers follow each other")
                return True
        self.counters["rejected_max_modules"] += 1
        self.counters["rejected"] += 1
        if self._bound_notes["max_modules"] == 0 and self.counters["rejected_max_modules"] == 1:
            log.warning(
                "bound hit: %d modules tracked (--max-modules), none retired; a new module id (first: %s) gets a "
                "slot once two of its messages follow each other, taking the slot of the oldest id that never sent "
                "such a sequence (the connectivity file's modules always get one); until then its messages are "
                "dropped",
                c.max_modules,
                module,
            )
        self._bound_notes["max_modules"] += 1
        return None

    def _connectivity_ids(self) -> frozenset[str]:
        w = self._watcher
        if w is None or w.current is None:
            return frozenset()
        if self._reserved[0] != w.loads:
            self._reserved = (w.loads, frozenset(w.current.modules))
        return self._reserved[1]

    def _victim(self, reserved: frozenset[str], any_unreserved: bool = False) -> str | None:
        """The oldest tracked id without a consistent sequence, not in the connectivity file;
        with ``any_unreserved``, else of those not in the file a stale one, then the one with
        the fewest messages, then the one seen least recently."""
        for m in self._unverified:
            if m not in reserved:
                return m
        if not any_unreserved:
            return None
        others = [
            (not h.status.stale, h.messages, h.seen_mono, m) for m, h in self._health.items() if m not in reserved
        ]
        return min(others)[3] if others else None

    def _evict(self, victim: str, module: str, why: str, always: bool = False) -> None:
        """Forget ``victim`` for ``module``; logged the first times (``always``: each time, the
        connectivity file's modules, at most the file's count)."""
        unproven = victim in self._unverified
        self._forget(victim)
        self.counters["evicted"] += 1
        self._bound_notes["evicted"] += 1
        if self.counters["evicted"] <= _LOG_FIRST or always:
            log.warning(
                "bound: %d modules tracked (--max-modules); evicted %s (%s) to make room for %s (%s)",
                self.config.max_modules,
                victim,
                "it never sent two messages in sequence"
                if unproven
                else "not in the connectivity file, the fewest messages",
                module,
                why,
            )

    def lost(self) -> int:
        """Messages lost on the way so far: the gaps in the message numbers of every module
        seen, forgotten ones included (queues full at a publisher or in between)."""
        with self._lock:
            return self.counters["gaps_of_forgotten"] + sum(h.status.gaps for h in self._health.values())

    def _forget(self, module: str) -> None:
        self._retired.pop(module, None)
        self._unverified.pop(module, None)
        gone = self._health.pop(module, None)
        if gone is not None:
            self.counters["gaps_of_forgotten"] += gone.status.gaps
        self._history.pop(module, None)
        self._history_bytes.pop(module, None)

    def _bad(self, reason: str, detail: str) -> None:
        self.counters[f"rejected_{reason}"] += 1
        self.counters["rejected"] += 1
        self._bad_since_tick[reason] += 1
        if self._bad_logged[reason] < _LOG_FIRST:
            self._bad_logged[reason] += 1
            more = " (further ones are summed up per interval)" if self._bad_logged[reason] == _LOG_FIRST else ""
            log.warning("dropped %s %s message: %s%s", "an" if reason[0] in "aeiou" else "a", reason, detail, more)

    def rejected(self) -> dict[str, Any]:
        """What was refused so far, by reason, and the fields of range and id refusals."""
        with self._lock:
            reasons = {
                r: n
                for r in (*REASONS, "multipart", "identity", "max_modules", "rate", "handshake")
                if (n := self.counters[f"rejected_{r}"])
            }
            return {
                "total": self.counters["rejected"] + self.counters["rejected_handshake"],
                "reasons": reasons,
                "fields": dict(sorted(self._refused_fields.items())),
            }

    def _check_monitor(self) -> None:
        # pyzmq (the station and pi extras) only when there is a station to talk to
        from zmq.utils.monitor import recv_monitor_message

        assert self._monitor is not None
        while True:
            try:
                ev = recv_monitor_message(self._monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            except zmq.ZMQError:  # pragma: no cover - monitor closed
                return
            self.counters["rejected_handshake"] += 1
            if self.counters["rejected_handshake"] <= 5:
                raw = ev.get("endpoint", b"?")
                where = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)
                log.warning("refused a publisher on %s: CURVE handshake failed (key not admitted, or no CURVE)", where)

    def tick(self) -> None:
        """The interval's work: health, connectivity, inference, CSV rows, state file."""
        now, mono = self._clock(), self._mono()
        c = self.config
        self._since_tick = 0
        self._ticked = True
        self._next_tick = max(self._next_tick + c.interval, mono + 0.25 * c.interval)
        if self._bad_since_tick and sum(self._bad_logged.values()) >= _LOG_FIRST:
            summary = ", ".join(f"{k} {v}" for k, v in sorted(self._bad_since_tick.items()))
            fields = ", ".join(f"{k} {v}" for k, v in self._refused_fields.most_common(5))
            log.warning(
                "dropped bad messages in the last interval: %s%s",
                summary,
                f" (so far by field: {fields})" if fields else "",
            )
        self._bad_since_tick.clear()
        self._log_bounds()
        if self._watcher is not None:
            self._watcher.check()
        if self._auth is not None and c.curve_admit is not None:
            stamp = self._keys_state(c.curve_admit)
            if stamp != self._keys_stamp:
                self._keys_stamp = stamp
                self._auth.configure_curve(domain="*", location=str(c.curve_admit))
                self._load_key_ids(c.curve_admit)
                log.info("CURVE: admitted keys re-read (%d key(s))", len(stamp or []))
        with self._lock:
            retire_after = c.stale_after + c.stale_rows_for
            for m, h in self._health.items():
                line = h.check_stale(mono, c.stale_after)
                if line:
                    log.warning(line)
                line = h.check_retired(mono, retire_after)
                if line:
                    self._retired[m] = None
                    self.counters["retired"] += 1
                    if self.counters["retired"] <= 50 or self.counters["retired"] % 1000 == 0:
                        log.warning(line)
            stale = {m for m, h in self._health.items() if h.status.stale}
        if mono >= self._next_infer:
            self._next_infer = mono + c.infer_every
            self._infer(stale)
        # formatting 1000 rows and ranking 2000 leaves take tens of milliseconds: done in
        # slices between drains (a thread would have to fight the receiving loop for the GIL),
        # the file I/O and fsync by the writer thread
        self._finish_job()
        step, self._clock_step = self._clock_step, 0.0
        self._job = self._interval_job(now, stale, step)

    def _log_bounds(self) -> None:
        """One line per bound hit in the last interval (the first hits were logged as they came)."""
        notes = self._bound_notes
        if not notes:
            return
        c = self.config
        rate = {k[5:]: v for k, v in notes.items() if k.startswith("rate ")}
        if rate:
            top = ", ".join(f"{m} {v}" for m, v in sorted(rate.items(), key=lambda kv: -kv[1])[:5])
            log.warning(
                "bound hit: rate limit (%g messages/s per module, burst %g): dropped %d message(s) of %d module(s) "
                "in the last interval (%s)",
                c.max_rate,
                c.max_burst,
                sum(rate.values()),
                len(rate),
                top,
            )
        if notes["max_modules"]:
            log.warning(
                "bound hit: %d modules tracked (--max-modules): dropped %d message(s) of new module ids in the "
                "last interval",
                c.max_modules,
                notes["max_modules"],
            )
        if notes["evicted"] > 1:
            log.warning(
                "bound: evicted %d module id(s) in the last interval to make room for new ids (admission policy)",
                notes["evicted"],
            )
        if notes["forgotten"] > 1:
            log.warning(
                "bound: forgot %d retired module(s) in the last interval to make room for new ids", notes["forgotten"]
            )
        notes.clear()

    def _interval_job(self, now: float, stale: set[str], clock_step: float = 0.0) -> Iterator[None]:
        """The work of one interval in slices of a few ms; ends by handing the text to the writer.

        Runs in the receiving thread (the only one that changes the station's state), so it
        reads the kept messages and health without the lock; a row shows its module as it was
        when the row was formatted, within milliseconds of ``now``. Retired modules get no row.
        Each module's latest record is decoded once, for its row and the advice (of the modules
        not stale).
        """
        parts: list[str] = []
        n_rows = 0
        step = round(clock_step, 3) if clock_step else 0
        stamp = round(now, 6)  # the station's clock readings to the µs (station_time) and the ms (last_seen)
        csv = self._csv
        parents = self.parents() if csv is not None else {}
        inferred = inferred_parents(self._links) if csv is not None else {}
        retired = self._retired
        modules = sorted(m for m in self._history if m not in retired or m not in stale)
        free: dict[str, float] = {}  # R at the free leaves of the modules not stale
        yield
        for i in range(0, len(modules), _ROWS_PER_SLICE):
            rows = []
            for m in modules[i : i + _ROWS_PER_SLICE]:
                h, hist = self._health.get(m), self._history.get(m)
                rec = _record_of(hist[-1]) if h is not None and hist else None
                if h is None or rec is None:  # evicted between two slices (admission.py)
                    continue
                if m not in stale:
                    free.update(rec.free_leaf_R())
                if csv is None or m in retired:
                    continue
                st = h.status
                rows.append(
                    station_row(
                        rec,
                        station_time=stamp,
                        parents=parents.get(m, []),
                        inferred_parents=inferred.get(m, []),
                        last_seen=round(st.last_seen, 3),
                        stale=st.stale,
                        gaps=st.gaps,
                        restarts=st.restarts,
                        seq=h.seq,
                        messages=h.messages,
                        late=h.late,
                        clock_step=step,
                    )
                )
            if csv is not None:
                text, k = format_rows(rows, csv.columns)
                parts.append(text)
                n_rows += k
            yield
        best = suggestion(free)
        if best is not None and best.port != self._last_advice:
            self._last_advice = best.port
            log.info(
                "advice: add the next module at %s (R %.4f, %.1f%% of the resource)",
                best.port,
                best.R,
                100 * best.share,
            )
        # more growing tips than 1/sigma: said when it starts, and when it is over
        warning = leaves_warning(len(free)) if free else None
        if (warning is None) != (self._leaves_warning is None):
            if warning:
                log.warning("%s", warning)
            else:
                log.info("free leaves: %d, within 1/sigma again", len(free))
        self._leaves_warning = warning
        state_text = None
        if self.config.state_path is not None:
            state = {m: h.to_state() for m, h in self._health.items()}
            # compact JSON: the C encoder (indentation would make it several times slower)
            doc = {
                "format": STATE_FORMAT,
                "version": STATE_VERSION,
                "saved": now,
                "modules": state,
                "counters": dict(sorted(self.counters.items())),
                "rejected": self.rejected(),
                "clock_steps": [[round(t, 3), round(d, 3)] for t, d in self.clock_steps],
            }
            state_text = json.dumps(doc, separators=(",", ":")) + "\n"
        try:
            self._jobs.put(("".join(parts), n_rows, state_text), timeout=max(1.0, self.config.interval))
        except queue.Full:
            self.counters["intervals_not_written"] += 1
            log.error("station writer is behind (disk too slow?); the interval at %.3f is not written", now)

    def _write_loop(self) -> None:
        """The writer thread: station CSV rows and the state file, one interval at a time."""
        while True:
            job = self._jobs.get()
            try:
                if job is None:
                    return
                self._write_job(*job)
            except Exception as exc:  # the writer must outlive any one bad interval
                log.error("station writer: interval not written (%s: %s)", type(exc).__name__, exc)
            finally:
                self._jobs.task_done()

    def _write_job(self, csv_text: str, n_rows: int, state_text: str | None) -> None:
        """Write one interval's CSV rows and the state file (in the writer thread: I/O only)."""
        if self._csv is not None:
            self._csv.write_text(csv_text, n_rows)  # keeps what the disk refuses, retries next time
        if state_text is not None and self.config.state_path is not None:
            try:
                atomic_write_text(self.config.state_path, state_text)
            except OSError as exc:
                if not self._state_failing:
                    log.error(
                        "station state %s: cannot write (%s); the last good one stays, retried every interval",
                        self.config.state_path,
                        exc.strerror or exc,
                    )
                self._state_failing = True
            else:
                if self._state_failing:
                    log.warning("station state %s: written again", self.config.state_path)
                self._state_failing = False

    def flush(self, timeout: float = 10.0) -> None:
        """Finish the interval being formatted; wait until the writer thread has written it."""
        self._finish_job()
        end = _time.monotonic() + timeout
        while self._jobs.unfinished_tasks and _time.monotonic() < end and self._writer.is_alive():
            _time.sleep(0.01)

    def expect_change(self, settle: float | None = None) -> None:
        """The structure or its environment changes now on purpose (the twin's own scripted
        event, say): the connectivity disagreements of the next ``settle`` seconds (default
        two inference rounds) are transients of that change and are not reported."""
        until = self._mono() + (2 * self.config.infer_every if settle is None else float(settle))
        self._quiet_until = max(self._quiet_until, until)

    def _infer(self, stale: set[str]) -> None:
        with self._lock:
            window = 30
            hists = _LazyHistories({m: list(h)[-window:] for m, h in self._history.items()})
            raw = self._latest_raw(stale)
        latest = _latest_of(raw)
        links = infer_links(hists, tolerance=self.config.infer_tolerance, window=window, latest=latest)
        file_parents = {}
        if self._watcher is not None and self._watcher.current is not None:
            file_parents = self._watcher.current.parents()
        dis = compare_connectivity(file_parents, links, latest) if self._watcher is not None else []
        if self._mono() < self._quiet_until:
            dis = []  # a change the caller announced (expect_change): its transient is no disagreement
        confirmed, new = self._confirm.update(dis)
        with self._lock:
            self._links = links
            self.disagreements = confirmed
        for d in new:
            log.warning("connectivity: %s", d)

    def close(self) -> None:
        """Write a last interval, close the socket, the CSV and the authenticator. Idempotent."""
        if self._closed:
            return
        try:
            if self._since_tick or not self._ticked:  # what came after the last interval
                self.tick()
            self._finish_job()
        except Exception as exc:  # pragma: no cover - never fail on the way out
            log.error("last interval not written: %s", exc)
        self._teardown()

    def _teardown(self) -> None:
        self._closed = True
        writer = getattr(self, "_writer", None)
        if writer is not None and writer.is_alive():
            self._jobs.put(None)
            writer.join(timeout=30)
        sub = getattr(self, "_sub", None)
        if sub is not None and self._monitor is not None:
            with contextlib.suppress(zmq.ZMQError):
                sub.disable_monitor()
        for s in (sub, self._monitor):
            if s is not None:
                with contextlib.suppress(zmq.ZMQError):
                    s.close(linger=0)
        if self._auth is not None:
            self._auth.stop()
        if self._csv is not None:
            self._csv.close()
        for fd in self._locks:  # closing drops the lock
            with contextlib.suppress(OSError):
                os.close(fd)
        self._locks.clear()
        if self._own_context:
            self._context.term()
