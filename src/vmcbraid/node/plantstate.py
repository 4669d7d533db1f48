"""The plant's vessels as its modules last saved or reported them, for ``solve --from``.

Sources, each a path:

* a node **state file** (``vmcbraid.state``, one module: what ``node run --state`` writes);
* a **folder** of them (``*.state.json``: the twin's output folder, or the state files
  collected from the Pis); files of another format in it (a station state) are skipped;
* a **CSV log** of modules (the module CSV a node writes, or the station CSV): the last row
  of each module is used.

When a module appears in several sources, its latest (by its ``time``) wins. A station
state file (``vmcbraid.station-state``) holds sequence numbers, not vessels: it is refused
with a pointer to the station CSV.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..files import read_text
from ..model import CompiledStructure, ConfigError, Genome, RunConstants
from ..model.multistart import InitialState
from ..model.reader import read_json
from ..telemetry.schema import row_to_record
from .state import STATE_FORMAT, NodeState

_NEEDED_COLUMNS = ("module", "time", "V_1", "V_2", "R_out_1", "R_out_2", "S_out_1", "S_out_2", "S_out_3")


@dataclass(slots=True)
class PlantState:
    """Each module's last vessels, resource sent and success sent.

    Attributes:
        modules: module id → ``{"V": [..2], "R_out": [..2], "S_out": [..3 or None], "R_in": [..3 or None],
            "time": t, "iteration": i, "genome_checksum": c}``.
        sources: the paths read.
        origin: module id → the path its values came from.
    """

    modules: dict[str, dict[str, Any]] = field(default_factory=dict)
    sources: list[str] = field(default_factory=list)
    origin: dict[str, str] = field(default_factory=dict)

    def checksums(self) -> set[str]:
        """The genome checksums the modules reported."""
        return {str(m["genome_checksum"]) for m in self.modules.values() if m.get("genome_checksum")}

    def add(self, module: str, values: dict[str, Any], source: str) -> None:
        old = self.modules.get(module)
        if old is None or float(values["time"]) >= float(old["time"]):
            self.modules[module] = values
            self.origin[module] = source


def read_plant_state(paths: list[str | os.PathLike[str]]) -> PlantState:
    """Read every path (state file, folder of state files, or CSV log); raise
    :class:`ConfigError` naming the file, line and key on bad input."""
    out = PlantState()
    for p in paths:
        path = Path(p)
        out.sources.append(str(path))
        if path.is_dir():
            files = sorted(path.glob("*.state.json"))
            n = 0
            for f in files:
                doc = _json(f)
                if isinstance(doc, dict) and doc.get("format") != STATE_FORMAT:
                    continue  # e.g. the station's own state file next to its CSV
                _add_state(out, doc, str(f))
                n += 1
            if n == 0:
                raise ConfigError(
                    "no node state files (*.state.json of format 'vmcbraid.state') in this folder", source=str(path)
                )
            continue
        text = read_text(path)
        if text.lstrip().startswith("{"):
            _add_state(out, _json(path, text), str(path))
        else:
            _add_csv(out, text, str(path))
    return out


def _json(path: Path, text: str | None = None) -> Any:
    if text is None:
        text = read_text(path)
    return read_json(text, str(path)).data  # the one reader: syntax, nesting and huge numbers, located


def _add_state(out: PlantState, doc: Any, source: str) -> None:
    if isinstance(doc, dict) and doc.get("format") == "vmcbraid.station-state":
        raise ConfigError(
            "a station state file holds message sequence numbers, not vessels; give the station CSV "
            "(its last row of each module is used) or the modules' state files",
            source=source,
            key="format",
        )
    st = NodeState.from_json(doc, source)
    out.add(
        st.module,
        {
            "V": list(st.V),
            "R_out": list(st.R_out),
            "S_out": list(st.S_out),
            "R_in": list(st.R_in),
            "time": st.time,
            "iteration": st.iteration,
            "genome_checksum": st.genome_checksum,
        },
        source,
    )


def _add_csv(out: PlantState, text: str, source: str) -> None:
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        header = reader.fieldnames or []
    except csv.Error as exc:
        raise ConfigError(f"not a CSV file ({exc})", source=source, line=1) from None
    missing = [c for c in _NEEDED_COLUMNS if c not in header]
    if missing:
        raise ConfigError(
            "expected a node state file (JSON), a folder of them, or a module or station CSV log; "
            f"this file's header lacks the column(s) {', '.join(missing)}",
            source=source,
            line=1,
        )
    last: dict[str, tuple[dict[str, Any], int]] = {}
    try:
        for row in reader:
            if row.get("module"):
                last[str(row["module"])] = (row, reader.line_num)
    except csv.Error as exc:
        raise ConfigError(f"malformed CSV ({exc})", source=source, line=reader.line_num) from None
    if not last:
        raise ConfigError("the log has a header but no rows", source=source, line=2)
    for module, (row, line) in last.items():
        try:
            r = row_to_record(row)
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"bad row of module {module}: {exc}", source=source, line=line) from None
        out.add(
            module,
            {
                "V": r.V,
                "R_out": r.R_out,
                "S_out": r.S_out,
                "R_in": r.R_in,
                "time": r.time,
                "iteration": r.iteration,
                "genome_checksum": r.genome_checksum,
            },
            f"{source}:{line}",
        )


def initial_from_state(
    paths: list[str | os.PathLike[str]],
    cs: CompiledStructure,
    constants: RunConstants,
    genome: Genome,
    structure_name: str = "the structure",
) -> tuple[InitialState, list[str]]:
    """The start of the iteration from the plant's own saved vessels (``solve --from``), and
    notes on what did not match: modules in the state but not in the structure (ignored),
    modules without a state (started at V0), another genome's checksum.

    Raises:
        ConfigError: no source can be read, or none of its modules is in the structure.
    """
    plant = read_plant_state(paths)
    if not any(m in cs.ids for m in plant.modules):
        raise ConfigError(
            f"none of the modules in the state ({', '.join(sorted(plant.modules)) or 'none'}) is in {structure_name}",
            source=", ".join(plant.sources),
        )
    initial = InitialState.from_modules(cs, plant.modules, constants, source=", ".join(plant.sources))
    notes: list[str] = []
    other = sorted(set(plant.modules) - set(cs.ids))
    if other:
        notes.append(f"modules in the state but not in the structure (ignored): {', '.join(other)}")
    if initial.missing:
        notes.append(f"modules without a state (started at V0, nothing sent): {', '.join(initial.missing)}")
    sums = plant.checksums() - {genome.checksum()}
    if sums:
        notes.append(
            f"the state was written with genome checksum {', '.join(sorted(sums))}; solving with {genome.checksum()}"
        )
    return initial, notes
