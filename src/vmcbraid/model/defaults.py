"""The solvers' defaults that the command line states in its help, in a module that loads
no numpy (building the command line must not load the solver)."""

from __future__ import annotations

DEFAULT_STARTS = 16
"""Starts of :func:`vmcbraid.model.multistart.steady_states` on a structure with several parents."""
