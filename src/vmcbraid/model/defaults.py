"""The solvers' defaults that the command line states in its help, in a module that loads
no numpy (building the command line must not load the solver)."""

from __future__ import annotations

DEFAULT_STARTS = 64
"""Starts of :func:`vmcbraid.model.multistart.steady_states` on a plant-sized structure with
several parents (up to :data:`LARGE` modules)."""
DEFAULT_STARTS_LARGE = 16
"""Its starts on a larger structure."""
LARGE = 2000
"""Modules above which a structure is large (fewer default starts, no block starts)."""
