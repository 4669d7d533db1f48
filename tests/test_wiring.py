"""The wiring file: the shipped RN default, validation with clear errors, calibration edits."""

from __future__ import annotations

import pytest

from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring, set_leaf_values
from vmcbraid.model import ConfigError

TEXT = default_wiring_text()


def test_default_rn_wiring(wiring):
    assert wiring.board == "RN" and wiring.frequency == 100.0
    assert len(wiring.parents) == 3 and len(wiring.leaves) == 2
    pins = wiring.all_pins()
    assert len(pins) == 14  # 5 ports x 2 + 2 LEDs + 2 buttons, all different
    assert {lf.accel_address for lf in wiring.leaves} == {0x18, 0x19}
    assert sorted(c for lf in wiring.leaves for c in lf.light_channels) == list(range(8))
    assert all(p.decoder == "edge" for p in wiring.parents)
    assert wiring.paper.queue_len == 5000 and wiring.paper.threshold == 0.1


def bad(text: str) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        parse_wiring(text, "w.toml")
    return e.value


def test_pin_used_twice_names_both_uses_and_line():
    text = TEXT.replace("tx = 22\n", "tx = 17\n")
    err = bad(text)
    assert "GPIO17 is already used by parent 1 tx" in str(err)
    assert err.key == "parent[2].tx"
    assert err.line == text.splitlines().index("tx = 17", text.splitlines().index("tx = 17") + 1) + 1


def test_pin_that_does_not_exist():
    err = bad(TEXT.replace("led = 12", "led = 40"))
    assert "no such pin" in str(err) and err.key == "leaf[1].led"


def test_pin_of_spi_or_i2c_bus():
    assert "SPI0 MOSI" in str(bad(TEXT.replace("rx = 27", "rx = 10")))
    assert "I2C1 SDA" in str(bad(TEXT.replace("button = 20", "button = 2")))


@pytest.mark.parametrize(
    "old, new, expect",
    [
        ('decoder = "edge"', 'decoder = "fast"', "expected one of 'edge', 'paper'"),
        ("version = 1", "version = 7", "unsupported version 7"),
        ('format = "vmcbraid.wiring"', 'format = "vmcbraid.genome"', "this is not a wiring file"),
        (
            "light_channels = [4, 5, 6, 7]",
            "light_channels = [3, 5, 6, 7]",
            "MCP3008 channel 3 is already used by leaf 1 sensor 4",
        ),
        ("light_channels = [4, 5, 6, 7]", "light_channels = [4, 5, 6]", "expected a list of 4 integers 0..7"),
        ("accel_address = 0x19", "accel_address = 0x18", "set the jumper of one LIS3DH"),
        ("accel_address = 0x19", "accel_address = 0x1d", "expected 0x18 or 0x19"),
        ("range_g = 2", "range_g = 3", "expected one of 2, 4, 8, 16"),
        ("queue_len = 5000", "queue_len = 0", "expected an integer in [1, 1000000]"),
        ("queue_len = 5000", "queue_len = 1000000000000000000000000000000", "expected an integer in [1, 1000000]"),
        ("tx = 24\n", "tx = 24\ncolour = 1\n", "unknown key"),
        ("bus = 1", "bus = 1\n[oops]", "unknown key"),
    ],
)
def test_malformed_wiring(old, new, expect):
    assert old in TEXT
    err = bad(TEXT.replace(old, new, 1))
    assert expect in str(err)
    assert str(err).startswith("w.toml")


def test_a_key_is_located_in_its_own_table():
    # regression: the [decoder.edge] threshold was reported at the [decoder.paper] threshold's line
    lines = TEXT.splitlines()
    edge = next(i for i, ln in enumerate(lines) if ln.startswith("[decoder.edge]"))
    at = next(i for i in range(edge, len(lines)) if lines[i].startswith("threshold"))
    text = "\n".join(lines[:at] + ["threshold = 1.5"] + lines[at + 1 :]) + "\n"
    err = bad(text)
    assert err.key == "decoder.edge.threshold" and err.line == at + 1
    assert str(err).startswith(f"w.toml:{at + 1}: decoder.edge.threshold: 1.5 is out of range")
    paper = next(i for i, ln in enumerate(lines) if ln.startswith("[decoder.paper]"))
    paper_line = next(i for i in range(paper, len(lines)) if lines[i].startswith("threshold")) + 1
    assert paper_line != err.line


def test_wrong_number_of_ports():
    text = TEXT.replace("[[parent]]\ntx = 24\nrx = 25\n", "")
    assert "expected exactly 3 [[parent]] tables, found 2" in str(bad(text))


def test_not_toml():
    err = bad("format = \n")
    assert "not valid TOML" in str(err) and err.line == 1


def test_bright_must_exceed_dark():
    text = set_leaf_values(TEXT, 0, "dark", [0.1, 0.1, 0.1, 0.1])
    text2 = text.replace("bright = [1.0, 1.0, 1.0, 1.0]", "bright = [0.5, 0.1, 1.0, 1.0]", 1)
    assert "sensor 2: bright (0.1) must be above dark (0.1)" in str(bad(text2))


def test_set_leaf_values_keeps_the_rest_of_the_file():
    text = set_leaf_values(TEXT, 1, "dark", [0.01, 0.02, 0.03, 0.04])
    w = parse_wiring(text)
    assert w.leaves[1].dark == (0.01, 0.02, 0.03, 0.04)
    assert w.leaves[0].dark == (0.0, 0.0, 0.0, 0.0)
    changed = [(a, b) for a, b in zip(TEXT.splitlines(), text.splitlines()) if a != b]
    assert len(changed) == 1 and len(text.splitlines()) == len(TEXT.splitlines())
    # a key that is not there yet is added to the right table
    stripped = TEXT.replace("bright = [1.0, 1.0, 1.0, 1.0]\naccel_address = 0x18", "accel_address = 0x18")
    assert stripped != TEXT
    out = set_leaf_values(stripped, 0, "bright", [0.9, 0.9, 0.8, 0.9])
    assert parse_wiring(out).leaves[0].bright == (0.9, 0.9, 0.8, 0.9)
    with pytest.raises(ConfigError, match="must be above dark"):
        set_leaf_values(TEXT, 0, "bright", [0.0, 0.5, 0.5, 0.5])


LEAF1_MULTILINE = """\
# leaf 1 calibrated by hand
dark = [
    0.02,  # sensor 1
    0.03,
    0.02,
    0.02,
]   # measured under a black cloth
bright = [0.9, 0.9,
          0.9, 0.9]"""


def _multiline_wiring() -> str:
    """The shipped wiring, leaf 1's calibration as multi-line arrays with comments."""
    base = default_wiring_text()
    plain = "dark = [0.0, 0.0, 0.0, 0.0]\nbright = [1.0, 1.0, 1.0, 1.0]"
    assert base.count(plain) == 2
    text = base.replace(plain, LEAF1_MULTILINE, 1)
    return text.replace(plain, plain + "  # not calibrated yet", 1)


def test_set_leaf_values_edits_toml_as_toml_with_multiline_arrays_and_comments():
    text = _multiline_wiring()
    start = parse_wiring(text)
    assert start.leaves[0].dark == (0.02, 0.03, 0.02, 0.02)
    out = set_leaf_values(text, 0, "dark", [0.05, 0.06, 0.07, 0.08])
    out = set_leaf_values(out, 1, "bright", [0.8, 0.85, 0.9, 0.95])
    w = parse_wiring(out)
    assert w.leaves[0].dark == (0.05, 0.06, 0.07, 0.08)
    assert w.leaves[0].bright == start.leaves[0].bright and w.leaves[1].dark == start.leaves[1].dark
    assert w.leaves[1].bright == (0.8, 0.85, 0.9, 0.95)
    # comments, the other arrays' layout and everything outside the edited values stay
    for kept in (
        "# leaf 1 calibrated by hand",
        "# measured under a black cloth",
        "# not calibrated yet",
        "bright = [0.9, 0.9,\n          0.9, 0.9]",
    ):
        assert kept in out, kept
    assert out[: out.index("[[leaf]]")] == text[: text.index("[[leaf]]")]
    # the multi-line array is still one
    dark = out[out.index("dark = [") : out.index("]", out.index("dark = ["))]
    assert dark.count("\n") == 5  # one value a line


def test_calibrate_mock_on_a_multiline_wiring_file(tmp_path, capsys):
    from vmcbraid.cli import main

    f = tmp_path / "wiring.toml"
    f.write_text(_multiline_wiring())
    assert main(["node", "calibrate", "--mock", "--dark", "--wiring", str(f), "--samples", "3"]) == 0
    text = f.read_text()
    w = parse_wiring(text)
    assert 0.01 < w.leaves[0].dark[0] < 0.06 and 0.01 < w.leaves[1].dark[0] < 0.07
    assert "# measured under a black cloth" in text and "# not calibrated yet" in text
    # a broken file is reported with its own line number, and not written
    bad_text = _multiline_wiring().replace("    0.03,\n", "    0.03,,\n")
    f.write_text(bad_text)
    assert main(["node", "calibrate", "--mock", "--dark", "--wiring", str(f), "--samples", "1"]) == 2
    err = capsys.readouterr().err
    line = bad_text.splitlines().index("    0.03,,") + 1
    assert f"{f}:{line}" in err and "not valid TOML" in err
    assert f.read_text() == bad_text
