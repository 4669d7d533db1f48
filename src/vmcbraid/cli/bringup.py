"""Bringing a module up: ``vmcbraid node pinout``, ``node selftest``, ``node install-service``
and ``station install-service``."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, TextIO

from ..model import ConfigError
from . import service as _service

if TYPE_CHECKING:  # the hardware classes only for their types: `vmcbraid --help` does not load them
    from ..hardware.board import Board
    from ..hardware.mock import MockFaults
    from ..hardware.selftest import Person
    from ..hardware.wiring import Wiring


def register_node(nsub: argparse._SubParsersAction) -> None:
    """Add ``pinout``, ``selftest`` and ``install-service`` to ``vmcbraid node``."""
    po = nsub.add_parser(
        "pinout",
        help="draw the Pi's 40-pin header with the role of every pin in a wiring file",
        description=(
            "Draw the Raspberry Pi's 40-pin GPIO header as text, each pin with its role from the wiring file "
            "(link tx/rx of every plug, LEDs, buttons, the MCP3008's SPI lines, the LIS3DHs' I2C lines), then a "
            "line per part with the physical pin numbers to solder to. Reserved pins (HAT EEPROM, unused bus "
            "lines, UART) are marked; a pin with two roles is marked as a conflict, the file's error is printed "
            "and the exit code is 2."
        ),
    )
    po.add_argument("--wiring", metavar="W.toml", help="wiring file (default: the shipped RN board wiring)")
    po.add_argument(
        "--markdown",
        action="store_true",
        help="print only the per-part wiring table, as Markdown (as in docs/build.md)",
    )
    po.set_defaults(handler=pinout)

    st = nsub.add_parser(
        "selftest",
        help="test every part of this module's board: ADC and light channels, LIS3DHs, LEDs, PWM links",
        description=(
            "Test the board part by part and print one table, a line per part: the MCP3008 answers on its SPI bus "
            "and each photoresistor channel reads within the physical range (not shorted, not floating); both "
            "LIS3DH answer WHO_AM_I at their addresses and read about 1 g (and, asking you to tilt leaf 1's arm, "
            "which one is on which arm); each LED pin drives and the LED is seen blinking (you are asked); each PWM "
            "transmitter pin drives high and low; and with a loop-back cable between a leaf plug and a parent plug, "
            "the receivers on it decode a sweep of values within the decoder's accuracy. Exit code 0: every line "
            "passed; 1: a part failed (the table says which and what it means, see docs/build.md); 3: the board "
            "could not be opened. Stop the node first (it holds the pins)."
        ),
    )
    st.add_argument("--wiring", metavar="W.toml", help="wiring file (default: the shipped RN board wiring)")
    st.add_argument(
        "--mock",
        action="store_true",
        help="simulated board (gpiozero MockFactory, fake MCP3008 and LIS3DH) with a loop-back cable between "
        "leaf plug 1 and parent plug 1; questions are answered by a simulated person",
    )
    st.add_argument(
        "--mock-fault",
        action="append",
        default=[],
        choices=sorted(MOCK_FAULTS),
        metavar="FAULT",
        help=f"with --mock: build this fault into the simulated board, to see how it shows (repeatable): {', '.join(sorted(MOCK_FAULTS))}",
    )
    st.add_argument(
        "--no-ask",
        action="store_true",
        help="ask nothing: LEDs are tested by reading their pins back, the LIS3DH's arm is not checked",
    )
    st.add_argument("--no-loopback", action="store_true", help="no loop-back cable at hand: skip the receivers")
    st.add_argument(
        "--json",
        action="store_true",
        help="print the result as one JSON object (format vmcbraid.selftest) instead of the table",
    )
    st.set_defaults(handler=selftest)

    _service.register_node(nsub)


def pinout(args: argparse.Namespace) -> int:
    from ..files import read_text
    from ..hardware.pinout import (
        plan_from_wiring,
        render_header,
        roles_from_text,
        wiring_table_markdown,
        wiring_table_text,
    )
    from ..hardware.wiring import load_wiring

    try:
        wiring = load_wiring(args.wiring)
    except ConfigError as exc:
        if args.wiring is None or args.markdown:
            raise
        # a file the parser refuses: still draw the pins it names, so the conflict shows
        plan = roles_from_text(read_text(args.wiring), args.wiring)
        sys.stdout.write(render_header(plan))
        sys.stdout.flush()
        print(f"vmcbraid: error: {exc}", file=sys.stderr)
        return 2
    if args.markdown:
        sys.stdout.write(wiring_table_markdown(wiring))
        return 0
    sys.stdout.write(render_header(plan_from_wiring(wiring)))
    sys.stdout.write("\n" + wiring_table_text(wiring))
    return 0


MOCK_FAULTS = {
    "no-adc": "no MCP3008 on the SPI bus",
    "floating-channel": "leaf 2 sensor 2's channel is an open input",
    "shorted-channel": "leaf 1 sensor 3's channel is shorted to GND",
    "no-accel": "leaf 2 has no LIS3DH",
    "wrong-address": "leaf 2's LIS3DH jumper is at leaf 1's address",
    "swapped-accel": "the two LIS3DHs' address jumpers are swapped",
    "stuck-tx": "parent plug 2's tx pin is shorted to GND",
    "stuck-led": "leaf 1's LED pin is shorted to GND",
    "no-cable": "no loop-back cable",
}


def mock_faults(names: list[str], wiring: Wiring) -> MockFaults:
    """The :class:`~vmcbraid.hardware.mock.MockFaults` of the ``--mock-fault`` names."""
    from ..hardware.mock import MockFaults

    w = wiring
    a1, a2 = (lf.accel_address for lf in w.leaves)
    adc = True
    floating: set[int] = set()
    shorted: dict[int, float] = {}
    stuck: dict[int, bool] = {}
    accel_at: tuple[int | None, int | None] | None = None
    for name in names:
        if name == "no-adc":
            adc = False
        elif name == "floating-channel":
            floating.add(w.leaves[1].light_channels[1])
        elif name == "shorted-channel":
            shorted[w.leaves[0].light_channels[2]] = 0.0
        elif name == "no-accel":
            accel_at = (a1, None)
        elif name == "wrong-address":
            accel_at = (a1, a1)
        elif name == "swapped-accel":
            accel_at = (a2, a1)
        elif name == "stuck-tx":
            stuck[w.parents[1].tx] = False
        elif name == "stuck-led":
            stuck[w.leaves[0].led] = False
    return MockFaults(
        adc=adc, floating_channels=frozenset(floating), shorted_channels=shorted, accel_at=accel_at, stuck_pins=stuck
    )


class TerminalPerson:
    """The person at the module, asked on stderr, answering on stdin (EOF: no answer)."""

    def __init__(self, stdin: TextIO | None = None, stderr: TextIO | None = None) -> None:
        self.stdin = stdin or sys.stdin
        self.stderr = stderr or sys.stderr

    def _ask(self, text: str) -> str | None:
        print(text, end=" ", file=self.stderr, flush=True)
        line = self.stdin.readline()
        if not line:
            print("(no answer)", file=self.stderr, flush=True)
            return None
        return line.strip().lower()

    def tilt(self, leaf: int, text: str) -> bool:
        return self._ask(f"{text}; then press Enter.") is not None

    def untilt(self, leaf: int, text: str) -> bool:
        return self._ask(f"{text}; then press Enter.") is not None

    def sees_blinking(self, leaf: int, text: str) -> bool | None:
        while True:
            answer = self._ask(f"{text} [y/n]")
            if answer is None:
                return None
            if answer in ("y", "yes"):
                return True
            if answer in ("n", "no"):
                return False


def _open_real_board(wiring: Wiring) -> Board:
    """The real board, or a :class:`HardwareError` saying why it cannot be opened."""
    # gpiozero (the pi extra) only on real or mocked hardware
    from gpiozero.exc import BadPinFactory

    from ..hardware.board import open_board
    from ..hardware.interfaces import HardwareError, SensorError

    try:
        return open_board(wiring)
    except BadPinFactory as exc:
        raise HardwareError(
            f"no GPIO pin factory could be loaded ({exc}); on a Raspberry Pi install lgpio (sudo apt install python3-lgpio), "
            "on a PC try --mock",
            source="GPIO",
        ) from None
    except ImportError as exc:  # GPIOZERO_PIN_FACTORY names a factory whose library is not installed
        raise HardwareError(
            f"the GPIO pin factory cannot be loaded ({exc}); on a Raspberry Pi install lgpio (sudo apt install python3-lgpio) "
            "or unset GPIOZERO_PIN_FACTORY; on a PC try --mock",
            source="GPIO",
        ) from None
    except SensorError:
        raise
    except Exception as exc:  # a pin in use (the node running?), no permission, ...
        raise HardwareError(
            f"cannot open the board's pins: {type(exc).__name__}: {exc}; is the node running? stop it first "
            "(sudo systemctl stop vmcbraid-node); is this user in the gpio group?",
            source=str(getattr(wiring, "source", "wiring")),
        ) from None


def selftest(args: argparse.Namespace) -> int:
    import json
    import os
    import warnings

    from ..hardware.selftest import run_selftest
    from ..hardware.wiring import load_wiring

    wiring = load_wiring(args.wiring)
    if args.mock_fault and not args.mock:
        raise ConfigError("--mock-fault needs --mock", key="--mock-fault")

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    mock = None
    person: Person | None = None
    notes: list[str] = []
    if args.mock:
        from ..hardware.mock import MockPerson, connect, open_mock_board

        mock = open_mock_board(wiring, faults=mock_faults(args.mock_fault, wiring))
        if "no-cable" not in args.mock_fault:
            connect(mock, 1, mock, 1)  # the loop-back cable: leaf plug 1 <-> parent plug 1 of the same board
        board = mock.board
        person = None if args.no_ask else MockPerson(mock, log=say)
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            board = _open_real_board(wiring)
        notes += [str(w.message) for w in caught]
        spidev = f"/dev/spidev{wiring.spi_port}.{wiring.spi_device}"
        if not os.path.exists(spidev):
            notes.append(
                f"SPI not enabled ({spidev} missing): gpiozero bit-bangs the SPI pins instead (sudo raspi-config nonint do_spi 0)"
            )
        person = None if args.no_ask else TerminalPerson()
    notes += list(getattr(board, "problems", []))
    try:
        result = run_selftest(board, wiring, person=person, loopback=not args.no_loopback, mock=args.mock, notes=notes)
    finally:
        if mock is not None:
            mock.close()
        else:
            board.close()
    if args.json:
        json.dump(result.to_json(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(result.table())
    return 0 if result.passed else 1
