"""Published shares as a recording: a target ``twin fit`` fits the room to (docs/calibrate.md).

A paper reports what a plant did as a few shares per phase, not as logs. A **shares file**
(``format = "vmcbraid.shares"``, ``version = 1``) holds them::

    format = "vmcbraid.shares"
    version = 1
    source = "Hofstadler et al., ALIFE 2018, section 4"
    scenario = "interactive-growth"      # the story they belong to (optional)

    [[phase]]
    label = "A"                          # a labelled event of the scenario: its phase's shares
    [[phase.share]]
    leaves = ["RPN1-1"]                  # the summed share of these free leaves ...
    value = 0.54
    [[phase.share]]
    rank = 1                             # ... or of the k-th largest free leaf
    value = 0.47

The prediction of a room (:func:`predict`): the story told without its nodes — each phase's
structure, the modules placed in the scenario's world, every ``suggested`` leaf the largest
predicted share before it, a tilt as the event says — and each phase's shares the expected
steady state through the scenario's links (:func:`vmcbraid.twin.linkstate.link_steady_state`,
the fast growth evaluator's). The fit (:func:`fit_shares`) moves the room's light — the room
light, each lamp's position, aim, beam width and intensity — to bring the predicted shares to
the published ones — the sum of squared differences in share points, each point beyond
:data:`MARGIN` counting ten times — by CMA-ES (pycma: a
prediction jumps where a decision or a shadow changes, so no gradient): first over the whole
box, then near the best with the cost averaged over a few rooms whose lamps are moved a
little (:data:`JITTER`), so the room found does not sit on a shadow's edge. The twin's own
re-enactments then measure the fitted room's shares (the mean over each phase's last 120 s,
several seeds), as ``docs/experiments.md`` measures the scenario's.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError, Structure
from ..model.geometry import vec3
from ..model.reader import read_toml
from ..model.structure import LeafPort
from ..twin.environment import Environment
from ..twin.events import EVENTS
from ..twin.linkstate import link_steady_state
from ..twin.scenario import SUGGESTED, Scenario
from ..twin.world import World
from .light import _aim_angles, _direction
from .replay import _placement

SHARES_FORMAT_VERSION = 1
MAX_PHASES = 1000


@dataclass(frozen=True, slots=True)
class ShareTarget:
    """One published number: the summed share of ``leaves``, or the ``rank``-th largest leaf's."""

    value: float
    leaves: tuple[str, ...] = ()
    rank: int | None = None
    note: str = ""

    def describe(self) -> str:
        return "+".join(self.leaves) if self.leaves else f"leaf ranked {self.rank}"

    def of(self, shares: dict[str, float]) -> float:
        """The target's quantity in a phase's shares."""
        if self.leaves:
            return float(sum(shares.get(p, 0.0) for p in self.leaves))
        ranked = sorted(shares.values(), reverse=True)
        assert self.rank is not None
        return float(ranked[self.rank - 1]) if len(ranked) >= self.rank else 0.0


@dataclass(slots=True)
class SharesFile:
    """A parsed shares file: per phase label, its targets."""

    source: str
    reference: str
    scenario: str | None
    phases: dict[str, list[ShareTarget]]


def parse_shares(text: str, source: str = "shares") -> SharesFile:
    """Parse and check a shares file (``ConfigError`` naming file, line and key)."""
    doc = read_toml(text, source, "shares", (SHARES_FORMAT_VERSION,))
    root = doc.root
    root.only(("format", "version", "source", "scenario", "description", "phase"))
    reference = root.text("source", "", max_len=1000)
    root.text("description", "")
    scenario = root.text("scenario", None, max_len=4096) if "scenario" in root else None
    phases: dict[str, list[ShareTarget]] = {}
    for pt in root.tables("phase", low=1, high=MAX_PHASES):
        pt.only(("label", "share", "note"))
        label = pt.text("label", max_len=200, nonempty=True)
        pt.text("note", "")
        if label in phases:
            raise pt.error(f"phase {label!r} is given twice", "label")
        targets = []
        for st in pt.tables("share", low=1, high=100):
            st.only(("leaves", "rank", "value", "note"))
            value = st.number("value", low=0.0, high=1.0)
            note = st.text("note", "")
            if ("leaves" in st) == ("rank" in st):
                raise st.error(
                    "give either leaves (a list of leaf ports) or rank (1: the largest share), not both", "value"
                )
            if "leaves" in st:
                leaves = st.strings("leaves", what='leaf ports such as "RPN1-1"', max_items=100)
                for x in leaves:
                    try:
                        LeafPort.parse(x)
                    except ConfigError as exc:
                        raise st.error(exc.message, "leaves") from None
                targets.append(ShareTarget(value, tuple(leaves), None, note))
            else:
                targets.append(ShareTarget(value, (), st.integer("rank", low=1, high=1000), note))
        phases[label] = targets
    return SharesFile(source, reference, scenario, phases)


def load_shares(path: str | os.PathLike[str]) -> SharesFile:
    """Read a shares file."""
    from ..files import read_text

    return parse_shares(read_text(path), str(path))


def is_shares_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a TOML file whose format is ``vmcbraid.shares`` (a cheap look at its text)."""
    p = Path(path)
    if not p.is_file() or p.suffix != ".toml":
        return False
    try:
        head = p.read_text(encoding="utf-8", errors="replace")[:4096]
    except OSError:
        return False
    return '"vmcbraid.shares"' in head


# --- the prediction ----------------------------------------------------------------------------


@dataclass(slots=True)
class Prediction:
    """Each labelled phase's predicted shares and the decisions made on the way."""

    shares: dict[str, dict[str, float]]
    decisions: list[tuple[str, str]] = field(default_factory=list)


def _structure(world: World, levels: dict[str, str], parents: dict[str, list[str]], sc: Scenario) -> Structure:
    st = Structure()
    for m, level in levels.items():
        light = np.clip(world.light(m), 0.0, 1.0)
        for leaf in (1, 2):
            pr = sc.sensors.photoresistor(f"{m}-{leaf}")
            if pr is not None:
                light[leaf - 1] = np.clip(np.asarray(pr.offset) / 0.85 + np.asarray(pr.gain) * light[leaf - 1], 0, 1)
        lam = light.mean(axis=1)
        st.add_module(m, level, (float(lam[0]), float(lam[1])), world.tilt(m))
    for m, ports in parents.items():
        for p in ports:
            st.attach(m, p)
    return st


def predict(sc: Scenario, environment: Environment | None = None) -> Prediction:
    """The shares at the end of every labelled phase of ``sc`` (in ``environment`` if given),
    from steady states (see the module docstring)."""
    env = environment or sc.environment
    world = World(env, sc.self_shading)
    levels: dict[str, str] = {}
    parents: dict[str, list[str]] = {}
    for d in sc.modules:
        world.place(_placement(d.id, d.level, d.parents, d.position, d.lean, d.lean_azimuth, d.turn))
        levels[d.id] = d.level
        parents[d.id] = list(d.parents)
    shim = _WorldShim(world)
    out = Prediction({})
    current: dict[str, float] = {}

    def shares_now() -> dict[str, float]:
        st = _structure(world, levels, parents, sc)
        R = link_steady_state(st, sc.genome, sc.constants, sc.link.noise, sc.link.quantisation)
        if R is None:
            raise sc.error("the shares target needs a story whose structure stays a tree", "event")
        total = sum(R.values())
        return {p: v / total for p, v in R.items()} if total > 0 else dict.fromkeys(R, 1.0 / max(len(R), 1))

    events = list(sc.events)
    for k, ev in enumerate(events):
        p = ev.params
        if ev.action == "add_module":
            ports = list(p["parent"])
            if ports == [SUGGESTED]:
                taken = {q for ps in parents.values() for q in ps}
                free = {q: v for q, v in current.items() if q not in taken}
                ports = [max(free, key=lambda q: free[q])]
                out.decisions.append((p["id"], ports[0]))
            level = p.get("level", "L2")
            world.place(
                _placement(
                    p["id"],
                    level,
                    ports,
                    tuple(p.get("position", (0, 0, 0))),
                    p.get("lean", 0.0),
                    p.get("lean_azimuth", 180.0),
                    p.get("turn", 0.0),
                )
            )
            levels[p["id"]] = level
            parents[p["id"]] = ports
        elif ev.action in ("tilt", "lamp", "remove_lamp", "shade", "remove_shade", "ambient"):
            EVENTS[ev.action].run(shim, ev)  # type: ignore[arg-type]  # world events use only the world and known(), all the shim has
        elif ev.action not in ("mark",):
            raise sc.error(
                f"a {ev.action} event: the shares prediction tells only growth and the world", "action", ev.index
            )
        nxt = events[k + 1].at if k + 1 < len(events) else sc.duration
        if nxt > ev.at or k + 1 == len(events):
            current = shares_now()
            if ev.label:
                out.shares[ev.label] = current
    return out


class _WorldShim:
    def __init__(self, world: World) -> None:
        self.world = world

    def known(self, module: str) -> str:
        return module


# --- the fit -----------------------------------------------------------------------------------


@dataclass(slots=True)
class RoomParam:
    """One searched parameter of the room: its key, the scenario's value, bounds, a unit."""

    key: str
    nominal: float
    low: float
    high: float
    scale: float


def room_params(env: Environment) -> list[RoomParam]:
    """The room light and each lamp's position, aim (azimuth, elevation), beam width and intensity."""
    out = [RoomParam("environment.ambient", env.ambient, 0.0, max(1.0, 4 * env.ambient), 0.05)]
    for lid, lamp in env.lamps.items():
        key = f"environment.lamp[{lid}]"
        for i in range(3):
            out.append(
                RoomParam(f"{key}.position[{i}]", lamp.position[i], lamp.position[i] - 1.0, lamp.position[i] + 1.0, 0.1)
            )
        az, el = _aim_angles(lamp.direction)
        out.append(RoomParam(f"{key}.direction (azimuth)", az, az - 60.0, az + 60.0, 10.0))
        out.append(RoomParam(f"{key}.direction (elevation)", el, max(-90.0, el - 45.0), min(90.0, el + 45.0), 10.0))
        out.append(RoomParam(f"{key}.beam_width", lamp.beam_width, 10.0, 180.0, 10.0))
        out.append(RoomParam(f"{key}.intensity", lamp.intensity, 0.05, 5.0 * max(lamp.intensity, 0.2), 0.2))
    return out


def environment_of(env: Environment, params: Sequence[RoomParam], x: Sequence[float]) -> Environment:
    """``env`` with the values ``x`` of ``params``, rounded as a fitted file writes them (mm,
    four decimals of a direction and an intensity), so what is predicted is what is written."""
    out = env
    vals = dict(zip((p.key for p in params), x))
    out = replace(out, ambient=round(max(vals.get("environment.ambient", out.ambient), 0.0), 4))
    for lid, lamp in list(out.lamps.items()):
        key = f"environment.lamp[{lid}]"
        if f"{key}.position[0]" not in vals:
            continue
        length = float(np.linalg.norm(lamp.direction))
        direction = _direction(vals[f"{key}.direction (azimuth)"], vals[f"{key}.direction (elevation)"], length)
        out = out.with_lamp(
            replace(
                lamp,
                position=vec3([round(vals[f"{key}.position[{i}]"], 3) for i in range(3)]),
                direction=vec3([round(c, 4) for c in direction]),
                beam_width=round(min(max(vals[f"{key}.beam_width"], 1.0), 360.0), 2),
                intensity=round(max(vals[f"{key}.intensity"], 0.0), 4),
            )
        )
    return out


MARGIN = 2.0
"""Share points beyond which a difference from the published value costs ten times more."""
JITTER = (0.015, 1.5)
"""How much the robust objective moves each lamp (metres per coordinate, degrees of aim; one
standard deviation): a room whose shares jump when a lamp moves by a centimetre (a shadow's
edge on a photoresistor) is no description of a real one."""


def _jittered(env: Environment, rng: np.random.Generator) -> Environment:
    out = env
    for lamp in list(out.lamps.values()):
        az, el = _aim_angles(lamp.direction)
        length = float(np.linalg.norm(lamp.direction))
        d_az, d_el = rng.normal(0.0, JITTER[1], 2)
        out = out.with_lamp(
            replace(
                lamp,
                position=vec3(np.asarray(lamp.position) + rng.normal(0.0, JITTER[0], 3)),
                direction=_direction(az + d_az, el + d_el, length),
            )
        )
    return out


@dataclass(slots=True)
class SharesFit:
    """The fitted room and how its predictions compare with the targets (in share points)."""

    target: SharesFile
    params: list[RoomParam]
    x: np.ndarray
    environment: Environment
    before: Prediction
    after: Prediction
    rms_before: float
    rms_after: float
    evaluations: int


def residuals(target: SharesFile, pred: Prediction) -> np.ndarray:
    """Predicted minus published, in share points, target by target."""
    out = []
    for label, targets in target.phases.items():
        shares = pred.shares.get(label)
        for t in targets:
            out.append(100.0 * ((t.of(shares) if shares is not None else 0.0) - t.value))
    return np.array(out)


def check_target(target: SharesFile, sc: Scenario) -> None:
    """Every phase label of the target must be a labelled event of the scenario."""
    labels = {e.label for e in sc.events if e.label}
    for label in target.phases:
        if label not in labels:
            raise ConfigError(
                f"phase {label!r} is not a labelled event of {sc.source} (its labels: {', '.join(sorted(labels)) or 'none'})",
                source=target.source,
                key="phase",
            )


def fit_shares(
    target: SharesFile,
    sc: Scenario,
    seed: int = 1,
    generations: int = 200,
    robust: int = 8,
    progress: Callable[[str], None] | None = None,
) -> SharesFit:
    """Fit ``sc``'s room light to the published shares (see the module docstring).

    Args:
        target: the published shares.
        sc: the story and the room to start from.
        seed: CMA-ES's seed.
        generations: of the search over the whole box.
        robust: rooms with each lamp moved a little (:data:`JITTER`, the same ones for every
            candidate) that the second, local search judges a candidate by as well: the mean
            of their costs and the room's, averaged with the worst of them (0: none).
    """
    import cma  # the calibrate extra: loaded only for a shares fit

    check_target(target, sc)
    params = room_params(sc.environment)
    x0 = np.array([p.nominal for p in params])
    lo = np.array([p.low for p in params])
    hi = np.array([p.high for p in params])
    scale = np.array([p.scale for p in params])
    count = [0]
    n_targets = sum(len(t) for t in target.phases.values())

    def res(env: Environment) -> np.ndarray:
        count[0] += 1
        try:
            return residuals(target, predict(sc, env))
        except ConfigError:
            return np.full(n_targets, 100.0)

    rng = np.random.default_rng(seed)
    jitters = [np.random.default_rng(rng.integers(2**63)) for _ in range(robust)]
    states = [j.bit_generator.state for j in jitters]

    def sq(r: np.ndarray) -> float:
        # squared points, and more for every point beyond MARGIN: no share is left far off for
        # the sake of the others
        return float(np.sum(r**2) + np.sum((3.0 * np.maximum(np.abs(r) - MARGIN, 0.0)) ** 2))

    def cost(z: Sequence[float], jittered: bool) -> float:
        env = environment_of(sc.environment, params, np.clip(x0 + np.asarray(z) * scale, lo, hi))
        c = sq(res(env))
        if jittered:  # the mean over the room and its moved copies, and the worst of them
            costs = [c]
            for j, state in zip(jitters, states):
                j.bit_generator.state = state  # the same moved rooms for every candidate
                costs.append(sq(res(_jittered(env, j))))
            c = 0.5 * (float(np.mean(costs)) + max(costs))
        return c

    def search(z0: np.ndarray, sigma: float, gens: int, jittered: bool, what: str) -> np.ndarray:
        es = cma.CMAEvolutionStrategy(
            list(z0),
            sigma,
            {
                "bounds": [list((lo - x0) / scale), list((hi - x0) / scale)],
                "seed": seed,
                "verbose": -9,
                "maxiter": gens,
            },
        )
        while not es.stop():
            zs = es.ask()
            es.tell(zs, [cost(z, jittered) for z in zs])
            if progress is not None and es.countiter % 20 == 0:
                progress(f"shares: {what}, generation {es.countiter}, cost {es.result.fbest:.1f}")
        return np.asarray(es.result.xbest)

    before = predict(sc)
    z = search(np.zeros(len(params)), 0.5, generations, False, "the whole box")
    if robust:
        z = search(z, 0.1, max(10, generations // 5), True, f"near the best, averaged over {robust} moved lamps")
    x = np.clip(x0 + z * scale, lo, hi)
    env = environment_of(sc.environment, params, x)
    after = predict(sc, env)
    rb, ra = residuals(target, before), residuals(target, after)
    return SharesFit(
        target,
        params,
        x,
        env,
        before,
        after,
        math.sqrt(float(np.sum(rb**2)) / n_targets),
        math.sqrt(float(np.sum(ra**2)) / n_targets),
        count[0],
    )


def shares_table(target: SharesFile, columns: dict[str, dict[str, dict[str, float]]]) -> list[dict[str, Any]]:
    """One row per published number: phase, what it is, the paper's value and each column's (points)."""
    rows = []
    for label, targets in target.phases.items():
        for t in targets:
            row: dict[str, Any] = {"phase": label, "share": t.describe(), "paper": 100.0 * t.value}
            for name, shares in columns.items():
                s = shares.get(label)
                row[name] = None if s is None else 100.0 * t.of(s)
            rows.append(row)
    return rows


def measured_shares(
    sc: Scenario,
    seeds: Sequence[int],
    map_runs: Callable[[list[tuple[Scenario, int]]], list[Any]] | None = None,
) -> dict[str, dict[str, float]]:
    """Each labelled phase's shares in the twin itself: the mean over the phase's last 120 s
    (:data:`vmcbraid.calibrate.gap.SHARE_WINDOW`) of re-enactments with ``seeds``, averaged
    (``map_runs``: runs ``[(scenario, seed), ...]`` elsewhere, in order; default here)."""
    from .gap import SHARE_WINDOW, mean_shares, view_of_reenactment
    from .replay import reenact

    jobs = [(sc, seed) for seed in seeds]
    runs = map_runs(jobs) if map_runs is not None else [reenact(s, seed) for s, seed in jobs]
    acc: dict[str, dict[str, float]] = {}
    bounds = sorted({e.at for e in sc.events} | {sc.duration})
    labels = {e.at: e.label for e in sc.events if e.label}
    for seed, run in zip(seeds, runs):
        view = view_of_reenactment(run, f"seed {seed}")
        for a, b in itertools.pairwise(bounds):
            if a not in labels:
                continue
            w = min(SHARE_WINDOW, 0.5 * (b - a))
            shares = mean_shares(view, np.arange(b - w, b, 1.0))
            row = acc.setdefault(labels[a], {})
            for p, v in shares.items():
                row[p] = row.get(p, 0.0) + v / len(seeds)
    return acc


def fitted_shares_text(fit: SharesFit, sc: Scenario, target_path: str, name: str) -> str:
    """``sc``'s text with the fitted room, each value with a comment saying it was fitted to the shares."""
    import tomlkit  # only to write a fitted file, keeping its layout

    doc = tomlkit.parse(sc.text or "")
    vals = dict(zip((p.key for p in fit.params), fit.x.tolist()))
    env = doc["environment"]
    was = sc.environment
    comment = f"fitted to the shares of {target_path}"
    env["ambient"] = round(vals["environment.ambient"], 4)
    env["ambient"].comment(f"{comment}; was {was.ambient:g}")
    for t in env.get("lamp", []):
        lid = t["id"]
        lamp = fit.environment.lamps[lid]
        old = was.lamps[lid]
        for key, value, before in (
            ("position", [round(x, 3) for x in lamp.position], list(old.position)),
            ("direction", [round(x, 4) for x in lamp.direction], list(old.direction)),
            ("intensity", round(lamp.intensity, 4), old.intensity),
            ("beam_width", round(lamp.beam_width, 2), old.beam_width),
        ):
            arr: Any = value
            if isinstance(value, list):
                arr = tomlkit.array()
                for x in value:
                    arr.append(float(x))
            t[key] = arr
            t[key].comment(f"{comment}; was {before}")
    doc["name"] = name
    doc["description"] = f"{sc.description}; the room fitted to the shares of {Path(target_path).name}"
    head = (
        f"# The room fitted by `vmcbraid twin fit {target_path} --scenario {sc.name}` to the published shares\n"
        f"# ({fit.target.reference or fit.target.source}): RMS {fit.rms_before:.2f} share points before,"
        f" {fit.rms_after:.2f} after (steady states); the story is the scenario's own.\n"
    )
    return head + tomlkit.dumps(doc)


def sensitivity(
    target: SharesFile, sc: Scenario, environment: Environment, rooms: int = 20, seed: int = 0
) -> np.ndarray:
    """Per published number, the largest change (share points) of its prediction over
    ``rooms`` copies of ``environment`` whose lamps are moved a little (:data:`JITTER`): how
    much a room's shares hang on where exactly its lamps are."""
    base = residuals(target, predict(sc, environment))
    rng = np.random.default_rng(seed)
    worst = np.zeros(len(base))
    for _ in range(rooms):
        worst = np.maximum(worst, np.abs(residuals(target, predict(sc, _jittered(environment, rng))) - base))
    return worst
