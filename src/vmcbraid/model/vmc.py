"""The VMC equations (docs/model.md) and the per-module step.

The equation functions accept floats or numpy arrays alike, so the per-module
:func:`step` (called by the Pi runtime and the twin) and the vectorised reference solver
compute with the very same formulas.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, MAX_PARENTS

try:  # the ufunc behind np.clip, without its Python wrapper (the growth evaluator clamps small arrays often)
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip  # type: ignore[no-redef]

X = TypeVar("X", float, np.ndarray)


def clamp01(x: X) -> X:
    """Clamp to [0, 1] (floats stay floats, arrays stay arrays)."""
    if isinstance(x, np.ndarray):
        return _clip(x, 0.0, 1.0)
    return min(max(x, 0.0), 1.0)


def tip_success(genome: Genome, sigma: float, tilt: X, light: X) -> X:
    """Success produced by a growing tip: ``σ · clamp(ω_c + ω_φ·φ + ω_λ·λ, 0, 1)``."""
    return sigma * clamp01(genome.omega_c + genome.omega_phi * tilt + genome.omega_lambda * light)


def transfer_factor(genome: Genome, tilt_m: X, light_m: X) -> X:
    """Factor on the summed success of a module: ``clamp(ρ_c + ρ_φ·φ_m + ρ_λ·λ_m, 0, 1)``."""
    return clamp01(genome.rho_c + genome.rho_phi * tilt_m + genome.rho_lambda * light_m)


def vessel_update(genome: Genome, vessel: X, success: X, out: np.ndarray | None = None) -> X:
    """One vessel adaptation: ``V ← V + α·(S^β − V)``.

    With ``out`` (arrays only), the result is written there without temporaries.
    """
    if out is not None:
        if genome.beta == 2.0:
            np.multiply(success, success, out=out)
        else:
            np.power(success, genome.beta, out=out)
        out -= vessel
        out *= genome.alpha
        out += vessel
        return out
    if genome.beta == 2.0:
        target = success * success
    else:
        target = success**genome.beta
    return vessel + genome.alpha * (target - vessel)


@dataclass(frozen=True, slots=True)
class ModuleState:
    """What a module carries from one iteration to the next: V per leaf port."""

    V: tuple[float, float]

    @classmethod
    def initial(cls, constants: RunConstants) -> ModuleState:
        return cls((constants.V0,) * LEAVES_PER_MODULE)


@dataclass(frozen=True, slots=True)
class StepInputs:
    """Everything a module reads in one iteration.

    Attributes:
        R_in: resource received on each parent port (1..3), ``None`` when not connected.
        S_child: success received from the child on each leaf port, ``None`` when the
            port is free (a growing tip).
        tilt, light: φ and λ of each leaf (0..1); clamped into [0, 1].
    """

    R_in: Sequence[float | None]
    S_child: Sequence[float | None]
    tilt: Sequence[float]
    light: Sequence[float]


@dataclass(frozen=True, slots=True)
class StepOutputs:
    """Everything a module computes in one iteration.

    Attributes:
        R: resource of the module, ``R_m`` (generated ``R0`` when no parent is connected).
        generated: True when ``R`` was generated because no parent was connected.
        S: success used at each leaf port (from the child, or produced by the tip).
        V: the new vessels.
        R_out: resource sent on each leaf port (the tip's share when free).
        S_m: the module's success.
        S_out: success sent on each parent port, ``None`` where not connected.
        tilt_m, light_m: the module's mean sensors.
    """

    R: float
    generated: bool
    S: tuple[float, float]
    V: tuple[float, float]
    R_out: tuple[float, float]
    S_m: float
    S_out: tuple[float | None, ...]
    tilt_m: float
    light_m: float


def step(
    genome: Genome, constants: RunConstants, state: ModuleState, inputs: StepInputs
) -> tuple[ModuleState, StepOutputs]:
    """One VMC iteration of one module, in the paper's order (docs/model.md).

    1. R in, 2. S in, 3. vessels, 4. R out, 5. S out. Pure: no I/O, no clock.
    """
    if len(inputs.R_in) > MAX_PARENTS:
        raise ValueError(f"at most {MAX_PARENTS} parent ports, got {len(inputs.R_in)}")
    if (
        len(inputs.S_child) != LEAVES_PER_MODULE
        or len(inputs.tilt) != LEAVES_PER_MODULE
        or len(inputs.light) != LEAVES_PER_MODULE
    ):
        raise ValueError(f"S_child, tilt and light need one value per leaf port ({LEAVES_PER_MODULE})")
    tilt = [clamp01(float(x)) for x in inputs.tilt]
    light = [clamp01(float(x)) for x in inputs.light]

    # 1. R in
    connected = [r for r in inputs.R_in if r is not None]
    generated = not connected
    R_m = constants.R0 if generated else float(sum(connected))

    # 2. S in
    S = tuple(
        float(tip_success(genome, constants.sigma, tilt[i], light[i])) if s is None else float(s)
        for i, s in enumerate(inputs.S_child)
    )

    # 3. vessels
    V = tuple(float(vessel_update(genome, state.V[i], S[i])) for i in range(LEAVES_PER_MODULE))

    # 4. R out
    total_V = sum(V)
    if total_V > 0.0:
        R_out = tuple(R_m * v / total_V for v in V)
    else:
        R_out = (R_m / LEAVES_PER_MODULE,) * LEAVES_PER_MODULE

    # 5. S out
    tilt_m = sum(tilt) / LEAVES_PER_MODULE
    light_m = sum(light) / LEAVES_PER_MODULE
    S_m = float(transfer_factor(genome, tilt_m, light_m)) * sum(S)
    if R_m > 0.0:
        S_out = tuple(None if r is None else S_m * r / R_m for r in inputs.R_in)
    else:
        S_out = tuple(None if r is None else S_m / len(connected) for r in inputs.R_in)

    return ModuleState(V), StepOutputs(
        R=R_m,
        generated=generated,
        S=S,  # type: ignore[arg-type]
        V=V,  # type: ignore[arg-type]
        R_out=R_out,  # type: ignore[arg-type]
        S_m=S_m,
        S_out=S_out,
        tilt_m=tilt_m,
        light_m=light_m,
    )
