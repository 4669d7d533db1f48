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
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..model import Genome, RunConstants, Structure
from ..model.vmc import tip_success, transfer_factor

_PHI_X = np.linspace(-9.0, 9.0, 18001)
_PHI = 0.5 * (1.0 + np.array([math.erf(x / math.sqrt(2.0)) for x in _PHI_X]))
_GH_Z, _GH_W = np.polynomial.hermite_e.hermegauss(40)
_GH_W = _GH_W / _GH_W.sum()


def _cdf(x: np.ndarray) -> np.ndarray:
    return np.interp(x, _PHI_X, _PHI, left=0.0, right=1.0)


def expected_reading(x: np.ndarray, noise: float, quantisation: float,
                     f: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """``E[f(reading)]`` of a link carrying ``x`` (each clamped to [0, 1] as a transmitter
    does): reading = clamp(round((x + noise·Z) / q)·q, 0, 1), Z standard normal. ``f``
    defaults to the identity."""
    return expected_readings(x, noise, quantisation, [f or (lambda v: v)])[0]


def expected_readings(x: np.ndarray, noise: float, quantisation: float,
                      fs: list[Callable[[np.ndarray], np.ndarray]]) -> list[np.ndarray]:
    """:func:`expected_reading` for several functions of the same readings at once."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    q = quantisation
    if noise <= 0.0:
        r = np.clip(np.round(x / q) * q, 0.0, 1.0) if q > 0.0 else x
        return [f(r) for f in fs]
    if q <= 0.0:
        r = np.clip(x[..., None] + noise * _GH_Z, 0.0, 1.0)
        return [(f(r) * _GH_W).sum(axis=-1) for f in fs]
    m = int(math.ceil(7.0 * noise / q)) + 1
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


def link_steady_state(structure: Structure, genome: Genome, constants: RunConstants, noise: float,
                      quantisation: float) -> dict[str, float] | None:
    """Expected R at every free leaf at steady state under the link model (module docstring);
    None when the structure is not a forest (a module with several parents)."""
    st = link_state(structure, genome, constants, noise, quantisation)
    return None if st is None else st.free_leaf_R()


@lru_cache(maxsize=16)
def _reading_table(noise: float, quantisation: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``E[reading]`` and ``log E[reading^β]`` on a grid of carried values ``x``, for
    interpolation: the grid is uniform in ``u = log(x + noise)`` (fine where the clamp at 0
    bends the readings, logarithmic above) plus fine points within 12 noise widths of 1.
    Returns ``x``, ``u``, the means and the logarithms of the vessels."""
    u = np.linspace(math.log(noise), math.log(1.0 + noise), 1201)
    x = np.unique(np.clip(np.concatenate([np.exp(u) - noise, np.linspace(1.0 - 12.0 * noise, 1.0, 193)]), 0.0, 1.0))
    power = (lambda r: r * r) if beta == 2.0 else (lambda r: r**beta)
    mean, vessel = expected_readings(x, noise, quantisation, [lambda r: r, power])
    return x, np.log(x + noise), mean, np.log(np.maximum(vessel, 1e-300))


def link_state(structure: Structure, genome: Genome, constants: RunConstants, noise: float, quantisation: float,
               samples: int = 0, rng: np.random.Generator | None = None) -> LinkState | None:
    """The expected steady state (and ``samples`` snapshots, drawn from ``rng``) of a forest
    under the link model; None when a module has several parents.

    With noise the expected readings are interpolated in a table computed once per noise,
    quantisation and β (relative error below 10⁻⁵, ``tests/test_grow.py``); without noise
    they are exact."""
    mods = list(structure)
    if any(len(m.parents) > 1 for m in mods):
        return None
    n = len(mods)
    index = {m.id: i for i, m in enumerate(mods)}
    parent = np.full(n, -1)
    pleaf = np.zeros(n, dtype=int)
    child = np.full((n, 2), -1)
    depth = np.zeros(n, dtype=int)
    for mid in structure.topological_order():
        spec = structure.module(mid)
        if spec.parents:
            i, p = index[mid], index[spec.parents[0].module]
            parent[i], pleaf[i] = p, spec.parents[0].leaf - 1
            child[p, pleaf[i]] = i
            depth[i] = depth[p] + 1
    sensors = np.array([(*m.tilt, *m.light) for m in mods], dtype=float).reshape(n, 4)
    tilt = np.clip(sensors[:, :2], 0.0, 1.0)
    light = np.clip(sensors[:, 2:], 0.0, 1.0)
    g = genome
    beta, a = g.beta, g.alpha
    power = (lambda r: r * r) if beta == 2.0 else (lambda r: r**beta)
    tip = tip_success(g, constants.sigma, tilt, light)
    factor = transfer_factor(g, tilt.mean(axis=1), light.mean(axis=1))
    M = samples if noise > 0.0 or quantisation > 0.0 else 0
    C = 1 + M  # column 0: the expected state; 1..M: snapshots
    S_in = np.repeat(tip[:, :, None], C, axis=2)
    V = power(S_in)
    S_m = np.zeros((n, C))
    if noise > 0.0:
        xs, us, mean_t, log_vessel_t = _reading_table(noise, quantisation, beta)

        def expect(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x = np.clip(x, 0.0, 1.0)
            return np.interp(x, xs, mean_t), np.exp(np.interp(np.log(x + noise), us, log_vessel_t))
    else:
        def expect(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            m = expected_readings(x, 0.0, quantisation, [lambda r: r])[0]
            return m, power(m)
    if M:
        assert rng is not None
        z_s = rng.standard_normal((n, M)) * noise  # the reading of each module's S by its parent
        z_r = rng.standard_normal((n, M)) * noise  # the reading of each module's R from its parent

        def sample(x: np.ndarray, z: np.ndarray) -> np.ndarray:
            v = np.clip(x, 0.0, 1.0) + z
            if quantisation > 0.0:
                v = np.round(v / quantisation) * quantisation
            return np.clip(v, 0.0, 1.0)
    levels = [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1 if n else 0)]
    for lv in reversed(levels):  # tips to roots
        ch = child[lv]
        rows, leaves = np.nonzero(ch >= 0)
        if rows.size:
            at, kid = lv[rows], ch[rows, leaves]
            mean, vessel = expect(S_m[kid, 0])
            S_in[at, leaves, 0] = mean
            V[at, leaves, 0] = vessel
            if M:
                r = sample(S_m[kid, 1:], z_s[kid])
                S_in[at, leaves, 1:] = r
                V[at, leaves, 1:] = (1.0 - a) * vessel[:, None] + a * power(r)
        S_m[lv] = factor[lv][:, None] * (S_in[lv, 0] + S_in[lv, 1])
    R = np.zeros((n, C))
    R_out = np.zeros((n, 2, C))
    for lv in levels:  # roots to tips
        has = parent[lv] >= 0
        R[lv[~has]] = constants.R0
        kids = lv[has]
        if kids.size:
            sent = R_out[parent[kids], pleaf[kids]]
            R[kids, 0] = expect(sent[:, 0])[0]
            if M:
                R[kids, 1:] = sample(sent[:, 1:], z_r[kids])
        total = V[lv].sum(axis=1)
        safe = np.where(total > 0.0, total, 1.0)
        R_out[lv] = np.where((total > 0.0)[:, None, :], V[lv] * (R[lv] / safe)[:, None, :], (R[lv] / 2.0)[:, None, :])
    fi, fl = np.nonzero(child < 0)
    ports = [f"{mods[i].id}-{leaf + 1}" for i, leaf in zip(fi.tolist(), fl.tolist())]
    out = R_out[fi, fl]
    return LinkState(ports, out[:, 0].copy(), out[:, 1:].T.copy())
