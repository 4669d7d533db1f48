"""Serving the dashboard: waitress, bounded so that floods of slow or idle connections cannot
keep a normal client out, and memory comes back after them.

waitress already answers from a fixed pool of threads (an idle connection costs no thread: it
waits in the event loop) and parses HTTP strictly. On top of it, here:

* **connections per client address** (:data:`CLIENT_CONNECTIONS`) **and in all**
  (:data:`SERVER_CONNECTIONS`): a new connection beyond either is not left waiting in the
  listen queue (where it would wait behind every slow one); it is taken, and the connection
  of that address (or, at the total, of any address) that has waited longest without a
  request being answered is closed instead — the oldest half-sent request first, then the
  longest idle one;
* **deadlines that a trickle cannot reset**: a request's headers must be complete within
  :data:`HEADER_DEADLINE` seconds of its first byte and its body within
  :data:`BODY_DEADLINE`, however often bytes arrive; a connection without a request in
  progress is closed after :data:`IDLE_TIMEOUT`; a response the client stops reading for
  :data:`SEND_STALL` seconds is abandoned (its worker thread is freed);
* **bounded requests**: headers :data:`MAX_HEADER` bytes, bodies :data:`MAX_BODY` bytes (413
  beyond), of which at most :data:`BODY_IN_MEMORY` is held in memory (the rest in a temporary
  file, deleted with the request); bodies larger than that share :data:`BODY_BUDGET` bytes in
  all — beyond it their connections are not read (the senders wait in TCP) until the budget
  frees, so a flood of large bodies costs neither memory nor the event loop's time, while
  small requests go on;
* **at most** :data:`MAX_PIPELINED` **requests queued on one connection** (a client that sends
  request after request without reading the answers): the ones beyond are dropped and the
  connection closes after answering those;
* **requests answered in turn by client address**: the worker threads take the waiting
  requests one address after the other (round robin, in order within an address), so the
  requests of one flooding address wait behind each other, not in front of everyone else's;
* after a flood (many connections closed since the last check), freed memory is handed back
  to the system (glibc's ``malloc_trim``), so the process shrinks back to its size before.

The checks run every :data:`CHECK_EVERY` seconds in waitress's own event loop.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import ctypes.util
import logging
import socket
import time
from typing import Any

import waitress.server
from waitress.adjustments import Adjustments
from waitress.channel import HTTPChannel
from waitress.task import ThreadedTaskDispatcher

SERVER_THREADS = 8
"""Worker threads answering requests (a browser's page polls once a second)."""
SERVER_CONNECTIONS = 500
"""Open connections at most, from all addresses (each costs a socket and a few kB)."""
CLIENT_CONNECTIONS = 32
"""Open connections at most from one client address (a browser opens about 6)."""
IDLE_TIMEOUT = 10
"""Seconds after which a connection without a request in progress is closed."""
HEADER_DEADLINE = 10.0
"""Seconds from a request's first byte to the end of its headers."""
BODY_DEADLINE = 30.0
"""Seconds from a request's first byte to the end of its body."""
SEND_STALL = 15.0
"""Seconds a response may wait for the client to read any of it."""
MAX_HEADER = 64 * 1024
"""Largest request line plus headers (bytes); beyond: 431."""
MAX_BODY = 4 * 1024 * 1024
"""Largest request body (bytes; a callback carries a figure back, about 0.5 MB); beyond: 413."""
BODY_IN_MEMORY = 64 * 1024
"""Bytes of a request body held in memory; the rest waits in a temporary file."""
BODY_BUDGET = 16 * 1024 * 1024
"""Bytes of large request bodies (beyond :data:`BODY_IN_MEMORY` each) being received at once."""
MAX_PIPELINED = 4
"""Requests one connection may have waiting (browsers send one at a time)."""
CHECK_EVERY = 1.0
"""Seconds between two checks of the deadlines."""
TRIM_AFTER = 50
"""Connections closed since the last check after which freed memory is handed back."""


def _malloc_trim() -> Any:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):  # not glibc
        return None


_TRIM = _malloc_trim()


class _FairQueue:
    """The waiting tasks (channels with a request) by client address, taken in turn: what
    waitress's dispatcher keeps in a ``deque`` (``append``, ``popleft``, ``len``), fairly."""

    def __init__(self) -> None:
        self._by: collections.OrderedDict[Any, collections.deque[Any]] = collections.OrderedDict()
        self._n = 0

    def append(self, task: Any) -> None:
        addr = getattr(task, "addr", None)
        key = addr[0] if isinstance(addr, tuple) else addr
        self._by.setdefault(key, collections.deque()).append(task)
        self._n += 1

    def popleft(self) -> Any:
        key, tasks = next(iter(self._by.items()))
        task = tasks.popleft()
        del self._by[key]
        if tasks:
            self._by[key] = tasks  # to the end of the turn
        self._n -= 1
        return task

    def __len__(self) -> int:
        return self._n

    def __bool__(self) -> bool:
        return self._n > 0


class _Channel(HTTPChannel):
    """waitress's channel, with the time its current request began and of its last send."""

    def __init__(self, server: Any, sock: Any, addr: Any, adj: Any, map: Any = None) -> None:
        super().__init__(server, sock, addr, adj, map)
        self.request_started: float | None = None
        self.sent_at = self.creation_time

    def readable(self) -> bool:
        if self.total_outbufs_len > 0:
            return False  # the client has not read its last answer: no next request yet
        r = self.request
        if (
            r is not None
            and r.body_rcv is not None
            and len(r.body_rcv) >= BODY_IN_MEMORY
            and self.server.large_bodies > BODY_BUDGET
        ):
            return False
        return bool(super().readable())

    def received(self, data: bytes) -> bool:
        request: Any = getattr(self, "request", None)  # waitress's, set as it parses (untyped)
        if request is None and data:
            self.request_started = time.time()
        out = super().received(data)
        if getattr(self, "request", None) is None:
            self.request_started = None
        if len(self.requests) > MAX_PIPELINED:
            with self.requests_lock:
                del self.requests[MAX_PIPELINED:]
                self.will_close = True  # after answering those
                self.request = None
        return out

    def _flush_some(self, do_close: bool = True) -> bool:
        sent = super()._flush_some(do_close)
        if sent:
            self.sent_at = time.time()
        return sent

    def handle_close(self) -> None:
        self.server.closed_since_check += 1
        super().handle_close()


class _Server(waitress.server.TcpWSGIServer):
    """A TCP server of waitress with the caps and deadlines of this module."""

    channel_class = _Channel

    def __init__(self, *args: Any, client_connections: int = CLIENT_CONNECTIONS, **kwargs: Any) -> None:
        self.client_connections = client_connections
        self.closed_since_check = 0
        self.shed = 0
        self.deadlines_hit = 0
        self.large_bodies = 0
        super().__init__(*args, **kwargs)

    def readable(self) -> bool:
        # once per turn of the event loop: the bytes of large bodies being received
        total = 0
        for c in self.active_channels.values():
            r = c.request
            if r is not None and r.body_rcv is not None:
                n = len(r.body_rcv)
                if n >= BODY_IN_MEMORY:
                    total += n
        self.large_bodies = total
        # never stop accepting: at the caps a waiting connection is shed instead (handle_accept)
        now = time.time()
        cleanup: float = getattr(self, "next_channel_cleanup", 0.0)  # waitress's (untyped)
        if now >= cleanup:
            self.next_channel_cleanup = now + self.adj.cleanup_interval
            self.maintenance(now)
        return bool(self.accepting)

    def handle_accept(self) -> None:
        try:
            v = self.accept()
            if v is None:
                return
            conn, addr = v
            self.set_socket_options(conn)
        except OSError:
            return
        host = addr[0] if isinstance(addr, tuple) else addr
        channels = list(self.active_channels.values())
        mine = [c for c in channels if (c.addr[0] if isinstance(c.addr, tuple) else c.addr) == host]
        if len(mine) >= self.client_connections:
            self._shed(mine)
        elif len(channels) >= self.adj.connection_limit:
            self._shed(channels)
        self.channel_class(self, conn, self.fix_addr(addr), self.adj, map=self._map)

    def _shed(self, candidates: list[Any]) -> None:
        """Close the candidate that has waited longest without a request being answered."""
        idle = [c for c in candidates if not c.requests and c.connected]
        if not idle:
            return  # all of them are being answered: the new one waits its turn with them
        partial = [c for c in idle if c.request_started is not None]
        victim = min(partial, key=lambda c: c.request_started) if partial else min(idle, key=lambda c: c.last_activity)
        self.shed += 1
        with contextlib.suppress(OSError):
            victim.handle_close()

    def pull_trigger(self) -> None:
        with contextlib.suppress(OSError):  # a worker finishing after the server was closed
            super().pull_trigger()

    def maintenance(self, now: float) -> None:
        idle_cutoff = now - self.adj.channel_timeout
        for c in list(self.active_channels.values()):
            started = c.request_started
            partial = c.request
            late = (
                partial is not None
                and started is not None
                and (
                    (not partial.headers_finished and now - started > HEADER_DEADLINE) or now - started > BODY_DEADLINE
                )
            )
            stalled = c.total_outbufs_len > 0 and now - c.sent_at > SEND_STALL
            if late or stalled:
                self.deadlines_hit += 1
                c.will_close = True
                if not c.requests:
                    with contextlib.suppress(OSError):
                        c.handle_close()
            elif not c.requests and partial is None and c.last_activity < idle_cutoff:
                c.will_close = True
        if self.closed_since_check >= TRIM_AFTER and _TRIM is not None:
            _TRIM(0)
        self.closed_since_check = 0


def make_server(
    wsgi_app: Any,
    host: str,
    port: int,
    *,
    threads: int = SERVER_THREADS,
    connections: int = SERVER_CONNECTIONS,
    client_connections: int = CLIENT_CONNECTIONS,
    idle_timeout: int = IDLE_TIMEOUT,
) -> Any:
    """A waitress server of ``wsgi_app`` on ``host:port`` (``port=0``: a free one) with the
    bounds of this module; ``.run()`` serves, ``.effective_port`` is the port bound.

    Raises:
        OSError, ValueError: the address cannot be listened on (the caller words it).
    """
    adj = Adjustments(
        host=host,
        port=port,
        threads=threads,
        connection_limit=connections,
        channel_timeout=idle_timeout,
        cleanup_interval=CHECK_EVERY,
        max_request_body_size=MAX_BODY,
        max_request_header_size=MAX_HEADER,
        inbuf_overflow=BODY_IN_MEMORY,
        asyncore_use_poll=True,
        expose_tracebacks=False,
        ident="vmcbraid",
        clear_untrusted_proxy_headers=True,
    )
    dispatcher = ThreadedTaskDispatcher()
    dispatcher.queue = _FairQueue()
    dispatcher.set_thread_count(adj.threads)
    # waitress warns at every request that has to wait: under a flood, once per request
    logging.getLogger("waitress.queue").setLevel(logging.ERROR)
    listen = [s for s in adj.listen if s[0] in (socket.AF_INET, socket.AF_INET6)]
    if len(listen) != 1:
        raise ValueError(f"{host!r} names {len(listen)} addresses; give one address to listen on")
    return _Server(
        wsgi_app,
        {},
        True,
        None,
        dispatcher=dispatcher,
        adj=adj,
        sockinfo=listen[0],
        client_connections=client_connections,
    )
