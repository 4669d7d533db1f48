"""``vmcbraid node pinout``: the 40-pin header with the wiring's roles, conflicts, reserved pins."""

from __future__ import annotations

import re
import subprocess

import pytest

from conftest import VMCBRAID
from vmcbraid.hardware.pinout import (
    MARK_BUS,
    MARK_CONFLICT,
    MARK_RESERVED,
    MARK_UART,
    header_pins,
    physical_pin,
    plan_from_wiring,
    render_header,
    roles_from_text,
)
from vmcbraid.hardware.wiring import default_wiring_text

pytestmark = pytest.mark.timeout(60)
ROW = re.compile(
    r"^(?P<lrole>.*?)\s+(?P<lmark>[!*~-]?)\s+(?P<lname>\S+) \((?P<l> ?\d+)\) \((?P<r> ?\d+)\) (?P<rname>\S+)\s*(?P<rmark>[!*~-]?)\s*(?P<rrole>.*)$"
)


def rows(text: str) -> dict[int, tuple[str, str, str]]:
    """Physical pin -> (header name, mark, role) read back from the drawing."""
    out = {}
    for line in text.splitlines():
        m = ROW.match(line)
        if m:
            out[int(m["l"])] = (m["lname"], m["lmark"], m["lrole"].strip())
            out[int(m["r"])] = (m["rname"], m["rmark"], m["rrole"].strip())
    return out


def test_header_layout_is_the_40_pin_one():
    pins = header_pins()
    assert [p.physical for p in pins] == list(range(1, 41))
    assert sorted(p.bcm for p in pins if p.bcm is not None) == list(range(28))
    assert physical_pin(17) == 11 and physical_pin(2) == 3 and physical_pin(21) == 40
    assert [p.name for p in pins if p.physical in (1, 2, 6, 39)] == ["3V3", "5V", "GND", "GND"]


def test_shipped_wiring_drawn_pin_by_pin(wiring):
    text = render_header(plan_from_wiring(wiring))
    got = rows(text)
    assert len(got) == 40
    # every role of the wiring file is at the physical pin of its BCM number, unmarked
    for bcm, what in wiring.all_pins().items():
        name, mark, role = got[physical_pin(bcm)]
        assert name == f"GPIO{bcm}" and role.lower() == what.lower() and mark == ""
    # the buses the chips use, the reserved pins and the UART are marked
    assert got[3][1:] == (MARK_BUS, "I2C1 SDA -> both LIS3DH SDA")
    assert got[23][1] == MARK_BUS and "MCP3008 CLK" in got[23][2]
    assert got[24][1] == MARK_BUS and "MCP3008 CS" in got[24][2]
    assert got[26][1:] == (MARK_RESERVED, "SPI0 CE1 (reserved)")
    assert got[27][1] == MARK_RESERVED and "EEPROM" in got[27][2]
    assert got[8][1] == MARK_UART and got[10][1] == MARK_UART
    assert got[1] == ("3V3", "", "") and got[40] == ("GPIO21", "", "")  # free
    assert not [ln for ln in text.splitlines() if ln.startswith((MARK_CONFLICT + " ", MARK_UART + " GPIO"))]  # no notes


def test_a_conflict_and_a_uart_pin_are_marked(tmp_path):
    bad = (
        default_wiring_text()
        .replace("tx = 22\n", "tx = 17\n")
        .replace("button = 20", "button = 14")
        .replace("led = 26", "led = 7")
    )
    plan = roles_from_text(bad, "w.toml")
    text = render_header(plan)
    got = rows(text)
    assert got[11][1] == MARK_CONFLICT and got[11][2] == "parent 1 tx + parent 2 tx"
    assert got[15][2] == ""  # GPIO22 is free now
    assert got[8][1:] == (MARK_UART, "leaf 2 button")
    assert got[26][1] == MARK_CONFLICT and "leaf 2 LED" in got[26][2] and "SPI0 CE1" in got[26][2]
    assert "! GPIO17 has 2 roles: parent 1 tx, parent 2 tx" in text
    assert "~ GPIO14 (leaf 2 button) is UART TXD: disable the serial console" in text
    # the command: the drawing on stdout, the parser's located error on stderr, exit 2
    w = tmp_path / "w.toml"
    w.write_text(bad)
    r = subprocess.run(VMCBRAID + ["node", "pinout", "--wiring", str(w)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert rows(r.stdout)[11][1] == MARK_CONFLICT
    assert re.fullmatch(
        r"vmcbraid: error: .*w\.toml:\d+: parent\[2\]\.tx: GPIO17 is already used by parent 1 tx; every pin may be used once\n",
        r.stderr,
    )


def test_pins_that_do_not_exist_are_listed(tmp_path):
    plan = roles_from_text(default_wiring_text().replace("led = 12", "led = 40"), "w.toml")
    assert plan.problems == ["leaf 1 LED: 40 is not a GPIO of the 40-pin header (0..27)"]
    assert "! leaf 1 LED: 40 is not a GPIO" in render_header(plan)


def test_cli_shipped_wiring(tmp_path):
    r = subprocess.run(VMCBRAID + ["node", "pinout"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("board RN · wiring vmcbraid/data/wiring-rn.toml")
    assert len(rows(r.stdout)) == 40
    assert "parent plug 1  tx GPIO17 (pin 11)   rx GPIO27 (pin 13)" in r.stdout
    r = subprocess.run(VMCBRAID + ["node", "pinout", "--markdown"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("| part | connections |")
    r = subprocess.run(
        VMCBRAID + ["node", "pinout", "--wiring", str(tmp_path / "none.toml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "none.toml: file not found" in r.stderr
