"""Who gets a slot once the station tracks ``--max-modules`` modules (docs/security.md, "Bounds").

Without CURVE anyone can send messages under any module id, so the slots could all be taken
by forged ids that each sent one message. What a real module shows and a one-off forgery does
not is a *consistent sequence*: two messages of the same boot whose message numbers follow
each other (a forward step of 1 to :data:`~vmcbraid.station.bounds.SEQUENCE_STEP`). The
station's policy, in this order, when a new id arrives and every slot is taken:

1. a retired module (stale for ``--stale-after`` + ``--stale-rows-for``) is forgotten;
2. a module of the connectivity file always gets a slot: the oldest tracked id that never
   showed a consistent sequence is evicted, else of the ids not in the file a stale one, then
   the one with the fewest messages, then the one seen least recently (when every tracked
   module is in the file, it is taken above the cap);
3. any other id gets a slot once it has shown a consistent sequence — its last message is
   remembered in :class:`Probation`, a fixed table — by evicting the oldest id that never did;
4. otherwise the message is dropped (``rejected_max_modules``).

So a forger who keeps a consistent sequence going for ``--max-modules`` ids holds those slots
like real modules would (until they retire); the connectivity file's modules still keep theirs.
"""

from __future__ import annotations

import os
from array import array
from hashlib import blake2b

from . import bounds


def follows(prev_seq: int, seq: int) -> bool:
    """True when message number ``seq`` continues ``prev_seq`` in one boot (a consistent step)."""
    return 0 < seq - prev_seq <= bounds.SEQUENCE_STEP


class Probation:
    """The last message number of ids not tracked yet, in a fixed table of ``slots`` entries.

    An entry is found by a keyed hash of the module id and boot id (the key is random per
    station, so a forger cannot aim ids at one entry); a newer id on the same entry replaces
    the older one, so a flood of forged ids costs a real newcomer at most a few more messages.
    """

    def __init__(self, slots: int = bounds.PROBATION_SLOTS) -> None:
        self._key = os.urandom(16)
        self._tags = array("Q", bytes(8 * slots))
        self._seqs = array("q", [-(2**62)]) * slots  # follows nothing

    def shows_sequence(self, module: str, boot_id: str, seq: int) -> bool:
        """Remember this message; True when it follows the last one remembered of the same id and boot."""
        d = blake2b(f"{module}\n{boot_id}".encode(), key=self._key, digest_size=16).digest()
        i = int.from_bytes(d[:8], "little") % len(self._tags)
        tag = int.from_bytes(d[8:], "little")
        ok = self._tags[i] == tag and follows(self._seqs[i], seq)
        self._tags[i], self._seqs[i] = tag, seq
        return ok
