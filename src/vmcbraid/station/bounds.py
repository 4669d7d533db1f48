"""The station's resource bounds and their defaults (docs/security.md, "Bounds").

Chosen for a few hundred real modules, each sending about one message a second (up to 10
in fast runs), whose publishers queue up to 1000 messages (their SNDHWM) while the station is
away. One place for the defaults: :class:`~vmcbraid.station.aggregator.StationConfig` and
``vmcbraid station listen`` both read them. No pyzmq here, so the command line can show them.
"""

from __future__ import annotations

MAX_MODULES = 500
"""Modules tracked at most (latest record, history, health, CSV rows)."""

STALE_ROWS_FOR = 60.0
"""Seconds a stale module still gets CSV rows; then it is retired (one summary line)."""

MAX_RATE = 50.0
"""Messages per second per module id (token bucket refill; 0: no limit)."""

MAX_BURST = 1500.0
"""Messages per module id accepted at once above the rate (a module's queue after an outage)."""

RCVHWM = 100
"""Messages libzmq queues per connected peer (10 s of a module at 10 Hz). When a peer's queue
is full libzmq stops reading its connection: the rest wait in TCP's buffers (the kernel's, not
the station's) and then in the publisher's own queue (its SNDHWM, 1000), whose overflow the
publisher drops and the station counts as gaps. So the station's process holds at most
``peers * RCVHWM`` messages in libzmq: 1000 publishers of real messages (0.75 kB) about 75 MB
(it was 2000: 2.2-2.6 GB measured with 1000 publishers at 10 Hz on a machine that could not
keep up)."""

RCVBUF = 65536
"""Bytes of the kernel's receive buffer per publisher connection (``SO_RCVBUF``; Linux keeps up
to twice this): about 85 real messages. Without it the kernel grows each buffer to several MB
(``net.ipv4.tcp_rmem``) and a station that cannot keep up hides a minute of backlog there
instead of letting the publishers' queues fill and their overflow show as gaps."""

CLOCK_STEP = 1.0
"""A wall-clock step larger than this (seconds) is logged and written into the CSV."""

HISTORY = 600
"""Messages kept per module for the dashboard and the inference (as bytes, ~0.75 kB each)."""

HISTORY_BYTES_EACH = 1024
"""History bytes per kept message on average: a module's history holds at most
``HISTORY * HISTORY_BYTES_EACH`` bytes (600 kB), so the histories of all modules hold at most
``MAX_MODULES`` times that (300 MB), whatever size the messages are."""

PROBATION_SLOTS = 65536
"""Entries of the table that remembers the last message of module ids the station could not
take yet (``--max-modules`` reached): 16 bytes each, 1 MB in all, whatever the number of ids."""

SEQUENCE_STEP = 1000
"""The largest forward step in a module's message numbers (within one boot) that still counts
as a consistent sequence (a publisher queues 1000 messages at most while the station is away)."""
