"""The module runtime: ports (Neighbour / Parent / Child), the loop, state file, CSV log."""

from ..clock import Clock, SystemClock
from .csvlog import COLUMNS, EXTRA_COLUMNS, CsvLog
from .ports import Child, Neighbour, Parent
from .runtime import GenomeChanged, Node, NodeFiles, open_node_files
from .state import NodeState, StateLocked, StateStore

__all__ = [
    "COLUMNS",
    "EXTRA_COLUMNS",
    "Child",
    "Clock",
    "CsvLog",
    "GenomeChanged",
    "Neighbour",
    "Node",
    "NodeFiles",
    "NodeState",
    "Parent",
    "StateLocked",
    "StateStore",
    "SystemClock",
    "open_node_files",
]
