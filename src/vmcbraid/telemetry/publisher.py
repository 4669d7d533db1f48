"""The interface through which a node hands each iteration to telemetry."""

from __future__ import annotations

from typing import Protocol

from .schema import IterationRecord


class Publisher(Protocol):
    """Sends records to the station. Must never block or raise into the node's loop.

    Attributes:
        dropped: messages dropped so far (queue full, no station, ...).
    """

    @property
    def dropped(self) -> int:
        """Messages dropped so far (read-only to a caller; the publisher counts them)."""
        ...

    def publish(self, record: IterationRecord) -> None: ...

    def heartbeat(self, module: str, boot_id: str, iteration: int, time: float) -> None: ...

    def close(self) -> None: ...


class NullPublisher:
    """A publisher that sends nothing (a node with no station configured)."""

    dropped = 0

    def publish(self, record: IterationRecord) -> None:
        return None

    def heartbeat(self, module: str, boot_id: str, iteration: int, time: float) -> None:
        return None

    def close(self) -> None:
        return None
