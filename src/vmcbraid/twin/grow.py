"""The fast growth evaluator: auto-grow by steady states instead of running every node.

The asynchronous twin (:class:`vmcbraid.twin.engine.Twin`) runs each module's real node code
and grows by watching the modules' noisy records until the suggested leaf has stayed the same
for ``autogrow.stable_for`` seconds. Here the same growth is computed directly: at every step
each leaf's light and tilt are read from the same :class:`~vmcbraid.twin.world.World`
(geometry, lamps, shades, self-shading, gravity — noise-free), the steady state of the VMC on
the structure is solved, and a module is braided onto the suggested leaf, exactly as auto-grow
would (the same level rule, ``max_depth`` filter, next free ``RPNn`` id, module budget and
hysteresis). Between steps the scenario's timed events are applied at the times a *growth
clock* estimates (see :class:`GrowthClock`), so a lamp that moves at 1800 s moves between the
same two growths as in the twin.

Everything is deterministic; with ``noise`` a seeded Gaussian noise is added to each leaf's
light and tilt at every step (an approximation of the twin's sensor noise, for studies of
robustness). ``docs/evolve.md`` states how far the decisions agree with the twin's.

Where to grow, with which id and level, what is reserved: the growth policy
(:mod:`vmcbraid.twin.policy`), the same the twin uses. A growth is a :class:`GrowthRun`: it
asks for one steady state at a time (a :class:`SteadyStateRequest`), so that many growths can
be stepped side by side and their steady states solved together; :func:`grow` runs one to its
end.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np

from ..model import ConfigError, Genome, NotAForestError, RunConstants, Structure, solve
from ..model import steady_state as exact
from ..model.advisor import LeafRank, natural_key, rank_free_leaves
from ..model.structure import LeafPort
from ..model.tree import TreePlan
from . import policy
from .events import EVENTS
from .links import LinkModel
from .linkstate import (
    LinkState,
    Normals,
    forest_link_block,
    forest_link_state,
    forest_link_states,
    normals_per_state,
)
from .policy import autogrow_settings
from .scenario import SUGGESTED, AutoGrow, Event, ModuleDecl, Scenario
from .sensors import leaf_noise
from .shading import max_last, sum_last
from .tape import NormalTape
from .world import Environment, Placement, World

WORLD_ACTIONS = frozenset(name for name, e in EVENTS.items() if isinstance(e.needs, frozenset) and not e.needs)
"""Events that change only the world (light, shades, placements): the twin's own event types
that need nothing of a wiring back end."""
STRUCTURE_ACTIONS = frozenset({"unplug", "replug", "remove_module"})
"""Events that change what is plugged into what, which the evaluator applies to its structure
as the twin does (an unplugged module stands as a root of its own, as a node with no parent
does; its port is kept for a replug without a port)."""
INERT_ACTIONS = frozenset({"mark"})
"""Events that change nothing the evaluator sees (a point for the summary): their ranking is one
of the sun's steps ranked ahead (:meth:`GrowthRun._sun_candidates`), at the event's time."""
EVALUATED_ACTIONS = WORLD_ACTIONS | STRUCTURE_ACTIONS | {"add_module"}
"""Every event the evaluator applies; the others (``crash``, ``restart``) need nodes that run."""


class _Plant:
    """What an event's :attr:`~vmcbraid.twin.events.EventType.run` needs of a twin, on the
    evaluator's world and structure (``add_module`` is the evaluator's own: it records a decision)."""

    def __init__(self, world: World, structure: Structure, levels: dict[str, str]) -> None:
        self.world = world
        self.structure = structure
        self.levels = levels
        self.unplugged: dict[str, list[str]] = {}  # module -> leaf ports it was unplugged from

    def known(self, module: str) -> str:
        if module not in self.structure:
            raise ConfigError(
                f"unknown module {module!r} (modules now: {', '.join(self.structure.ids) or 'none'})", key="module"
            )
        return module

    def unplug(self, module: str, port: str | None) -> list[str]:
        done = [str(p) for p in self.structure.module(module).parents if port is None or str(p) == port]
        for p in done:
            self.structure.detach(module, p)
        self.unplugged.setdefault(module, []).extend(done)
        return done

    def replug(self, module: str, port: str | None) -> str:
        waiting = self.unplugged.get(module, [])
        port = policy.replug_port(module, port, waiting)
        self.structure.attach(module, port)
        if port in waiting:
            waiting.remove(port)
        return port

    def remove_module(self, module: str) -> None:
        for leaf, child in self.structure.children(module):
            self.structure.detach(child, LeafPort(module, leaf))
        for p in list(self.structure.module(module).parents):
            self.structure.detach(module, p)
        self.structure.remove_module(module)
        self.levels.pop(module, None)
        self.unplugged.pop(module, None)
        self.world.remove(module)


SteadyState = Callable[[Structure, Genome, RunConstants], dict[str, float]]
"""A function from a structure (with each leaf's light and tilt) to the R at its free leaves."""


def free_leaf_steady_state(structure: Structure, genome: Genome, constants: RunConstants) -> dict[str, float]:
    """R at every free leaf at the VMC's steady state: the model's exact engine on a forest,
    and on a structure with a module on several parents the state the iteration reaches from
    V0 (one of possibly several, as the plant's own start would).

    The one place where the growth evaluator calls the solver. Raises :class:`GrowthError`
    when the iteration does not converge (or cycles).
    """
    try:
        return exact(structure, genome, constants).free_leaf_R
    except NotAForestError:
        pass
    sol = solve(structure, genome, constants)
    if not sol.converged or sol.cycle is not None:
        period = getattr(sol.cycle, "period", None)
        cyc = f", it cycles with period {period}" if period else ""
        raise GrowthError(
            f"the solver did not settle in {sol.iterations} iterations (residual {sol.residual:.3g}{cyc})"
        )
    return sol.free_leaf_R


class GrowthError(RuntimeError):
    """A growth that cannot go on (the solver did not converge, no leaf to grow on, ...)."""


@dataclass(frozen=True, slots=True)
class Decision:
    """One module braided on.

    Attributes:
        module, level: the new module.
        port: the leaf port it was braided onto.
        time: when (virtual seconds; for auto-grow the growth clock's estimate).
        source: ``"autogrow"`` or ``"event"`` (an ``add_module`` event).
        share: the port's share of the summed free-leaf R at that moment (NaN for an
            ``add_module`` event with an explicit port).
        best, best_share: the evaluator's own suggestion then and its share (the same as
            ``port`` unless the growth follows given ports, see :func:`grow`).
    """

    module: str
    level: str
    port: str
    time: float
    source: str
    share: float = float("nan")
    best: str | None = None
    best_share: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "module": self.module,
            "level": self.level,
            "port": self.port,
            "time": self.time,
            "source": self.source,
            "share": num(self.share),
            "best": self.best,
            "best_share": num(self.best_share),
        }


@dataclass(frozen=True, slots=True)
class GrowthClock:
    """When auto-grow grows, estimated without running the nodes.

    In the twin a new suggestion is established a moment after a change (the modules must
    report, and the first records after a plug-in carry transients) and auto-grow adds the
    module once it has stayed the suggestion for ``stable_for``. Here each change (the start,
    a growth, an event that changes the suggestion) establishes the suggestion ``settle``
    seconds later, and the module grows ``stable_for`` after that — later when link noise
    topples the suggestion now and then: with ``p`` the estimated chance that it survives one
    check (snapshots of the link-aware steady state, :mod:`vmcbraid.twin.linkstate`) and
    ``N = stable_for / check_every`` checks in a row needed, the expected number of checks
    is ``(1 − p^N) / ((1 − p)·p^N)``.

    Attributes:
        settle: seconds from a change to the new suggestion (default: one check interval
            plus the longest wait between iterations, what the twin needs for every module
            to report once).
    """

    settle: float | None = None

    def settle_for(self, sc: Scenario) -> float:
        if self.settle is not None:
            return self.settle
        return sc.autogrow.check_every + sc.constants.wait_max


@dataclass(slots=True)
class Growth:
    """The result of a growth.

    Attributes:
        scenario: the scenario grown (with the genome used).
        world: the world at the end: placements of every module and the environment after
            the events applied.
        structure: what is plugged into what at the end, each leaf's light and tilt filled in.
        levels: each module's level.
        decisions: the modules braided on, in order.
        time: the virtual time reached (the scenario's duration, or the last growth when
            events are not applied).
        steps: steady states solved.
        stability: for each suggestion, the estimated chance that it survives one of the
            twin's checks under link noise (1: always).
    """

    scenario: Scenario
    world: World
    structure: Structure
    levels: dict[str, str]
    decisions: list[Decision] = field(default_factory=list)
    time: float = 0.0
    steps: int = 0
    stability: list[float] = field(default_factory=list)

    @property
    def ports(self) -> list[str]:
        """The leaf ports grown onto, in order (the decision sequence)."""
        return [d.port for d in self.decisions]


@dataclass
class SteadyStateRequest:
    """What a :class:`GrowthRun` needs solved before it goes on: the steady state of its
    structure in its world now. :meth:`solve` computes it; a caller that batches many runs
    may compute the same from these fields and hand it to :meth:`GrowthRun.answer` (the
    requests of one run in the order they come: they share its snapshots' rng).

    Attributes:
        structure: the structure (with each leaf's light and tilt filled in when ``plan`` is
            None: the solver reads them there).
        plan: the tree plan of a forest (None: a module on several parents, or links off:
            the noise-free ``solver``).
        tilt, light: with ``plan``, each module's φ and λ ``(n, 2)`` in the structure's order.
        genome, constants, link, samples, rng, sensor_noise: what the link-aware steady state
            takes (:func:`~vmcbraid.twin.linkstate.forest_link_state`); ``rng`` is the run's
            :class:`~vmcbraid.twin.tape.NormalTape` (its ``standard_normal`` as a generator's).
        solver: the noise-free steady state (without ``plan``).
        share: the same (not None) for requests of growths that share their world and
            history (:class:`SharedWorlds`): the same structure in the same light, so that
            :func:`solve_together` may solve them together.
    """

    structure: Structure
    plan: TreePlan | None
    tilt: np.ndarray | None
    light: np.ndarray | None
    genome: Genome
    constants: RunConstants
    link: LinkModel
    samples: int
    rng: Normals
    sensor_noise: Any
    solver: SteadyState
    share: Any = None

    def solve(self) -> SolvedSteadyState:
        """The steady state: R at every free leaf, and (through the links) its snapshots."""
        if self.plan is None:
            return SolvedSteadyState(self.solver(self.structure, self.genome, self.constants))
        assert self.tilt is not None and self.light is not None, "a request with a plan has tilt and light"
        st = forest_link_state(
            self.plan,
            self.tilt,
            self.light,
            self.genome,
            self.constants,
            self.link.noise,
            self.link.quantisation,
            self.samples,
            self.rng,
            self.sensor_noise,
        )
        return SolvedSteadyState(st.free_leaf_R(), st)


@dataclass(frozen=True, slots=True)
class SolvedSteadyState:
    """The answer to a :class:`SteadyStateRequest`.

    Attributes:
        free_leaf_R: R at every free leaf.
        snapshots: through the links, the link-aware steady state with its noisy snapshots
            (``ports``, ``samples``: what the growth clock's stability estimate reads); None
            for the noise-free steady state.
    """

    free_leaf_R: dict[str, float]
    snapshots: Any = None


T = TypeVar("T")
Steps = Generator[SteadyStateRequest, SolvedSteadyState, T]
"""A part of a growth run: it asks for steady states (yields requests, is sent the answers)
and returns ``T``."""


@dataclass(slots=True)
class _ChecksRun:
    """The run of the twin's checks the current suggestion has survived (see
    :class:`GrowthClock`): it starts at ``run_start``; ``p`` is the survival per check since
    ``t_last`` (the last ranking)."""

    settle: float
    check_every: float
    since: float = 0.0
    run_start: float = 0.0
    t_last: float = 0.0
    p: float = 1.0

    def establish(self, t: float, p: float) -> None:
        """A new suggestion at ``t`` (a change, a growth, the start): its run starts once it settles."""
        self.since = self.run_start = self.t_last = t + self.settle
        self.p = p

    def carry_on(self, t: float, p: float) -> None:
        """The same suggestion ranked again at ``t``, now surviving a check with ``p``: the
        run went on since the last ranking, toppled now and then with the chance before."""
        c = self.check_every
        a = max(self.t_last, self.run_start)
        if t > a and self.p < 1.0:
            pm = self.p ** ((t - a) / c)
            length = pm * (a - self.run_start) / c + self.p * (1.0 - pm) / (1.0 - self.p)  # expected, in checks
            self.run_start = t - length * c
        self.t_last = max(t, self.t_last)
        self.p = p

    def growth_time(self, autogrow: AutoGrow, n_checks: int) -> float:
        """When auto-grow grows if nothing changes before."""
        c = self.check_every
        length = max(0.0, (self.t_last - self.run_start) / c)
        extra = (_expected_checks(length, self.p, n_checks) - (n_checks - length)) * c
        return policy.earliest_growth(autogrow, self.run_start + autogrow.stable_for + max(0.0, extra))


SUN_BLOCK = 64
"""At most this many steps of the sun are ranked together (:meth:`GrowthRun._sun_candidates`)."""


@dataclass(slots=True)
class _SunBlock:
    """The coming steps of the sun ranked at once, on the structure and world of ``version``:
    at each of ``times`` the expected R at the free leaves (``R``, a row per step) and the
    snapshots (``samples``, ``samples_per`` rows per step), each step drawing ``normals``
    numbers of the run's tape; the free leaves a module may be braided on (``allowed``) and,
    per step, each one's chance to survive a check as the suggestion (``survive``; None:
    :meth:`GrowthRun._survival` says 1 without counting); ``next`` is the next step to hand out."""

    version: int
    times: list[float]
    ports: list[str]
    R: np.ndarray
    samples: np.ndarray
    samples_per: int
    normals: int
    allowed: frozenset[str]
    survive: list[dict[str, float]] | None
    rows: list[list[float]]
    order: list[list[int]]
    totals: list[float]
    next: int = 0


class GrowthRun:
    """One growth of the fast evaluator, step by step (see the module docstring).

    The run asks for one steady state at a time (:attr:`pending`, a
    :class:`SteadyStateRequest`) and goes on when it is given the answer (:meth:`answer`);
    :meth:`run` answers every request itself and returns the :class:`Growth`. Many runs
    (genomes, environments) can be stepped side by side and their requests solved together.
    ``grow(scenario, ...)`` is ``GrowthRun(scenario, ...).run()``.

    Args: as :func:`grow`.

    Raises:
        ConfigError: an event the evaluator cannot apply (crash, restart), at construction.
        GrowthError: the solver did not converge (from :meth:`SteadyStateRequest.solve`), or
            no leaf to grow on.
    """

    def __init__(
        self,
        scenario: Scenario,
        genome: Genome | None = None,
        *,
        max_modules: int | None = None,
        events: bool = True,
        environment: Environment | None = None,
        noise: float = 0.0,
        seed: int | Sequence[int] | None = None,
        clock: GrowthClock = GrowthClock(),
        solver: SteadyState = free_leaf_steady_state,
        links: bool = True,
        stability_samples: int = 128,
        stability_seed: int | Sequence[int] = 0,
        follow: Sequence[str] | None = None,
        worlds: SharedWorlds | None = None,
    ) -> None:
        sc = self.scenario = scenario if genome is None else replace(scenario, genome=genome)
        ag = autogrow_settings(sc, max_modules)
        if max_modules is None and not sc.autogrow.enabled:
            ag = replace(ag, enabled=False, max_modules=0)
        self.autogrow = ag
        env = sc.environment if environment is None else environment  # a value: never changed
        # the world's clock is the growth clock's time: the sun (if any) stands where it stands then
        self._now = 0.0
        self._sun_step = env.sun.step() if env.sun is not None else math.inf
        self.structure = Structure()
        self.levels: dict[str, str] = {}
        # growths in one room share their world while they place the same modules (not under a sun: its clock is the run's)
        self._worlds = worlds.joined(env, sc) if worlds is not None and env.sun is None else None
        self._world_key: tuple[Any, ...] = ("start",)
        start = self._worlds.get(self._world_key) if self._worlds is not None else None
        self.world = start or World(env, sc.self_shading, clock=(lambda: self._now) if env.sun is not None else None)
        for decl in sc.modules:
            _place(self.world if start is None else None, self.structure, self.levels, decl)
        if self._worlds is not None and start is None:
            self._worlds.put(self._world_key, self.world)
        for decl in sc.modules:
            for p in decl.parents:
                self.structure.attach(decl.id, p)
        self._plant = _Plant(self.world, self.structure, self.levels)
        self.noise = noise
        self._rng = np.random.default_rng(_seed_words(seed)) if noise > 0.0 else None
        self._reserved_ids = policy.event_ids(sc.events)
        self.growth = Growth(sc, self.world, self.structure, self.levels)
        self.solver = solver
        self.links = links
        self.stability_samples = stability_samples
        self._sensor_noise = leaf_noise(sc.sensors.light_noise, sc.sensors.accel_noise)
        self._n_checks = max(1, math.ceil(ag.stable_for / ag.check_every - 1e-9))
        # the snapshots' normals: the stream of default_rng(seed words), shared by every growth of the same seed
        self._snap_rng = NormalTape([*_seed_words(stability_seed), 104729])
        self._snapshot: Any = None
        self._checks = _ChecksRun(clock.settle_for(sc), ag.check_every)
        self._forced = None if follow is None else list(follow)
        self._pending_events = [e for e in sc.events if events]
        for e in self._pending_events:
            if e.action not in EVALUATED_ACTIONS:
                raise ConfigError(
                    f"the growth evaluator applies world events, add_module, remove_module, unplug and replug; a "
                    f"{e.action!r} event needs the asynchronous twin (vmcbraid twin run)",
                    source=sc.source,
                    key=f"event[{e.index}].action",
                )
        self._next_tick = math.inf
        self._block: _SunBlock | None = None
        self._survivals: dict[str, float] | None = None  # from a block: each leaf's chance as the suggestion
        self._steps = self._story()
        self.pending: SteadyStateRequest | None = None
        self._go(None)

    # --- the world, shared with growths that placed the same modules -----------------------
    def _set_world(self, world: World) -> None:
        self.world = self._plant.world = self.growth.world = world

    def _change_world(self, key: tuple[Any, ...], change: Callable[[World], None] | None) -> None:
        """Change the world by ``change`` (``key`` names the change; None: the world stays as
        it is, the structure changed): in a world of its own, or — shared — into the world
        that a growth with the same history made already, or into a copy changed here and
        kept for the others."""
        if self._worlds is None:
            if change is not None:
                change(self.world)
            return
        key = (*self._world_key, key)
        world = self._worlds.get(key)
        if world is None:
            if change is None:
                world = self.world
            else:
                world = self.world.copy()
                change(world)
            self._worlds.put(key, world)
        self._set_world(world)
        self._world_key = key

    def _braid(self, decl: ModuleDecl) -> None:
        """Add ``decl``'s module to the structure and place it in the world (not yet plugged in)."""
        self.structure.add_module(decl.id, decl.level)
        self.levels[decl.id] = decl.level
        placement = _placement(decl)
        self._change_world(
            (
                "place",
                decl.id,
                decl.level,
                placement.mount,
                tuple(decl.parents),
                tuple(decl.position),
                decl.lean,
                decl.lean_azimuth,
                decl.turn,
            ),
            lambda w: w.place(placement),
        )

    def _event(self, ev: Event) -> None:
        """Apply a timed event (not ``add_module``): a world event to the (shared) world, the
        others to the structure (the world of its own from a removal on)."""
        if self._worlds is not None and ev.action in WORLD_ACTIONS:
            before = self.world

            def change(world: World) -> None:
                self._plant.world = world
                try:
                    EVENTS[ev.action].run(self._plant, ev)  # type: ignore[arg-type]  # the plant does the events it applies
                finally:
                    self._plant.world = before

            self._change_world(("event", ev.index), change)
            return
        if self._worlds is not None and ev.action not in ("unplug", "replug"):  # it changes the world its own way
            self._set_world(self.world.copy())
            self._worlds = None
        EVENTS[ev.action].run(self._plant, ev)  # type: ignore[arg-type]  # as above
        if self._worlds is not None:  # the same world, another structure: part of the history
            self._change_world(("event", ev.index), None)

    # --- driving the run -----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """The growth is over (:attr:`result` is its outcome)."""
        return self.pending is None

    @property
    def result(self) -> Growth:
        """The growth, once :attr:`done`."""
        if not self.done:
            raise RuntimeError("the growth has not finished: answer its pending request first")
        return self.growth

    def answer(self, solved: SolvedSteadyState) -> None:
        """Give the run the answer to :attr:`pending`; it goes on to its next request or its end."""
        if self.pending is None:
            raise RuntimeError("the growth has finished: it has no request to answer")
        self._go(solved)

    def run(self) -> Growth:
        """Answer every request (:meth:`SteadyStateRequest.solve`) and return the growth."""
        while self.pending is not None:
            self._go(self.pending.solve())
        return self.growth

    def _go(self, solved: SolvedSteadyState | None) -> None:
        try:
            self.pending = self._steps.send(solved) if solved is not None else next(self._steps)
        except StopIteration:
            self.pending = None

    # --- the steps ---------------------------------------------------------------------------
    def _rank(self, needed: bool = True) -> Steps[list[LeafRank]]:
        """The free leaves ranked by the steady state of the structure in the world now (a
        generator: it asks for the steady state, then returns the ranking). Not ``needed``
        (nothing can grow any more): only the sensor noise is drawn, so that the draws after
        it stay the same."""
        self._block = None  # the sun's steps ranked ahead were for the structure and world before
        self._survivals = None
        if not needed and self._rng is None:  # no ranking and no sensor noise to draw: the light is not read
            self._snapshot = None
            return []
        index, light, tilt = self.world.leaf_values()
        if self._rng is not None:
            light = np.clip(light + self._rng.normal(0.0, self.noise, light.shape), 0.0, 1.0)
            tilt = np.clip(tilt + self._rng.normal(0.0, self.noise, tilt.shape), 0.0, 1.0)
        self._snapshot = None
        if not needed:
            return []
        self.growth.steps += 1
        structure, sc = self.structure, self.scenario
        share = None if self._worlds is None else (id(self._worlds), self._world_key)
        if not self.links:
            plan = None
        elif self._worlds is not None:  # the plan of the structure this history made (one per history)
            plan = self._worlds.plan(self._world_key, structure)
        else:
            plan = TreePlan.of(structure)
        rows_tilt = rows_light = None
        if plan is None:  # the noise-free steady state (a module on several parents always)
            _set_sensors(structure, index, light, tilt)
        else:
            rows = np.fromiter((index[m.id] for m in structure), dtype=np.intp, count=len(structure))
            rows_tilt, rows_light = tilt[rows], light[rows]
        request = SteadyStateRequest(
            structure,
            plan,
            rows_tilt,
            rows_light,
            sc.genome,
            sc.constants,
            sc.link,
            self.stability_samples,
            self._snap_rng,
            self._sensor_noise,
            self.solver,
            share,
        )
        solved = yield request
        self._snapshot = solved.snapshots
        if plan is None:
            return rank_free_leaves(solved.free_leaf_R)
        return rank_free_leaves(solved.free_leaf_R, _port_key)

    def _sun_candidates(self, now: float, horizon: float) -> list[LeafRank] | None:
        """The candidates (:meth:`_candidates` of :meth:`_rank`) at a step of the sun (at
        ``now``, nothing else changed since the last ranking), from a block of the sun's coming
        steps ranked at once (before ``horizon`` seconds, when an event is due). Only the light
        changes from one step to the next: the rays of the room light, the lamps and the tubes
        stay, the sun's own rays are traced for all the steps in one go, the link-aware states
        and their snapshots are solved for all of them together (each step's snapshots from the
        numbers of the run's tape it would have drawn), and so are the chances that each leaf,
        as the suggestion, survives a check (:meth:`_survival`). The same rankings, snapshots
        and chances as step by step. None: rank as usual (a growth noise, no links, a module on
        several parents, the sun rising or setting now)."""
        b = self._block
        if b is None or b.next >= len(b.times) or b.times[b.next] != now or b.version != self.world.version:
            b = self._block = self._new_sun_block(now, horizon)
            if b is None:
                return None
        i = b.next
        b.next += 1
        self.growth.steps += 1
        self._snap_rng.skip(b.normals)
        m = b.samples_per
        self._snapshot = LinkState(b.ports, b.R[i], b.samples[i * m : (i + 1) * m])
        self._survivals = b.survive[i] if b.survive is not None else None
        # rank_free_leaves' ranking of the step, its order worked out for the block (the same shares)
        row, total, ports = b.rows[i], b.totals[i], b.ports
        if total > 0:
            return [LeafRank(ports[j], row[j], row[j] / total) for j in b.order[i]]
        even = 1.0 / len(ports)
        return [LeafRank(ports[j], row[j], even) for j in b.order[i]]

    def _new_sun_block(self, now: float, horizon: float) -> _SunBlock | None:
        """Rank the sun's steps from ``now`` on (see :meth:`_sun_candidates`)."""
        if self._rng is not None or not self.links or not math.isfinite(self._sun_step):
            return None
        structure, sc = self.structure, self.scenario
        plan = TreePlan.of(structure)
        if plan is None:
            return None
        t_grow = self._checks.growth_time(self.autogrow, self._n_checks)
        # the coming rankings: the sun's steps and the inert events before the horizon, in the
        # order the story meets them (an event first at a step's time: it takes the step)
        marks = [e.at for e in self._pending_events if e.action in INERT_ACTIONS and now <= e.at < horizon]
        times, t, tick, j = [now], now, self._next_tick, 0
        while len(times) < SUN_BLOCK:
            if j < len(marks) and marks[j] <= tick:
                t = marks[j]
                j += 1
                if t >= tick:
                    tick = _tick_after(t, self._sun_step)
            else:
                t = tick
                tick = _tick_after(t, self._sun_step)
            if t >= horizon or t > sc.duration:
                break
            if t > t_grow and len(times) >= 4:  # a growth is due: the steps after it would be wasted
                break
            times.append(t)
        values = self.world.leaf_values_with_sun_at(times)
        if values is None:
            return None
        index, lights, tilt = values
        del times[len(lights) :]  # the sun rises or sets after these
        T = len(times)
        rows = np.fromiter((index[m.id] for m in structure), dtype=np.intp, count=len(structure))
        link, M = sc.link, self.stability_samples
        noisy = link.noise > 0.0 or link.quantisation > 0.0
        k = normals_per_state(len(structure), M, self._sensor_noise) if noisy and M else 0
        normals = self._snap_rng.peek(k * T).reshape(T, k) if k else None
        R, samples = forest_link_block(
            plan,
            tilt[rows],
            lights[:, rows],
            sc.genome,
            sc.constants,
            link.noise,
            link.quantisation,
            M,
            normals,
            self._sensor_noise,
        )
        ports = list(plan.ports)
        allowed = frozenset(r.port for r in self._candidates([LeafRank(p, 0.0, 0.0) for p in ports]))
        survive = None
        if len(samples) and len(allowed) >= 2:  # each leaf's chance to survive a check as the suggestion
            cols = [i for i, p in enumerate(ports) if p in allowed]
            survive = [dict(zip(ports, row)) for row in _chances(samples, cols, self.autogrow.margin, T).tolist()]
        # each step's ranking (rank_free_leaves: most R first, ties in the ports' natural order) for the block,
        # as positions among the ports of the allowed ones, and each step's sum of R in the ports' order
        rows = R.tolist()
        rank = np.empty(len(ports), dtype=np.intp)
        rank[sorted(range(len(ports)), key=lambda j: _port_key(ports[j]))] = np.arange(len(ports))
        ok = [p in allowed for p in ports]
        order = [[j for j in o if ok[j]] for o in np.lexsort((np.broadcast_to(rank, R.shape), -R), axis=-1).tolist()]
        return _SunBlock(
            self.world.version,
            times,
            ports,
            R,
            samples,
            len(samples) // T,
            k,
            allowed,
            survive,
            rows,
            order,
            [sum(r) for r in rows],
        )

    def _horizon(self) -> float:
        """The time of the next pending event that changes something (the sun's steps ranked
        ahead end there)."""
        return next((e.at for e in self._pending_events if e.action not in INERT_ACTIONS), math.inf)

    def _can_still_grow(self) -> bool:
        """Whether a ranking can still be used: auto-grow has not reached the budget, or a
        later add_module event braids onto the suggested leaf."""
        return policy.within_budget(self.autogrow, len(self.structure)) or any(
            e.action == "add_module" and e.params["parent"] == [SUGGESTED] for e in self._pending_events
        )

    def _reserved(self) -> frozenset[str]:
        """Leaves that later events need (the policy's): neither auto-grow nor a suggested
        add takes them, as in the twin."""
        return policy.reserved_ports(self._pending_events, self._plant.unplugged)

    def _candidates(self, r: list[LeafRank]) -> list[LeafRank]:
        """The policy's candidates among ``r`` (with shared worlds: the leaves the policy allows
        on the structure of this history, worked out once per history)."""
        reserved, max_depth = self._reserved(), self.autogrow.max_depth
        if self._worlds is None or not r:
            return policy.candidates(r, self.structure, reserved, max_depth)
        key = (self._world_key, reserved, max_depth)
        known = self._worlds.allowed.get(key)
        if known is None or not all(x.port in known[0] for x in r):
            ok = policy.candidates(r, self.structure, reserved, max_depth)
            self._worlds.allowed[key] = known = (frozenset(x.port for x in r), frozenset(x.port for x in ok))
            return ok
        allowed = known[1]
        return [x for x in r if x.port in allowed]

    def _survival(self, sug: LeafRank | None, allowed: list[LeafRank]) -> float:
        """The estimated chance that ``sug`` survives one of the twin's checks: the checks
        see snapshots, and in each the suggestion survives only while no allowed leaf's
        share beats it by more than ``margin``."""
        st = self._snapshot
        if sug is None or st is None or len(allowed) < 2 or st.samples.shape[0] == 0:
            return 1.0
        if self._survivals is not None:  # counted for the block of the sun's steps
            p = self._survivals[sug.port]
            self.growth.stability.append(p)
            return p
        col = {p: i for i, p in enumerate(st.ports)}
        p = float(_chances(st.samples, [col[x.port] for x in allowed], self.autogrow.margin, 1)[0, col[sug.port]])
        self.growth.stability.append(p)
        return p

    def _advance(self, t: float) -> float:
        self._now = t
        if t >= self._next_tick:
            self._next_tick = _tick_after(t, self._sun_step)
        return t

    def _story(self) -> Steps[None]:
        """The growth from the start to its end, asking for each steady state on the way."""
        sc, ag, out, checks = self.scenario, self.autogrow, self.growth, self._checks
        structure, levels, pending, forced = (self.structure, self.levels, self._pending_events, self._forced)
        end = sc.duration
        current = self._candidates((yield from self._rank()))
        suggested = current[0] if current else None
        checks.establish(0.0, self._survival(suggested, current))  # established a moment after the start
        now = 0.0
        self._next_tick = _tick_after(0.0, self._sun_step)  # when the sun moves on (never without a sun)
        while True:
            can_grow = suggested is not None and policy.within_budget(ag, len(structure))
            t_grow = checks.growth_time(ag, self._n_checks) if can_grow else math.inf
            t_event = pending[0].at if pending else math.inf
            # the sun moving on changes the light like a world event (growth first at equal times:
            # the modules' records do not show the new light yet)
            t_sun = (
                self._next_tick
                if self._next_tick < t_grow and self._next_tick < t_event and self._can_still_grow()
                else math.inf
            )
            if (pending and t_event <= t_grow and t_event <= end) or t_sun <= end:  # events first at equal times
                if t_sun < t_event:
                    now = self._advance(t_sun)
                    new = self._sun_candidates(now, self._horizon())
                    if new is None:
                        new = self._candidates((yield from self._rank(self._can_still_grow())))
                else:
                    ev = pending.pop(0)
                    now = self._advance(ev.at)
                    new = None
                    if ev.action == "add_module":
                        yield from self._add_module_event(ev, self._reserved())
                    else:
                        try:
                            self._event(ev)
                        except ConfigError as exc:
                            raise sc.error(f"at {ev.at:g} s: {exc.message}", exc.key, ev.index) from None
                        if ev.action in INERT_ACTIONS and self._can_still_grow():
                            new = self._sun_candidates(now, self._horizon())
                    if new is None:
                        new = self._candidates((yield from self._rank(self._can_still_grow())))
                current = new
                top = policy.keep_with_margin(new, suggested.port if suggested is not None else None, ag.margin)
                if top is None or suggested is None or top.port != suggested.port:
                    checks.establish(now, self._survival(top, new))
                else:
                    checks.carry_on(now, self._survival(top, new))
                suggested = top
                continue
            if t_grow > end or not can_grow:
                break
            assert suggested is not None
            now = self._advance(t_grow)
            best = suggested
            if forced is not None:
                if not forced:
                    break
                suggested = _forced(forced.pop(0), current, structure)
            port = LeafPort.parse(suggested.port)
            level = policy.child_level(levels[port.module], ag.max_level)
            mid = policy.next_id(structure, self._reserved_ids)
            self._braid(ModuleDecl(mid, level, (suggested.port,)))
            structure.attach(mid, port)
            out.decisions.append(
                Decision(mid, level, suggested.port, now, "autogrow", suggested.share, best.port, best.share)
            )
            current = self._candidates((yield from self._rank(self._can_still_grow())))
            suggested = current[0] if current else None
            checks.establish(now, self._survival(suggested, current))
        out.time = end
        self._advance(end)  # the world as it is at the end (where the sun stands then)
        _fill_sensors(self.world, structure)  # (the world may be one shared with other growths: see SharedWorlds)

    def _add_module_event(self, ev: Event, reserved: frozenset[str]) -> Steps[None]:
        """An ``add_module`` event: the module braided on where it says (or at the suggested
        leaf of the moment: a ranking), recorded as a decision."""
        sc, structure, forced = self.scenario, self.structure, self._forced
        p = ev.params
        parents = list(p["parent"])
        share = best_share = float("nan")
        best = None
        if parents == [SUGGESTED]:
            # the twin takes the suggestion of the moment, without max_depth or hysteresis
            r = policy.candidates((yield from self._rank()), structure, reserved)
            if not r:
                raise GrowthError(f"event[{ev.index}] at {ev.at:g} s: no free leaf to braid onto")
            best, best_share = r[0].port, r[0].share
            chosen = r[0] if forced is None or not forced else _forced(forced.pop(0), r, structure)
            parents, share = [chosen.port], chosen.share
        elif forced:
            forced.pop(0)
        decl = ModuleDecl(
            p["id"],
            p["level"],
            tuple(parents),
            tuple(p.get("position", (0.0, 0.0, 0.0))),
            p.get("lean", 0.0),
            p.get("lean_azimuth", 180.0),
            p.get("turn", 0.0),
        )
        try:
            self._braid(decl)
            for port in parents:
                structure.attach(decl.id, port)
        except ConfigError as exc:
            raise sc.error(f"at {ev.at:g} s: {exc.message}", "parent", ev.index) from None
        self.growth.decisions.append(
            Decision(decl.id, decl.level, parents[0], ev.at, "event", share, best or parents[0], best_share)
        )


def grow(
    scenario: Scenario,
    genome: Genome | None = None,
    *,
    max_modules: int | None = None,
    events: bool = True,
    environment: Environment | None = None,
    noise: float = 0.0,
    seed: int | Sequence[int] | None = None,
    clock: GrowthClock = GrowthClock(),
    solver: SteadyState = free_leaf_steady_state,
    links: bool = True,
    stability_samples: int = 128,
    stability_seed: int | Sequence[int] = 0,
    follow: Sequence[str] | None = None,
) -> Growth:
    """Grow ``scenario``'s starting structure under its auto-grow rules, by steady states.

    Args:
        scenario: the environment, starting structure, constants, events and auto-grow rules.
        genome: the genome (default: the scenario's).
        max_modules: the module budget (default: ``autogrow.max_modules``); auto-grow is on
            even when the scenario does not enable it, unless the budget is already reached.
        events: apply the scenario's timed events (world events and ``add_module``) at the
            growth clock's times. Growth ends at the budget or at the scenario's duration,
            whichever comes first, as in the twin.
        environment: use this environment instead of the scenario's (a variant); it is
            copied, never changed.
        noise: standard deviation of a Gaussian noise added to each leaf's light and tilt at
            every step (0: none). ``seed`` seeds it.
        clock: estimates when auto-grow grows (see :class:`GrowthClock`).
        solver: the noise-free steady-state function (default :func:`free_leaf_steady_state`).
        links: take the steady state as the modules see it through the scenario's links
            (``[link]`` noise and quantisation, :mod:`vmcbraid.twin.linkstate`) rather than
            the noise-free one; both are the same when the links are ideal. Structures with
            a module on several parents always use ``solver``.
        stability_samples: with ``links``, snapshots drawn per step to estimate how often
            the suggestion survives a check of the twin's auto-grow; a suggestion that link
            noise keeps toppling takes longer to grow (see :class:`GrowthClock`). 0: never.
        stability_seed: seeds those snapshots (an integer or a sequence of integers).
        follow: braid onto these ports in this order instead of the suggestions (auto-grow
            and ``add_module`` at the suggested leaf alike), and record the evaluator's own
            suggestion at each step beside them (``Decision.best``): how another growth's
            decisions compare with the steady states on the same structures. Growth stops
            when the list is used up.

    Raises:
        ConfigError: an event the evaluator cannot apply (crash, restart, unplug, replug).
        GrowthError: the solver did not converge.
    """
    return GrowthRun(
        scenario,
        genome,
        max_modules=max_modules,
        events=events,
        environment=environment,
        noise=noise,
        seed=seed,
        clock=clock,
        solver=solver,
        links=links,
        stability_samples=stability_samples,
        stability_seed=stability_seed,
        follow=follow,
    ).run()


def solve_together(requests: Sequence[SteadyStateRequest]) -> list[SolvedSteadyState | Exception]:
    """The answers to ``requests`` (of different runs), in order; a request that cannot be
    solved gets its error in its place. Requests of growths that share their world and
    history (:attr:`SteadyStateRequest.share`) and draw their snapshots from the same point
    of the same stream are solved in one go (:func:`~vmcbraid.twin.linkstate.forest_link_states`),
    each with the answer its own :meth:`~SteadyStateRequest.solve` gives."""
    out: list[SolvedSteadyState | Exception | None] = [None] * len(requests)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, r in enumerate(requests):
        if r.share is not None and r.plan is not None and isinstance(r.rng, NormalTape):
            key = (r.share, r.rng.stream_id, r.rng.position, r.samples, r.link, r.sensor_noise, r.constants)
            groups.setdefault(key, []).append(i)
    for idx in groups.values():
        if len(idx) < 2:
            continue
        first = requests[idx[0]]
        same = [i for i in idx if _same_light(requests[i], first)]
        if len(same) < 2:
            continue
        try:
            _solve_shared([requests[i] for i in same], out, same)
        except Exception:  # solved one by one below, each with its own error
            for i in same:
                out[i] = None
    answers: list[SolvedSteadyState | Exception] = []
    for r, a in zip(requests, out):
        if a is None:
            try:
                a = r.solve()
            except Exception as exc:  # the run's own failure, for its caller
                a = exc
        answers.append(a)
    return answers


def _same_light(a: SteadyStateRequest, b: SteadyStateRequest) -> bool:
    """Whether the two requests (with plans) give their modules the same tilt and light."""
    return (
        a.tilt is not None
        and b.tilt is not None
        and a.light is not None
        and b.light is not None
        and np.array_equal(a.light, b.light)
        and np.array_equal(a.tilt, b.tilt)
    )


def _solve_shared(group: list[SteadyStateRequest], out: list[Any], where: list[int]) -> None:
    """The requests of ``group`` (the same structure, light and snapshot numbers; genomes of
    their own) solved together into ``out`` at ``where``; each run's tape moves on as its own
    :meth:`SteadyStateRequest.solve` would move it."""
    r = group[0]
    assert r.plan is not None and r.tilt is not None and r.light is not None and isinstance(r.rng, NormalTape)
    link, M = r.link, r.samples
    noisy = (link.noise > 0.0 or link.quantisation > 0.0) and M > 0
    k = normals_per_state(len(r.plan.order), M, r.sensor_noise) if noisy else 0
    states = forest_link_states(
        r.plan,
        r.tilt,
        r.light,
        [q.genome for q in group],
        r.constants,
        link.noise,
        link.quantisation,
        M,
        r.rng.peek(k) if k else None,
        r.sensor_noise,
    )
    for q, i, st in zip(group, where, states):
        if k:
            tape = q.rng
            assert isinstance(tape, NormalTape)
            tape.skip(k)
        out[i] = SolvedSteadyState(st.free_leaf_R(), st)


def grow_together(runs: Sequence[GrowthRun]) -> list[Growth | Exception]:
    """Run ``runs`` side by side to their ends: at each round every unfinished run's pending
    steady state is solved together (:func:`solve_together`) and answered. Returns each run's
    growth, or the error that ended it (the same as its own :meth:`GrowthRun.run` raises).
    Runs of one room given one :class:`SharedWorlds` share their worlds while their histories
    are the same."""
    out: list[Growth | Exception | None] = [r.growth if r.done else None for r in runs]
    active = [i for i, r in enumerate(runs) if not r.done]
    while active:
        answers = solve_together([runs[i].pending for i in active])  # type: ignore[misc]  # an active run has one
        still = []
        for i, a in zip(active, answers):
            if isinstance(a, Exception):
                out[i] = a
                continue
            try:
                runs[i].answer(a)
            except Exception as exc:  # the run's own failure, for its caller
                out[i] = exc
                continue
            if runs[i].done:
                out[i] = runs[i].growth
            else:
                still.append(i)
        active = still
    return out  # type: ignore[return-value]  # no None left: every run has ended


_port_key = lru_cache(maxsize=4096)(natural_key)
"""The ranking's order of port names, cached (a growth ranks the same names at every step)."""


def _chances(samples: np.ndarray, cols: list[int], margin: float, T: int) -> np.ndarray:
    """Each free leaf's chance to survive a check as the suggestion, ``(T, F)``, from ``T``
    moments' snapshots (``samples``, ``(T · M, F)``, moment after moment): the share of the
    ``M`` snapshots of its moment in which no allowed leaf (``cols``) beats its share of the
    summed R by more than ``margin``."""
    F = samples.shape[1]
    total = sum_last(samples)[:, None]
    positive = total > 0.0
    if positive.all():
        shares = samples / total
    else:
        shares = np.where(positive, samples / np.where(positive, total, 1.0), 1.0 / F)
    best = max_last(shares if len(cols) == F else shares[:, cols])
    ok = (best[:, None] - shares <= margin).reshape(T, -1, F)
    M = ok.shape[1]
    # counted along the snapshots laid out last (numpy counts along a short middle axis slowly)
    return np.count_nonzero(np.ascontiguousarray(ok.transpose(0, 2, 1)), axis=2) / M


def _expected_checks(length: float, p: float, n: int) -> float:
    """Expected checks until a run of ``n`` surviving checks is complete, from a run of
    ``length``, each check survived with chance ``p``:
    ``(1 − p^n)/((1 − p)·p^n) − (1 − p^L)/((1 − p)·p^L)``."""
    if p >= 1.0:
        return max(0.0, n - length)
    if p <= 0.0:
        return math.inf
    try:
        full = (1.0 - p**n) / ((1.0 - p) * p**n)
        done = (1.0 - p**length) / ((1.0 - p) * p**length) if length > 0.0 else 0.0
    except (OverflowError, ZeroDivisionError):
        return math.inf
    return max(0.0, full - done)


def _tick_after(t: float, step: float) -> float:
    """The first time after ``t`` at which the world's sun, recomputed every ``step``
    seconds (:meth:`World.sun_time`), stands somewhere else; infinite for no sun."""
    if not math.isfinite(step):
        return math.inf
    k = math.floor(t / step) + 1
    tick = k * step
    while tick // step < k:  # the world computes the step as clock // step
        tick = math.nextafter(tick, math.inf)
    return tick


def _forced(port: str, ranking: list[LeafRank], structure: Structure) -> LeafRank:
    for r in ranking:
        if r.port == port:
            return r
    raise GrowthError(f"cannot follow {port!r}: not a free leaf of the structure ({len(structure)} modules)")


def _seed_words(seed: int | Sequence[int] | None) -> list[int]:
    if seed is None:
        return [0]
    if isinstance(seed, int):
        return [seed]
    return [int(x) for x in seed]


def _place(world: World | None, structure: Structure, levels: dict[str, str], decl: ModuleDecl) -> None:
    """Add ``decl``'s module to the structure and (unless None) place it in ``world``."""
    structure.add_module(decl.id, decl.level)
    levels[decl.id] = decl.level
    if world is not None:
        world.place(_placement(decl))


def _placement(decl: ModuleDecl) -> Placement:
    mount = None
    if decl.parents:
        first = LeafPort.parse(decl.parents[0])
        mount = (first.module, first.leaf)
    return Placement(decl.id, decl.level, mount, decl.position, decl.lean, decl.lean_azimuth, decl.turn)


class SharedWorlds:
    """The worlds of growths in one room, shared while their histories are the same.

    Growths of a population in one room braid the same first modules more often than not:
    their worlds are then the same, and so is their light. Runs given one ``SharedWorlds``
    (:class:`GrowthRun`'s ``worlds``) keep each world they make under the history that made it
    (the modules placed and the world events applied, in order); a run whose history is one
    seen before takes that world instead of computing it again, and a run that goes its own
    way continues in a copy. A world once kept is never changed, so every growth sees the
    world it would have had alone. The structure's tree plan is made once per history too, and
    the requests of runs with the same history carry the same :attr:`SteadyStateRequest.share`,
    so that :func:`solve_together` solves their link-aware states in one go. Not under a sun
    (the sun stands where the run's own clock says). ``kept``: how many worlds it holds.
    """

    def __init__(self) -> None:
        self._worlds: dict[tuple[Any, ...], World] = {}
        self._plans: dict[tuple[Any, ...], TreePlan | None] = {}
        self.allowed: dict[tuple[Any, ...], tuple[frozenset[str], frozenset[str]]] = {}
        """Per history, reserved leaves and depth limit: the leaves ranked and those the policy allows."""
        self._room: tuple[Environment, bool, tuple[ModuleDecl, ...]] | None = None

    @property
    def kept(self) -> int:
        return len(self._worlds)

    def joined(self, environment: Environment, scenario: Scenario) -> SharedWorlds:
        """This, for a growth of ``scenario`` in ``environment`` (the room every growth given it must share)."""
        room = (environment, scenario.self_shading, tuple(scenario.modules))
        if self._room is None:
            self._room = room
        elif self._room != room:
            raise ValueError("growths that share worlds must grow the same modules in the same room")
        return self

    def get(self, key: tuple[Any, ...]) -> World | None:
        return self._worlds.get(key)

    def put(self, key: tuple[Any, ...], world: World) -> None:
        self._worlds[key] = world

    def plan(self, key: tuple[Any, ...], structure: Structure) -> TreePlan | None:
        """The tree plan of ``structure``, the structure of the history ``key`` (made once per history)."""
        if key not in self._plans:
            self._plans[key] = TreePlan.of(structure)
        return self._plans[key]


def _fill_sensors(world: World, structure: Structure) -> None:
    """Each leaf's λ and φ from the world (:meth:`World.leaf_values`)."""
    _set_sensors(structure, *world.leaf_values())


def _set_sensors(structure: Structure, index: dict[str, int], light: np.ndarray, tilt: np.ndarray) -> None:
    lt, tt = light.tolist(), tilt.tolist()
    for m in structure:
        i = index[m.id]
        m.light = (lt[i][0], lt[i][1])
        m.tilt = (tt[i][0], tt[i][1])


def twin_decisions(twin: Any) -> list[tuple[float, str, str]]:
    """The modules a finished :class:`~vmcbraid.twin.engine.Twin` braided on, in order:
    ``(time, module, port)`` for auto-grow and for ``add_module`` events alike."""
    out = [(t, m, p) for t, m, p in twin.grown]
    for ph in twin.phases:
        if ph.action == "add_module" and "module" in ph.result:
            port = ph.result["port"]
            out.append((ph.at, ph.result["module"], port if isinstance(port, str) else port[0]))
    return sorted(out, key=lambda x: x[0])
