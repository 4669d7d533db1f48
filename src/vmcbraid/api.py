"""The Python API: what a notebook needs, re-exported by ``vmcbraid`` (``vmcbraid.solve``, ...).

Each function is a thin, documented door onto the code the command line runs — the same
readers, solver, twin and figures — so a notebook gets the same answers and the same clear
errors (:class:`~vmcbraid.model.ConfigError` naming the file, the line and the key):

* structures: :func:`load_structure`, :func:`load_genome`, :func:`solve`, :func:`steady_states`
  (what ``vmcbraid solve`` computes);
* the digital twin: :func:`load_scenario`, :func:`run_scenario` (``vmcbraid twin run``);
* logs: :func:`read_log` (a module or station CSV, a recording or a run's folder as a pandas
  DataFrame, checked as ``vmcbraid plot`` checks it);
* figures: :func:`module_figure`, :func:`growth_figure`, :func:`save_figure` (``vmcbraid plot``).

Paths may be given as ``str`` or :class:`pathlib.Path`. pandas and matplotlib are imported
only by the functions that need them (``pip install 'vmc-braid[notebook]'``). See docs/api.md.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .files import load_genome as _read_genome
from .files import load_structure as _read_structure
from .model import CompiledStructure, ConfigError, Genome, RunConstants, Solution, Structure
from .model import solve as _solve
from .model.genome import leaves_warning
from .model.multistart import SteadyStates
from .model.multistart import steady_states as _steady_states
from .model.reader import check_integer, require_number

if TYPE_CHECKING:
    import pandas
    from matplotlib.figure import Figure

    from .twin.engine import Twin
    from .twin.scenario import Scenario
    from .views.figures import FigureStyle, Slot
    from .views.logs import Log

PathLike = str | os.PathLike[str]

__all__ = [
    "TwinRun",
    "growth_figure",
    "load_genome",
    "load_scenario",
    "load_structure",
    "module_figure",
    "read_log",
    "run_scenario",
    "save_figure",
    "solve",
    "steady_states",
]


def _need(module: str, what: str) -> Any:
    """Import an optional package, or say which extra brings it."""
    from importlib import import_module

    try:
        return import_module(module)
    except ImportError as exc:
        raise ImportError(
            f"{what} needs {module.split('.')[0]} ({exc}); install it with: pip install 'vmc-braid[notebook]'"
        ) from exc


# --- structures and genomes ---------------------------------------------------------------------


def load_structure(path: PathLike) -> tuple[Structure, RunConstants]:
    """Read a structure file (``vmcbraid.structure``) and the run constants of its ``[constants]`` table.

    What the table does not give follows the one default rule of docs/model.md (σ = 1/16).

    Example::

        structure, constants = vmcbraid.load_structure("examples/paper-five-modules.toml")
        structure.ids            # ['RPN1', 'RPN2', ...]

    Raises:
        ConfigError: the file is missing or bad, naming the file, line and key.
    """
    return _read_structure(path)


def load_genome(path: PathLike | None = None) -> Genome:
    """Read a genome file (``vmcbraid.genome``); with no path, the paper's genome.

    Example::

        g = vmcbraid.load_genome()                               # the paper's
        g = vmcbraid.load_genome("runs/reach/best-genome.toml")  # one that `vmcbraid evolve` wrote
        g.checksum()

    Raises:
        ConfigError: the file is missing or bad, naming the file, line and key.
    """
    return Genome.PAPER if path is None else _read_genome(path)


def _genome(genome: Genome | PathLike | None) -> Genome:
    return genome if isinstance(genome, Genome) else load_genome(genome)


def _structure(
    structure: Structure | CompiledStructure | PathLike, constants: RunConstants | None
) -> tuple[Structure | CompiledStructure, RunConstants]:
    """A structure object and its constants: a file's own ``[constants]`` unless ``constants`` is given."""
    if isinstance(structure, (Structure, CompiledStructure)):
        return structure, constants if constants is not None else RunConstants()
    st, own = load_structure(structure)
    constants = own if constants is None else constants
    warning = leaves_warning(st.free_leaf_count(), constants.sigma)
    if warning:
        warnings.warn(f"{os.fspath(structure)}: {warning}", stacklevel=3)
    return st, constants


def _integer(value: Any, key: str, low: int, high: int) -> int:
    return check_integer(value, low=low, high=high, fail=lambda m: ConfigError(m, key=key))


def _iteration(tolerance: Any, max_iterations: Any) -> tuple[float, int]:
    """The ranges of ``vmcbraid solve --tolerance`` and ``--max-iterations``."""
    return (
        require_number(tolerance, key="tolerance", source=None, low=0.0, high=1.0),
        _integer(max_iterations, "max_iterations", 1, 100_000_000),
    )


def solve(
    structure: Structure | CompiledStructure | PathLike,
    genome: Genome | PathLike | None = None,
    constants: RunConstants | None = None,
    *,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
) -> Solution:
    """The steady state reached from V = V0: resource per free leaf, ranking and suggestion.

    On a tree it is exact and unique; with several parents it is the one reached from V0
    (:func:`steady_states` finds them all).

    Args:
        structure: a structure file, or a :class:`~vmcbraid.model.Structure` (or compiled one).
        genome: a :class:`~vmcbraid.model.Genome`, a genome file, or None: the paper's.
        constants: run constants; default: the file's ``[constants]`` (for an object: the default rule).
        tolerance, max_iterations: when an iteration has settled, and when to give up.

    Example::

        sol = vmcbraid.solve("examples/paper-five-modules.toml")
        sol.suggestion.port, sol.suggestion.share    # ('RPN5-1', 0.349...)
        sol.free_leaf_R                              # {'RPN5-1': 0.349..., ...}

    Raises:
        ConfigError: a bad structure or genome file, naming it.
    """
    tolerance, max_iterations = _iteration(tolerance, max_iterations)
    st, constants = _structure(structure, constants)
    return _solve(st, _genome(genome), constants, tolerance=tolerance, max_iterations=max_iterations)


def steady_states(
    structure: Structure | CompiledStructure | PathLike,
    genome: Genome | PathLike | None = None,
    constants: RunConstants | None = None,
    *,
    starts: int | None = None,
    seed: int = 0,
    tolerance: float = 1e-12,
    max_iterations: int = 10_000,
    from_state: PathLike | Sequence[PathLike] | None = None,
) -> SteadyStates:
    """Every stable steady state and cycle, as ``vmcbraid solve`` finds them (``--json`` is ``.to_json()``).

    A tree has one steady state (computed exactly); with several parents every pattern of
    flowing parent links is solved exactly, the iteration runs from ``starts`` starts (V0, one
    extreme per parent port, seeded random vessels with nothing sent and with their flows
    running, loop extremes, faces, then pushes around what was found), every distinct outcome
    is reported with the share of starts that reached it, and ``.complete`` says whether the
    list is proved complete (the exhaustive method, up to 6 modules).

    Args:
        structure, genome, constants: as for :func:`solve`.
        starts: sampled starts (structures with several parents; default 64, 16 above 2000
            modules). seed: of the random starts.
        from_state: the plant's own saved state (``solve --from``): a node state file, a
            folder of them (a twin run's ``--out``), or a module or station CSV, or a list of
            these; ``.reached`` is then the state the plant's vessels lead to, and ``.notes``
            says what did not match (modules missing from either side, another genome).

    Example::

        res = vmcbraid.steady_states("examples/two-parents.toml", starts=64)
        [s.label for s in res.states], res.history_dependent   # (['A', 'B'], True)
        res.reached.solution.suggestion                        # the state V0 leads to

    Raises:
        ConfigError: a bad structure or genome file, naming it.
    """
    tolerance, max_iterations = _iteration(tolerance, max_iterations)
    if starts is not None:
        starts = _integer(starts, "starts", 1, 1_000_000)  # the ranges of `vmcbraid solve --starts --seed`
    seed = _integer(seed, "seed", 0, 2**63 - 1)
    st, constants = _structure(structure, constants)
    g = _genome(genome)
    initial = None
    notes: list[str] = []
    if from_state is not None:
        from .node.plantstate import initial_from_state

        cs = st if isinstance(st, CompiledStructure) else CompiledStructure.from_structure(st)
        paths = [from_state] if isinstance(from_state, (str, os.PathLike)) else list(from_state)
        name = os.fspath(structure) if isinstance(structure, (str, os.PathLike)) else "the structure"
        initial, notes = initial_from_state(paths, cs, constants, g, name)
        st = cs
    res = _steady_states(
        st,
        g,
        constants,
        starts=starts,
        rng=np.random.default_rng(seed),
        seed=seed,
        initial=initial,
        tolerance=tolerance,
        max_iterations=max_iterations,
    )
    res.notes = notes
    return res


# --- the digital twin ---------------------------------------------------------------------------


def load_scenario(name_or_path: PathLike) -> Scenario:
    """A scenario file, or a built-in scenario by name (``vmcbraid twin list``), loaded and checked.

    An existing file wins over a built-in name, as for ``vmcbraid twin run``.

    Example::

        sc = vmcbraid.load_scenario("autogrow")
        sc.duration, [m.id for m in sc.modules]      # (3600.0, ['RPN1'])

    Raises:
        ConfigError: no such file or built-in scenario (the built-in names are listed), or a
            bad scenario file, naming the file, line and key.
    """
    from .twin.builtin import resolve_scenario

    return resolve_scenario(name_or_path)


@dataclass(slots=True)
class TwinRun:
    """A finished twin run (:func:`run_scenario`).

    Attributes:
        twin: the twin after the run (closed): its ``structure``, ``world``, ``modules``,
            ``phases`` and ``latest`` records are there to look at.
        summary: the run's summary (format ``vmcbraid.twin-summary``, docs/twin.md), as
            ``twin run --json`` prints it and ``summary.json`` holds.
        out: the output folder, or None when the run kept no files.
    """

    twin: Twin
    summary: dict[str, Any]
    out: Path | None

    @property
    def station_csv(self) -> Path | None:
        """``out/station.csv``: the station's log of the run (for :func:`read_log`, :func:`growth_figure`)."""
        from .twin.stationlog import STATION_FILE

        return None if self.out is None else self.out / STATION_FILE


def run_scenario(
    scenario: Scenario | PathLike,
    out: PathLike | None = None,
    *,
    genome: Genome | PathLike | None = None,
    until: float | None = None,
    speed: float | None = None,
) -> TwinRun:
    """Run a scenario in the digital twin, as ``vmcbraid twin run SCENARIO --out OUT`` does.

    With ``out``, the folder gets what ``twin run --out`` writes: each module's CSV and state
    file, ``station.csv`` (the station's format, on the run's clock), ``summary.json``,
    ``structure.toml``, ``connectivity.toml`` and ``world.jsonl``.

    Args:
        scenario: a :class:`~vmcbraid.twin.scenario.Scenario`, a scenario file or a built-in name.
        out: the output folder (created), or None to keep no files.
        genome: run with this genome (object or file) instead of the scenario's.
        until: stop at this run time in seconds (default: the scenario's duration); the run is
            then ended as at its duration (last shares, every node's last state).
        speed: fast wiring: virtual seconds per real second (default: as fast as possible).
            Faithful wiring runs in real time.

    Example::

        run = vmcbraid.run_scenario("autogrow", out="run", until=600)   # 10 virtual minutes
        run.summary["grown"]          # the modules auto-grow added: time, module, leaf
        run.station_csv               # Path('run/station.csv')

    Raises:
        ConfigError: a bad scenario or genome, or an event the scenario's wiring cannot do,
            naming the file, line and key; a package the scenario needs (its sun: astral) is
            not installed (before any file is written).
    """
    from .twin.builtin import require_scenario_extras
    from .twin.run import run_to_end

    if until is not None:  # the ranges of `twin run --until` and `--speed`
        until = require_number(until, key="until", source=None, low=0.0, high=1e9)
    if speed is not None:
        speed = require_number(speed, key="speed", source=None, low=0.0, high=1e6, low_open=True)
    sc = scenario if not isinstance(scenario, (str, os.PathLike)) else load_scenario(scenario)
    if genome is not None:
        sc = dataclasses.replace(sc, genome=_genome(genome))
    require_scenario_extras(sc)
    for warning in sc.warnings:
        warnings.warn(warning, stacklevel=2)
    result = run_to_end(sc, out, until=until, speed=speed)
    return TwinRun(result.twin, result.summary, result.folder)


# --- logs ---------------------------------------------------------------------------------------


def _log_file(path: PathLike) -> Path:
    """A log file, or a run's folder (``twin run --out``) standing for its ``station.csv``."""
    from .twin.stationlog import STATION_FILE

    p = Path(path)
    if p.is_dir():
        if not (p / STATION_FILE).is_file():
            raise ConfigError(
                f"is a folder without {STATION_FILE}; expected a module or station CSV, a recording, "
                f"or a twin run's output folder (twin run --out)",
                source=str(p),
            )
        return p / STATION_FILE
    return p


def _read(path: PathLike) -> tuple[Path, Log]:
    from .views.logs import load_log

    p = _log_file(path)
    return p, load_log(p)


def read_log(path: PathLike) -> pandas.DataFrame:
    """A module CSV, a station CSV, a recording (JSON lines) or a run's folder as a pandas DataFrame.

    The file is checked first by the reader ``vmcbraid plot`` and the dashboard use, so a
    truncated, foreign or out-of-range file is one :class:`~vmcbraid.model.ConfigError` naming
    the file and line. A folder stands for its ``station.csv``. Every column of the file is
    kept (docs/telemetry.md): one row per line, times in seconds (``time``: the module's
    clock, run time in a twin run; ``station_time`` in a station CSV); text columns
    (``module``, ``boot_id``, ``events``, ``parents``, ...) are strings, ``""`` when empty; an
    empty number (a parent port with nothing plugged in) is NaN.

    Example::

        df = vmcbraid.read_log("run/station.csv")      # or "run", or "run/RPN1.csv"
        df.groupby("module")["R"].last()

    Raises:
        ConfigError: a missing, empty, foreign or malformed file, naming the file and line.
    """
    pd = _need("pandas", "read_log")

    from .telemetry.schema import STATION_CSV_COLUMNS, TEXT_COLUMNS
    from .views.logs import entry_row

    p, log = _read(path)
    if log.kind == "recording":
        blank = dict.fromkeys(TEXT_COLUMNS, "")  # what a recording does not carry, as an empty cell
        df = pd.DataFrame([{**blank, **entry_row(e)} for e in log.entries], columns=STATION_CSV_COLUMNS)
        for c in df.columns:
            if c not in TEXT_COLUMNS:  # as pandas reads the same rows from a CSV (None: NaN)
                df[c] = pd.to_numeric(df[c])
    else:
        df = pd.read_csv(p, dtype=dict.fromkeys(TEXT_COLUMNS, str))
    for c in df.columns:
        if c in TEXT_COLUMNS:
            df[c] = df[c].fillna("").astype(str)
    df.attrs["path"] = str(p)
    df.attrs["kind"] = log.kind
    return df


# --- figures ------------------------------------------------------------------------------------


def module_figure(
    log: PathLike,
    module: str | None = None,
    *,
    slots: str | Sequence[Slot] | None = None,
    title: str | None = None,
    style: FigureStyle | None = None,
) -> Figure:
    """The single-module figure (``vmcbraid plot module``): S, V, R, light and tilt of both leaves over time.

    Args:
        log: a module CSV, a station CSV, a recording or a run's folder (its ``station.csv``).
        module: which module; needed when the log holds several.
        slots: state slots to shade: ``"A=0:300,B=300:600"``, a slots TOML file, a twin
            ``summary.json``, ``"none"``, a list of :class:`~vmcbraid.views.slots.Slot`; default:
            the ``summary.json`` beside the log (a twin run's labelled events), if any.
        title: the figure's title (default: the module). style: a
            :class:`~vmcbraid.views.figures.FigureStyle` (width, height, dpi, font size, style sheet).

    Example::

        fig = vmcbraid.module_figure("run/RPN1.csv")
        fig.savefig("rpn1.png", dpi=150)

    Raises:
        ConfigError: a bad log or slots, or a module that is not in the log, naming them.
    """
    _need("matplotlib", "module_figure")
    from .views.figures import module_figure as _module_figure
    from .views.figures import module_records, slots_for

    p, lg = _read(log)
    records = module_records(lg, module, key="module=")
    chosen = slots_for(slots, p)[0] if slots is None or isinstance(slots, str) else list(slots)
    return _module_figure(records, chosen, title=title, start_time=lg.run_start, style=style)


def growth_figure(
    log: PathLike,
    at: str | Sequence[float] | None = None,
    *,
    title: str | None = None,
    style: FigureStyle | None = None,
) -> Figure:
    """The growth figure (``vmcbraid plot growth``): the structure at several times, V as arrow width, R as colour.

    Args:
        log: a station CSV, a recording or a run's folder (its ``station.csv``): a log that
            says which leaf each module is plugged into.
        at: snapshot times in seconds since the run's start, or text as ``--at`` takes it
            (``"600,1200,40:00"``); default: just after each change of the story (``plot growth``).
        title, style: as for :func:`module_figure`.

    Example::

        fig = vmcbraid.growth_figure("run", at=[120, 300, 600])
        fig.savefig("growth.png", dpi=150)

    Raises:
        ConfigError: a bad log, a module CSV (no connectivity) or a time outside the log.
    """
    _need("matplotlib", "growth_figure")
    from .views.figures import growth_figure as _growth_figure
    from .views.timefmt import parse_times

    times = parse_times(at, key="at") if isinstance(at, str) else (None if at is None else [float(t) for t in at])
    _, lg = _read(log)
    return _growth_figure(lg, times, title=title, style=style)


def save_figure(fig: Figure, path: PathLike, style: FigureStyle | None = None) -> Path:
    """Save a figure as PNG, SVG or PDF (by the suffix), as ``vmcbraid plot -o`` does (300 dpi by default).

    Example::

        vmcbraid.save_figure(vmcbraid.growth_figure("run"), "growth.pdf")

    Raises:
        ConfigError: an unknown suffix, or a file that cannot be written, naming it.
    """
    _need("matplotlib", "save_figure")
    from .views.figures import save_figure as _save_figure

    return _save_figure(fig, path, style)
