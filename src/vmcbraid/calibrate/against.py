"""``vmcbraid evolve check DIR --against RUN``: the evolved genome's predicted growth against the recorded one.

An evolution run predicts how a plant grows with its best genome in its room (the config's
scenario, possibly one fitted to the plant's logs by ``twin fit``). Once the lab has grown
the plant with that genome, the recording says how it grew. The prediction is the twin's own
growth — every module's node code, auto-grow to the config's budget, the scenario's events —
and the fast evaluator's decisions beside it; the gap between the prediction and the
recording is the reality gap of :mod:`vmcbraid.calibrate.gap`, the one definition.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Any

from ..evolve.config import EvolveConfig
from ..model import ConfigError, Genome
from ..twin.grow import autogrow_settings, grow
from .gap import RealityGap, reality_gap, view_of_recording, view_of_reenactment
from .recording import Recording, load_recording
from .replay import reenact


@dataclass(slots=True)
class Against:
    """The recorded growth against the predicted one.

    Attributes:
        recording: the recorded run.
        gap: recording (A) against the twin's prediction (B).
        fast_ports: the fast evaluator's decisions (leaf ports, in order).
        recorded_ports: the recording's growths (leaf ports, in order).
        same_from_start: how many of the recorded decisions, from the first, the fast evaluator made.
        seed: the twin's seed.
    """

    recording: Recording
    gap: RealityGap
    fast_ports: list[str]
    recorded_ports: list[str]
    same_from_start: int
    seed: int

    def to_json(self) -> dict[str, Any]:
        return {
            "recording": self.recording.source,
            "seed": self.seed,
            "recorded_decisions": self.recorded_ports,
            "fast_evaluator_decisions": self.fast_ports,
            "same_decisions_from_start": self.same_from_start,
            "gap": self.gap.to_json(),
        }


def check_against(
    cfg: EvolveConfig,
    genome: Genome,
    run: str | os.PathLike[str],
    connectivity: str | os.PathLike[str] | None = None,
    seed: int | None = None,
) -> Against:
    """Grow ``genome`` in ``cfg``'s room (the twin, auto-grow to the budget) and compare it with
    the recording ``run`` by the reality gap.

    Raises:
        ConfigError: the recording is bad (located), or was grown with another genome.
    """
    rec = load_recording(run, connectivity)
    if rec.genome_checksum != genome.checksum():
        first = next(iter(rec.modules.values()))
        raise ConfigError(
            f"the run was grown with the genome of checksum {rec.genome_checksum}, the evolved genome's is "
            f"{genome.checksum()}: compare a run grown with the evolved genome",
            source=first.source,
            line=first.lines[0],
            key="genome_checksum",
        )
    seed = cfg.scenario.seed if seed is None else seed
    sc = replace(
        cfg.scenario,
        genome=genome,
        seed=seed,
        wiring="fast",
        autogrow=autogrow_settings(cfg.scenario, cfg.budget),
    )
    if not cfg.events:
        sc = replace(sc, events=())
    predicted = reenact(sc)
    recorded = view_of_recording(rec, str(run))
    gap = reality_gap(recorded, view_of_reenactment(predicted, f"the twin with the evolved genome (seed {seed})"))
    fast = grow(cfg.scenario, genome, max_modules=cfg.budget, events=cfg.events).ports
    ports = [p for _, _, p in recorded.growths]
    same = 0
    for a, b in zip(ports, fast):
        if a != b:
            break
        same += 1
    return Against(rec, gap, fast, ports, same, seed)
