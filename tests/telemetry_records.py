"""Records for the telemetry and station tests (built by hand, as a node would fill them)."""

from __future__ import annotations

from vmcbraid.telemetry.schema import IterationRecord


def make_record(
    module: str = "RPN1",
    boot_id: str = "boot-a",
    iteration: int = 0,
    time: float = 1_765_540_000.0,
    *,
    R: float = 1.0,
    R_in: list[float | None] | None = None,
    R_out: list[float] | None = None,
    S: list[float] | None = None,
    S_out: list[float | None] | None = None,
    child_connected: list[bool] | None = None,
    genome_checksum: str = "g0",
) -> IterationRecord:
    R_in = R_in if R_in is not None else [None, None, None]
    R_out = R_out if R_out is not None else [R / 2, R / 2]
    S = S if S is not None else [0.05, 0.03]
    S_out = S_out if S_out is not None else [None if r is None else 0.9 * sum(S) for r in R_in]
    return IterationRecord(
        module=module,
        boot_id=boot_id,
        iteration=iteration,
        time=time,
        genome_checksum=genome_checksum,
        R_in=R_in,
        R=R,
        generated=all(r is None for r in R_in),
        S=S,
        V=[s * s for s in S],
        R_out=R_out,
        S_m=0.9 * sum(S),
        S_out=S_out,
        parent_connected=[r is not None for r in R_in],
        child_connected=child_connected if child_connected is not None else [False, False],
        light=[0.6, 0.3],
        tilt=[0.83, 0.83],
        events=["boot"] if iteration == 0 else [],
    )
