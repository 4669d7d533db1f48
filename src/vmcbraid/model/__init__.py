"""The pure VMC model: genome, structure graph, equations, per-module step, solver.

Nothing in this package does I/O, reads a clock or uses global randomness.

Its names are loaded on first use (PEP 562): ``from vmcbraid.model import ConfigError, Genome``
imports the errors and the genome only, so a Raspberry Pi module's runtime, which needs the
genome and the per-module step, starts without the solver.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names for type checkers; at run time __getattr__ loads each on first use
    from .advisor import LeafRank, rank_free_leaves, suggestion
    from .errors import ConfigError, StructureError
    from .genome import PRESETS, Genome, RunConstants
    from .ids import MODULE_ID_MAX_CHARS, MODULE_ID_RULE, check_module_id, is_module_id
    from .solver import (
        ENGINES,
        ArraySolution,
        CompiledStructure,
        Cycle,
        Solution,
        named_solution,
        solve,
        solve_arrays,
        steady_state,
    )
    from .structure import LEAVES_PER_MODULE, MAX_PARENTS, LeafPort, ModuleSpec, Structure
    from .tree import NotAForestError
    from .vmc import (
        ModuleState,
        StepInputs,
        StepOutputs,
        clamp01,
        step,
        tip_success,
        transfer_factor,
        vessel_update,
    )

_HOME = {
    "advisor": ("LeafRank", "rank_free_leaves", "suggestion"),
    "errors": ("ConfigError", "StructureError"),
    "genome": ("PRESETS", "Genome", "RunConstants"),
    "ids": ("MODULE_ID_MAX_CHARS", "MODULE_ID_RULE", "check_module_id", "is_module_id"),
    "solver": (
        "ENGINES",
        "ArraySolution",
        "CompiledStructure",
        "Cycle",
        "Solution",
        "named_solution",
        "solve",
        "solve_arrays",
        "steady_state",
    ),
    "structure": ("LEAVES_PER_MODULE", "MAX_PARENTS", "LeafPort", "ModuleSpec", "Structure"),
    "tree": ("NotAForestError",),
    "vmc": (
        "ModuleState",
        "StepInputs",
        "StepOutputs",
        "clamp01",
        "step",
        "tip_success",
        "transfer_factor",
        "vessel_update",
    ),
}
"""Each submodule and the names this package takes from it."""

_MODULE_OF = {name: module for module, names in _HOME.items() for name in names}

__all__ = [
    "ENGINES",
    "LEAVES_PER_MODULE",
    "MAX_PARENTS",
    "MODULE_ID_MAX_CHARS",
    "MODULE_ID_RULE",
    "PRESETS",
    "ArraySolution",
    "CompiledStructure",
    "ConfigError",
    "Cycle",
    "Genome",
    "LeafPort",
    "LeafRank",
    "ModuleSpec",
    "ModuleState",
    "NotAForestError",
    "RunConstants",
    "Solution",
    "StepInputs",
    "StepOutputs",
    "Structure",
    "StructureError",
    "check_module_id",
    "clamp01",
    "is_module_id",
    "named_solution",
    "rank_free_leaves",
    "solve",
    "solve_arrays",
    "steady_state",
    "step",
    "suggestion",
    "tip_success",
    "transfer_factor",
    "vessel_update",
]


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))
