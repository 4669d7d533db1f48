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
exact noise-free steady state (tested against :func:`vmcbraid.model.solve`). The expectations
are exact sums over the quantised readings' probabilities (no sampling), so the result is
deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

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


def sample_reading(x: np.ndarray, noise: float, quantisation: float, rng: np.random.Generator) -> np.ndarray:
    """One random reading of a link carrying each ``x``, as :class:`~vmcbraid.twin.links.FastLink` reads it."""
    v = np.clip(x, 0.0, 1.0)
    if noise > 0.0:
        v = v + rng.normal(0.0, noise, np.shape(v))
    if quantisation > 0.0:
        v = np.round(v / quantisation) * quantisation
    return np.clip(v, 0.0, 1.0)


@dataclass(slots=True)
class LinkState:
    """The expected steady state on a forest under the link model, and what one needs to
    draw snapshots around it (:meth:`snapshots`)."""

    ids: list[str]
    free: list[tuple[int, int]]
    levels: list[np.ndarray]
    parent: np.ndarray
    pleaf: np.ndarray
    child: np.ndarray
    tip: np.ndarray
    factor: np.ndarray
    S_m: np.ndarray
    V: np.ndarray
    R_out: np.ndarray
    genome: Genome
    R0: float
    noise: float
    quantisation: float

    def free_leaf_R(self) -> dict[str, float]:
        return {f"{self.ids[i]}-{leaf + 1}": float(self.R_out[i, leaf]) for i, leaf in self.free}

    def snapshots(self, samples: int, rng: np.random.Generator) -> tuple[list[str], np.ndarray]:
        """``samples`` snapshots of the free leaves' R as the modules' latest records would
        show them: every link reading drawn afresh around the steady state, each vessel
        ``(1 − α)·E[V] + α·reading^β`` (a vessel mostly holds its latest reading), success
        summed up and resource split down with those readings. Returns the free ports and
        an array ``(samples, ports)``."""
        g = self.genome
        n, M = len(self.ids), samples
        a, beta = g.alpha, g.beta
        S_in = np.repeat(self.tip[:, :, None], M, axis=2)
        V = np.repeat(self.V[:, :, None], M, axis=2)
        S_m = np.zeros((n, M))
        nz, q = self.noise, self.quantisation
        for lv in reversed(self.levels):
            ch = self.child[lv]
            occ = ch >= 0
            if occ.any():
                rows, leaves = np.nonzero(occ)
                r = sample_reading(S_m[ch[rows, leaves]], nz, q, rng)
                S_in[lv[rows], leaves] = r
                V[lv[rows], leaves] = (1.0 - a) * self.V[lv[rows], leaves][:, None] + a * (r * r if beta == 2.0 else r**beta)
            S_m[lv] = self.factor[lv][:, None] * (S_in[lv, 0] + S_in[lv, 1])
        R = np.zeros((n, M))
        R_out = np.zeros((n, 2, M))
        for lv in self.levels:
            roots = lv[self.parent[lv] < 0]
            R[roots] = self.R0
            kids = lv[self.parent[lv] >= 0]
            if kids.size:
                R[kids] = sample_reading(R_out[self.parent[kids], self.pleaf[kids]], nz, q, rng)
            total = V[lv].sum(axis=1)
            safe = np.where(total > 0.0, total, 1.0)
            R_out[lv] = np.where((total > 0.0)[:, None, :], V[lv] * (R[lv] / safe)[:, None, :], (R[lv] / 2.0)[:, None, :])
        ports = [f"{self.ids[i]}-{leaf + 1}" for i, leaf in self.free]
        rows = np.array([i for i, _ in self.free], dtype=int)
        cols = np.array([leaf for _, leaf in self.free], dtype=int)
        return ports, R_out[rows, cols].T


def link_steady_state(structure: Structure, genome: Genome, constants: RunConstants, noise: float,
                      quantisation: float) -> dict[str, float] | None:
    """Expected R at every free leaf at steady state under the link model (module docstring);
    None when the structure is not a forest (a module with several parents)."""
    st = link_state(structure, genome, constants, noise, quantisation)
    return None if st is None else st.free_leaf_R()


def link_state(structure: Structure, genome: Genome, constants: RunConstants, noise: float,
               quantisation: float) -> LinkState | None:
    """The :class:`LinkState` of a forest (None: a module has several parents)."""
    mods = list(structure)
    if any(len(m.parents) > 1 for m in mods):
        return None
    ids = [m.id for m in mods]
    index = {m: i for i, m in enumerate(ids)}
    n = len(ids)
    order = structure.topological_order()
    depth = np.zeros(n, dtype=int)
    parent = np.full(n, -1)
    pleaf = np.zeros(n, dtype=int)
    child = np.full((n, 2), -1)
    for mid in order:
        i = index[mid]
        spec = structure.module(mid)
        if spec.parents:
            p = index[spec.parents[0].module]
            parent[i], pleaf[i] = p, spec.parents[0].leaf - 1
            child[p, pleaf[i]] = i
            depth[i] = depth[p] + 1
    tilt = np.clip(np.array([m.tilt for m in mods], dtype=float).reshape(n, 2), 0.0, 1.0)
    light = np.clip(np.array([m.light for m in mods], dtype=float).reshape(n, 2), 0.0, 1.0)
    beta = genome.beta
    tip = tip_success(genome, constants.sigma, tilt, light)
    S_in = tip.copy()
    V = S_in**beta
    factor = transfer_factor(genome, tilt.mean(axis=1), light.mean(axis=1))
    S_m = np.zeros(n)
    levels = [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1 if n else 0)]
    power = (lambda r: r * r) if beta == 2.0 else (lambda r: r**beta)
    for lv in reversed(levels):  # tips to roots
        ch = child[lv]
        occ = ch >= 0
        if occ.any():
            rows, leaves = np.nonzero(occ)
            mean, vessel = expected_readings(S_m[ch[rows, leaves]], noise, quantisation, [lambda r: r, power])
            S_in[lv[rows], leaves] = mean
            V[lv[rows], leaves] = vessel
        S_m[lv] = factor[lv] * (S_in[lv, 0] + S_in[lv, 1])
    R = np.zeros(n)
    R_out = np.zeros((n, 2))
    for lv in levels:  # roots to tips
        roots = lv[parent[lv] < 0]
        R[roots] = constants.R0
        kids = lv[parent[lv] >= 0]
        if kids.size:
            R[kids] = expected_reading(R_out[parent[kids], pleaf[kids]], noise, quantisation)
        total = V[lv].sum(axis=1)
        safe = np.where(total > 0.0, total, 1.0)
        R_out[lv] = np.where((total > 0.0)[:, None], V[lv] * (R[lv] / safe)[:, None], (R[lv] / 2.0)[:, None])
    free = [(i, leaf) for i in range(n) for leaf in (0, 1) if child[i, leaf] < 0]
    return LinkState(ids, free, levels, parent, pleaf, child, tip, factor, S_m, V, R_out, genome, constants.R0,
                     noise, quantisation)
