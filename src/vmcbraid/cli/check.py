"""``vmcbraid check FILE...``: validate any file vmcbraid reads, by its ``format`` key.

Nothing is run, written, moved or opened for writing: each file is read (bounded, regular
files only) and checked by the same reader the command that uses it would call. Prints
``FILE: ok (...)`` on stdout, or the located error ``vmcbraid: error: FILE:LINE: KEY: ...``
on stderr; exit 0 when every file is good, 2 otherwise.

The registry :data:`CHECKERS` maps a format kind (``vmcbraid.<kind>``) to a function that
takes the path and returns a one-line summary (raising :class:`ConfigError` when the file is
bad). A new format adds one entry here (or calls :func:`add_format` before ``check`` runs)::

    add_format("evolve", lambda path: summary_of(load_evolve_config(path)))
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path

from ..model import ConfigError
from ..model.words import count

Checker = Callable[[Path], str]
"""Takes the path of a file of its kind; returns a one-line summary or raises ConfigError."""


def _genome(path: Path) -> str:
    from ..files import load_genome

    return f"genome, checksum {load_genome(path).checksum()}"


def _structure(path: Path) -> str:
    from ..files import load_structure
    from ..model.genome import leaves_warning

    st, c = load_structure(path)
    _warn(leaves_warning(st.free_leaf_count(), c.sigma), path)
    leaves = count(st.free_leaf_count(), "free leaf", "free leaves")
    return f"structure, {count(len(st), 'module')}, {leaves}, sigma = {c.sigma:g}"


def _wiring(path: Path) -> str:
    from ..hardware.wiring import load_wiring

    w = load_wiring(path)
    return f"wiring of board {w.board!r}, {len(w.all_pins())} GPIO pins"


def _scenario(path: Path) -> str:
    from ..twin.scenario import load_scenario

    sc = load_scenario(path)
    for w in sc.warnings:
        _warn(w)
    parts = f"{count(len(sc.modules), 'module')}, {count(len(sc.events), 'event')}"
    return f"scenario {sc.name!r}, {parts}, {sc.duration:g} s, {sc.wiring} wiring"


def _connectivity(path: Path) -> str:
    from ..files import read_text
    from ..station.connectivity import parse_connectivity

    return f"connectivity, {parse_connectivity(read_text(path), str(path)).summary()}"


def _experiment(path: Path) -> str:
    from ..files import load_experiment

    c = load_experiment(path).constants
    return f"experiment, R0 = {c.R0:g}, sigma = {c.sigma:g}, V0 = {c.V0:g}, wait {c.wait_min:g}..{c.wait_max:g} s"


def _state(path: Path) -> str:
    from ..files import read_text
    from ..node.state import MAX_STATE_BYTES, NodeState

    s = NodeState.from_text(read_text(path, MAX_STATE_BYTES), str(path))  # read only: never moved aside
    return f"node state of {s.module}, iteration {s.iteration}, boot {s.boot_count}"


def _slots(path: Path) -> str:
    from ..views.slots import load_slots

    return f"slots, {count(len(load_slots(path)), 'slot')}"


def _shares(path: Path) -> str:
    from ..calibrate.shares import load_shares

    target = load_shares(path)
    n = sum(len(t) for t in target.phases.values())
    return f"shares, {count(len(target.phases), 'phase')}, {count(n, 'published share')}"


def _evolve(path: Path) -> str:
    from ..evolve.config import load_evolve_config

    cfg = load_evolve_config(path)
    n = len(cfg.searched)
    # pycma's own default population when the config names none: 4 + floor(3 ln n)
    pop = cfg.population if cfg.population is not None else f"{4 + int(3 * math.log(max(n, 1)))} (CMA-ES's default)"
    parts = [f"evolve config {cfg.name!r}, {count(n, 'parameter')} searched"]
    if cfg.generations:
        parts.append(f"{count(cfg.generations, 'generation')} of {pop}")
    if cfg.map is not None:
        cells = "x".join(str(d.cells) for d in cfg.map.descriptors)
        axes = ", ".join(d.name for d in cfg.map.descriptors)
        parts.append(f"a map of {cells} cells over {axes}, {count(cfg.map.iterations, 'iteration')}")
    if cfg.front is not None:
        parts.append(
            f"a front of {', '.join(cfg.front.objectives)}, {count(cfg.front.generations, 'generation')} "
            f"of {cfg.front.population}"
        )
    parts.append(f"{count(cfg.rooms.heldout, 'held-out room')}")
    return ", ".join(parts)


def _checkpoint(path: Path) -> str:
    from ..evolve.builtin import resolve_config
    from ..evolve.checkpoint import CHECKPOINT
    from ..evolve.config import load_evolve_config
    from ..evolve.run import load_state, recorded_config

    if path.name != CHECKPOINT:
        raise ConfigError(
            f"a checkpoint is read as {CHECKPOINT} in its run's folder, beside run.json", source=str(path)
        )
    cfg = load_evolve_config(resolve_config(recorded_config(path.parent)))
    state = load_state(path.parent, cfg)
    assert state is not None
    return (
        f"evolve checkpoint of {cfg.name!r}, {state.generation} generations replayed, {state.evaluations} evaluations"
    )


def _log(path: Path) -> str:
    from ..views.logs import load_log

    log = load_log(path)
    for w in log.warnings:
        _warn(w)
    return f"{log.kind} log, {count(len(log.entries), 'row')}, {'module' if len(log.modules) == 1 else 'modules'} {', '.join(log.modules)}"


CHECKERS: dict[str, Checker] = {
    "genome": _genome,
    "structure": _structure,
    "wiring": _wiring,
    "scenario": _scenario,
    "connectivity": _connectivity,
    "experiment": _experiment,
    "state": _state,
    "slots": _slots,
    "recording": _log,
    "evolve": _evolve,
    "shares": _shares,
    "evolve-checkpoint": _checkpoint,
}
"""Format kind → checker. Module and station CSVs (no ``format`` key) are told by their header."""


def add_format(kind: str, checker: Checker) -> None:
    """Add (or replace) the checker of ``vmcbraid.<kind>`` files."""
    CHECKERS[kind] = checker


def _warn(message: str | None, path: Path | None = None) -> None:
    if message:
        print(f"vmcbraid: warning: {f'{path}: ' if path else ''}{message}", file=sys.stderr)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="validate files vmcbraid reads (genome, structure, wiring, scenario, ...) without running anything",
        description=(
            "Check each FILE with the reader that the command using it would call, chosen by the file's "
            'format key (format = "vmcbraid.<kind>"; module and station CSVs by their header). Prints '
            "'FILE: ok (...)' or the located error, and runs, writes or moves nothing. Exit 0 when every "
            f"file is good, 2 otherwise. Kinds: {', '.join(sorted(CHECKERS))}, and CSV logs."
        ),
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="files to check")
    p.set_defaults(handler=run)


def kind_of(path: Path, text: str) -> str:
    """The format kind of a file's text: its ``format`` key, or ``log`` for a module/station CSV."""
    from ..model.reader import format_of, read_json, read_json_lines, read_toml

    head = text.lstrip()
    if head.startswith("{"):
        try:
            kind = format_of(read_json(text, str(path)).data)  # a JSON file (node state)
        except ConfigError as whole:
            try:  # a recording: JSON lines, the first one its header
                kind = next((format_of(d) for _, d in read_json_lines(head.split("\n", 1)[0], str(path))), None)
            except ConfigError:
                kind = None
            if kind != "recording":
                raise whole from None
    else:
        first = head.split("\n", 1)[0]
        looks_csv = path.suffix.lower() == ".csv" or re.fullmatch(r"[\w\" ]+(,[\w\" ]+)+\r?", first) is not None
        try:
            kind = format_of(read_toml(text, str(path)).data)
        except ConfigError:
            if looks_csv:
                return "log"
            raise
        if looks_csv and kind is None:
            return "log"
    if kind is None:
        raise ConfigError(
            f'missing or foreign format key; expected format = "vmcbraid.<kind>" with a kind of {", ".join(sorted(CHECKERS))}',
            source=str(path),
            key="format",
        )
    if kind not in CHECKERS:
        raise ConfigError(
            f"vmcbraid check does not know format 'vmcbraid.{kind}'; it knows {', '.join(sorted(CHECKERS))}",
            source=str(path),
            key="format",
        )
    return kind


def check_file(path: str | os.PathLike[str]) -> str:
    """Check one file; return its summary or raise :class:`ConfigError`."""
    from ..files import MAX_LOG_BYTES, check_input_file, read_text

    p = check_input_file(path)
    text = read_text(p, MAX_LOG_BYTES)
    kind = kind_of(p, text)
    if kind == "log":
        return _log(p)
    return CHECKERS[kind](p)


def run(args: argparse.Namespace) -> int:
    bad = 0
    for f in args.files:
        try:
            summary = check_file(f)
        except ConfigError as exc:
            bad += 1
            print(f"vmcbraid: error: {exc}", file=sys.stderr)
            continue
        print(f"{f}: ok ({summary})", flush=True)
    return 2 if bad else 0
