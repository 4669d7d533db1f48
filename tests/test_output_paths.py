"""Every output path of every command (issue 21, item 5): what cannot be written is one located
error line (exit 2) before anything is made, and a special file (a FIFO, a device) is refused,
never opened: ``export -o``, ``plot ... -o``, ``evolve run --out``, ``install-service
--output``, ``keys new --dir``, ``station connectivity init``, ``node init``, ``twin run --out``,
``demo --out``, ``station listen --csv/--state``, ``node run --log/--state``."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from conftest import VMCBRAID
from test_evolve import small_config
from vmcbraid.cli import main
from vmcbraid.files import check_output

# every command's unwritable outputs, in real processes: left out of make test-fast
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "examples" / "logs"
MODULE_CSV = LOGS / "growth-RPN1.csv"
STATION_CSV = LOGS / "growth-station.csv"


def _bad_targets(tmp: Path, suffix: str) -> dict[str, tuple[Path | str, str]]:
    """Outputs that cannot be written, each with the words its error must hold."""
    tmp.mkdir(parents=True, exist_ok=True)
    fifo = tmp / f"fifo{suffix}"
    os.mkfifo(fifo)
    folder = tmp / f"folder{suffix}"
    folder.mkdir()
    dangling = tmp / f"dangling{suffix}"
    dangling.symlink_to(tmp / "nowhere" / "x")
    a_file = tmp / "a-file"
    a_file.write_text("x")
    return {
        "fifo": (fifo, "is a FIFO (named pipe); only a regular file is written"),
        "device": (Path("/dev/null"), "is a character device; only a regular file is written"),
        "folder": (folder, "is a folder; expected a file name"),
        "dangling link": (dangling, "is a symbolic link to"),
        "long name": (tmp / ("x" * 300 + suffix), "a file or folder name has at most 255"),
        "through a file": (a_file / f"x{suffix}", "is not a folder"),
        "unwritable": (Path("/proc/vmcbraid-no-such") / f"x{suffix}", "cannot be written"),
        "empty": ("", "expected a file name, found an empty one"),
    }


def _commands(tmp: Path, out: Path | str) -> dict[str, list[str]]:
    return {
        "export -o": ["export", str(STATION_CSV), "--at", "end", "-o", str(out)],
        "plot module -o": ["plot", "module", str(MODULE_CSV), "-o", str(out)],
        "plot growth -o": ["plot", "growth", str(STATION_CSV), "-o", str(out)],
    }


SUFFIX = {"export -o": ".glb", "plot module -o": ".png", "plot growth -o": ".svg"}


@pytest.mark.parametrize("command", list(SUFFIX))
def test_an_output_file_that_cannot_be_written_is_one_located_error(tmp_path, capsys, command):
    for case, (target, words) in _bad_targets(tmp_path / command.replace(" ", "_"), SUFFIX[command]).items():
        argv = _commands(tmp_path, target)[command]
        assert main(argv) == 2, (command, case)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("vmcbraid: error: "), (command, case, err)
        assert words in err[0] and "Traceback" not in err[0], (command, case, err[0])
        if case not in ("empty",):
            shown = str(target) if len(str(target)) <= 300 else str(target)[:300]
            assert shown in err[0], (command, case, err[0])


def test_a_fifo_as_output_is_refused_at_once_by_a_real_process(tmp_path):
    fifo = tmp_path / "out.png"
    os.mkfifo(fifo)
    r = subprocess.run(
        [*VMCBRAID, "plot", "growth", str(STATION_CSV), "-o", str(fifo)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "is a FIFO" in r.stderr and "Traceback" not in r.stderr


def test_a_link_to_a_file_is_written_through_and_stays_a_link(tmp_path):
    real = tmp_path / "real.png"
    real.write_bytes(b"old")
    link = tmp_path / "link.png"
    link.symlink_to(real)
    assert main(["plot", "growth", str(STATION_CSV), "-o", str(link)]) == 0
    assert link.is_symlink() and real.read_bytes()[:4] == b"\x89PNG"


FOLDER_CASES = ["file", "fifo", "dangling link", "long name", "through a file", "unwritable", "empty"]


def _bad_folders(tmp: Path) -> dict[str, tuple[Path | str, str]]:
    f = tmp / "a-file"
    f.write_text("x")
    fifo = tmp / "fifo"
    os.mkfifo(fifo)
    dangling = tmp / "dangling"
    dangling.symlink_to(tmp / "nowhere")
    return {
        "file": (f, "is a file; expected a folder"),
        "fifo": (fifo, "is a FIFO (named pipe); expected a folder"),
        "dangling link": (dangling, "is a symbolic link to"),
        "long name": (tmp / ("d" * 300), "a file or folder name has at most 255"),
        "through a file": (f / "sub", "is not a folder"),
        "unwritable": (Path("/proc/vmcbraid-no-such/sub"), "cannot be written"),
        "empty": ("", "expected a file name, found an empty one"),
    }


def test_output_folders_of_every_command_are_checked_before_anything_is_made(tmp_path, capsys):
    cfg = small_config(tmp_path)
    for case, (target, words) in _bad_folders(tmp_path).items():
        commands = {
            "evolve run --out": ["evolve", "run", str(cfg), "--out", str(target), "--workers", "1", "--no-progress"],
            "node install-service --output": ["node", "install-service", "--user", "pi", "--output", str(target)],
            "keys new --dir": ["keys", "new", "RPN1", "--dir", str(target)],
            "node init": ["node", "init", str(target)],
            "twin run --out": ["twin", "run", "autogrow", "--out", str(target)],
            "demo --out": ["demo", "--no-dashboard", "--out", str(target)],
        }
        for command, argv in commands.items():
            if command == "node install-service --output" and case in ("file", "fifo", "empty"):
                continue  # --output is a folder and NAME.service is written in it: see the next test
            code = main(argv)
            err = capsys.readouterr().err.strip().splitlines()
            assert code == 2 and err and err[-1].startswith("vmcbraid: error: "), (command, case, err)
            assert words in err[-1] and "Traceback" not in "\n".join(err), (command, case, err[-1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "dangling", "fifo", "small.toml"]


def test_a_unit_or_key_file_that_cannot_be_written_is_refused(tmp_path, capsys):
    (tmp_path / "vmcbraid-node.service").mkdir()
    assert main(["node", "install-service", "--user", "pi", "--output", str(tmp_path)]) == 2
    assert "vmcbraid-node.service: --output: cannot write the unit (is a folder" in capsys.readouterr().err
    keys = tmp_path / "keys"
    keys.mkdir()
    (keys / "RPN1.key").symlink_to(tmp_path / "elsewhere.key")
    assert main(["keys", "new", "RPN1", "--dir", str(keys)]) == 2
    assert "exists already" in capsys.readouterr().err and not (tmp_path / "elsewhere.key").exists()
    os.mkfifo(keys / "RPN2.key_secret")
    assert main(["keys", "new", "RPN2", "--dir", str(keys)]) == 2
    assert "exists already" in capsys.readouterr().err
    conn = tmp_path / "conn.toml"
    os.mkfifo(conn)
    assert main(["station", "connectivity", "init", str(conn)]) == 2
    assert "is a FIFO" in capsys.readouterr().err


def test_the_station_and_the_node_refuse_special_files_as_their_outputs(tmp_path, capsys):
    fifo = tmp_path / "station.csv"
    os.mkfifo(fifo)
    r = subprocess.run(
        [*VMCBRAID, "station", "listen", "--csv", str(fifo), "--duration", "1", "--endpoint", "tcp://127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and f"{fifo}: --csv: is a FIFO" in r.stderr, r.stderr
    r = subprocess.run(
        [*VMCBRAID, "station", "listen", "--csv", str(tmp_path / "s.csv"), "--state", "/dev/null", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "/dev/null: --state: is a character device" in r.stderr, r.stderr
    log = tmp_path / "log"
    log.write_text("not a folder")
    r = subprocess.run(
        [
            *VMCBRAID,
            "node",
            "run",
            "--mock",
            "--genome",
            str(ROOT / "examples" / "genome-paper.toml"),
            "--state",
            str(tmp_path / "st" / "s.json"),
            "--log",
            str(log),
            "--iterations",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and f"{log}: --log: is a file; expected a folder" in r.stderr, r.stderr


def test_check_output_returns_the_target_of_a_link_and_takes_new_folders(tmp_path):
    assert check_output(tmp_path / "new" / "deeper" / "x.png") == tmp_path / "new" / "deeper" / "x.png"
    real = tmp_path / "r.txt"
    real.write_text("x")
    (tmp_path / "l.txt").symlink_to(real)
    assert check_output(tmp_path / "l.txt") == real.resolve()
