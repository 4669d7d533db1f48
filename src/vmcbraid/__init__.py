"""vmc-braid: grow braided modular structures under the Vascular Morphogenesis Controller.

The Python API for notebooks and scripts (docs/api.md)::

    import vmcbraid
    run = vmcbraid.run_scenario("autogrow", out="run", until=600)
    df = vmcbraid.read_log(run.out)

Its names are loaded on first use (PEP 562), so ``import vmcbraid`` stays cheap: it imports
neither pandas nor matplotlib, nor the twin, until a function that needs them is called.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

# public name -> the module (relative to this package) that defines it
_LAZY = {
    "load_structure": ".api",
    "load_genome": ".api",
    "solve": ".api",
    "steady_states": ".api",
    "load_scenario": ".api",
    "run_scenario": ".api",
    "TwinRun": ".api",
    "read_log": ".api",
    "module_figure": ".api",
    "growth_figure": ".api",
    "save_figure": ".api",
    "FigureStyle": ".views.figures",
    "ConfigError": ".model",
    "Genome": ".model",
    "RunConstants": ".model",
    "Structure": ".model",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
