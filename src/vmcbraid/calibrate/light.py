"""The room fitted to the photoresistors' raw readings (scipy's least squares).

While the world stands still (an epoch of the story, :func:`vmcbraid.calibrate.replay.story_epochs`)
each photoresistor reads one level plus noise, so the recording reduces to one mean raw
reading per photoresistor and epoch (and how many readings it is the mean of). The twin's own
:class:`~vmcbraid.twin.world.World` predicts each level from the modules' poses (the story's,
from their accelerometers): the level is linear in the room light and in each lamp's
intensity, ``level = ambient·a + Σ intensity_j·l_j(position, direction, beam)`` (``a`` and
``l_j`` are what the world gives with that one source at unit strength, shading and
self-shading included), and the raw reading is
``dark + offset + gain·min(level, 1)·(bright − dark)`` with the node's own calibration
(:attr:`~vmcbraid.calibrate.recording.ModuleTrack.calibration`). The parameters are each
lamp's position, aim (two angles), beam width and intensity, the room light, and each
photoresistor's gain and offset; the residual of an epoch's mean is weighted by the square
root of its count over the readings' noise, so the sum of squares is a χ².

**What the data cannot tell.** The overall scale of the gains against the light's strength
is never in the readings (all gains ×s with the light ÷s reads the same): when both are free,
the fit holds the median photoresistor at the calibration's gain (a constraint on the mean
log gain of the photoresistors that agree with the majority, found in a second pass). Beyond
that, a parameter is **identifiable** when its standard error from the readings' noise (from
the Jacobian at the solution, ``σ² (JᵀJ)⁻¹``) is at most its :data:`RESOLUTION`; the
uncertainty reported at the end is that error scaled by the square root of the reduced χ²
when the fit leaves more than noise. Parameters enter in :data:`STAGES` — the room, then the gains, then the
offsets — and after each fit the worst of those that are not identifiable (of the newest
stage first; of several, the one whose estimate is nearest the scenario's value in standard
errors, which the data least contradict) is set back to the scenario's value and the fit is
done again, until every free parameter is identifiable. (While stages are still to come, only parameters the data do not
fix at all — :data:`DEGENERATE` — are left out: a parameter loosely fixed while a later
stage's parameters are still at the scenario's values may be well fixed once they are free.) Finally an identifiable
parameter whose estimate is within :data:`SIGNIFICANT` standard errors of the scenario's
value is set back to it too (the data do not show a difference: noise is not fitted into a
parameter), and the rest is fitted once more.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..model.geometry import Placement
from ..twin.world import Environment, Lamp, World
from .noise import ADC_STEP
from .recording import Recording
from .replay import Epoch

SKIP_SECONDS = 3.0
"""Readings this close to the start or end of an epoch are left out (the story's event times
are estimates within a wait)."""
SIGNIFICANT = 3.0
"""An estimate within this many standard errors of the scenario's value keeps the scenario's value."""
RESOLUTION = {
    "position": 0.01,  # metres
    "aim": 1.0,  # degrees
    "beam_width": 1.0,  # degrees
    "intensity": 0.015,  # relative (log)
    "ambient": 0.015,  # relative (log)
    "gain": 0.015,  # relative (log)
    "offset": 0.002,  # ADC fraction
}
"""Per kind of parameter, the largest standard error (in its own unit) at which it is called
identifiable: 1 cm, 1°, 1.5 %, 2 ADC counts — a third of what the fit is meant to get right
(3 cm, 5 %). The fit works in these units."""
DEGENERATE = 100.0
"""A standard error above this many resolutions: the data do not fix the parameter at all (a
degeneracy with others), and it is left out before the next stage enters."""
KINDS = tuple(RESOLUTION)
STAGES = (
    frozenset({"ambient", "position", "aim", "beam_width", "intensity"}),
    frozenset({"gain"}),
    frozenset({"offset"}),
)
"""The order in which parameters enter the fit: the room, then each photoresistor's gain, then
its offset. When a later one makes the fit unable to tell a parameter, the later one is left out."""
FD_STEP = 0.5
"""Finite-difference step of the lamps' geometry, in resolution units (0.5 cm, 0.5°)."""


@dataclass(slots=True)
class Param:
    """One parameter of the light fit.

    Attributes:
        name: its scenario key (``environment.lamp[left].position[0]``,
            ``sensors.photoresistor.RPN1-2.gain[3]``).
        kind: one of :data:`RESOLUTION`'s keys.
        nominal: the scenario's value (in the fit's own coordinates: log for intensities,
            ambient and gains; degrees for the aim).
        value: the current estimate (same coordinates).
        target: what it belongs to: a lamp id, a photoresistor ``(module, leaf, k)``, or None.
        index: which coordinate (0..2 of a position, 0..1 of the aim), else 0.
        free: fitted now.
        identifiable, significant: after the fit.
        uncertainty: its standard error (own coordinates; None when not fitted).
        note: why it is what it is.
    """

    name: str
    kind: str
    nominal: float
    value: float
    target: str | tuple[str, int, int] | None = None
    index: int = 0
    free: bool = True
    identifiable: bool | None = None
    significant: bool | None = None
    uncertainty: float | None = None
    note: str = ""

    @property
    def resolution(self) -> float:
        """The smallest change of this parameter that matters (own coordinates)."""
        return RESOLUTION[self.kind]

    @property
    def sensor(self) -> tuple[str, int, int]:
        """The photoresistor ``(module, leaf, k)`` a gain or an offset belongs to."""
        if not isinstance(self.target, tuple):
            raise TypeError(f"{self.name} belongs to no photoresistor")
        return self.target

    def shown(self, x: float | None = None) -> float:
        """The value in the scenario's own units (``x`` in the fit's coordinates; default the estimate)."""
        v = self.value if x is None else x
        return math.exp(v) if self.kind in ("intensity", "ambient", "gain") else v


@dataclass(slots=True)
class SensorData:
    """The photoresistors' readings reduced to one mean per photoresistor and epoch.

    Attributes:
        sensors: ``(module, leaf 1..2, k 0..3)`` of each photoresistor, in order.
        epochs: the epochs used.
        mean, count: ``(E, P)`` mean raw reading and number of readings (0: none).
        dark, bright: ``(P,)`` the node's calibration of each.
        groups: the readings of each photoresistor and epoch (for the noise estimate).
        accel_groups: each accelerometer axis's readings per stretch of a still pose
            (:func:`pose_stretches`: a lamp, a shade or the room light moves no accelerometer).
    """

    sensors: list[tuple[str, int, int]]
    epochs: list[Epoch]
    mean: np.ndarray
    count: np.ndarray
    dark: np.ndarray
    bright: np.ndarray
    groups: list[np.ndarray] = field(default_factory=list)
    accel_groups: list[np.ndarray] = field(default_factory=list)


def _mount_chain(placements: dict[str, Placement], module: str) -> tuple[Placement, ...] | None:
    """``module``'s placement and those of the modules it is mounted on, down to the floor
    (None: not placed)."""
    chain: list[Placement] = []
    p = placements.get(module)
    while p is not None and len(chain) <= len(placements):
        chain.append(p)
        p = placements.get(p.mount[0]) if p.mount is not None else None
    return tuple(chain) if chain else None


def pose_stretches(epochs: Sequence[Epoch], module: str) -> list[tuple[float, float]]:
    """The stretches (start, end) of ``epochs`` during which ``module``'s accelerometers read
    one "up": consecutive epochs in which it and every module it is mounted on are placed
    alike, merged (an epoch ends at any change of the world; a lamp, a shade or the room light
    moves no accelerometer)."""
    out: list[tuple[float, float]] = []
    last = None
    for ep in epochs:
        chain = _mount_chain(ep.placements, module)
        if chain is not None and chain == last and out and out[-1][1] == ep.start:
            out[-1] = (out[-1][0], ep.end)
        elif chain is not None:
            out.append((ep.start, ep.end))
        last = chain
    return out


def _within(t: np.ndarray, start: float, end: float, gaps: Sequence[tuple[float, float]]) -> np.ndarray:
    """Which of the times ``t`` lie within ``start..end``, :data:`SKIP_SECONDS` from either end
    and outside the stated ``gaps``."""
    sel = (t > start + SKIP_SECONDS) & (t < end - SKIP_SECONDS)
    for a, b in gaps:
        sel &= ~((t >= a) & (t <= b))
    return sel


def sensor_data(rec: Recording, epochs: Sequence[Epoch], dark: float, bright: float) -> SensorData:
    """Reduce the recording's raw readings to epoch means (``dark``/``bright``: the calibration
    of a module whose log does not give its own)."""
    gap_spans: dict[str, list[tuple[float, float]]] = {}
    for g in rec.gaps:
        gap_spans.setdefault(g.module, []).append((g.start, g.end))
    sensors: list[tuple[str, int, int]] = []
    cal_d, cal_b = [], []
    for m, tr in rec.modules.items():
        for leaf in (1, 2):
            for k in range(4):
                sensors.append((m, leaf, k))
                if tr.calibration is not None:
                    cal_d.append(tr.calibration[leaf - 1, k, 0])
                    cal_b.append(tr.calibration[leaf - 1, k, 1])
                else:
                    cal_d.append(dark)
                    cal_b.append(bright)
    E, P = len(epochs), len(sensors)
    mean = np.zeros((E, P))
    count = np.zeros((E, P))
    groups: list[np.ndarray] = []
    accel_groups: list[np.ndarray] = []
    col = 0
    for m, tr in rec.modules.items():
        gaps = gap_spans.get(m, [])
        for start, end in pose_stretches(epochs, m):
            sel = _within(tr.t, start, end, gaps)
            for leaf in (1, 2):
                okt = sel & tr.tilt_ok[:, leaf - 1]
                if okt.sum() > 1:
                    for axis in range(3):
                        accel_groups.append(tr.accel[okt, leaf - 1, axis])
        for e, ep in enumerate(epochs):
            sel = _within(tr.t, ep.start, ep.end, gaps)
            if m not in ep.placements or not sel.any():
                continue
            for leaf in (1, 2):
                ok = sel & tr.light_ok[:, leaf - 1]
                if ok.sum():
                    vals = tr.raw[ok, leaf - 1, :]
                    for k in range(4):
                        v = vals[:, k]
                        c = col + (leaf - 1) * 4 + k
                        mean[e, c] = v.mean()
                        count[e, c] = len(v)
                        groups.append(v)
        col += 8
    return SensorData(sensors, list(epochs), mean, count, np.array(cal_d), np.array(cal_b), groups, accel_groups)


def _aim_angles(direction: Sequence[float]) -> tuple[float, float]:
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    return math.degrees(math.atan2(d[1], d[0])), math.degrees(math.asin(max(-1.0, min(1.0, d[2]))))


def _direction(az: float, el: float, length: float) -> tuple[float, float, float]:
    a, e = math.radians(az), math.radians(el)
    return (length * math.cos(e) * math.cos(a), length * math.cos(e) * math.sin(a), length * math.sin(e))


def light_params(env: Environment, rec: Recording, kinds: Sequence[str] = KINDS) -> list[Param]:
    """Every parameter of the light fit, at the scenario's values (those of ``kinds`` free)."""
    out: list[Param] = []
    want = set(kinds)
    out.append(
        Param("environment.ambient", "ambient", math.log(max(env.ambient, 1e-6)), 0.0, None, 0, "ambient" in want)
    )
    for lid, lamp in env.lamps.items():
        key = f"environment.lamp[{lid}]"
        for i in range(3):
            out.append(Param(f"{key}.position[{i}]", "position", lamp.position[i], 0.0, lid, i, "position" in want))
        az, el = _aim_angles(lamp.direction)
        out.append(Param(f"{key}.direction (azimuth)", "aim", az, 0.0, lid, 0, "aim" in want))
        out.append(Param(f"{key}.direction (elevation)", "aim", el, 0.0, lid, 1, "aim" in want))
        out.append(Param(f"{key}.beam_width", "beam_width", lamp.beam_width, 0.0, lid, 0, "beam_width" in want))
        out.append(
            Param(
                f"{key}.intensity", "intensity", math.log(max(lamp.intensity, 1e-6)), 0.0, lid, 0, "intensity" in want
            )
        )
    for m in rec.modules:
        for leaf in (1, 2):
            for k in range(4):
                port = f"{m}-{leaf}"
                out.append(
                    Param(f"sensors.photoresistor.{port}.gain[{k}]", "gain", 0.0, 0.0, (m, leaf, k), k, "gain" in want)
                )
                out.append(
                    Param(
                        f"sensors.photoresistor.{port}.offset[{k}]",
                        "offset",
                        0.0,
                        0.0,
                        (m, leaf, k),
                        k,
                        "offset" in want,
                    )
                )
    for p in out:
        p.value = p.nominal
    return out


def _at(t: float) -> Callable[[], float]:
    """A clock that stands at ``t``."""
    return lambda: t


class LightModel:
    """The predicted mean raw readings of :class:`SensorData` for given parameters.

    One :class:`World` per epoch and light source (the room light at unit strength, each lamp
    alone at unit intensity), built once; a lamp's world is recomputed only when its geometry
    changes (cached by geometry), so the linear parameters cost nothing.
    """

    def __init__(self, data: SensorData, params: list[Param], sc_env: Environment, self_shading: bool) -> None:
        self.data = data
        self.params = params
        self.lamp_ids = list(sc_env.lamps)
        self.self_shading = self_shading
        self.lengths = {lid: float(np.linalg.norm(lp.direction)) for lid, lp in sc_env.lamps.items()}
        self.base_lamps = {lid: replace(lp) for lid, lp in sc_env.lamps.items()}
        self.index = {p.name: i for i, p in enumerate(params)}
        self._columns: dict[str, np.ndarray] = {}
        for c, (m, leaf, k) in enumerate(data.sensors):
            self._columns.setdefault(m, np.zeros(8, dtype=int))[(leaf - 1) * 4 + k] = c
        E, P = data.mean.shape
        self.use = data.count > 0
        # per epoch: the room-light part (fixed: shades and poses only), the sun's and fixed lamps'
        self.ambient_part = np.zeros((E, P))
        self.fixed_part = np.zeros((E, P))
        self._lamp_worlds: dict[tuple[int, str], World] = {}
        self._cache: dict[tuple[int, str, tuple[float, ...]], np.ndarray] = {}
        self.ambient_fixed = np.zeros(E, dtype=bool)
        self.ambient_value = np.zeros(E)
        self.lamp_fixed: list[dict[str, set[str]]] = []
        for e, ep in enumerate(data.epochs):
            env = ep.environment
            w = World(Environment(ambient=1.0, shades=env.shades), self_shading)
            for pl in ep.placements.values():
                w.place(replace(pl))
            self.ambient_part[e] = self._read(w, e)
            fixed = set_by = ep.set_by_events
            self.ambient_fixed[e] = "ambient" in set_by
            self.ambient_value[e] = env.ambient
            if env.sun is not None:
                mid = 0.5 * (ep.start + ep.end)  # the sun where it stands half-way through the epoch
                ws = World(Environment(ambient=0.0, shades=env.shades, sun=env.sun), self_shading, clock=_at(mid))
                for pl in ep.placements.values():
                    ws.place(replace(pl))
                self.fixed_part[e] += self._read(ws, e)
            self.lamp_fixed.append({lid[5:]: keys for lid, keys in fixed.items() if lid.startswith("lamp.")})
            for lid, lamp in env.lamps.items():
                if not lamp.on or lamp.intensity <= 0.0:
                    continue
                wl = World(
                    Environment(ambient=0.0, lamps={lid: replace(lamp, intensity=1.0)}, shades=env.shades), self_shading
                )
                for pl in ep.placements.values():
                    wl.place(replace(pl))
                self._lamp_worlds[(e, lid)] = wl

    def _read(self, w: World, e: int) -> np.ndarray:
        """The world's level at every photoresistor of the data (0 where its module is absent)."""
        out = np.zeros(len(self.data.sensors))
        for m, cols in self._columns.items():
            if m in w.placements:
                out[cols] = w.light(m).reshape(8)
        return out

    def _lamp(self, values: np.ndarray, lid: str, e: int) -> tuple[Lamp, tuple[float, ...]]:
        """Lamp ``lid`` in epoch ``e`` with the parameters ``values`` (event-set keys kept)."""
        ep = self.data.epochs[e]
        lamp = ep.environment.lamps[lid]
        fixed = self.lamp_fixed[e].get(lid, set())
        key = f"environment.lamp[{lid}]"
        pos = list(lamp.position)
        if "position" not in fixed and lid in self.base_lamps:
            for i in range(3):
                pos[i] = values[self.index[f"{key}.position[{i}]"]]
        direction = lamp.direction
        if "direction" not in fixed and lid in self.base_lamps:
            direction = _direction(
                values[self.index[f"{key}.direction (azimuth)"]],
                values[self.index[f"{key}.direction (elevation)"]],
                self.lengths[lid],
            )
        beam = lamp.beam_width
        if "beam_width" not in fixed and lid in self.base_lamps:
            beam = min(max(values[self.index[f"{key}.beam_width"]], 1.0), 360.0)
        geo = (*pos, *direction, beam)
        x, y, z = pos
        return replace(lamp, position=(x, y, z), direction=direction, beam_width=beam, intensity=1.0), geo

    def lamp_part(self, values: np.ndarray, lid: str, e: int) -> np.ndarray:
        """The level each photoresistor gets from lamp ``lid`` at unit intensity in epoch ``e``."""
        lamp, geo = self._lamp(values, lid, e)
        key = (e, lid, tuple(round(x, 12) for x in geo))
        got = self._cache.get(key)
        if got is None:
            w = self._lamp_worlds[(e, lid)]
            w.environment = w.environment.with_lamp(lamp)
            got = self._cache[key] = self._read(w, e)
            if len(self._cache) > 20000:
                self._cache.clear()
        return got

    def intensity(self, values: np.ndarray, lid: str, e: int) -> float:
        lamp = self.data.epochs[e].environment.lamps[lid]
        if "intensity" in self.lamp_fixed[e].get(lid, set()) or lid not in self.base_lamps:
            return lamp.intensity
        return math.exp(values[self.index[f"environment.lamp[{lid}].intensity"]])

    def ambient(self, values: np.ndarray, e: int) -> float:
        if self.ambient_fixed[e]:
            return float(self.ambient_value[e])
        return math.exp(values[self.index["environment.ambient"]])

    def level(self, values: np.ndarray) -> np.ndarray:
        """``(E, P)`` predicted levels."""
        E = self.data.mean.shape[0]
        out = self.fixed_part.copy()
        for e in range(E):
            out[e] += self.ambient(values, e) * self.ambient_part[e]
            for ee, lid in self._lamp_worlds:
                if ee == e:
                    out[e] += self.intensity(values, lid, e) * self.lamp_part(values, lid, e)
        return out

    def sensor_arrays(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(P,)`` each photoresistor's gain and offset."""
        P = len(self.data.sensors)
        g = np.empty(P)
        o = np.empty(P)
        for c, (m, leaf, k) in enumerate(self.data.sensors):
            port = f"{m}-{leaf}"
            g[c] = math.exp(values[self.index[f"sensors.photoresistor.{port}.gain[{k}]"]])
            o[c] = values[self.index[f"sensors.photoresistor.{port}.offset[{k}]"]]
        return g, o

    def predict(self, values: np.ndarray) -> np.ndarray:
        """``(E, P)`` predicted mean raw readings."""
        d = self.data
        g, o = self.sensor_arrays(values)
        lv = np.minimum(self.level(values), 1.0)
        return np.clip(d.dark + o + g * lv * (d.bright - d.dark), 0.0, 1.0)


@dataclass(slots=True)
class LightFit:
    """The result: the parameters (estimates, uncertainties, identifiability), the data, the
    residuals before and after (``(E, P)`` in noise units), the noise used and notes."""

    params: list[Param]
    data: SensorData
    noise: float
    before: np.ndarray
    after: np.ndarray
    chi2_before: float
    chi2_after: float
    dof: int
    notes: list[str]
    model: LightModel

    def level(self) -> np.ndarray:
        """``(E, P)`` the fitted levels."""
        return self.model.level(np.array([p.value for p in self.params]))


def fit_light(
    rec: Recording,
    epochs: Sequence[Epoch],
    env: Environment,
    self_shading: bool,
    noise: float,
    kinds: Sequence[str] = KINDS,
    dark: float = 0.05,
    bright: float = 0.9,
    max_rounds: int = 40,
) -> LightFit:
    """Fit the room's light and the photoresistors to ``rec`` (see the module docstring).

    Args:
        rec: the recording.
        epochs: the story's epochs (its world as it stood).
        env: the scenario's environment (the nominal values, where the fit starts).
        self_shading: as the scenario has it.
        noise: the raw readings' noise (ADC fraction), for the weights.
        kinds: which kinds of parameter may be fitted (:data:`KINDS`).
        dark, bright: the calibration of modules whose logs do not give theirs.
    """
    # threadpoolctl (the calibrate extra) only for a fit
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # small matrices: a BLAS's threads only fight over a shared machine's cores
        return _fit_light(rec, epochs, env, self_shading, noise, kinds, dark, bright, max_rounds)


def _fit_light(
    rec: Recording,
    epochs: Sequence[Epoch],
    env: Environment,
    self_shading: bool,
    noise: float,
    kinds: Sequence[str],
    dark: float,
    bright: float,
    max_rounds: int,
) -> LightFit:
    # scipy (the calibrate extra) only for a fit
    from scipy.optimize import least_squares

    data = sensor_data(rec, epochs, dark, bright)
    params = light_params(env, rec, kinds)
    model = LightModel(data, params, env, self_shading)
    nominal = np.array([p.nominal for p in params])
    sigma = max(noise, ADC_STEP / math.sqrt(12.0))
    w = np.sqrt(data.count) / sigma
    use = data.count > 0
    notes: list[str] = []
    # a parameter nothing depends on (a lamp that is never on, a module's absent sensors) is out at once
    for p in params:
        if p.kind in ("gain", "offset"):
            c = data.sensors.index(p.sensor)
            if not use[:, c].any():
                p.free, p.identifiable, p.note = False, False, "no readings of this photoresistor"
        elif p.target is not None and not any(lid == p.target for (_, lid) in model._lamp_worlds):
            p.free, p.identifiable, p.note = False, False, "the lamp is never on in the story"
    if not any(not model.ambient_fixed[e] for e in range(len(epochs))):
        params[0].free, params[0].identifiable, params[0].note = False, False, "events set the room light all along"

    def residual(values: np.ndarray) -> np.ndarray:
        return ((model.predict(values) - data.mean) * w)[use]

    def solve(free: list[int], gauge: list[int], robust: bool = False) -> tuple[np.ndarray, np.ndarray, object]:
        res = np.array([p.resolution for p in params])
        x0 = np.zeros(len(free))
        base = np.array([p.value for p in params])
        base[[i for i in range(len(params)) if i not in free]] = nominal[
            [i for i in range(len(params)) if i not in free]
        ]

        def values_of(x: np.ndarray) -> np.ndarray:
            v = base.copy()
            v[free] = base[free] + x * res[free]
            return v

        def fun(x: np.ndarray) -> np.ndarray:
            r = residual(values_of(x))
            if gauge:
                r = np.append(r, GAUGE_WEIGHT * np.mean(values_of(x)[gauge]) / RESOLUTION["gain"])
            return r

        def jac(x: np.ndarray) -> np.ndarray:
            v = values_of(x)
            return _jacobian(model, v, free, res, w, use, gauge)

        # from where the fit stands and from the scenario's values: once parameters are left out,
        # the others' values of the fit with them may be a start from which a saturated reading
        # (a level above 1 has no slope) holds the search where it is
        starts = [x0, (nominal[free] - base[free]) / res[free]]
        if not np.any(starts[1]):
            starts = starts[:1]
        best = None
        for x_start in starts:
            if robust:  # a few photoresistors far off their calibration must not pull the room after them
                first = least_squares(
                    fun, x_start, jac=jac, method="trf", x_scale=1.0, max_nfev=200, loss="soft_l1", f_scale=3.0
                )
                x_start = first.x
            out = least_squares(fun, x_start, jac=jac, method="trf", x_scale=1.0, max_nfev=200)
            if best is None or out.cost < best.cost:
                best = out
        assert best is not None
        return values_of(best.x), best.jac, best

    def gauge_of(free: list[int], inliers: set[int] | None) -> list[int]:
        gains = [i for i in free if params[i].kind == "gain"]
        scale = [i for i in free if params[i].kind in ("ambient", "intensity")]
        if not gains or not scale:
            return []
        return [i for i in gains if inliers is None or i in inliers]

    before = residual(nominal)
    inliers: set[int] | None = None
    free: list[int] = []
    res_ = np.array([p.resolution for p in params])
    stages: list[list[int]] = []
    for stage in STAGES:
        new = [i for i, p in enumerate(params) if p.free and p.kind in stage]
        if new:
            stages.append(new)
    # each stage in turn, dropping what the data cannot fix at all (a degeneracy: the offset of a
    # photoresistor that saw one level only is its gain); then, with every stage in, the worst of
    # those only loosely fixed, one by one, the newest stage's first
    for depth in range(len(stages) + 1):
        final = depth == len(stages)
        if not final:
            free += stages[depth]
        newest = stages[min(depth, len(stages) - 1)] if stages else []
        limit = 1.0 if final else DEGENERATE
        for _ in range(max_rounds):
            if not free:
                break
            for i, p in enumerate(params):
                if i not in free:
                    p.value = float(nominal[i])
            gauge = gauge_of(free, inliers)
            # the room alone, with gains still to come: robustly (then the plain χ² from there)
            values, J, _ = solve(free, gauge, robust=depth == 0 and len(stages) > 1)
            for i in free:
                params[i].value = float(values[i])
            if gauge and inliers is None:
                g = np.array([values[i] for i in gauge])
                med = float(np.median(g))
                spread = max(1.4826 * float(np.median(np.abs(g - med))), 0.01)
                inliers = {i for i in gauge if abs(values[i] - med) <= 3.0 * spread}
                notes.append(
                    "the gains' overall scale against the light's strength is in no recording: the mean log gain of "
                    f"the {len(inliers)} photoresistors that agree with the median is held at the calibration's"
                )
                continue
            # what the data can tell: the information of the readings' noise alone (a misfit of
            # parameters not yet free must not make the others look unknowable)
            std = standard_errors(J)
            for k, i in enumerate(free):
                params[i].uncertainty = float(std[k] * params[i].resolution)
            bad = [k for k in range(len(free)) if std[k] > limit]
            if not bad:
                break
            later = [k for d in range(len(stages) - 1, -1, -1) for k in bad if free[k] in stages[d]]
            order = [k for k in later if free[k] in newest] or later  # the newest stage's go first
            first_stage = next(d for d in range(len(stages) - 1, -1, -1) if any(free[k] in stages[d] for k in order))
            mine = [k for k in order if free[k] in stages[first_stage]]
            far = [k for k in mine if std[k] > 10.0 * limit]
            # of those loosely fixed, the one the data least contradict at the scenario's value goes
            # first (its estimate nearest the scenario's, in standard errors): a parameter the fit
            # needs is kept while another one it can do without is left out
            least = min(mine, key=lambda k: ((values[free[k]] - nominal[free[k]]) / (std[k] * res_[free[k]])) ** 2)
            # (many at once only while stages are to come: then only what is not fixed at all goes)
            drop = [free[k] for k in far] if len(far) > 1 and not final else [free[least]]
            for i in drop:
                p = params[i]
                p.free, p.identifiable, p.value = False, False, float(nominal[i])
                p.note = (
                    f"the recording cannot tell it: standard error {std[free.index(i)] * p.resolution:.3g} "
                    f"(identifiable means at most {p.resolution:g})"
                )
            free = [i for i in free if i not in drop]
    for i in free:
        params[i].identifiable = True
    # the identifiable ones that do not differ from the scenario keep its value; the rest is
    # fitted once more (and so on, until no more fall back: at most a few rounds)
    keep_free = list(free)
    for _ in range(4):
        insignificant = [
            i for i in keep_free if abs(params[i].value - nominal[i]) <= SIGNIFICANT * (params[i].uncertainty or 0.0)
        ]
        for i in insignificant:
            params[i].significant = False
            params[i].value = float(nominal[i])
            params[i].note = f"identifiable, but within {SIGNIFICANT:g} standard errors of the scenario's value: kept"
        keep_free = [i for i in keep_free if i not in insignificant]
        if not keep_free:
            break
        gauge = gauge_of(keep_free, inliers)
        values, J, _ = solve(keep_free, gauge)
        r = residual(values)
        dof = max(int(use.sum()) - len(keep_free), 1)
        chi2 = float(np.sum(r**2))
        # more than noise leaves (beyond three standard deviations of a χ²): the errors grow with it
        scale = math.sqrt(chi2 / dof) if chi2 > dof + 3.0 * math.sqrt(2.0 * dof) else 1.0
        std = standard_errors(J) * scale
        for k, i in enumerate(keep_free):
            params[i].value = float(values[i])
            params[i].significant = True
            params[i].uncertainty = float(std[k] * params[i].resolution)
            params[i].note = "fitted" + (
                f" (uncertainty × {scale:.2g}: the fit leaves more than noise)" if scale > 1.05 else ""
            )
        if not insignificant:
            break
    values = np.array([p.value for p in params])
    after = residual(values)
    grid_before = np.zeros(data.mean.shape)
    grid_after = np.zeros(data.mean.shape)
    grid_before[use] = before
    grid_after[use] = after
    dof = max(int(use.sum()) - len(keep_free), 1)
    return LightFit(
        params,
        data,
        sigma,
        grid_before,
        grid_after,
        float(np.sum(before**2)),
        float(np.sum(after**2)),
        dof,
        notes,
        model,
    )


def standard_errors(J: np.ndarray) -> np.ndarray:
    """Each parameter's standard error from the Jacobian ``J`` of residuals in noise units:
    the square roots of ``(JᵀJ)⁻¹``'s diagonal, from the singular values (a direction the
    data do not fix has a singular value of about 0 and gives its parameters an error of
    about 1e12, where a pseudo-inverse would give them none)."""
    if J.size == 0:
        return np.zeros(J.shape[1])
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    floor = max(float(sv.max()), 1e-300) * 1e-12
    inv = 1.0 / np.maximum(sv, floor) ** 2
    out = np.sqrt(np.einsum("ki,k,ki->i", vt, inv, vt))
    if len(sv) < J.shape[1]:  # more parameters than residuals: the rest is not fixed at all
        out[:] = np.maximum(out, 1e12)
    return out


GAUGE_WEIGHT = 100.0
"""Weight of the constraint that holds the median photoresistor's gain (in noise units per
resolution unit of the mean log gain): far above any reading's."""


def _jacobian(
    model: LightModel,
    values: np.ndarray,
    free: list[int],
    res: np.ndarray,
    w: np.ndarray,
    use: np.ndarray,
    gauge: list[int],
) -> np.ndarray:
    """The residuals' derivatives by the free parameters in resolution units: analytic for
    the linear ones (room light, intensities, gains, offsets), forward differences for the
    lamps' geometry."""
    d = model.data
    params = model.params
    E, P = d.mean.shape
    g, o = model.sensor_arrays(values)
    level = model.level(values)
    inside = level < 1.0
    lv = np.minimum(level, 1.0)
    span = d.bright - d.dark
    raw = d.dark + o + g * lv * span
    unclipped = (raw > 0.0) & (raw < 1.0)
    dlevel = g * span * inside * unclipped  # d raw / d level
    cols = []
    col_of = {s: c for c, s in enumerate(d.sensors)}
    for i in free:
        p = params[i]
        D = np.zeros((E, P))
        if p.kind == "ambient":
            for e in range(E):
                if not model.ambient_fixed[e]:
                    D[e] = dlevel[e] * model.ambient(values, e) * model.ambient_part[e]
        elif p.kind == "intensity":
            lid = p.target
            for e, l2 in model._lamp_worlds:
                if l2 == lid and "intensity" not in model.lamp_fixed[e].get(lid, set()):
                    D[e] = dlevel[e] * model.intensity(values, lid, e) * model.lamp_part(values, lid, e)
        elif p.kind in ("position", "aim", "beam_width"):
            lid = p.target
            h = FD_STEP * p.resolution
            up = values.copy()
            up[i] += h
            for e, l2 in model._lamp_worlds:
                if l2 != lid:
                    continue
                # forward differences: the lamp's light at ``values`` is cached from the residuals
                diff = (model.lamp_part(up, lid, e) - model.lamp_part(values, lid, e)) / h
                D[e] = dlevel[e] * model.intensity(values, lid, e) * diff
        elif p.kind == "gain":
            c = col_of[p.sensor]
            D[:, c] = g[c] * lv[:, c] * span[c] * unclipped[:, c]
        elif p.kind == "offset":
            c = col_of[p.sensor]
            D[:, c] = unclipped[:, c].astype(float)
        cols.append((D * w)[use] * res[i])
    J = np.stack(cols, axis=1) if cols else np.zeros((int(use.sum()), 0))
    if gauge:
        row = np.zeros(len(free))
        for k, i in enumerate(free):
            if i in gauge:
                row[k] = GAUGE_WEIGHT / len(gauge) * res[i] / RESOLUTION["gain"]
        J = np.vstack([J, row])
    return J


Progress = Callable[[str], None]
