"""The pure VMC model: genome, structure graph, equations, per-module step, solver.

Nothing in this package does I/O, reads a clock or uses global randomness.
"""

from .advisor import LeafRank, rank_free_leaves, suggestion
from .errors import ConfigError, StructureError
from .genome import PRESETS, Genome, RunConstants
from .ids import MODULE_ID_MAX_CHARS, MODULE_ID_RULE, check_module_id, is_module_id
from .solver import ENGINES, ArraySolution, CompiledStructure, Cycle, Solution, named_solution, solve, solve_arrays, steady_state
from .tree import NotAForestError
from .structure import LEAVES_PER_MODULE, MAX_PARENTS, LeafPort, ModuleSpec, Structure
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

__all__ = [
    "MODULE_ID_MAX_CHARS",
    "MODULE_ID_RULE",
    "check_module_id",
    "is_module_id",
    "LEAVES_PER_MODULE",
    "MAX_PARENTS",
    "PRESETS",
    "ArraySolution",
    "CompiledStructure",
    "Cycle",
    "ENGINES",
    "ConfigError",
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
    "clamp01",
    "rank_free_leaves",
    "solve",
    "named_solution",
    "solve_arrays",
    "steady_state",
    "step",
    "suggestion",
    "tip_success",
    "transfer_factor",
    "vessel_update",
]
