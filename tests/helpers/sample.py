"""A small scripted growth run that produces real recorded messages for examples and tests.

Every module computes with :func:`vmcbraid.model.vmc.step` (the equations the Pi runtime
and the twin use), iterating in lock step (each reads what its neighbours sent in the
previous iteration). A lamp lights the left or the right leaves; modules are braided onto
the suggested leaf (:func:`vmcbraid.model.advisor.suggestion`) as the run goes; one module's
WiFi drops for a while so the station marks it stale and counts the missed messages.

This is not the twin (no environment, wiring or scheduler): it only makes the station's
view of a plausible run so the dashboard and the figures have something true to show.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from vmcbraid.model.advisor import suggestion
from vmcbraid.model.genome import Genome, RunConstants
from vmcbraid.model.geometry import LEVEL_GEOMETRY, arm_rotation
from vmcbraid.model.structure import LEAVES_PER_MODULE, LeafPort, Structure
from vmcbraid.model.vmc import ModuleState, StepInputs, StepOutputs, step
from vmcbraid.telemetry.health import ModuleStatus
from vmcbraid.telemetry.schema import N_PARENT_PORTS, IterationRecord
from vmcbraid.views.logs import LogEntry

#: 2026-06-01 00:00:00 UTC, so example logs carry plausible wall-clock times.
DEFAULT_START = 1_780_272_000.0


@dataclass(slots=True)
class SampleScript:
    """What happens in the sample run.

    Attributes:
        iterations: how many iterations every module runs.
        period: seconds between iterations (and between station snapshots).
        grow_at: iterations at which a new module is braided onto the suggested leaf.
        lamp_switch_at: iteration at which the lamp moves from the left to the right.
        outage: ``(module, first, last)``: that module's telemetry is lost for those
            iterations (it keeps running; the station sees it stale, then counts gaps).
        seed: seed of the sensor noise.
    """

    iterations: int = 120
    period: float = 2.0
    grow_at: tuple[int, ...] = (15, 30, 45, 85)
    lamp_switch_at: int = 70
    outage: tuple[str, int, int] | None = ("RPN2", 90, 99)
    seed: int = 7
    start: float = DEFAULT_START
    genome: Genome = field(default_factory=lambda: Genome.PAPER)
    constants: RunConstants = field(default_factory=lambda: RunConstants.for_max_leaves(8, V0=1.0))


@dataclass(slots=True)
class SampleRun:
    """The result of a sample run.

    Attributes:
        entries: what the station kept: one entry per module per snapshot (station CSV rows).
        records: every record of every module (the module CSVs), per module in order.
        structure: the final structure.
        grown: ``(iteration, module, leaf port)`` of each braiding.
        script: the script that was run.
    """

    entries: list[LogEntry]
    records: dict[str, list[IterationRecord]]
    structure: Structure
    grown: list[tuple[int, str, str]]
    script: SampleScript


def leaf_accel(level: str, tilt: float) -> list[list[float]]:
    """What the two leaves' accelerometers of one rigid module read (g, each in its board's
    axes, z along its arm) when the module stands so that both arms make the angle of the
    tilt ``φ`` with "up": its stem leaned sideways, out of the plane of its arms, by the
    angle α with ``cos(π(1 − φ)) = cos(splay) · cos α`` (an upright stem when ``φ`` is the
    design's). Both leaves see the same "up", so the poses estimated from them are real."""
    splay = math.radians(LEVEL_GEOMETRY[level].splay)
    cos_a = min(1.0, math.cos(math.pi * (1.0 - tilt)) / math.cos(splay))
    a = math.acos(cos_a)
    up = np.array([0.0, math.sin(a), cos_a])  # "up" in the module's frame
    return [(arm_rotation(leaf, LEVEL_GEOMETRY[level].splay).T @ up).tolist() for leaf in (1, 2)]


def _light(leaf: int, lamp_left: bool, module_index: int) -> float:
    lit = (leaf == 1) == lamp_left
    base = 0.85 if lit else 0.25
    return base - 0.04 * module_index


def run_sample(script: SampleScript | None = None) -> SampleRun:
    """Run the script and return what the modules logged and the station kept."""
    sc = script or SampleScript()
    rng = random.Random(sc.seed)
    st = Structure()
    st.add_module("RPN1", "L0")
    boot = {"RPN1": f"{rng.getrandbits(32):08x}"}
    state = {"RPN1": ModuleState.initial(sc.constants)}
    outputs: dict[str, StepOutputs] = {}
    records: dict[str, list[IterationRecord]] = {"RPN1": []}
    entries: list[LogEntry] = []
    grown: list[tuple[int, str, str]] = []
    events: dict[str, list[str]] = {"RPN1": ["boot"]}
    last_sent: dict[str, float] = {}
    gaps: dict[str, int] = {}
    missed: dict[str, int] = {}
    checksum = sc.genome.checksum()

    for k in range(sc.iterations):
        if k in sc.grow_at:
            free_R = {
                str(LeafPort(m, i + 1)): o.R_out[i]
                for m, o in outputs.items()
                for i in range(LEAVES_PER_MODULE)
                if st.child_at(LeafPort(m, i + 1)) is None
            }
            best = suggestion(free_R)
            if best is not None:
                new = f"RPN{len(st) + 1}"
                parent = LeafPort.parse(best.port)
                st.add_module(new, "L1" if parent.module == "RPN1" else "L2")
                st.attach(new, parent)
                boot[new] = f"{rng.getrandbits(32):08x}"
                state[new] = ModuleState.initial(sc.constants)
                records[new] = []
                events[new] = ["boot", "plug parent 1"]
                events.setdefault(parent.module, []).append(f"plug leaf {parent.leaf}")
                grown.append((k, new, best.port))
        lamp_left = k < sc.lamp_switch_at
        t_iter = sc.start + k * sc.period
        new_out: dict[str, StepOutputs] = {}
        for mi, spec in enumerate(st):
            m = spec.id
            R_in: list[float | None] = [None] * N_PARENT_PORTS
            for p, port in enumerate(spec.parents):
                prev = outputs.get(port.module)
                R_in[p] = prev.R_out[port.leaf - 1] if prev is not None else 0.0
            S_child: list[float | None] = []
            for leaf in range(1, LEAVES_PER_MODULE + 1):
                child = st.child_at(LeafPort(m, leaf))
                if child is None:
                    S_child.append(None)
                else:
                    # a child plugged in this iteration has sent nothing yet: the port still reads free
                    prev = outputs.get(child)
                    p = st.parent_port_of(child, LeafPort(m, leaf))
                    S_child.append(prev.S_out[p - 1] if prev is not None else None)
            light = [min(1.0, max(0.0, _light(i + 1, lamp_left, mi) + rng.gauss(0.0, 0.01))) for i in range(2)]
            tilt = [0.83 - 0.05 * (spec.level != "L0"), 0.83 - 0.05 * (spec.level != "L0")]
            state[m], out = step(sc.genome, sc.constants, state[m], StepInputs(R_in, S_child, tilt, light))
            new_out[m] = out
            rec = IterationRecord(
                module=m,
                boot_id=boot[m],
                iteration=len(records[m]),
                time=t_iter + 0.05 * mi,
                genome_checksum=checksum,
                R_in=R_in,
                R=out.R,
                generated=out.generated,
                S=list(out.S),
                V=list(out.V),
                R_out=list(out.R_out),
                S_m=out.S_m,
                S_out=list(out.S_out) + [None] * (N_PARENT_PORTS - len(out.S_out)),
                parent_connected=[r is not None for r in R_in],
                child_connected=[s is not None for s in S_child],
                light_raw=[[min(1.0, max(0.0, lv + rng.gauss(0.0, 0.02))) for _ in range(4)] for lv in light],
                light=light,
                accel=leaf_accel(spec.level, tilt[0]),
                tilt=tilt,
                events=events.pop(m, []),
            )
            records[m].append(rec)
            lost = sc.outage is not None and sc.outage[0] == m and sc.outage[1] <= k <= sc.outage[2]
            if lost:
                missed[m] = missed.get(m, 0) + 1
            else:
                gaps[m] = gaps.get(m, 0) + missed.pop(m, 0)
                last_sent[m] = rec.time + 0.02
        outputs = new_out
        # the station's snapshot of this period
        t_station = t_iter + 0.5 * sc.period
        for spec in st:
            m = spec.id
            sent = [r for r in records[m] if r.time + 0.02 <= last_sent.get(m, -1.0)]
            if not sent:
                continue
            seen = last_sent[m]
            entries.append(
                LogEntry(
                    station_time=t_station,
                    record=sent[-1],
                    parents=[str(p) for p in spec.parents],
                    status=ModuleStatus(
                        module=m,
                        last_seen=seen,
                        stale=t_station - seen > 2.5 * sc.period,
                        gaps=gaps.get(m, 0),
                        restarts=0,
                        boot_id=boot[m],
                    ),
                )
            )
    return SampleRun(entries, records, st, grown, sc)
