"""The record of one module iteration: what a node logs, publishes and the station keeps.

Pure data; the codec (versioned envelope, bytes) builds on it. Lists are per port:
3 parent ports (index 0..2 = parent port 1..3) and 2 leaf ports (index 0..1 = leaf 1..2).
Values of S, V and R are in [0, 1]; ``None`` marks a port that is not connected.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(slots=True)
class IterationRecord:
    """The full state of one iteration of one module.

    Attributes:
        module: module id, e.g. ``RPN1``.
        boot_id: random id chosen at each start of the node process.
        iteration: iteration count, never going backwards across restarts.
        time: wall-clock time of the iteration (seconds since the Unix epoch; the twin's
            virtual clock in twin runs).
        genome_checksum: :meth:`vmcbraid.model.Genome.checksum` of the genome in use.
        R_in: resource received per parent port (None when not connected).
        R: the module's resource (generated R0 when no parent is connected).
        generated: True when R was generated (no parent connected).
        S: success per leaf port (from the child or produced by the tip).
        V: vessel per leaf port.
        R_out: resource sent per leaf port.
        S_m: the module's success.
        S_out: success sent per parent port (None when not connected).
        parent_connected, child_connected: link state per parent / leaf port.
        light_raw: per leaf, the 4 photoresistor readings as ADC fractions 0..1.
        light: per leaf, calibrated light λ 0..1.
        accel: per leaf, accelerometer reading (x, y, z) in g.
        tilt: per leaf, φ = 1 − θ/180° (0..1).
        events: what happened this iteration (``plug parent 1``, ``unplug leaf 2``,
            ``sensor light leaf 1 failed``, ``boot``, ...).
        dropped: telemetry messages dropped so far by this boot of the node.
    """

    module: str
    boot_id: str
    iteration: int
    time: float
    genome_checksum: str
    R_in: list[float | None]
    R: float
    generated: bool
    S: list[float]
    V: list[float]
    R_out: list[float]
    S_m: float
    S_out: list[float | None]
    parent_connected: list[bool]
    child_connected: list[bool]
    light_raw: list[list[float]] = field(default_factory=lambda: [[0.0] * 4, [0.0] * 4])
    light: list[float] = field(default_factory=lambda: [0.0, 0.0])
    accel: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    tilt: list[float] = field(default_factory=lambda: [1.0, 1.0])
    events: list[str] = field(default_factory=list)
    dropped: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "IterationRecord":
        return cls(**data)

    def free_leaf_R(self) -> dict[str, float]:
        """R at this module's free leaf ports, keyed ``RPN1-1``/``RPN1-2``."""
        return {
            f"{self.module}-{i + 1}": self.R_out[i]
            for i in range(len(self.R_out))
            if not self.child_connected[i]
        }
