"""Per-module health, the one rule of the station and the twin: last seen, gaps, restarts, stale, retired.

Pure bookkeeping: the caller passes its clock readings, the wall clock (``now``, for what is
shown and saved) and a monotonic one (``mono``, for every duration: stale, retired, the rate
limit), so a step of the wall clock changes no duration.

**Gaps are messages missed.** A node numbers every message of one boot from 0 (``seq``), so a
jump in ``seq`` within one boot is a gap, and a new boot whose first message seen is not its
first (``seq > 0``) missed that many; a new boot id is a restart. Iteration numbers are not
message numbers: heartbeats are messages without an iteration of their own, and a node that
resumes from its state file repeats or skips iterations on purpose, so an iteration that jumps
across a restart is no loss. A source without message numbers (the twin's own station log, a
module CSV replayed) numbers a module's records within a boot by their iterations
(:meth:`ModuleHealth.observe_record`): there, a record missing within a boot is a gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..model.ids import is_module_id
from .codec import MAX_COUNT, MAX_TIME, Envelope, iteration_envelope
from .schema import IterationRecord


@dataclass(slots=True)
class ModuleStatus:
    """Health of one module as the station sees it.

    Attributes:
        module: module id.
        last_seen: station wall-clock time of the last message (seconds since epoch).
        stale: True when no message arrived for longer than the stale timeout.
        gaps: messages missed, counted from sequence numbers.
        restarts: boot-id changes seen.
        boot_id: the current boot id.
    """

    module: str
    last_seen: float
    stale: bool = False
    gaps: int = 0
    restarts: int = 0
    boot_id: str = ""


@dataclass(slots=True)
class ModuleHealth:
    """Health of one module.

    Attributes:
        status: the public :class:`ModuleStatus` (last_seen, stale, gaps, restarts, boot_id).
        seq: last sequence number seen (-1 before any).
        iteration: last iteration number seen.
        messages: messages accepted from this module by this station.
        out_of_order: messages whose sequence number did not increase within one boot.
        resumed: True when this entry was restored from a station state file and no
            message arrived since.
        late: messages received that were sent before this station run started (queued by
            the module's publisher while the station was down, delivered on reconnection).
        seen_mono: monotonic time of the last message (durations are measured on it).
        retired: stale for so long that it gets no more CSV rows until it sends again.
        tokens, token_time: the module's rate-limit bucket (messages, monotonic time).
        refused: messages of this module refused by the station's bounds (rate limit).
        boot_start: for :meth:`observe_record`: the iteration of the first record seen of
            the current boot (its message number 0).
    """

    status: ModuleStatus
    seq: int = -1
    iteration: int = -1
    messages: int = 0
    out_of_order: int = 0
    resumed: bool = False
    late: int = 0
    seen_mono: float = 0.0
    retired: bool = False
    tokens: float = 0.0
    token_time: float = 0.0
    refused: int = 0
    boot_start: int = 0

    def allow(self, mono: float, rate: float, burst: float) -> bool:
        """Take one message from the rate-limit bucket (``rate`` per second, ``burst`` at most)."""
        if rate <= 0:
            return True
        tokens = min(burst, self.tokens + (mono - self.token_time) * rate)
        self.token_time = mono
        if tokens < 1.0:
            self.tokens = tokens
            self.refused += 1
            return False
        self.tokens = tokens - 1.0
        return True

    def observe(self, env: Envelope, now: float, mono: float | None = None) -> list[str]:
        """Take one message; return log lines about what changed (gap, restart, back).

        Args:
            env: the message.
            now: station wall-clock time (shown as ``last_seen``).
            mono: station monotonic time (default ``now``, for callers with one clock).
        """
        mono = now if mono is None else mono
        out: list[str] = []
        st = self.status
        m = env.module
        if st.stale:
            out.append(f"{m}: back after {mono - self.seen_mono:.1f} s without messages")
            st.stale = False
        self.retired = False
        if st.boot_id and env.boot_id != st.boot_id:
            st.restarts += 1
            out.append(
                f"{m}: restarted (boot {st.boot_id[:8]} -> {env.boot_id[:8]}, iteration {self.iteration} -> {env.iteration})"
            )
            if env.seq > 0:
                st.gaps += env.seq
                out.append(f"{m}: missed the first {env.seq} messages of the new boot")
        elif st.boot_id:
            missed = env.seq - self.seq - 1
            if missed > 0:
                st.gaps += missed
                when = " while the station was down" if self.resumed else ""
                out.append(f"{m}: gap of {missed} messages{when} (seq {self.seq + 1}..{env.seq - 1})")
            elif missed == 0 and self.resumed:
                out.append(f"{m}: nothing lost while the station was down (seq {env.seq} follows {self.seq})")
            elif missed < 0:
                self.out_of_order += 1
                out.append(f"{m}: sequence went back ({env.seq} after {self.seq}): two nodes with the same module id?")
        else:
            out.append(f"{m}: first message (boot {env.boot_id[:8]}, seq {env.seq}, iteration {env.iteration})")
        st.boot_id = env.boot_id
        st.last_seen = now
        self.seen_mono = mono
        self.seq = env.seq
        self.iteration = env.iteration
        self.messages += 1
        self.resumed = False
        return out

    def observe_record(self, record: IterationRecord, now: float, mono: float | None = None) -> list[str]:
        """Take one record from a source without message numbers (see the module docstring).

        Within one boot a record's message number is its iteration counted from the boot's
        first record seen, so a record missing within a boot is a gap; the first record of a
        new boot is its message 0 (a restart, nothing missed). The message is sent at ``now``.
        """
        if record.boot_id != self.status.boot_id:
            self.boot_start = record.iteration
        return self.observe(iteration_envelope(record, record.iteration - self.boot_start, now), now, mono)

    def check_stale(self, mono: float, stale_after: float) -> str | None:
        """Mark the module stale after ``stale_after`` seconds of silence; return a log line.

        ``mono`` is the station's monotonic clock (the wall clock for callers that have one clock).
        """
        st = self.status
        if not st.stale and mono - self.seen_mono > stale_after:
            st.stale = True
            return f"{st.module}: stale (no message for {mono - self.seen_mono:.1f} s)"
        return None

    def check_retired(self, mono: float, after: float) -> str | None:
        """Retire a stale module silent for ``after`` seconds: no more CSV rows; a summary line."""
        st = self.status
        if self.retired or not st.stale or mono - self.seen_mono <= after:
            return None
        self.retired = True
        return (
            f"{st.module}: stale for {mono - self.seen_mono:.0f} s: no more CSV rows until it sends again "
            f"(summary: {self.messages} message(s) this run, last iteration {self.iteration}, gaps {st.gaps}, "
            f"restarts {st.restarts}, refused {self.refused})"
        )

    # --- station state file ----------------------------------------------------------------
    def to_state(self) -> dict[str, Any]:
        """What the station state file keeps of this module (read back by :meth:`from_state`)."""
        st = self.status
        return {
            "boot_id": st.boot_id,
            "seq": self.seq,
            "iteration": self.iteration,
            "gaps": st.gaps,
            "restarts": st.restarts,
            "last_seen": st.last_seen,
        }

    @classmethod
    def from_state(cls, module: str, data: dict[str, Any], mono: float = 0.0, now: float | None = None) -> ModuleHealth:
        """Rebuild from the station state file (:meth:`to_state`).

        Raises:
            ValueError: the module id or a value is not what :meth:`to_state` writes (a
                module id; integers 0..2**53, ``seq``/``iteration`` may be -1; a finite time).
        """
        if not is_module_id(module):
            raise ValueError(f"module {module!r} is not a module id")
        if not isinstance(data, dict):
            raise ValueError(f"{module}: expected an object, found {type(data).__name__}")

        def count(key: str, low: int = 0) -> int:
            v = data[key]
            if type(v) is not int or not low <= v <= MAX_COUNT:
                raise ValueError(f"{module}.{key}: expected an integer {low}..2**53, found {v!r}"[:200])
            return v

        last_seen = data["last_seen"]
        if type(last_seen) not in (int, float) or not math.isfinite(last_seen) or not 0 <= last_seen <= MAX_TIME:
            raise ValueError(f"{module}.last_seen: expected seconds since the epoch, found {last_seen!r}"[:200])
        boot = data["boot_id"]
        if not isinstance(boot, str) or len(boot) > 64 or not boot.isprintable():
            raise ValueError(f"{module}.boot_id: expected a boot id, found {boot!r}"[:200])
        st = ModuleStatus(
            module=module,
            last_seen=float(last_seen),
            stale=True,
            gaps=count("gaps"),
            restarts=count("restarts"),
            boot_id=boot,
        )
        # how long ago it was seen, on this run's monotonic clock (0 when the wall clock is behind)
        ago = 0.0 if now is None else max(0.0, now - st.last_seen)
        return cls(
            status=st, seq=count("seq", -1), iteration=count("iteration", -1), resumed=True, seen_mono=mono - ago
        )

    @classmethod
    def new(cls, module: str, now: float, mono: float | None = None, burst: float = 0.0) -> ModuleHealth:
        """A module seen for the first time at ``now`` (wall) / ``mono``, with a full rate-limit bucket of ``burst``."""
        mono = now if mono is None else mono
        return cls(status=ModuleStatus(module=module, last_seen=now), seen_mono=mono, tokens=burst, token_time=mono)
