"""docs/build.md cannot drift from the shipped wiring file or from the self-test."""

from __future__ import annotations

import re

from conftest import ROOT
from vmcbraid.hardware.mock import MockFaults, connect
from vmcbraid.hardware.pinout import plan_from_wiring, render_header, wiring_table_markdown
from vmcbraid.hardware.selftest import FAULTS, run_selftest

DOC = (ROOT / "docs" / "build.md").read_text()


def generated(title: str) -> str:
    m = re.search(rf"<!-- generated: {re.escape(title)} -->\n(.*?)<!-- end generated -->", DOC, re.S)
    assert m, f"docs/build.md has no generated block {title!r}"
    return m[1]


def test_wiring_drawing_and_table_are_the_shipped_wiring(wiring):
    # the shipped file as `vmcbraid node pinout` reads it (same source name in the title)
    from vmcbraid.hardware.wiring import load_wiring

    shipped = load_wiring(None)
    header = render_header(plan_from_wiring(shipped))
    assert generated("vmcbraid node pinout (header)") == "```text\n" + header + "```\n", (
        "docs/build.md: the header drawing differs from the shipped wiring; paste `vmcbraid node pinout` (the drawing) there"
    )
    assert generated("vmcbraid node pinout --markdown") == wiring_table_markdown(shipped), (
        "docs/build.md: the wiring table differs from the shipped wiring; paste `vmcbraid node pinout --markdown` there"
    )


def test_every_selftest_fault_is_explained():
    documented = set(re.findall(r"^\| `([a-z0-9-]+)` \|", DOC, re.M))
    assert documented == set(FAULTS)
    # and every code the checks use is a known one
    source = (ROOT / "src" / "vmcbraid" / "hardware" / "selftest.py").read_text()
    used = set(re.findall(r'"((?:adc|channel|accel|pin|led|rx|no)-[a-z0-9-]+)"', source)) | set(
        re.findall(r'c\.fault = FAIL, "([a-z0-9-]+)"', source)
    )
    assert used and used <= set(FAULTS)


def test_sample_table_lines_are_what_the_selftest_prints(mock_boards, wiring):
    block = re.search(r"```text\n(part +where +result +detail\n.*?)```", DOC, re.S)[1]
    mb = mock_boards(wiring, faults=MockFaults(stuck_pins={wiring.parents[1].tx: False}))
    connect(mb, 1, mb, 1)
    table = run_selftest(mb.board, wiring, mock=True).table()

    def columns(text):  # part, where, result of each line
        return [
            tuple(re.split(r"\s{2,}", ln)[:3]) for ln in text.splitlines() if re.search(r"\s{2}(ok|FAIL|skip)\s{2}", ln)
        ]

    real, sample = set(columns(table)), columns(block)
    assert len(sample) >= 6 and all(s in real for s in sample), (sample, real)
