"""Per-module health as the station sees it: last seen, gaps, restarts, stale.

Pure bookkeeping: the caller passes the station's clock reading. Sequence numbers count
every message of one boot of a node from 0, so a jump is a gap; a new boot id is a restart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..telemetry.codec import Envelope
from ..views.view import ModuleStatus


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
    """

    status: ModuleStatus
    seq: int = -1
    iteration: int = -1
    messages: int = 0
    out_of_order: int = 0
    resumed: bool = False
    late: int = 0

    def observe(self, env: Envelope, now: float) -> list[str]:
        """Take one message; return log lines about what changed (gap, restart, back)."""
        out: list[str] = []
        st = self.status
        m = env.module
        if st.stale:
            out.append(f"{m}: back after {now - st.last_seen:.1f} s without messages")
            st.stale = False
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
        self.seq = env.seq
        self.iteration = env.iteration
        self.messages += 1
        self.resumed = False
        return out

    def check_stale(self, now: float, stale_after: float) -> str | None:
        """Mark the module stale after ``stale_after`` seconds of silence; return a log line."""
        st = self.status
        if not st.stale and now - st.last_seen > stale_after:
            st.stale = True
            return f"{st.module}: stale (no message for {now - st.last_seen:.1f} s)"
        return None

    # --- station state file ----------------------------------------------------------------
    def to_state(self) -> dict[str, Any]:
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
    def from_state(cls, module: str, data: dict[str, Any]) -> "ModuleHealth":
        st = ModuleStatus(
            module=module,
            last_seen=float(data["last_seen"]),
            stale=True,
            gaps=int(data["gaps"]),
            restarts=int(data["restarts"]),
            boot_id=str(data["boot_id"]),
        )
        return cls(status=st, seq=int(data["seq"]), iteration=int(data["iteration"]), resumed=True)

    @classmethod
    def new(cls, module: str, now: float) -> "ModuleHealth":
        return cls(status=ModuleStatus(module=module, last_seen=now))
