"""Putting a node together from its files and its board (used by ``vmcbraid node run``)."""

from __future__ import annotations

import os
import random
import socket
from dataclasses import dataclass
from typing import Any

from ..files import load_genome
from ..hardware.board import Board, open_board
from ..hardware.wiring import Wiring, load_wiring
from ..model import MODULE_ID_RULE, ConfigError, RunConstants, is_module_id
from ..telemetry.publisher import NullPublisher, Publisher
from .ports import Child, Parent
from .runtime import Node, open_node_files
from .state import StateStore


def ports_for_board(board: Board, V0: float = 1.0) -> tuple[list[Parent], list[Child]]:
    """The node's ports over the links, sensors and LEDs of ``board``."""
    parents = [Parent(link, p) for p, link in enumerate(board.parent_links, 1)]
    children = [
        Child(link, i, board.light[i - 1], board.tilt[i - 1], board.leds[i - 1], V=V0)
        for i, link in enumerate(board.leaf_links, 1)
    ]
    return parents, children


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
    """A :class:`Node` over the links, sensors and LEDs of ``board``, keeping its files at
    ``state_path`` and in ``log_dir`` (:meth:`Node.from_files`)."""
    parents, children = ports_for_board(board, constants.V0)
    return Node.from_files(
        genome,
        constants,
        module,
        parents,
        children,
        state_path=state_path,
        log_dir=log_dir,
        fsync=fsync_log,
        rng=rng,
        publisher=publisher or NullPublisher(),
        accept_genome=accept_genome,
        extra_events=board.take_button_events,
        startup_events=[f"hardware: {p}" for p in board.problems],
    )


def load_pin_factory(wiring: Wiring) -> None:
    """Load gpiozero's pin factory (no pin is claimed), quietly: gpiozero warns once for every
    factory it falls back from (lgpio, RPi.GPIO, pigpio, native) before it finds one or gives
    up; those warnings are left out, and a failure is one ConfigError saying what to install.
    """
    import warnings

    # gpiozero (the pi extra) only on real or mocked hardware
    from gpiozero import Device
    from gpiozero.exc import BadPinFactory, PinFactoryFallback

    if Device.pin_factory is not None:
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PinFactoryFallback)
        try:
            Device.pin_factory = Device._default_pin_factory()
        except BadPinFactory as exc:
            raise ConfigError(
                f"no GPIO pin factory could be loaded ({exc}); on a Raspberry Pi install lgpio "
                "(sudo apt install python3-lgpio, or pip install lgpio), elsewhere use --mock",
                source=wiring.source,
            ) from None


def open_hardware(wiring: Wiring) -> Board:
    """Open the real board; a missing or unusable pin factory becomes a clear ConfigError."""
    # gpiozero (the pi extra) only on real or mocked hardware
    from gpiozero.exc import GPIOZeroError

    load_pin_factory(wiring)
    try:
        return open_board(wiring)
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
    """The module id in the state file if it has a valid one, else the host name.

    Raises:
        ConfigError: the host name is not a valid module id (then ``--module`` is needed).
    """
    if state_path is not None:
        m = StateStore.peek(state_path)
        if m:
            return m
    host = socket.gethostname().split(".")[0]
    if not is_module_id(host):
        raise ConfigError(
            f"no module id: the state file has none and the host name {host[:40]!r} is not one "
            f"({MODULE_ID_RULE}); give --module ID",
            key="--module",
        )
    return host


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
    if not mock:
        load_pin_factory(wiring)  # no pin factory (a PC without --mock): an error before any file is made
    # the state file's lock first: a second node on it stops here, before it touches the pins
    files = open_node_files(state_path, log_dir, module)
    mock_board = None
    try:
        if mock:
            from ..hardware.mock import open_mock_board

            mock_board = open_mock_board(wiring)
            board = mock_board.board
        else:
            board = open_hardware(wiring)
    except BaseException:
        files.close()
        raise
    try:
        parents, children = ports_for_board(board, constants.V0)
        node = Node(
            genome,
            constants,
            files.module,
            parents,
            children,
            store=files.store,
            log=files.log,
            rng=random.Random(seed),
            publisher=publisher or NullPublisher(),
            accept_genome=accept_genome,
            extra_events=board.take_button_events,
            startup_events=[f"hardware: {p}" for p in board.problems],
        )
    except BaseException:
        files.close()
        if mock_board is not None:
            mock_board.close()
        else:
            board.close()
        raise
    return NodeSetup(node, board, mock_board)
