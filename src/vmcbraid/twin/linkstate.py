"""The VMC's steady state on a tree as the twin's links let the modules see it.

In the asynchronous twin every value a module reads from a neighbour has passed a link:
Gaussian noise (``link.noise``) is added, the reading is rounded to ``link.quantisation`` and
clamped to [0, 1] (:class:`vmcbraid.twin.links.FastLink`). For the paper's genome the
success signals (≈ σ·0.6 at a tip) are far above that noise and the noise-free steady state
predicts what the modules do. A genome whose tips produce very little success is another
matter: its signals drown in the link noise, and the clamp at 0 biases every reading
upwards — the parent's vessel towards a child then holds E[reading^β], not S^β.

:func:`link_steady_state` computes, on a tree, the stationary *expected* values under that
link model, in one pass from the tips to the roots and one back:

* success: a free leaf produces ``tip_success`` (the model's equation); a module sends
  ``S_m = transfer_factor · Σ_i S_i`` where an occupied leaf contributes the expected reading
  of its child's ``S_m``;
* vessels: ``V_i = S_i^β`` at a free leaf, ``E[reading(S_child)^β]`` at an occupied one (the
  vessel update ``V ← V + α(S^β − V)`` is linear in ``S^β``, so this is its stationary mean);
* resource: a root generates R₀, a module splits its R by ``V_i / Σ V`` (equally when 0),
  and a child receives the expected reading of its share.

With ``noise = 0`` and ``quantisation = 0`` every reading is the value itself and this is the
exact noise-free steady state (tested against :func:`vmcbraid.model.steady_state`). The expectations
are sums over the quantised readings' probabilities (no sampling; :func:`link_state`
interpolates them in a table made once per β, within 10⁻⁵), so the result is deterministic.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

from ..model import Genome, RunConstants, Structure
from ..model.tree import TreePlan
from ..model.vmc import resource_split, tip_success, transfer_factor, vessel_target, vessel_update


class Normals(Protocol):
    """Where snapshots draw their noise: a numpy ``Generator`` or a :class:`~vmcbraid.twin.tape.NormalTape`."""

    def standard_normal(self, size: tuple[int, ...]) -> np.ndarray:
        """Standard normal numbers of shape ``size``."""
        ...


_PHI_X = np.linspace(-9.0, 9.0, 18001)
_PHI = 0.5 * (1.0 + np.array([math.erf(x / math.sqrt(2.0)) for x in _PHI_X]))
_GH_Z, _GH_W = np.polynomial.hermite_e.hermegauss(40)
_GH_W = _GH_W / _GH_W.sum()


def _cdf(x: np.ndarray) -> np.ndarray:
    return np.interp(x, _PHI_X, _PHI, left=0.0, right=1.0)


def expected_reading(
    x: np.ndarray, noise: float, quantisation: float, f: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """``E[f(reading)]`` of a link carrying ``x`` (each clamped to [0, 1] as a transmitter
    does): reading = clamp(round((x + noise·Z) / q)·q, 0, 1), Z standard normal. ``f``
    defaults to the identity."""
    return expected_readings(x, noise, quantisation, [f or (lambda v: v)])[0]


def expected_readings(
    x: np.ndarray, noise: float, quantisation: float, fs: list[Callable[[np.ndarray], np.ndarray]]
) -> list[np.ndarray]:
    """:func:`expected_reading` for several functions of the same readings at once."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    q = quantisation
    if noise <= 0.0:
        r = np.clip(np.round(x / q) * q, 0.0, 1.0) if q > 0.0 else x
        return [f(r) for f in fs]
    if q <= 0.0:
        r = np.clip(x[..., None] + noise * _GH_Z, 0.0, 1.0)
        return [(f(r) * _GH_W).sum(axis=-1) for f in fs]
    m = math.ceil(7.0 * noise / q) + 1
    k = np.round(x / q)[..., None] + np.arange(-m - 1, m + 1)
    edges = _cdf(((k + 0.5) * q - x[..., None]) / noise)
    p = np.diff(edges, axis=-1)
    total = p.sum(axis=-1, keepdims=True)
    p = p / np.where(total > 0.0, total, 1.0)
    r = np.clip(k[..., 1:] * q, 0.0, 1.0)
    return [(f(r) * p).sum(axis=-1) for f in fs]


@dataclass(slots=True)
class LinkState:
    """The expected steady state on a forest under the link model, and snapshots around it.

    Attributes:
        ports: the free leaves (``RPN2-1``), in module order.
        R: expected R at each free leaf.
        samples: ``(samples, ports)`` snapshots of the free leaves' R as the modules' latest
            records would show them (empty when none were asked for): every link reading
            drawn afresh around the steady state, each vessel ``(1 − α)·E[V] + α·reading^β``
            (a vessel mostly holds its latest reading), success summed up and resource split
            down with those readings.
    """

    ports: list[str]
    R: np.ndarray
    samples: np.ndarray

    def free_leaf_R(self) -> dict[str, float]:
        return dict(zip(self.ports, self.R.tolist()))


def link_steady_state(
    structure: Structure, genome: Genome, constants: RunConstants, noise: float, quantisation: float
) -> dict[str, float] | None:
    """Expected R at every free leaf at steady state under the link model (module docstring);
    None when the structure is not a forest (a module with several parents)."""
    st = link_state(structure, genome, constants, noise, quantisation)
    return None if st is None else st.free_leaf_R()


@lru_cache(maxsize=8)
def _reading_grid(noise: float, quantisation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid of :func:`_reading_table` (the same for every β): ``x``, ``u``, and per grid
    point the readings ``r`` it may give with their weights ``w`` (the sums of
    :func:`expected_readings` are ``(f(r) · w).sum(-1)``), read-only."""
    u = np.linspace(math.log(noise), math.log(1.0 + noise), 1201)
    x = np.unique(np.clip(np.concatenate([np.exp(u) - noise, np.linspace(1.0 - 12.0 * noise, 1.0, 193)]), 0.0, 1.0))
    q = quantisation
    if q <= 0.0:
        r = np.clip(x[..., None] + noise * _GH_Z, 0.0, 1.0)
        w = _GH_W
    else:  # expected_readings' own sums, kept for every β
        m = math.ceil(7.0 * noise / q) + 1
        k = np.round(x / q)[..., None] + np.arange(-m - 1, m + 1)
        edges = _cdf(((k + 0.5) * q - x[..., None]) / noise)
        w = np.diff(edges, axis=-1)
        total = w.sum(axis=-1, keepdims=True)
        w = w / np.where(total > 0.0, total, 1.0)
        r = np.clip(k[..., 1:] * q, 0.0, 1.0)
    out = (x, np.log(x + noise), r, w)
    for a in out:
        a.flags.writeable = False
    return out


@lru_cache(maxsize=256)
def _reading_table(
    noise: float, quantisation: float, beta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``E[reading]`` and ``log E[reading^β]`` on a grid of carried values ``x``, for
    interpolation: the grid is uniform in ``u = log(x + noise)`` (fine where the clamp at 0
    bends the readings, logarithmic above) plus fine points within 12 noise widths of 1.
    Returns ``x``, ``u``, the means and the logarithms of the vessels. The grid and the
    readings' probabilities are computed once per noise and quantisation (a population's
    genomes differ in β: each new β costs only its powers)."""
    x, u, r, w = _reading_grid(noise, quantisation)
    mean, vessel = ((r * w).sum(axis=-1), (vessel_target(beta, r) * w).sum(axis=-1))
    return x, u, mean, np.log(np.maximum(vessel, 1e-300))


def link_state(
    structure: Structure,
    genome: Genome,
    constants: RunConstants,
    noise: float,
    quantisation: float,
    samples: int = 0,
    rng: np.random.Generator | None = None,
) -> LinkState | None:
    """The expected steady state (and ``samples`` snapshots, drawn from ``rng``) of a forest
    under the link model; None when a module has several parents.

    With noise the expected readings are interpolated in a table computed once per noise,
    quantisation and β (relative error below 10⁻⁵, ``tests/test_grow.py``); without noise
    they are exact."""
    forest = TreePlan.of(structure)
    if forest is None:
        return None
    mods = list(structure)
    sensors = np.array([(*m.tilt, *m.light) for m in mods], dtype=float).reshape(len(mods), 4)
    return forest_link_state(
        forest, sensors[:, :2], sensors[:, 2:], genome, constants, noise, quantisation, samples, rng
    )


try:  # the ufunc behind np.clip, without its Python wrapper
    from numpy._core.umath import clip as _clip  # type: ignore[attr-defined]  # numpy's stubs omit the ufunc
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip  # type: ignore[no-redef]  # the same ufunc, by its 1.x path


@lru_cache(maxsize=64)
def _reading_lists(noise: float, quantisation: float, beta: float) -> tuple[list[float], ...]:
    """:func:`_reading_table` as lists, for the expected state's scalar pass."""
    return tuple(t.tolist() for t in _reading_table(noise, quantisation, beta))


def _interp1(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp`` of one number (the same arithmetic, so the same result)."""
    j = bisect_right(xp, x) - 1
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1:
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j]) + fp[j]


def _over_the_wire(x: np.ndarray, noise: np.ndarray, q: float) -> None:
    """In place: values already clipped to [0, 1] as a receiver reads them — the link's noise
    added, rounded to the step ``q`` (none when 0), clipped to [0, 1] again."""
    x += noise
    if q > 0.0:
        x /= q
        np.rint(x, out=x)
        x *= q
    _clip(x, 0.0, 1.0, out=x)


def forest_link_state(
    forest: TreePlan,
    tilt: np.ndarray,
    light: np.ndarray,
    genome: Genome,
    constants: RunConstants,
    noise: float,
    quantisation: float,
    samples: int = 0,
    rng: Normals | None = None,
    sensor_noise: tuple[float, float] = (0.0, 0.0),
) -> LinkState:
    """:func:`link_state` on a forest's :class:`~vmcbraid.model.tree.TreePlan` (made with the
    modules' ids: :meth:`~vmcbraid.model.tree.TreePlan.of`) with each module's ``tilt`` and ``light``
    ``(n, 2)`` in the structure's order (the fast path of the growth evaluator).
    ``sensor_noise``: the standard deviations of a leaf's λ and φ as its sensors read them
    (:func:`vmcbraid.twin.sensors.leaf_noise`); each snapshot draws them afresh too, and a
    free leaf's vessel then mostly holds its latest success.

    The expected state is one pass over the modules in plain Python (a plant's modules are
    few, and numpy's cost per call would be most of the time); the snapshots are one pass
    per level of the tree over arrays of all snapshots."""
    n = len(forest.order)
    tilt = _clip(tilt, 0.0, 1.0)
    light = _clip(light, 0.0, 1.0)
    g = genome
    order = forest.perm

    def ordered(x: np.ndarray) -> np.ndarray:  # rows in the forest's order
        return x if forest.identity else x[order]

    tip = ordered(tip_success(g, constants.sigma, tilt, light)).reshape(2 * n)  # per flat leaf
    vtip = vessel_target(g.beta, tip)
    factor = ordered(transfer_factor(g, (tilt[:, 0] + tilt[:, 1]) / 2.0, (light[:, 0] + light[:, 1]) / 2.0))
    R_list, V0 = _expected_state(
        forest, tip.tolist(), vtip.tolist(), factor.tolist(), g.beta, constants, noise, quantisation
    )
    R = np.array(R_list)
    M = samples if noise > 0.0 or quantisation > 0.0 else 0
    if not M:
        return LinkState(list(forest.ports), R, np.zeros((0, len(R))))
    # --- the snapshots
    assert rng is not None
    # the reading of each module's S by its parent, and of its R from its parent (drawn in the
    # structure's order, used in the forest's)
    z_s = ordered(rng.standard_normal((n, M)) * noise)
    z_r = ordered(rng.standard_normal((n, M)) * noise)
    held = np.array(V0)[:, None]  # the expected vessels; one update towards the latest reading
    sl, st = sensor_noise
    if sl > 0.0 or st > 0.0:  # what each leaf's sensors read in this snapshot
        light_s = _clip(ordered(light)[:, :, None] + rng.standard_normal((n, 2, M)) * sl, 0.0, 1.0)
        tilt_s = _clip(ordered(tilt)[:, :, None] + rng.standard_normal((n, 2, M)) * st, 0.0, 1.0)
        S_in = tip_success(g, constants.sigma, tilt_s, light_s).reshape(2 * n, M)
        V = vessel_update(g, held, S_in)
        factor = transfer_factor(g, (tilt_s[:, 0] + tilt_s[:, 1]) / 2.0, (light_s[:, 0] + light_s[:, 1]) / 2.0)
    else:
        S_in = np.repeat(tip[:, None], M, axis=1)
        V = np.repeat(vtip[:, None], M, axis=1)
        factor = factor[:, None]
    snaps = _snapshot_pass(forest, g, float(constants.R0), quantisation, z_s, z_r, held, S_in, V, factor)
    return LinkState(list(forest.ports), R, snaps)


def _expected_state(
    forest: TreePlan,
    S0: list[float],
    V0: list[float],
    fac: list[float],
    beta: float,
    constants: RunConstants,
    noise: float,
    q: float,
) -> tuple[list[float], list[float]]:
    """The expected state, tips to roots, then roots to tips, from each flat leaf's tip
    production ``S0`` and vessel ``V0`` and each module's transfer factor (the forest's order;
    ``S0`` and ``V0`` are overwritten at the occupied leaves). Returns R at the free leaves
    and the expected vessels."""
    n = len(fac)
    sink = 2 * n  # the parent slot of a root
    child = forest.child
    Sm = [0.0] * n
    if noise > 0.0:
        xs, us, mean_t, log_vessel_t = _reading_lists(noise, q, beta)
    for i in range(n - 1, -1, -1):
        for f in (2 * i, 2 * i + 1):
            c = child[f]
            if c >= 0:
                x = Sm[c]
                x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
                if noise > 0.0:
                    S0[f] = _interp1(x, xs, mean_t)
                    V0[f] = math.exp(_interp1(math.log(x + noise), us, log_vessel_t))
                else:
                    m = x if q <= 0.0 else min(1.0, max(0.0, round(x / q) * q))
                    S0[f] = m
                    V0[f] = vessel_target(beta, m)
        Sm[i] = fac[i] * (S0[2 * i] + S0[2 * i + 1])
    R0 = float(constants.R0)
    out0 = [0.0] * (2 * n)
    for i, pl in enumerate(forest.slot.tolist()):
        if pl == sink:
            r = R0
        else:
            x = out0[pl]
            x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
            if noise > 0.0:
                r = _interp1(x, xs, mean_t)
            else:
                r = x if q <= 0.0 else min(1.0, max(0.0, round(x / q) * q))
        out0[2 * i], out0[2 * i + 1] = resource_split(r, V0[2 * i], V0[2 * i + 1])
    return [out0[f] for f in forest.free_leaves.tolist()], V0


def _interp_many(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """:func:`_interp1` of every number of ``x`` (elementwise, the same arithmetic: the same results)."""
    last = len(xp) - 1
    j = np.searchsorted(xp, x, side="right") - 1
    jj = _clip(j, 0, last - 1)
    x0, f0 = xp[jj], fp[jj]
    out = (fp[jj + 1] - f0) / (xp[jj + 1] - x0) * (x - x0) + f0
    out = np.where(x0 == x, f0, out)
    out = np.where(j < 0, fp[0], out)
    return np.where(j >= last, fp[last], out)


def _expected_states(
    forest: TreePlan,
    S0: np.ndarray,
    V0: np.ndarray,
    fac: np.ndarray,
    beta: float,
    constants: RunConstants,
    noise: float,
    q: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_expected_state` of ``T`` moments at once: ``S0`` and ``V0`` ``(2n, T)`` (overwritten
    at the occupied leaves), ``fac`` ``(n, T)``; a pass over the modules with every moment's
    numbers side by side, each the same as the scalar pass gives (the same arithmetic; the
    logarithms, exponentials and powers of single numbers by ``math`` and Python, as there).
    Returns R at the free leaves ``(free leaves, T)`` and the expected vessels ``(2n, T)``."""
    n = len(fac)
    sink = 2 * n
    child = forest.child
    Sm = np.empty_like(fac)
    if noise > 0.0:
        xs, us, mean_t, log_vessel_t = _reading_table(noise, q, beta)
    for i in range(n - 1, -1, -1):
        for f in (2 * i, 2 * i + 1):
            c = child[f]
            if c >= 0:
                x = _clip(Sm[c], 0.0, 1.0)
                if noise > 0.0:
                    S0[f] = _interp_many(x, xs, mean_t)
                    logs = np.array([math.log(v + noise) for v in x.tolist()])
                    V0[f] = [math.exp(v) for v in _interp_many(logs, us, log_vessel_t).tolist()]
                else:
                    m = x if q <= 0.0 else _clip(np.rint(x / q) * q, 0.0, 1.0)
                    S0[f] = m
                    V0[f] = [vessel_target(beta, v) for v in m.tolist()]
        Sm[i] = fac[i] * (S0[2 * i] + S0[2 * i + 1])
    R0 = float(constants.R0)
    out0 = np.empty_like(S0)
    for i, pl in enumerate(forest.slot.tolist()):
        if pl == sink:
            r = np.full(S0.shape[1], R0)
        else:
            x = _clip(out0[pl], 0.0, 1.0)
            if noise > 0.0:
                r = _interp_many(x, xs, mean_t)
            else:
                r = x if q <= 0.0 else _clip(np.rint(x / q) * q, 0.0, 1.0)
        resource_split(r, V0[2 * i], V0[2 * i + 1], out1=out0[2 * i], out2=out0[2 * i + 1])
    return out0[forest.free_leaves], V0


def _snapshot_pass(
    forest: TreePlan,
    g: Genome | Sequence[Genome],
    R0: float,
    q: float,
    z_s: np.ndarray,
    z_r: np.ndarray,
    held: np.ndarray,
    S_in: np.ndarray,
    V: np.ndarray,
    factor: np.ndarray,
) -> np.ndarray:
    """The snapshots' R at the free leaves, ``(C, free leaves)``, from per flat leaf the
    expected vessels ``held`` and the tips' success ``S_in`` and vessels ``V`` of each
    snapshot ``(2n, C)`` (``S_in`` is overwritten at the occupied leaves), each module's
    transfer factor ``(n, C)`` (or ``(n, 1)``) and the links' noise of each reading of S and R ``(n, C)``.
    ``g``: the genome, or one genome per block of ``C / len(g)`` columns (several genomes' snapshots at once)."""
    n = len(forest.order)
    C = S_in.shape[1]
    S_m = np.empty((n, C))
    bounds, occupied = forest.bounds, forest.occupied
    for d in range(len(bounds) - 1, -1, -1):  # tips to roots
        lo, hi = bounds[d]
        if d + 1 < len(bounds):
            occ = occupied[d]
            clo, chi = bounds[d + 1]
            in_place = type(occ) is slice  # a chain's level: the readings go straight into S_in
            r = S_in[occ] if in_place else np.empty((chi - clo, C))
            _clip(S_m[clo:chi], 0.0, 1.0, out=r)
            _over_the_wire(r, z_s[clo:chi], q)
            if not in_place:
                S_in[occ] = r
        s = S_m[lo:hi]
        np.add(S_in[2 * lo : 2 * hi : 2], S_in[2 * lo + 1 : 2 * hi : 2], out=s)
        s *= factor[lo:hi]
    occ = forest.occupied_all  # the vessels towards the children hold their readings
    if len(occ):
        if isinstance(g, Genome):
            V[occ] = vessel_update(g, held[occ], S_in[occ])
        else:  # each genome's own α and β on its columns
            h, s_occ = held[occ], S_in[occ]
            m = C // len(g)
            V_occ = np.empty_like(s_occ)
            for k, gk in enumerate(g):
                cols = slice(k * m, (k + 1) * m)
                V_occ[:, cols] = vessel_update(gk, h[:, cols], s_occ[:, cols])
            V[occ] = V_occ
    R_out = np.empty((2 * n, C))
    for d, (lo, hi) in enumerate(bounds):  # roots to tips
        if d == 0:
            Rl = np.full((hi - lo, C), R0)
        else:
            Rl = _clip(R_out[occupied[d - 1]], 0.0, 1.0)  # the parents' leaves of this level, in order
            _over_the_wire(Rl, z_r[lo:hi], q)
        a, b = slice(2 * lo, 2 * hi, 2), slice(2 * lo + 1, 2 * hi, 2)
        resource_split(Rl, V[a], V[b], out1=R_out[a], out2=R_out[b])
    return R_out[forest.free_leaves].T.copy()


def normals_per_state(n: int, samples: int, sensor_noise: tuple[float, float]) -> int:
    """How many standard normals :func:`forest_link_state` draws for ``n`` modules and
    ``samples`` snapshots (with ``sensor_noise`` the sensors' too)."""
    return (6 if sensor_noise[0] > 0.0 or sensor_noise[1] > 0.0 else 2) * n * samples


def forest_link_states(
    forest: TreePlan,
    tilt: np.ndarray,
    light: np.ndarray,
    genomes: Sequence[Genome],
    constants: RunConstants,
    noise: float,
    quantisation: float,
    samples: int,
    normals: np.ndarray | None,
    sensor_noise: tuple[float, float] = (0.0, 0.0),
) -> list[LinkState]:
    """:func:`forest_link_state` for several genomes on the same structure in the same light
    whose snapshots draw the same numbers — growths of a population in one room that braided
    alike, each drawing from the same stream at the same point (common random numbers):
    ``normals`` the ``k = normals_per_state(...)`` numbers each would draw, in its order
    (None: no snapshots). The snapshots of all genomes are one pass over arrays of all of
    them. Returns each genome's :class:`LinkState`, the same as its own call gives."""
    n = len(forest.order)
    G = len(genomes)
    tilt = _clip(tilt, 0.0, 1.0)
    light = _clip(light, 0.0, 1.0)
    order = forest.perm

    def ordered(x: np.ndarray) -> np.ndarray:  # rows in the forest's order
        return x if forest.identity else x[order]

    ports = list(forest.ports)
    tilt_m, light_m = (tilt[:, 0] + tilt[:, 1]) / 2.0, (light[:, 0] + light[:, 1]) / 2.0
    tips, vtips, factors, Rs, V0s = [], [], [], [], []
    for g in genomes:
        tip = ordered(tip_success(g, constants.sigma, tilt, light)).reshape(2 * n)
        vtip = vessel_target(g.beta, tip)
        factor = ordered(transfer_factor(g, tilt_m, light_m))
        R_list, V0 = _expected_state(
            forest, tip.tolist(), vtip.tolist(), factor.tolist(), g.beta, constants, noise, quantisation
        )
        tips.append(tip)
        vtips.append(vtip)
        factors.append(factor)
        Rs.append(np.array(R_list))
        V0s.append(V0)
    M = samples if noise > 0.0 or quantisation > 0.0 else 0
    if not M or normals is None:
        return [LinkState(ports, R, np.zeros((0, len(R)))) for R in Rs]
    C = G * M
    nm = n * M

    def every(x: np.ndarray) -> np.ndarray:  # the same numbers for every genome: (..., M) -> (..., G·M)
        return np.tile(x, (1,) * (x.ndim - 1) + (G,))

    z_s = every(ordered(normals[:nm].reshape(n, M) * noise))
    z_r = every(ordered(normals[nm : 2 * nm].reshape(n, M) * noise))
    held = np.repeat(np.array(V0s).T, M, axis=1)  # each genome's expected vessels, per snapshot
    sl, st = sensor_noise
    if sl > 0.0 or st > 0.0:  # what each leaf's sensors read in this snapshot (the same for every genome)
        light_s = every(_clip(ordered(light)[:, :, None] + normals[2 * nm : 4 * nm].reshape(n, 2, M) * sl, 0.0, 1.0))
        tilt_s = every(_clip(ordered(tilt)[:, :, None] + normals[4 * nm : 6 * nm].reshape(n, 2, M) * st, 0.0, 1.0))
        cols = _Columns(genomes, M)
        S_in = tip_success(cols, constants.sigma, tilt_s, light_s).reshape(2 * n, C)  # type: ignore[arg-type]  # per column
        V = np.empty_like(S_in)
        for k, g in enumerate(genomes):
            c = slice(k * M, (k + 1) * M)
            V[:, c] = vessel_update(g, held[:, c], S_in[:, c])
        factor = transfer_factor(
            cols,  # type: ignore[arg-type]  # the genomes' parameters per column, as a genome's are read
            (tilt_s[:, 0] + tilt_s[:, 1]) / 2.0,
            (light_s[:, 0] + light_s[:, 1]) / 2.0,
        )
    else:
        S_in = np.repeat(np.array(tips).T, M, axis=1)
        V = np.repeat(np.array(vtips).T, M, axis=1)
        factor = np.repeat(np.array(factors).T, M, axis=1)
    snaps = _snapshot_pass(forest, genomes, float(constants.R0), quantisation, z_s, z_r, held, S_in, V, factor)
    return [LinkState(ports, R, snaps[k * M : (k + 1) * M]) for k, R in enumerate(Rs)]


class _Columns:
    """The genomes' parameters per column of snapshots (``M`` columns per genome), where the
    equations take a genome: each column computes with its own genome's numbers."""

    def __init__(self, genomes: Sequence[Genome], M: int) -> None:
        for key in ("omega_c", "omega_phi", "omega_lambda", "rho_c", "rho_phi", "rho_lambda"):
            setattr(self, key, np.repeat(np.array([getattr(g, key) for g in genomes], dtype=float), M))


def forest_link_block(
    forest: TreePlan,
    tilt: np.ndarray,
    lights: np.ndarray,
    genome: Genome,
    constants: RunConstants,
    noise: float,
    quantisation: float,
    samples: int,
    normals: np.ndarray | None,
    sensor_noise: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forest_link_state` for ``T`` moments of the same structure whose light alone
    differs (the sun moving on): ``lights`` ``(T, n, 2)``, ``tilt`` ``(n, 2)``; ``normals``
    ``(T, k)`` the ``k = normals_per_state(...)`` numbers each of them would draw, in the
    order it draws them (None: no snapshots). Returns the expected R at the free leaves
    ``(T, free leaves)`` and the snapshots ``(T · samples, free leaves)`` (moment after
    moment), the same as ``T`` calls of :func:`forest_link_state` give."""
    n = len(forest.order)
    T = len(lights)
    tilt = _clip(tilt, 0.0, 1.0)
    lights = _clip(lights, 0.0, 1.0)
    g = genome
    order = forest.perm
    ident = forest.identity
    if not ident:
        tilt, lights = tilt[order], lights[:, order]  # rows in the forest's order
    tip = tip_success(g, constants.sigma, tilt[None], lights).reshape(T, 2 * n)
    vtip = vessel_target(g.beta, tip)
    factor = transfer_factor(g, ((tilt[:, 0] + tilt[:, 1]) / 2.0)[None], (lights[..., 0] + lights[..., 1]) / 2.0)
    R_free, V0_leaves = _expected_states(
        forest, tip.T.copy(), vtip.T.copy(), factor.T.copy(), g.beta, constants, noise, quantisation
    )
    R, V0s = R_free.T, V0_leaves.T
    M = samples if noise > 0.0 or quantisation > 0.0 else 0
    if not M or normals is None:
        return R, np.zeros((0, R.shape[1]))
    C = T * M
    nm = n * M

    def links(z: np.ndarray) -> np.ndarray:  # (T, n·M) drawn in the structure's order -> (n, C) in the forest's
        z = z.reshape(T, n, M)
        if not ident:
            z = z[:, order]
        return np.multiply(z.transpose(1, 0, 2), noise, out=np.empty((n, T, M))).reshape(n, C)

    z_s, z_r = links(normals[:, :nm]), links(normals[:, nm : 2 * nm])
    held = np.repeat(V0s.T, M, axis=1)  # the expected vessels of each moment, per snapshot
    sl, st = sensor_noise
    if sl > 0.0 or st > 0.0:

        def sensors(x: np.ndarray, z: np.ndarray, sd: float) -> np.ndarray:  # (n, 2, C)
            z = (z * sd).reshape(T, n, 2, M).transpose(1, 2, 0, 3)  # scaled where the numbers lie
            out = np.add(x[..., None], z, out=np.empty((n, 2, T, M)))
            return _clip(out, 0.0, 1.0, out=out).reshape(n, 2, C)

        light_s = sensors(lights.transpose(1, 2, 0), normals[:, 2 * nm : 4 * nm], sl)
        tilt_s = sensors(np.broadcast_to(tilt[:, :, None], (n, 2, T)), normals[:, 4 * nm : 6 * nm], st)
        S_in = tip_success(g, constants.sigma, tilt_s, light_s).reshape(2 * n, C)
        V = vessel_update(g, held, S_in)
        fac_s = transfer_factor(g, (tilt_s[:, 0] + tilt_s[:, 1]) / 2.0, (light_s[:, 0] + light_s[:, 1]) / 2.0)
    else:
        S_in = np.repeat(tip.T, M, axis=1)
        V = np.repeat(vtip.T, M, axis=1)
        fac_s = np.repeat(factor.T, M, axis=1)
    return R, _snapshot_pass(forest, g, float(constants.R0), quantisation, z_s, z_r, held, S_in, V, fac_s)
