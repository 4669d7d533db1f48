"""``node install-service`` / ``station install-service``: the systemd units, checked by
systemd's own analyzer where it is installed (syntax, and the exposure of their confinement),
by their keys always, and by running their ExecStart command lines — in a sandbox built like
their ``ProtectSystem=strict`` and ``ReadWritePaths=`` where this machine allows it."""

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
from vmcbraid.cli.service import CONFINEMENT, quote

# the systemd units' confinement in real processes: left out of make test-fast
pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
SHIPPED = ROOT / "src" / "vmcbraid" / "data" / "systemd"
EXE = str(Path(sys.executable).parent / "vmcbraid")  # this venv's program: exists, so the analyzer accepts it
ANALYZER = shutil.which("systemd-analyze")


def render(capsys, *args):
    assert main(list(args)) == 0
    out = capsys.readouterr()
    return out.out, out.err


REPEATED = {"DeviceAllow", "SystemCallFilter"}
"""Keys a unit may give more than once (their values joined by newlines here)."""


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
        key = key.strip()
        assert current is not None and (key not in current or key in REPEATED), line
        current[key] = (current[key] + "\n" if key in current else "") + value.strip()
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
        "WorkingDirectory",
        "ReadWritePaths",
        "PrivateDevices",
        "PrivateUsers",
        "DevicePolicy",
        "DeviceAllow",
        *(c.split("=", 1)[0] for c in CONFINEMENT),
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
    # a name with systemd's suffix, and systemd's other characters, are taken as they are
    r = subprocess.run(
        VMCBRAID + ["node", "install-service", "--name", "lab:pi-2.service", "--exec", EXE, "--output", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and (tmp_path / "lab:pi-2.service").exists(), r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "lab:pi-2.service",
        "station-a.service",
        "vmcbraid-node.service",
    ]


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
        (["node", "install-service", "--name", "../escaped"], r"--name: expected a unit name"),
        (["station", "install-service", "--name", "a\nsudo rm -rf /"], r"--name: expected a unit name"),
        (["node", "install-service", "--name", ""], r"--name: expected a unit name"),
        (["node", "install-service", "--name=-x"], r"--name: expected a unit name"),
        (["node", "install-service", "--name", "a b"], r"--name: expected a unit name"),
        (["node", "install-service", "--name", "tpl@"], r"--name: expected a unit name"),
        (["node", "install-service", "--name", "x" * 248], r"--name: expected a unit name.*at most 247"),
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


# --- confinement ----------------------------------------------------------------------------
def exposure(path: Path) -> float:
    r = subprocess.run(
        [ANALYZER, "security", "--offline=true", "--no-pager", str(path)], capture_output=True, text=True, timeout=60
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    return float(m[1])


@pytest.mark.skipif(ANALYZER is None, reason="systemd-analyze is not installed (Debian package systemd)")
def test_the_units_are_confined_by_systemd_analyze_security(capsys, tmp_path):
    node = render(capsys, "node", "install-service", "--dry-run", "--user", "pi", "--exec", EXE)[0]
    station = render(capsys, "station", "install-service", "--dry-run", "--user", "pi", "--exec", EXE, "--dashboard")[0]
    scores = {}
    for name, text, most in (("vmcbraid-node.service", node, 3.0), ("vmcbraid-station.service", station, 2.0)):
        (tmp_path / name).write_text(text)
        scores[name] = exposure(tmp_path / name)
        assert scores[name] <= most, (name, scores[name])
        for shipped in SHIPPED.glob("*.service"):
            assert exposure(shipped) <= (3.0 if "node" in shipped.name else 2.0)
    # the same units without their confinement: what the score was before (so the check can fail)
    bare = "\n".join(ln for ln in node.splitlines() if not ln.startswith(tuple(c.split("=")[0] for c in CONFINEMENT)))
    bare = "\n".join(ln for ln in bare.splitlines() if not ln.startswith(("DeviceAllow", "DevicePolicy")))
    (tmp_path / "bare.service").write_text(bare + "\n")
    assert exposure(tmp_path / "bare.service") > 9.0, scores
    unit = parse_unit(node)["Service"]
    assert unit["DeviceAllow"].split("\n") == ["char-gpiochip rw", "/dev/gpiomem rw", "char-spi rw", "char-i2c rw"]
    assert parse_unit(station)["Service"]["PrivateDevices"] == "yes"


def _can_sandbox() -> bool:
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("setpriv"):
        return False
    r = subprocess.run(["unshare", "--mount", "true"], capture_output=True, timeout=30)
    return r.returncode == 0


SANDBOX = r"""
set -e
# ProtectSystem=strict: every mount read-only but the API file systems
awk '{print $5}' /proc/self/mountinfo | while read -r m; do
  case "$m" in /proc|/proc/*|/sys|/sys/*|/dev|/dev/*) ;; *) mount -o remount,bind,ro "$m" 2>/dev/null || true ;; esac
done
# ReadWritePaths=
for w in $WRITABLE; do mount --bind "$w" "$w"; mount -o remount,bind,rw "$w"; done
# PrivateTmp=yes
mount -t tmpfs -o mode=1777 tmpfs /tmp
cd "$WORKDIR"
# NoNewPrivileges=yes, CapabilityBoundingSet= (empty)
exec setpriv --no-new-privs --bounding-set=-all --inh-caps=-all -- "$@"
"""


def run_confined(unit_text: str, extra_argv: list[str] | None = None) -> subprocess.CompletedProcess:
    """Run the unit's ExecStart (or ``extra_argv``) as its confinement would: a read-only
    file system but ``ReadWritePaths=``, a fresh /tmp, its working folder, no capabilities,
    no new privileges."""
    unit = parse_unit(unit_text)["Service"]
    writable = shlex.split(unit.get("ReadWritePaths", ""))
    env = {
        **os.environ,
        "WRITABLE": " ".join(writable),
        "WORKDIR": unit.get("WorkingDirectory", "/").replace("%%", "%"),
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    argv = extra_argv or exec_argv(parse_unit(unit_text))
    return subprocess.run(
        ["unshare", "--mount", "--propagation", "private", "sh", "-c", SANDBOX, "sandbox", *argv],
        capture_output=True,
        text=True,
        timeout=90,
        env=env,
    )


@pytest.fixture
def outside_tmp():
    """A folder outside /tmp (the sandbox puts a fresh /tmp over it)."""
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="vmcbraid-unit-", dir="/var/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.skipif(not _can_sandbox(), reason="needs root and unshare/setpriv to build the sandbox")
def test_the_confined_units_still_work_and_write_only_their_folders(capsys, outside_tmp):
    from vmcbraid.hardware.wiring import default_wiring_text

    if Path(EXE).resolve().is_relative_to("/tmp"):
        pytest.skip(
            "the unit's PrivateTmp puts a fresh /tmp over this checkout's program: run from a checkout outside /tmp"
        )
    base = outside_tmp
    state, log, wiring = base / "state" / "state.json", base / "log", base / "etc" / "wiring.toml"
    for d in (state.parent, log, wiring.parent):
        d.mkdir(parents=True)
    wiring.write_text(default_wiring_text())
    node, _ = render(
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
        "3",
        "--wait-min",
        "0",
        "--wait-max",
        "0.01",
    )
    r = run_confined(node)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "stopped after iteration 3" in r.stdout and (log / "RPN7.csv").exists() and state.exists()
    assert not (wiring.parent / "RPN7.csv").exists()
    # the sandbox is real: the same unit cannot write beside its wiring file
    r = run_confined(node, ["touch", str(wiring.parent / "x")])
    assert r.returncode != 0 and "Read-only file system" in r.stderr and not (wiring.parent / "x").exists()

    csv = base / "st" / "station.csv"
    csv.parent.mkdir()
    station, _ = render(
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
        "--dashboard",
        "--dashboard-host",
        "127.0.0.1",
        "--dashboard-port",
        str(free_port()),
        "--",
        "--duration",
        "2",
    )
    r = run_confined(station)
    assert r.returncode == 0, r.stdout + r.stderr
    assert csv.exists() and csv.with_suffix(".state.json").exists()
