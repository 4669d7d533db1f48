"""The pure VMC model: genome, structure graph, equations, per-module step, solver.

Nothing in this package does I/O, reads a clock or uses global randomness.
"""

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
