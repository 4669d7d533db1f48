"""The station's aggregator: one SUB socket that every module's publisher connects to.

:class:`Station` keeps the latest record and a bounded history per module, their health
(last seen, gaps, restarts, stale), the connectivity file (re-read on change) and the
inferred connectivity; it writes the station CSV at a fixed interval. It implements
:class:`~vmcbraid.views.view.StationView`, so a dashboard in the same process reads it
through :meth:`Station.snapshot` and :meth:`Station.history` while another thread runs
:meth:`Station.run`.

Input is never trusted: malformed, oversized, foreign or unknown-version messages are
counted by reason and dropped with a (rate-limited) log line.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import queue
import threading
import time as _time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq

from ..files import atomic_write_text
from ..model import ConfigError
from ..model.advisor import LeafRank
from ..telemetry.codec import MAX_MESSAGE_BYTES, DecodeError, Envelope, decode
from ..telemetry.schema import IterationRecord
from .advice import rank_from_records
from .connectivity import ConnectivityWatcher
from .csvlog import StationCsv, format_rows, station_row
from .health import ModuleHealth
from .inference import DisagreementFilter, InferredLink, compare_connectivity, infer_links, inferred_parents
from ..views.view import StationSnapshot

log = logging.getLogger("vmcbraid.station")

STATE_FORMAT = "vmcbraid.station-state"
STATE_VERSION = 1
DEFAULT_ENDPOINT = "tcp://*:5556"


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
        curve_admit: folder of admitted module public keys (``*.key``); needed with CURVE.
        rcvhwm: messages queued in the SUB socket before libzmq drops.
        max_message_bytes: larger messages are counted as oversized and dropped.
    """

    endpoint: str = DEFAULT_ENDPOINT
    csv_path: Path | None = None
    state_path: Path | None = None
    interval: float = 1.0
    stale_after: float = 5.0
    history: int = 600
    connectivity_path: Path | None = None
    infer_every: float = 10.0
    infer_tolerance: float = 0.02
    curve_secret: Path | None = None
    curve_admit: Path | None = None
    rcvhwm: int = 200_000
    max_message_bytes: int = MAX_MESSAGE_BYTES


Observer = Callable[[Envelope, float], None]
_ROWS_PER_SLICE = 100  # CSV rows formatted between two drains of the socket (a few ms)


def _records_of(raw: list[bytes]) -> list[IterationRecord]:
    out = []
    for data in raw:
        try:
            rec = decode(data).record
        except DecodeError:  # pragma: no cover - the bytes were decoded once already
            continue
        if rec is not None:
            out.append(rec)
    return out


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
        clock: the station's wall clock (seconds since the Unix epoch).
        observer: called with every accepted envelope and its receive time (benchmarks).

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
        clock: Callable[[], float] = _time.time,
        observer: Observer | None = None,
    ) -> None:
        self.config = config
        self._clock = clock
        self._observer = observer
        self._lock = threading.RLock()
        self._records: dict[str, IterationRecord] = {}
        # history as the messages' bytes: not tracked by Python's cyclic GC (a million small
        # lists of decoded records made every full collection stall the station for 0.3 s)
        self._history: dict[str, collections.deque[bytes]] = {}
        self._health: dict[str, ModuleHealth] = {}
        self._links: list[InferredLink] = []
        self.disagreements: list[str] = []
        self._confirm = DisagreementFilter()
        self.counters: collections.Counter[str] = collections.Counter()
        self._bad_logged: collections.Counter[str] = collections.Counter()
        self._bad_since_tick: collections.Counter[str] = collections.Counter()
        self._last_advice: str | None = None
        self._closed = False
        self._started = self._clock()
        self._since_tick = 0
        self._ticked = False
        self._job: Iterator[None] | None = None
        self._own_context = context is None
        self._context = context if context is not None else zmq.Context()
        self._auth: Any = None
        self._monitor: zmq.Socket[Any] | None = None
        self._keys_stamp: Any = None
        self._csv: StationCsv | None = None
        self._watcher: ConnectivityWatcher | None = None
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
        now = self._clock()
        self._next_tick = now + config.interval
        self._next_infer = now + min(config.infer_every, 3 * config.interval) if config.infer_every > 0 else float("inf")

    # --- setup ------------------------------------------------------------------------------
    def _setup_files(self) -> None:
        c = self.config
        if c.connectivity_path is not None:
            if not Path(c.connectivity_path).is_file():
                raise ConfigError("connectivity file not found", source=str(c.connectivity_path))
            self._watcher = ConnectivityWatcher(c.connectivity_path)
            self._watcher.check()
        if c.state_path is None and c.csv_path is not None:
            c.state_path = Path(c.csv_path).with_suffix(".state.json")
        if c.state_path is not None:
            self._load_state(Path(c.state_path))
        if c.csv_path is not None:
            self._csv = StationCsv(c.csv_path)

    def _make_socket(self) -> zmq.Socket[Any]:
        c = self.config
        sub = self._context.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.RCVHWM, c.rcvhwm)
        # libzmq cuts the connection of a peer that sends a frame larger than this (a memory
        # guard); frames between max_message_bytes and this are counted as oversized.
        sub.setsockopt(zmq.MAXMSGSIZE, max(16 * c.max_message_bytes, 1 << 20))
        try:
            if c.curve_secret is not None:
                self._setup_curve(sub)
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

    def _setup_curve(self, sub: zmq.Socket[Any]) -> None:
        from zmq.auth.thread import ThreadAuthenticator

        from ..telemetry.curve import admitted_keys, curve_available, load_secret

        c = self.config
        if not curve_available():
            raise ConfigError("CURVE was asked for but this libzmq has no CURVE support")
        if c.curve_admit is None:
            raise ConfigError("CURVE needs a folder of admitted module keys (--curve-admit)")
        keys = admitted_keys(c.curve_admit)
        public, secret = load_secret(c.curve_secret)  # type: ignore[arg-type]
        self._auth = ThreadAuthenticator(self._context, log=logging.getLogger("vmcbraid.station.auth"))
        self._auth.start()
        self._auth.configure_curve(domain="*", location=str(c.curve_admit))
        self._keys_stamp = self._keys_state()
        sub.curve_secretkey = secret
        sub.curve_publickey = public
        sub.curve_server = True
        self._monitor = sub.get_monitor_socket(
            zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        )
        log.info("CURVE on: %d admitted module key(s) in %s", len(keys), c.curve_admit)

    def _keys_state(self) -> Any:
        folder = Path(self.config.curve_admit)  # type: ignore[arg-type]
        try:
            return sorted((p.name, p.stat().st_mtime_ns) for p in folder.glob("*.key"))
        except OSError:
            return None

    def _load_state(self, path: Path) -> None:
        if not path.exists():
            return
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            if doc.get("format") != STATE_FORMAT or doc.get("version") != STATE_VERSION:
                raise ValueError(f"expected format {STATE_FORMAT!r} version {STATE_VERSION}")
            modules = {m: ModuleHealth.from_state(m, d) for m, d in doc["modules"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("station state %s cannot be read (%s); starting without it", path, exc)
            return
        self._health.update(modules)
        saved = float(doc.get("saved", 0.0))
        log.info(
            "resumed from %s: %d module(s); the station was down for %.1f s (last interval at %s). Messages the "
            "modules queued meanwhile arrive now; lost ones show as gaps",
            path,
            len(modules),
            self._clock() - saved,
            _time.strftime("%H:%M:%S", _time.localtime(saved)),
        )

    # --- StationView -------------------------------------------------------------------------
    def snapshot(self) -> StationSnapshot:
        """A consistent copy of the latest records, health and parents."""
        with self._lock:
            return StationSnapshot(
                time=self._clock(),
                records=dict(self._records),
                status={m: dataclasses.replace(h.status) for m, h in self._health.items()},
                parents={m: list(p) for m, p in self.parents().items()},
            )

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
            return rank_from_records(self._records, exclude=stale)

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
        wait = 0.0 if self._job is not None else max(0.0, min(timeout, self._next_tick - self._clock()))
        n = 0
        if self._poller.poll(int(wait * 1000)):
            n = self._drain()
        if self._job is not None:
            self._step()
        if self._monitor is not None:
            self._check_monitor()
        if self._clock() >= self._next_tick:
            self.tick()
        return n

    def _step(self) -> None:
        """One slice of the interval's formatting work (a few milliseconds), between drains."""
        try:
            next(self._job)  # type: ignore[arg-type]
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
        frames: list[tuple[bytes, float]] = []
        sub, clock, recv, append = self._sub, self._clock, self._sub.recv, frames.append
        more, RCVMORE = sub.getsockopt, zmq.RCVMORE  # (the .rcvmore property is slow)
        multipart = 0
        for _ in range(limit):
            try:
                data = recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            if more(RCVMORE):  # not one of ours: drain and count the whole multipart message
                while more(RCVMORE):
                    recv(zmq.NOBLOCK)
                multipart += 1
                continue
            append((data, clock()))
        n = len(frames) + multipart
        self.counters["received"] += n
        for _ in range(multipart):
            self._bad("multipart", "more than one frame, expected 1")
        decoded: list[tuple[Envelope, float, bytes]] = []
        max_bytes = self.config.max_message_bytes
        for data, t in frames:
            try:
                decoded.append((decode(data, max_bytes), t, data))
            except DecodeError as exc:
                self._bad(exc.reason, str(exc))
        if decoded:
            with self._lock:
                apply = self._apply
                for env, t, raw in decoded:
                    apply(env, t, raw)
                self.counters["accepted"] += len(decoded)
                self._since_tick += len(decoded)
            if self._observer is not None:
                for env, t, _ in decoded:
                    self._observer(env, t)
        return n

    def _apply(self, env: Envelope, now: float, raw: bytes) -> None:
        m = env.module
        h = self._health.get(m)
        if h is None:
            h = self._health[m] = ModuleHealth.new(m, now)
        if env.sent < self._started:
            h.late += 1
        lines = h.observe(env, now)
        if lines:
            for line in lines:
                (log.info if "first message" in line or "back after" in line else log.warning)(line)
        record = env.record
        if record is None:
            self.counters["heartbeats"] += 1
            return
        self._records[m] = record
        hist = self._history.get(m)
        if hist is None:
            hist = self._history[m] = collections.deque(maxlen=max(1, self.config.history))
        hist.append(raw)

    def _bad(self, reason: str, detail: str) -> None:
        self.counters[f"rejected_{reason}"] += 1
        self.counters["rejected"] += 1
        self._bad_since_tick[reason] += 1
        if self._bad_logged[reason] < 5:
            self._bad_logged[reason] += 1
            more = " (further ones are summed up per interval)" if self._bad_logged[reason] == 5 else ""
            log.warning("dropped a %s message: %s%s", reason, detail, more)

    def _check_monitor(self) -> None:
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
                where = ev.get("endpoint", b"?")
                if isinstance(where, bytes):
                    where = where.decode("utf-8", "replace")
                log.warning("refused a publisher on %s: CURVE handshake failed (key not admitted, or no CURVE)", where)

    def tick(self) -> None:
        """The interval's work: health, connectivity, inference, CSV rows, state file."""
        now = self._clock()
        self._since_tick = 0
        self._ticked = True
        self._next_tick = max(self._next_tick + self.config.interval, now + 0.25 * self.config.interval)
        if self._bad_since_tick and sum(self._bad_logged.values()) >= 5:
            summary = ", ".join(f"{k} {v}" for k, v in sorted(self._bad_since_tick.items()))
            log.warning("dropped bad messages in the last interval: %s", summary)
        self._bad_since_tick.clear()
        if self._watcher is not None:
            self._watcher.check()
        if self._auth is not None:
            stamp = self._keys_state()
            if stamp != self._keys_stamp:
                self._keys_stamp = stamp
                self._auth.configure_curve(domain="*", location=str(self.config.curve_admit))
                log.info("CURVE: admitted keys re-read (%d key(s))", len(stamp or []))
        with self._lock:
            for h in self._health.values():
                line = h.check_stale(now, self.config.stale_after)
                if line:
                    log.warning(line)
            stale = {m for m, h in self._health.items() if h.status.stale}
        if now >= self._next_infer:
            self._next_infer = now + self.config.infer_every
            self._infer(stale)
        # formatting 1000 rows and ranking 2000 leaves take tens of milliseconds: done in
        # slices between drains (a thread would have to fight the receiving loop for the GIL),
        # the file I/O and fsync by the writer thread
        self._finish_job()
        self._job = self._interval_job(now, stale)

    def _interval_job(self, now: float, stale: set[str]) -> Iterator[None]:
        """The work of one interval in slices of a few ms; ends by handing the text to the writer.

        Runs in the receiving thread (the only one that changes the station's state), so it
        reads records and health without the lock; a row shows its module as it was when the
        row was formatted, within milliseconds of ``now``.
        """
        ranking = rank_from_records(self._records, exclude=stale)
        if ranking and ranking[0].port != self._last_advice:
            best = ranking[0]
            self._last_advice = best.port
            log.info("advice: add the next module at %s (R %.4f, %.1f%% of the resource)", best.port, best.R, 100 * best.share)
        yield
        parts: list[str] = []
        n_rows = 0
        if self._csv is not None:
            parents = self.parents()
            inferred = inferred_parents(self._links)
            modules = sorted(self._records)
            yield
            for i in range(0, len(modules), _ROWS_PER_SLICE):
                rows = []
                for m in modules[i : i + _ROWS_PER_SLICE]:
                    h = self._health[m]
                    st = h.status
                    rows.append(
                        station_row(self._records[m], parents=parents.get(m, []), inferred_parents=inferred.get(m, []),
                                    last_seen=st.last_seen, stale=st.stale, gaps=st.gaps, restarts=st.restarts,
                                    seq=h.seq, messages=h.messages, late=h.late)
                    )
                text, k = format_rows(now, rows)
                parts.append(text)
                n_rows += k
                yield
        state = {m: h.to_state() for m, h in self._health.items()}
        state_text = None
        if self.config.state_path is not None:
            # compact JSON: the C encoder (indentation would make it several times slower)
            doc = {"format": STATE_FORMAT, "version": STATE_VERSION, "saved": now, "modules": state}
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
            try:
                self._csv.write_text(csv_text, n_rows)
            except OSError as exc:
                log.error("station CSV %s: cannot write (%s); the rows of this interval are lost", self._csv.path, exc)
        if state_text is not None and self.config.state_path is not None:
            try:
                atomic_write_text(self.config.state_path, state_text)
            except OSError as exc:
                log.error("station state %s: cannot write (%s)", self.config.state_path, exc)

    def flush(self, timeout: float = 10.0) -> None:
        """Finish the interval being formatted; wait until the writer thread has written it."""
        self._finish_job()
        end = _time.monotonic() + timeout
        while self._jobs.unfinished_tasks and _time.monotonic() < end and self._writer.is_alive():
            _time.sleep(0.01)

    def _infer(self, stale: set[str]) -> None:
        with self._lock:
            window = 30
            hists = _LazyHistories({m: list(h)[-window:] for m, h in self._history.items()})
            latest = {m: r for m, r in self._records.items() if m not in stale}
        links = infer_links(hists, tolerance=self.config.infer_tolerance, window=window, latest=latest)
        file_parents = {}
        if self._watcher is not None and self._watcher.current is not None:
            file_parents = self._watcher.current.parents()
        dis = compare_connectivity(file_parents, links, latest) if self._watcher is not None else []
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
            try:
                sub.disable_monitor()
            except zmq.ZMQError:  # pragma: no cover
                pass
        for s in (sub, self._monitor):
            if s is not None:
                try:
                    s.close(linger=0)
                except zmq.ZMQError:  # pragma: no cover
                    pass
        if self._auth is not None:
            self._auth.stop()
        if self._csv is not None:
            self._csv.close()
        if self._own_context:
            self._context.term()
