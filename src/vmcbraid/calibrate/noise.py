"""What a recording says about its noise and timing, from moments of what was logged.

None of these needs the room: each compares the recording with itself.

* **Waits** (:func:`wait_estimate`): the time between a module's consecutive iterations of one
  boot. The twin draws each wait uniformly from ``wait_min..wait_max``; the estimate is the
  uniform distribution's maximum-likelihood bounds (the extremes, widened by one spacing), and
  a Kolmogorov–Smirnov test says whether a uniform distribution describes the waits at all
  (on a Pi each iteration's own work adds to the wait); when it does not, the bounds are
  those of the uniform distribution with the waits' mean and standard deviation.
* **Links** (:func:`link_estimate`): what a parent port received (``R_in``) against what the
  leaf it is plugged into sent (``R_out`` of the parent's latest record at least one latency
  earlier), and what a leaf received (``S``) against what its child sent (``S_out``). The
  latency is the alignment that leaves the least spread; every received value sits on a
  lattice of the links' quantisation step; the noise is the standard deviation of the
  differences (without those beyond five robust deviations: a value caught in flight is not
  noise) less the quantisation's own share, ``step²/12``.
* **Sensors** (:func:`sensor_estimate`): the spread of each photoresistor's raw reading while
  nothing in the world changed (the same bins as the light fit) and of each accelerometer axis
  while the module's pose stood still (:func:`vmcbraid.calibrate.light.pose_stretches`: a
  change of light moves no accelerometer, so its stretches are longer), pooled; the ADC's own
  step (1/1023) is taken out the same way.

Each estimate says from how many values it came; one with too few is not identifiable and
the scenario keeps its own value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .recording import Recording

ADC_STEP = 1.0 / 1023.0
"""The MCP3008's step as an ADC fraction (10 bits)."""
MIN_VALUES = 30
"""Fewest values an estimate needs to be called identifiable."""
SETTLE_RECORDS = 5
"""Records after a plug left out of the link estimate (values still arriving)."""
QUANTISATION_STEPS = (0.1, 0.05, 0.025, 0.02, 0.01, 0.005, 0.0025, 0.002, 0.001, 0.0005, 0.00025, 0.0002, 0.0001)
"""The steps a link's quantisation is tested against, largest first (the largest on whose
lattice the received values lie wins)."""


@dataclass(frozen=True, slots=True)
class Estimate:
    """One estimated parameter.

    Attributes:
        name: the scenario key (``link.noise``).
        value: the estimate (None when not identifiable).
        uncertainty: one standard deviation of the estimate (None when not known).
        count: how many values it came from.
        identifiable: the recording fixes it.
        note: how it was estimated, or why it could not be.
    """

    name: str
    value: float | None
    uncertainty: float | None
    count: int
    identifiable: bool
    note: str


def wait_estimate(rec: Recording) -> tuple[Estimate, Estimate]:
    """``constants.wait_min`` and ``constants.wait_max`` from the iterations' spacing."""
    # scipy (the calibrate extra) only for a fit
    from scipy.special import kolmogorov

    gap_ends = {(g.module, g.end) for g in rec.gaps}
    parts = []
    for m, tr in rec.modules.items():
        for boot in tr.boots:
            t = tr.t[boot.first : boot.last + 1]
            d = np.diff(t)
            keep = np.array([(m, float(x)) not in gap_ends for x in t[1:]], dtype=bool)
            parts.append(d[keep])
    d = np.concatenate(parts) if parts else np.zeros(0)
    n = len(d)
    if n < MIN_VALUES:
        note = f"only {n} waits in the run (need {MIN_VALUES})"
        return (Estimate("constants.wait_min", None, None, n, False, note),) * 2
    lo, hi = float(d.min()), float(d.max())
    spacing = (hi - lo) / (n - 1)
    a, b = max(0.0, lo - spacing), hi + spacing
    # Kolmogorov–Smirnov against the uniform distribution on [a, b] (the asymptotic p-value)
    x = np.sort(np.clip((d - a) / max(b - a, 1e-12), 0.0, 1.0))
    k = np.arange(1, n + 1)
    ks_d = float(max(np.max(k / n - x), np.max(x - (k - 1) / n)))
    pvalue = float(kolmogorov(math.sqrt(n) * ks_d))
    if pvalue >= 0.01:
        note = f"uniform (Kolmogorov–Smirnov p = {pvalue:.2g}), bounds from the extremes of {n} waits"
        unc = spacing
    else:
        mean, sd = float(d.mean()), float(d.std(ddof=1))
        a, b = max(0.0, mean - math.sqrt(3.0) * sd), mean + math.sqrt(3.0) * sd
        note = (
            f"not uniform (Kolmogorov–Smirnov p = {pvalue:.2g}); the uniform bounds with the mean "
            f"{mean:.3f} s and standard deviation {sd:.3f} s of {n} waits"
        )
        unc = math.sqrt(3.0) * sd / math.sqrt(n)
    return (
        Estimate("constants.wait_min", a, unc, n, True, note),
        Estimate("constants.wait_max", b, unc, n, True, note),
    )


def mean_wait(rec: Recording) -> float:
    """The mean time between consecutive iterations (seconds; 1 when the run has too few)."""
    d = np.concatenate([tr.intervals() for tr in rec.modules.values()])
    return float(d.mean()) if len(d) else 1.0


def link_pairs(rec: Recording, latency: float) -> tuple[np.ndarray, np.ndarray]:
    """``(received, sent)`` over every plugged stretch, both directions (R down to the child,
    S up to the parent); the first :data:`SETTLE_RECORDS` records after a plug left out."""
    received: list[np.ndarray] = []
    sent: list[np.ndarray] = []
    for plug in rec.plugs:
        child = rec.modules[plug.module]
        pm, _, leaf_s = plug.leaf.rpartition("-")
        parent = rec.modules[pm]
        leaf = int(leaf_s) - 1
        p = plug.parent_port - 1
        # the child's records of this stretch: R_in received against the parent's R_out sent
        c = np.flatnonzero((child.t >= plug.start) & (child.t <= plug.end))[SETTLE_RECORDS:]
        j = np.searchsorted(parent.t, child.t[c] - latency, side="right") - 1
        ok = (j >= 0) & parent.child_connected[np.maximum(j, 0), leaf]
        received.append(child.R_in[c[ok], p])
        sent.append(parent.R_out[j[ok], leaf])
        # the parent's records of this stretch: S received at the leaf against the child's S_out sent
        q = np.flatnonzero((parent.t >= plug.start) & (parent.t <= plug.end) & parent.child_connected[:, leaf])
        q = q[SETTLE_RECORDS:]
        k = np.searchsorted(child.t, parent.t[q] - latency, side="right") - 1
        ok = (k >= 0) & child.parent_connected[np.maximum(k, 0), p]
        received.append(parent.S[q[ok], leaf])
        sent.append(child.S_out[k[ok], p])
    if not received:
        return np.zeros(0), np.zeros(0)
    r, s = np.concatenate(received), np.concatenate(sent)
    ok = np.isfinite(r) & np.isfinite(s)
    return r[ok], s[ok]


def quantisation_of(values: np.ndarray) -> float:
    """The largest of :data:`QUANTISATION_STEPS` on whose lattice 99 % of ``values`` lie (0: none)."""
    v = values[(values > 0.0) & (values < 1.0)]
    if len(v) < MIN_VALUES:
        return 0.0
    for q in QUANTISATION_STEPS:
        off = np.abs(v / q - np.round(v / q))
        if np.mean(off < 1e-6) >= 0.99:
            return q
    return 0.0


LATENCIES = np.round(np.arange(0.0, 0.5001, 0.01), 3)
"""The link latencies (seconds) tried when aligning what was sent with what was received."""


def _trimmed_std(e: np.ndarray) -> float:
    """The standard deviation of ``e`` without the values further than 5 robust deviations
    from the median (a value caught in flight is not noise)."""
    med = float(np.median(e))
    s0 = 1.4826 * float(np.median(np.abs(e - med)))
    keep = np.abs(e - med) <= 5.0 * max(s0, 1e-12)
    return float(np.std(e[keep], ddof=1)) if keep.sum() > 1 else 0.0


def link_estimate(rec: Recording, latency: float) -> tuple[Estimate, Estimate, Estimate]:
    """``link.noise``, ``link.quantisation`` and ``link.latency`` from what the links carried
    (``latency``: the scenario's, kept when the recording cannot tell it)."""
    received, sent = link_pairs(rec, latency)
    n = len(received)
    if n < MIN_VALUES:
        note = f"only {n} values crossed a link (need {MIN_VALUES}): a run of one module has no links"
        return (
            Estimate("link.noise", None, None, n, False, note),
            Estimate("link.quantisation", None, None, n, False, note),
            Estimate("link.latency", None, None, n, False, note),
        )
    # the latency: what was sent arrives that much later; the wrong one pairs a received value
    # with a value sent before or after it, which shows as spread wherever the values move
    spreads = []
    for lat in LATENCIES:
        r, s_ = link_pairs(rec, float(lat))
        spreads.append(float(np.std(r - s_)) if len(r) > 1 else math.inf)
    best = int(np.argmin(spreads))
    lat_est = float(LATENCIES[best])
    contrast = min(spreads[0], spreads[-1]) / spreads[best] if spreads[best] > 0 else 1.0
    if contrast >= 1.05:
        lat_estimate = Estimate(
            "link.latency",
            lat_est,
            0.01,
            n,
            True,
            f"the alignment of sent and received values that leaves the least spread (of {len(LATENCIES)} tried, 0..0.5 s)",
        )
        received, sent = link_pairs(rec, lat_est)
    else:
        lat_estimate = Estimate(
            "link.latency",
            None,
            None,
            n,
            False,
            "the values hardly move between iterations, so no alignment fits better than another",
        )
    q = quantisation_of(received)
    inner = (sent > 0.02) & (sent < 0.98)  # away from the clamp at 0 and 1
    e = (received - sent)[inner]
    spread = _trimmed_std(e)
    var = spread * spread - q * q / 12.0
    noise = math.sqrt(var) if var > 0.0 else 0.0
    unc = spread / math.sqrt(2.0 * max(len(e) - 1, 1))
    q_note = f"the received values lie on a lattice of {q:g}" if q else "the received values lie on no lattice"
    return (
        Estimate(
            "link.noise",
            noise,
            unc,
            len(e),
            True,
            f"spread of {len(e)} received-minus-sent values (beyond 5 robust deviations left out), less the quantisation's share",
        ),
        Estimate("link.quantisation", q, 0.0, n, True, q_note + f" ({n} values)"),
        lat_estimate,
    )


def pooled_std(groups: Sequence[np.ndarray], step: float = 0.0) -> tuple[float, float, int]:
    """The pooled within-group standard deviation of ``groups`` (each a 1-D array of readings),
    less a quantisation ``step``'s share; its uncertainty; the degrees of freedom."""
    ss = 0.0
    dof = 0
    for g in groups:
        if len(g) > 1:
            ss += float(np.sum((g - g.mean()) ** 2))
            dof += len(g) - 1
    if dof == 0:
        return 0.0, math.inf, 0
    var = ss / dof - step * step / 12.0
    sd = math.sqrt(var) if var > 0.0 else 0.0
    return sd, sd / math.sqrt(2.0 * dof), dof


def sensor_estimate(
    light_groups: Sequence[np.ndarray], accel_groups: Sequence[np.ndarray]
) -> tuple[Estimate, Estimate]:
    """``sensors.light_noise`` and ``sensors.accel_noise`` from readings grouped by a
    photoresistor (or accelerometer axis) and a stretch of constant world."""
    out = []
    for name, groups, step, what in (
        ("sensors.light_noise", light_groups, ADC_STEP, "raw photoresistor readings"),
        ("sensors.accel_noise", accel_groups, 0.0, "accelerometer readings per axis"),
    ):
        sd, unc, dof = pooled_std(groups, step)
        ok = dof >= MIN_VALUES
        note = f"pooled spread of {what} while the world stood still ({dof} degrees of freedom)"
        out.append(Estimate(name, sd if ok else None, unc if ok else None, dof, ok, note if ok else "too few readings"))
    return out[0], out[1]
