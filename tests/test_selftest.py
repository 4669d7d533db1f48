"""``vmcbraid node selftest`` on the mock board (gpiozero MockFactory beneath the real classes),
with building faults injected: each must be named, in the table and in the JSON."""

from __future__ import annotations

import io
import json
import subprocess

import pytest

from conftest import VMCBRAID
from vmcbraid.hardware.mock import MockFaults, MockPerson, connect
from vmcbraid.hardware.selftest import FAIL, OK, SKIP, run_selftest

pytestmark = pytest.mark.timeout(120)

PARTS = (
    ["MCP3008"]
    + [f"light leaf {i} sensor {k}" for i in (1, 2) for k in (1, 2, 3, 4)]
    + ["LIS3DH leaf 1", "LIS3DH leaf 2", "LED leaf 1", "LED leaf 2"]
    + [f"tx parent {p}" for p in (1, 2, 3)]
    + ["tx leaf 1", "tx leaf 2"]
    + [f"rx parent {p}" for p in (1, 2, 3)]
    + ["rx leaf 1", "rx leaf 2"]
    + ["loop-back cable"]
)


def selftest(mock_boards, wiring, faults=None, cable=True, ask=True, **kw):
    mb = mock_boards(wiring, faults=faults)
    if cable:
        connect(mb, 1, mb, 1)  # a loop-back cable: leaf plug 1 <-> parent plug 1
    person = MockPerson(mb) if ask else None
    return run_selftest(mb.board, wiring, person=person, mock=True, **kw)


def status(result):
    return {c.part: c.status for c in result.checks}


def test_a_good_board_passes_every_line(mock_boards, wiring):
    r = selftest(mock_boards, wiring)
    assert [c.part for c in r.checks] == PARTS
    assert r.passed and not r.failures()
    st = status(r)
    assert st["rx parent 1"] == OK and st["rx leaf 1"] == OK  # the two ends of the cable
    assert {st[f"rx parent {p}"] for p in (2, 3)} | {st["rx leaf 2"]} == {SKIP}  # no cable there
    by = {c.part: c for c in r.checks}
    assert by["rx parent 1"].values["from"] == "tx leaf 1" and by["rx leaf 1"].values["from"] == "tx parent 1"
    assert by["rx leaf 1"].values["max_error"] <= 0.01
    assert "on leaf 1's arm" in by["LIS3DH leaf 1"].detail and by["LIS3DH leaf 1"].values["moved_deg"] > 40
    assert "not on leaf 1's arm" in by["LIS3DH leaf 2"].detail
    assert by["LIS3DH leaf 2"].values["moved_deg"] < 1
    assert "blinking seen" in by["LED leaf 2"].detail
    assert by["light leaf 1 sensor 1"].values["mean"] == pytest.approx(0.62, abs=0.002)  # the mock environment
    doc = r.to_json()
    assert doc["format"] == "vmcbraid.selftest" and doc["passed"] is True and doc["failed"] == []
    assert r.table().rstrip().splitlines()[-1].startswith("self-test of board RN (mock): PASS")


FAULTS = {
    # name: (faults, cable, expected failing part -> fault code)
    "missing ADC": (MockFaults(adc=False), True, {"MCP3008": "adc-no-answer"}),
    "floating channel": (
        MockFaults(floating_channels=frozenset({5})),
        True,
        {"light leaf 2 sensor 2": "channel-floating"},
    ),
    "channel shorted to GND": (
        MockFaults(shorted_channels={2: 0.0}),
        True,
        {"light leaf 1 sensor 3": "channel-shorted-low"},
    ),
    "channel shorted to 3V3": (
        MockFaults(shorted_channels={7: 1.0}),
        True,
        {"light leaf 2 sensor 4": "channel-shorted-high"},
    ),
    "LIS3DH missing": (MockFaults(accel_at=(0x18, None)), True, {"LIS3DH leaf 2": "accel-missing"}),
    "LIS3DH jumper at the other address": (MockFaults(accel_at=(0x19, None)), True, {"LIS3DH leaf 1": "accel-missing"}),
    "swapped LIS3DH addresses": (
        MockFaults(accel_at=(0x19, 0x18)),
        True,
        {"LIS3DH leaf 1": "accel-swapped", "LIS3DH leaf 2": "accel-swapped"},
    ),
    "stuck transmitter pin": (MockFaults(stuck_pins={22: False}), True, {"tx parent 2": "pin-stuck"}),
    "stuck LED pin": (MockFaults(stuck_pins={26: True}), True, {"LED leaf 2": "pin-stuck"}),
    "stuck transmitter on the cable": (
        MockFaults(stuck_pins={5: False}),
        True,
        {"tx leaf 1": "pin-stuck", "rx parent 1": "rx-no-signal"},
    ),
    "transmitter on the cable stuck high": (
        MockFaults(stuck_pins={5: True}),
        True,
        {"tx leaf 1": "pin-stuck", "rx parent 1": "rx-unknown-signal"},
    ),
    "no loop-back cable": (MockFaults(), False, {"loop-back cable": "no-loopback"}),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_each_fault_is_named_in_the_table_and_the_json(mock_boards, wiring, name):
    faults, cable, expect = FAULTS[name]
    # the simulated person is needed only to tell the two arms apart (faster without)
    r = selftest(mock_boards, wiring, faults, cable=cable, ask=name == "swapped LIS3DH addresses")
    assert not r.passed
    got = {c.part: c.fault for c in r.failures()}
    assert got == expect, r.table()  # exactly these lines fail, with these codes
    table = r.table()
    for part in expect:
        [line] = [ln for ln in table.splitlines() if ln.startswith(part + " ")]
        assert f" {FAIL} " in line
    assert f"FAIL: {len(expect)} of {len(PARTS)} lines" in table
    doc = json.loads(json.dumps(r.to_json()))
    assert doc["passed"] is False and doc["failed"] == list(expect)
    assert {c["part"]: c["fault"] for c in doc["checks"] if c["status"] == FAIL} == expect


def test_fault_details_say_what_to_do(mock_boards, wiring):
    r = selftest(mock_boards, wiring, MockFaults(adc=False), cable=False, ask=False, loopback=False)
    by = {c.part: c for c in r.checks}
    assert "does not answer" in by["MCP3008"].detail and "/dev/spidev0.0" in by["MCP3008"].detail
    assert by["light leaf 1 sensor 1"].status == SKIP  # not blamed on the channels
    assert by["rx leaf 1"].status == SKIP and "--no-loopback" in by["rx leaf 1"].detail
    assert "loop-back cable" not in by  # not asked for: no line
    assert "which arm: not checked (--no-ask)" in by["LIS3DH leaf 1"].detail


def test_answers_from_a_terminal(mock_boards, wiring):
    from vmcbraid.cli.bringup import TerminalPerson

    mb = mock_boards(wiring)
    connect(mb, 1, mb, 1)
    err = io.StringIO()
    # Enter for the tilt (but a mock arm does not move by itself), Enter to put it back,
    # then: leaf 1's LED not seen, a bad answer asked again, leaf 2's seen
    person = TerminalPerson(stdin=io.StringIO("\n\nn\nmaybe\ny\n"), stderr=err)
    r = run_selftest(mb.board, wiring, person=person, mock=True)
    got = {c.part: c.fault for c in r.failures()}
    assert got == {
        "LIS3DH leaf 1": "accel-tilt-not-seen",
        "LIS3DH leaf 2": "accel-tilt-not-seen",
        "LED leaf 1": "led-not-seen",
    }
    assert err.getvalue().count("[y/n]") == 3 and "Tilt the arm of leaf 1" in err.getvalue()
    # standard input closed: no answers, nothing fails for want of one
    mb2 = mock_boards(wiring)
    connect(mb2, 1, mb2, 1)
    r = run_selftest(mb2.board, wiring, person=TerminalPerson(stdin=io.StringIO(""), stderr=io.StringIO()), mock=True)
    assert r.passed, r.table()
    assert "no answer" in {c.part: c for c in r.checks}["LED leaf 1"].detail


def run_cli(*args, timeout=120):
    return subprocess.run(VMCBRAID + ["node", "selftest", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_cli_mock_passes_and_reports_faults_with_exit_codes():
    r = run_cli("--mock", "--no-ask", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["passed"] and doc["mock"] and [c["part"] for c in doc["checks"]] == PARTS
    r = run_cli(
        "--mock", "--no-ask", "--mock-fault", "no-adc", "--mock-fault", "stuck-tx", "--mock-fault", "no-cable", "--json"
    )
    assert r.returncode == 1, r.stderr
    assert json.loads(r.stdout)["failed"] == ["MCP3008", "tx parent 2", "loop-back cable"]
    r = run_cli("--mock", "--mock-fault", "swapped-accel")  # the simulated person tilts leaf 1
    assert r.returncode == 1
    assert [ln.split()[:3] for ln in r.stdout.splitlines() if " FAIL " in ln] == [
        ["LIS3DH", "leaf", "1"],
        ["LIS3DH", "leaf", "2"],
    ]
    assert "swapped" in r.stdout and "Tilt the arm of leaf 1" in r.stderr
    assert r.stdout.rstrip().splitlines()[-1].startswith("self-test of board RN (mock): FAIL: 2 of 24 lines")


def test_cli_bad_use_is_one_clear_line(tmp_path):
    r = run_cli("--mock-fault", "no-adc")
    assert r.returncode == 2 and "--mock-fault needs --mock" in r.stderr
    bad = tmp_path / "w.toml"
    from vmcbraid.hardware.wiring import default_wiring_text

    bad.write_text(default_wiring_text().replace("led = 12", "led = 40"))
    r = run_cli("--mock", "--wiring", str(bad))
    assert r.returncode == 2 and "w.toml:" in r.stderr and "leaf[1].led" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("factory", [None, "lgpio"])
def test_cli_without_a_pin_factory_is_a_hardware_error(factory):
    # a PC without GPIO: gpiozero finds no pin factory (or the one asked for is not
    # installed here); the selftest stops with one line and exit 3
    import os

    env = {k: v for k, v in os.environ.items() if k != "GPIOZERO_PIN_FACTORY"}
    if factory:
        env["GPIOZERO_PIN_FACTORY"] = factory
    r = subprocess.run(VMCBRAID + ["node", "selftest", "--no-ask"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 3, r.stderr
    assert r.stderr.startswith("vmcbraid: error: hardware: GPIO: ") and "--mock" in r.stderr
    assert len(r.stderr.splitlines()) == 1 and r.stdout == ""
