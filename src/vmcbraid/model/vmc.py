"""The VMC equations (docs/model.md) and the per-module step.

The equation functions accept floats or numpy arrays alike, so the per-module
:func:`step` (called by the Pi runtime and the twin) and the vectorised reference solver
compute with the very same formulas.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from .genome import Genome, RunConstants
from .structure import LEAVES_PER_MODULE, MAX_PARENTS

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]
    """An array of values (resource, success, vessels, sensors: 0..1 or so), one per module or port."""

    _clip: Callable[[Array, float, float], Array]
else:
    # numpy and its clip ufunc, bound by _numpy_for on the first array: a module's own step computes
    # on floats, so a Raspberry Pi module's runtime starts without loading numpy
    np = _clip = None

X = TypeVar("X", float, "Array")
"""A value or an array of values: every equation computes on either."""


def _numpy_for(x: object) -> bool:
    """False when ``x`` is a Python number and numpy is not bound here (then it is no array);
    otherwise True, with numpy (and its clip) bound, for the ``isinstance(x, np.ndarray)`` that
    follows. A value other than a number can be an array only once numpy is loaded."""
    global np, _clip
    if np is None:
        if isinstance(x, (float, int)):
            return False
        # numpy, loaded already by whoever made x (nothing here loads it for the floats of a module's step)
        import numpy

        try:  # the ufunc behind np.clip, without its Python wrapper (the growth evaluator clamps small arrays often)
            from numpy._core.umath import clip  # type: ignore[attr-defined]  # numpy's stubs omit it
        except ImportError:  # numpy 1.x
            from numpy.core.umath import clip  # type: ignore[no-redef]  # the same ufunc, where 1.x kept it
        np, _clip = numpy, clip
    return True


def clamp01(x: X) -> X:
    """Clamp to [0, 1] (floats stay floats, arrays stay arrays)."""
    if isinstance(x, (float, int)):
        return min(max(x, 0.0), 1.0)
    _numpy_for(x)  # an array (or a numpy number): numpy's clip
    return _clip(x, 0.0, 1.0)


def tip_success(genome: Genome, sigma: float, tilt: X, light: X) -> X:
    """Success produced by a growing tip: ``σ · clamp(ω_c + ω_φ·φ + ω_λ·λ, 0, 1)``."""
    return sigma * clamp01(genome.omega_c + genome.omega_phi * tilt + genome.omega_lambda * light)


def transfer_factor(genome: Genome, tilt_m: X, light_m: X) -> X:
    """Factor on the summed success of a module: ``clamp(ρ_c + ρ_φ·φ_m + ρ_λ·λ_m, 0, 1)``."""
    return clamp01(genome.rho_c + genome.rho_phi * tilt_m + genome.rho_lambda * light_m)


def vessel_target(beta: float, success: X, out: Array | None = None) -> X:
    """The vessel a success holds at steady state: ``S^β`` (the fixed point of :func:`vessel_update`).

    With ``out`` (arrays only; ignored for a float), the result is written there.
    """
    if out is not None and _numpy_for(success) and isinstance(success, np.ndarray):
        if beta == 2.0:
            return np.multiply(success, success, out=out)
        return np.power(success, beta, out=out)
    if beta == 2.0:
        return success * success
    if isinstance(success, float):
        return float(success**beta)  # S >= 0: a real power
    return success**beta  # not np.power: numpy's ** takes sqrt for 0.5, square for 2 (other last bits)


def vessel_update(genome: Genome, vessel: X, success: X, out: Array | None = None) -> X:
    """One vessel adaptation: ``V ← V + α·(S^β − V)``.

    With ``out`` (arrays only; ignored for a float), the result is written there without temporaries.
    """
    if out is not None and _numpy_for(vessel) and isinstance(vessel, np.ndarray):
        vessel_target(genome.beta, success, out=out)
        out -= vessel
        out *= genome.alpha
        out += vessel
        return out
    return vessel + genome.alpha * (vessel_target(genome.beta, success) - vessel)


def resource_split(R: X, V1: X, V2: X, out1: Array | None = None, out2: Array | None = None) -> tuple[X, X]:
    """Resource a module sends on its two leaf ports: ``R_{m→i} = R_m · V_i / (V_1 + V_2)``,
    ``R_m / 2`` each when ``V_1 + V_2 = 0``.

    Floats or arrays of one shape (``R`` broadcast against the vessels); with ``out1`` and
    ``out2`` (arrays only) the two results are written there.
    """
    if not (_numpy_for(V1) and isinstance(V1, np.ndarray)):
        total = V1 + V2
        if total > 0.0:
            return R * V1 / total, R * V2 / total
        half = R / LEAVES_PER_MODULE
        return half, half
    total = np.add(V1, V2)
    zero = total <= 0.0
    empty = bool(zero.any())
    if empty:
        total[zero] = 1.0
    a = np.multiply(R, V1, out=out1)
    a /= total
    b = np.multiply(R, V2, out=out2)
    b /= total
    if empty:
        half = np.broadcast_to(np.divide(R, LEAVES_PER_MODULE), total.shape)[zero]
        a[zero] = half
        b[zero] = half
    return a, b


def success_split(S_m: X, R_p: X, R_m: X, parents: X | int) -> X:
    """Success a module sends to one parent: ``S_{m→p} = S_m · R_{p→m} / R_m``, or ``S_m``
    split equally over its ``parents`` connected parents when ``R_m = 0``.

    Floats or arrays of one shape (elementwise).
    """
    if not (_numpy_for(R_m) and isinstance(R_m, np.ndarray)):
        if R_m > 0.0:
            return S_m * R_p / R_m
        return S_m / parents
    pos = R_m > 0.0
    out = np.multiply(S_m, R_p)
    if pos.all():
        out /= R_m
        return out
    np.divide(out, R_m, out=out, where=pos)
    eq = np.broadcast_to(np.divide(S_m, parents), out.shape)
    out[~pos] = eq[~pos]
    return out


@dataclass(frozen=True, slots=True)
class ModuleState:
    """What a module carries from one iteration to the next: V per leaf port."""

    V: tuple[float, float]

    @classmethod
    def initial(cls, constants: RunConstants) -> ModuleState:
        """The state a module starts with: ``V0`` on both leaf ports."""
        return cls((constants.V0, constants.V0))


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
    S1, S2 = (
        float(tip_success(genome, constants.sigma, tilt[i], light[i])) if s is None else float(s)
        for i, s in enumerate(inputs.S_child)
    )
    S = (S1, S2)

    # 3. vessels
    V = (float(vessel_update(genome, state.V[0], S1)), float(vessel_update(genome, state.V[1], S2)))

    # 4. R out
    R_out = resource_split(R_m, V[0], V[1])

    # 5. S out
    tilt_m = sum(tilt) / LEAVES_PER_MODULE
    light_m = sum(light) / LEAVES_PER_MODULE
    S_m = float(transfer_factor(genome, tilt_m, light_m)) * sum(S)
    S_out = tuple(None if r is None else success_split(S_m, r, R_m, len(connected)) for r in inputs.R_in)

    return ModuleState(V), StepOutputs(
        R=R_m,
        generated=generated,
        S=S,
        V=V,
        R_out=R_out,
        S_m=S_m,
        S_out=S_out,
        tilt_m=tilt_m,
        light_m=light_m,
    )
