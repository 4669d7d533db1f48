"""``node install-service`` / ``station install-service``: the systemd units, checked by
systemd's own analyzer where it is installed, by their keys always, and by running their
ExecStart command lines."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import EXAMPLES, ROOT, VMCBRAID, free_port
from vmcbraid.cli import main
from vmcbraid.cli.service import quote

pytestmark = pytest.mark.timeout(120)
SHIPPED = ROOT / "src" / "vmcbraid" / "data" / "systemd"
EXE = str(Path(sys.executable).parent / "vmcbraid")  # this venv's program: exists, so the analyzer accepts it
ANALYZER = shutil.which("systemd-analyze")


def render(capsys, *args):
    assert main(list(args)) == 0
    out = capsys.readouterr()
    return out.out, out.err


def parse_unit(text: str) -> dict[str, dict[str, str]]:
    """Sections and keys of a unit file (continuation lines joined, comments dropped)."""
    sections: dict[str, dict[str, str]] = {}
    current = None
    logical = re.sub(r"\\\n", " ", text)
    for line in logical.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = re.fullmatch(r"\[(\w+)\]", line)
        if m:
            current = sections.setdefault(m[1], {})
            continue
        key, _, value = line.partition("=")
        assert current is not None and key.strip() not in current, line
        current[key.strip()] = value.strip()
    return sections


def exec_argv(unit: dict[str, dict[str, str]]) -> list[str]:
    return [a.replace("%%", "%").replace("$$", "$") for a in shlex.split(unit["Service"]["ExecStart"])]


def check_keys(text: str) -> dict[str, dict[str, str]]:
    unit = parse_unit(text)
    assert set(unit) == {"Unit", "Service", "Install"}
    known = {
        "Type",
        "User",
        "Group",
        "SupplementaryGroups",
        "ExecStart",
        "Environment",
        "Restart",
        "RestartSec",
        "KillSignal",
        "TimeoutStopSec",
    }
    assert set(unit["Service"]) <= known, set(unit["Service"]) - known
    s = unit["Service"]
    # the restart policy and the stop of docs/pi.md
    assert (s["Type"], s["Restart"], s["RestartSec"], s["KillSignal"], s["TimeoutStopSec"]) == (
        "exec",
        "always",
        "2",
        "SIGTERM",
        "20",
    )
    assert unit["Install"] == {"WantedBy": "multi-user.target"}
    assert os.path.isabs(exec_argv(unit)[0])
    return unit


def test_shipped_units_are_the_documented_defaults(capsys):
    node, _ = render(
        capsys,
        "node",
        "install-service",
        "--dry-run",
        "--user",
        "pi",
        "--exec",
        "/home/pi/vmcbraid-venv/bin/vmcbraid",
        "--station",
        "tcp://station.local:5556",
    )
    assert node == (SHIPPED / "vmcbraid-node.service").read_text()
    station, _ = render(
        capsys,
        "station",
        "install-service",
        "--dry-run",
        "--user",
        "pi",
        "--exec",
        "/home/pi/vmcbraid-venv/bin/vmcbraid",
    )
    assert station == (SHIPPED / "vmcbraid-station.service").read_text()
    # each unit's comments speak of its own program: the station's never of "the node"
    assert "the node" not in station and "the station" in station
    assert "the station" not in node and "the node: the current iteration" in node
    n = check_keys(node)
    assert n["Service"]["User"] == "pi" and n["Service"]["SupplementaryGroups"] == "gpio spi i2c"
    assert exec_argv(n) == [
        "/home/pi/vmcbraid-venv/bin/vmcbraid",
        "node",
        "run",
        "--quiet",
        "--genome",
        "/etc/vmcbraid/genome.toml",
        "--wiring",
        "/etc/vmcbraid/wiring.toml",
        "--state",
        "/var/lib/vmcbraid/state.json",
        "--log",
        "/var/lib/vmcbraid/log",
        "--station",
        "tcp://station.local:5556",
    ]
    st = check_keys(station)
    assert exec_argv(st)[1:] == [
        "station",
        "listen",
        "--endpoint",
        "tcp://*:5556",
        "--csv",
        "/var/lib/vmcbraid-station/station.csv",
    ]
    # the docs show the same unit
    assert node.split("[Unit]")[1] in (ROOT / "docs" / "pi.md").read_text()


def test_quoting_round_trips(capsys, tmp_path):
    odd = tmp_path / "my logs" / '100% $HOME "x"'
    node, _ = render(
        capsys,
        "node",
        "install-service",
        "--dry-run",
        "--user",
        "pi",
        "--exec",
        EXE,
        "--log",
        str(odd),
        "--",
        "--l-max",
        "8",
    )
    argv = exec_argv(check_keys(node))
    assert argv[argv.index("--log") + 1] == str(odd) and argv[-2:] == ["--l-max", "8"]
    assert quote("a b") == '"a b"' and quote("100%") == "100%%" and quote("$x") == '"$$x"'


def analyze(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([ANALYZER, "verify", str(path)], capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(
    ANALYZER is None,
    reason="systemd-analyze is not installed (Debian package systemd); the keys are checked by test_shipped_units_are_the_documented_defaults",
)
def test_systemd_analyze_accepts_the_units(capsys, tmp_path):
    odd = tmp_path / "my logs" / "100%"
    units = {
        "vmcbraid-node.service": render(
            capsys,
            "node",
            "install-service",
            "--dry-run",
            "--user",
            "pi",
            "--exec",
            EXE,
            "--log",
            str(odd),
            "--station",
            "tcp://station.local:5556",
        )[0],
        "vmcbraid-station.service": render(
            capsys,
            "station",
            "install-service",
            "--dry-run",
            "--user",
            "pi",
            "--exec",
            EXE,
            "--dashboard",
            "--connectivity",
            str(tmp_path / "c.toml"),
        )[0],
    }
    for name, text in units.items():
        path = tmp_path / name
        path.write_text(text)
        r = analyze(path)
        mine = [ln for ln in (r.stdout + r.stderr).splitlines() if name in ln]
        assert r.returncode == 0 and mine == [], r.stdout + r.stderr
    # the analyzer does complain here about a bad unit (so the check above can fail)
    bad = tmp_path / "bad.service"
    bad.write_text(
        units["vmcbraid-node.service"]
        .replace("Restart=always", "Restrat=always")
        .replace(EXE, str(tmp_path / "nothing"))
    )
    r = analyze(bad)
    assert r.returncode != 0 and "Unknown key" in r.stderr and "not executable" in r.stderr


def test_the_node_units_command_runs(capsys, tmp_path):
    from vmcbraid.hardware.wiring import default_wiring_text

    state, log, wiring = tmp_path / "state" / "state.json", tmp_path / "log", tmp_path / "etc" / "wiring.toml"
    wiring.parent.mkdir()
    wiring.write_text(default_wiring_text())
    text, err = render(
        capsys,
        "node",
        "install-service",
        "--dry-run",
        "--user",
        "pi",
        "--exec",
        EXE,
        "--genome",
        str(EXAMPLES / "genome-paper.toml"),
        "--wiring",
        str(wiring),
        "--state",
        str(state),
        "--log",
        str(log),
        "--module",
        "RPN7",
        "--",
        "--mock",
        "--iterations",
        "2",
        "--wait-min",
        "0",
        "--wait-max",
        "0.01",
    )
    assert "does not exist yet" in err and "dry run" in err
    argv = exec_argv(check_keys(text))
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "RPN7 #2" not in r.stdout  # --quiet: no line per iteration
    assert "stopped after iteration 2" in r.stdout and (log / "RPN7.csv").exists() and state.exists()


def test_the_station_units_command_runs(capsys, tmp_path):
    csv = tmp_path / "st" / "station.csv"
    csv.parent.mkdir()
    text, _ = render(
        capsys,
        "station",
        "install-service",
        "--dry-run",
        "--user",
        "pi",
        "--exec",
        EXE,
        "--endpoint",
        f"tcp://127.0.0.1:{free_port()}",
        "--csv",
        str(csv),
        "--",
        "--duration",
        "1",
    )
    r = subprocess.run(exec_argv(check_keys(text)), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert csv.exists()


def test_install_writes_the_unit_and_says_what_next(tmp_path):
    r = subprocess.run(
        VMCBRAID + ["node", "install-service", "--user", "pi", "--exec", EXE, "--output", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    unit = tmp_path / "vmcbraid-node.service"
    assert check_keys(unit.read_text())["Service"]["User"] == "pi"
    assert f"wrote {unit}" in r.stdout and "systemctl enable --now vmcbraid-node" in r.stdout
    r = subprocess.run(
        VMCBRAID
        + [
            "station",
            "install-service",
            "--user",
            "lab",
            "--name",
            "station-a",
            "--exec",
            EXE,
            "--output",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and (tmp_path / "station-a.service").exists()


@pytest.mark.parametrize(
    "args, expect",
    [
        (["node", "install-service", "--user", "bad user"], r"--user: expected a user name"),
        (["node", "install-service", "--module", "RPN 1"], r"--module: expected a module id"),
        (["node", "install-service", "--exec", "vmcbraid"], r"--exec: expected the absolute path"),
        (["node", "install-service", "--curve-secret", "m.key_secret"], r"CURVE needs both"),
        (["node", "install-service", "--", "--bogus"], r"would not start: unrecognized arguments: --bogus"),
        (
            ["node", "install-service", "--", "--l-max", "x"],
            r"would not start: --l-max: expected an integer, found 'x'",
        ),
        (["node", "install-service", "--log", "/tmp/a\nb"], r"control characters cannot go into a systemd unit"),
        (
            ["station", "install-service", "--output", "/proc/no/such"],
            r"cannot write the unit .*run with sudo, or --dry-run",
        ),
    ],
)
def test_bad_options_are_one_clear_line(args, expect):
    full = (
        args[:2]
        + (["--dry-run"] if "--output" not in args else [])
        + ["--exec", EXE] * ("--exec" not in args)
        + args[2:]
    )
    r = subprocess.run(VMCBRAID + full, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("vmcbraid: error: ")]
    assert len(errors) == 1 and re.search(expect, errors[0]), r.stderr
    assert "Traceback" not in r.stderr and "[Service]" not in r.stdout
