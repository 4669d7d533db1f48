"""The node's ZeroMQ publisher: sends each iteration's record and heartbeats to the station.

The socket connects to the station's endpoint (the station binds), so modules can come
and go and the station's address is the only thing a module needs to know. It never
blocks and never raises into the node's loop:

* the socket is an XPUB with ``XPUB_NODROP``: a full send queue (``SNDHWM``) makes the
  non-blocking send fail with ``EAGAIN`` instead of dropping silently, so the drop is
  counted;
* the XPUB also sees the station's subscription arrive and go (when the station stops or
  the link breaks), so messages sent while no station listens are counted as dropped too;
* any other failure (encoding, a closed socket) is counted and logged once per kind.

libzmq reconnects in the background: a station that starts late or restarts receives
the messages from then on.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import zmq

from ..clock import Clock, SystemClock
from ..model import ConfigError
from ..model.addresses import parse_address
from .codec import EncodeError, encode, heartbeat_envelope, iteration_envelope
from .schema import IterationRecord

log = logging.getLogger("vmcbraid.telemetry")

DEFAULT_SNDHWM = 1000
"""Messages queued per station connection before sends are dropped (about 100 s at 10 Hz)."""


class ZmqPublisher:
    """A :class:`~vmcbraid.telemetry.publisher.Publisher` over ZeroMQ.

    Args:
        endpoint: the station's endpoint, e.g. ``tcp://192.168.1.10:5556``.
        context: ZeroMQ context to use (default: a new one, closed by :meth:`close`).
        socket: an already made XPUB or PUB socket to use instead (not yet connected);
            then ``endpoint`` is still connected to.
        sndhwm: send high-water mark in messages.
        curve: optional CURVE client keys ``(public, secret, server_public)`` as z85 bytes.
        clock: its ``now()`` is the ``sent`` time (seconds since the Unix epoch; default the system clock).
        linger: seconds :meth:`close` waits to flush queued messages.

    Attributes:
        dropped: messages not handed to a station (queue full, no station, errors).
        sent: messages handed to ZeroMQ for a subscribed station.
        subscribed: True while a station is subscribed (as far as the XPUB knows).
    """

    def __init__(
        self,
        endpoint: str,
        *,
        context: zmq.Context[Any] | None = None,
        socket: zmq.Socket[Any] | None = None,
        sndhwm: int = DEFAULT_SNDHWM,
        curve: tuple[bytes, bytes, bytes] | None = None,
        clock: Clock | None = None,
        linger: float = 0.5,
    ) -> None:
        try:
            parse_address(endpoint, example="tcp://STATION:5556")
        except ConfigError as exc:
            raise ConfigError(exc.message, key="endpoint") from None
        self.endpoint = endpoint
        self.dropped = 0
        self.sent = 0
        self.subscribed = False
        self._seq = 0
        self._clock = (clock if clock is not None else SystemClock()).now
        self._genome_checksum = ""
        self._errors_logged: set[str] = set()
        self._own_context = context is None and socket is None
        self._context = context if context is not None else (zmq.Context() if socket is None else None)
        self._closed = False
        if socket is None:
            assert self._context is not None
            socket = self._context.socket(zmq.XPUB)
        self._socket = socket
        self._xpub = socket.type == zmq.XPUB
        socket.setsockopt(zmq.SNDHWM, sndhwm)
        socket.setsockopt(zmq.LINGER, int(linger * 1000))
        if self._xpub:
            socket.setsockopt(zmq.XPUB_NODROP, 1)
        else:
            self.subscribed = True  # a plain PUB cannot tell; assume a station
        if curve is not None:
            public, secret, server = curve
            socket.curve_publickey = public
            socket.curve_secretkey = secret
            socket.curve_serverkey = server
        socket.connect(endpoint)

    # --- Publisher protocol -------------------------------------------------------------------
    def publish(self, record: IterationRecord) -> None:
        """Send one iteration's record; never blocks or raises."""
        try:
            self._genome_checksum = record.genome_checksum
            env = iteration_envelope(record, self._seq, self._clock())
            self._send(encode(env))
        except Exception as exc:  # never into the node's loop
            self._fail(exc)
        finally:
            self._seq += 1

    def heartbeat(self, module: str, boot_id: str, iteration: int, time: float) -> None:
        """Send a heartbeat (no record); never blocks or raises."""
        try:
            env = heartbeat_envelope(module, boot_id, iteration, time, self._seq, self._clock(), self._genome_checksum)
            self._send(encode(env))
        except Exception as exc:
            self._fail(exc)
        finally:
            self._seq += 1

    def close(self) -> None:
        """Close the socket (and the context if this publisher made it). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._socket.close()
            if self._own_context and self._context is not None:
                self._context.term()
        except Exception as exc:  # pragma: no cover - closing must not raise either
            log.warning("telemetry: error while closing the publisher: %s", exc)

    # --- internals ------------------------------------------------------------------------------
    def _poll_subscriptions(self) -> None:
        if not self._xpub:
            return
        while True:
            try:
                msg = self._socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            if msg[:1] == b"\x01":
                if not self.subscribed:
                    log.info("telemetry: station subscribed at %s", self.endpoint)
                self.subscribed = True
            elif msg[:1] == b"\x00":
                if self.subscribed:
                    log.info("telemetry: station at %s went away; counting drops until it is back", self.endpoint)
                self.subscribed = False

    def _send(self, data: bytes) -> None:
        self._poll_subscriptions()
        if not self.subscribed:
            self.dropped += 1
            return
        try:
            self._socket.send(data, zmq.NOBLOCK)
            self.sent += 1
        except zmq.Again:
            self.dropped += 1

    def _fail(self, exc: BaseException) -> None:
        self.dropped += 1
        kind = type(exc).__name__
        if kind not in self._errors_logged:
            self._errors_logged.add(kind)
            what = "cannot encode the record" if isinstance(exc, EncodeError) else "send failed"
            log.warning("telemetry: %s (%s: %s); counting it as dropped (logged once)", what, kind, exc)


def load_curve_client(secret_file: str | Path, server_public_file: str | Path) -> tuple[bytes, bytes, bytes]:
    """Read a module's key pair and the station's public key for CURVE.

    Args:
        secret_file: the module's ``NAME.key_secret`` (made by ``vmcbraid keys new NAME``).
        server_public_file: the station's public ``.key`` file.

    Returns:
        ``(public, secret, server_public)`` for :class:`ZmqPublisher`'s ``curve``.
    """
    from .curve import load_public, load_secret

    public, secret = load_secret(secret_file)
    return public, secret, load_public(server_public_file)
