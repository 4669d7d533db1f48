"""Putting a node together from its files and its board (used by ``vmcbraid node run``)."""

from __future__ import annotations

import os
import random
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..files import load_genome, read_text
from ..hardware.board import Board, open_board
from ..hardware.wiring import Wiring, default_wiring_text, parse_wiring
from ..model import ConfigError, RunConstants
from ..telemetry.publisher import NullPublisher, Publisher
from .ports import Child, Parent
from .runtime import Node
from .state import StateStore


def load_wiring(path: str | os.PathLike[str] | None) -> Wiring:
    """The wiring file at ``path``, or the shipped RN board wiring for None."""
    if path is None:
        return parse_wiring(default_wiring_text(), "vmcbraid/data/wiring-rn.toml")
    return parse_wiring(read_text(path), str(path))


def node_for_board(
    board: Board,
    genome: Any,
    constants: RunConstants,
    module: str | None,
    state_path: str | os.PathLike[str] | None,
    log_dir: str | os.PathLike[str] | None,
    publisher: Publisher | None = None,
    rng: Any = None,
    accept_genome: bool = False,
    fsync_log: bool = True,
) -> Node:
    """A :class:`Node` over the links, sensors and LEDs of ``board``."""
    parents = [Parent(link, p) for p, link in enumerate(board.parent_links, 1)]
    children = [
        Child(link, i, board.light[i - 1], board.tilt[i - 1], board.leds[i - 1], V=constants.V0)
        for i, link in enumerate(board.leaf_links, 1)
    ]
    return Node(
        genome,
        constants,
        module,
        parents,
        children,
        rng=rng,
        publisher=publisher or NullPublisher(),
        state_path=state_path,
        log_dir=log_dir,
        accept_genome=accept_genome,
        fsync_log=fsync_log,
        extra_events=board.take_button_events,
        startup_events=[f"hardware: {p}" for p in board.problems],
    )


def open_hardware(wiring: Wiring) -> Board:
    """Open the real board; a missing or unusable pin factory becomes a clear ConfigError."""
    from gpiozero.exc import BadPinFactory, GPIOZeroError

    try:
        return open_board(wiring)
    except BadPinFactory as exc:
        raise ConfigError(
            f"no GPIO pin factory could be loaded ({exc}); on a Raspberry Pi install lgpio "
            "(sudo apt install python3-lgpio, or pip install lgpio), elsewhere use --mock",
            source=wiring.source,
        ) from None
    except GPIOZeroError as exc:
        raise ConfigError(f"cannot open the board's pins: {exc}", source=wiring.source) from None


@dataclass
class NodeSetup:
    """A node with the hardware beneath it (close both with :meth:`close`)."""

    node: Node
    board: Board
    mock: Any = None

    def close(self) -> None:
        self.node.close()
        if self.mock is not None:
            self.mock.close()
        else:
            self.board.close()


def default_module_id(state_path: str | os.PathLike[str] | None) -> str:
    """The module id in the state file if there is one, else the host name."""
    if state_path is not None:
        m = StateStore(state_path).peek_module()
        if m:
            return m
    return socket.gethostname().split(".")[0] or "RPN"


def open_node(
    genome_path: str | os.PathLike[str],
    state_path: str | os.PathLike[str],
    wiring_path: str | os.PathLike[str] | None,
    log_dir: str | os.PathLike[str],
    constants: RunConstants,
    module: str | None = None,
    mock: bool = False,
    publisher: Publisher | None = None,
    seed: int | None = None,
    accept_genome: bool = False,
    decoder: str | None = None,
) -> NodeSetup:
    """Read the files, open the board (real, or simulated with ``mock``) and build the node.

    Raises :class:`~vmcbraid.model.ConfigError` for a bad genome, wiring or state file.
    """
    genome = load_genome(genome_path)
    wiring = load_wiring(wiring_path)
    if decoder:
        wiring = wiring.with_decoder(decoder)
    if module is None:
        module = default_module_id(state_path)
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    mock_board = None
    if mock:
        from ..hardware.mock import open_mock_board

        mock_board = open_mock_board(wiring)
        board = mock_board.board
    else:
        board = open_hardware(wiring)
    try:
        node = node_for_board(
            board,
            genome,
            constants,
            module,
            state_path,
            log_dir,
            publisher=publisher,
            rng=random.Random(seed),
            accept_genome=accept_genome,
        )
    except BaseException:
        if mock_board is not None:
            mock_board.close()
        else:
            board.close()
        raise
    return NodeSetup(node, board, mock_board)
