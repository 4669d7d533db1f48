"""The node against its disk and its neighbours: a full disk (a tiny tmpfs mounted by the
test), a read-only file system, two nodes on one state file, module ids that would be paths.
Real processes (`vmcbraid node run --mock`)."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import threading
from pathlib import Path

import pandas as pd
import pytest

from conftest import EXAMPLES, VMCBRAID, wait_for

GENOME = str(EXAMPLES / "genome-paper.toml")
# real node processes killed, on full and read-only disks: left out of make test-fast
pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def node_cmd(state: Path, log: Path, *extra: str) -> list[str]:
    return VMCBRAID + ["node", "run", "--genome", GENOME, "--state", str(state), "--log", str(log), "--mock", *extra]


class NodeProc:
    """A node process whose stdout and stderr are read as they come."""

    def __init__(self, cmd: list[str]) -> None:
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self.iteration = 0
        self._threads = [
            threading.Thread(target=self._read, args=(self.p.stdout, self.out, True), daemon=True),
            threading.Thread(target=self._read, args=(self.p.stderr, self.err, False), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read(self, stream, lines: list[str], count: bool) -> None:
        for line in stream:
            lines.append(line)
            if count and line.startswith("RPN1 #"):
                self.iteration = int(line.split()[1][1:])

    def wait_for(self, what, timeout: float = 60.0, label: str = "") -> None:
        def running() -> None:
            assert self.p.poll() is None, f"node exited ({self.p.returncode}): {''.join(self.err)}"

        try:
            wait_for(what, what=label, timeout=timeout, check=running)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; stderr: {''.join(self.err)}") from None

    def term(self) -> int:
        self.p.send_signal(signal.SIGTERM)
        try:
            rc = self.p.wait(timeout=30)
        finally:
            if self.p.poll() is None:
                self.p.kill()
                self.p.wait(timeout=10)
        for t in self._threads:
            t.join(timeout=10)
        return rc

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(timeout=10)


@pytest.fixture
def tiny_fs(tmp_path):
    """Mount a tmpfs of the given size (KiB) at a new folder; unmounted after the test."""
    mounted: list[Path] = []

    def mount(kib: int, name: str = "fs") -> Path:
        where = tmp_path / name
        where.mkdir()
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={kib}k,mode=0755", "tmpfs", str(where)],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            pytest.skip(
                f"cannot mount a tmpfs here (the full-disk and read-only tests need root and mount): {r.stderr.strip()}"
            )
        mounted.append(where)
        return where

    yield mount
    for where in reversed(mounted):
        if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)


def fill(folder: Path) -> Path:
    """Fill the file system of ``folder`` up to the last byte."""
    filler = folder / "filler"
    with open(filler, "wb", buffering=0) as f:
        for size in (65536, 4096, 512, 64, 1):
            while True:
                try:
                    if f.write(b"\0" * size) < size:
                        break
                except OSError:
                    break
    return filler


def csv_iterations(path: Path, live: bool = False) -> list[int]:
    """Iterations in the CSV. At rest it must end in a complete row; while the node is
    writing (``live``), a row it is in the middle of writing is left out."""
    raw = path.read_bytes()
    if live:
        raw = raw[: raw.rfind(b"\n") + 1]
    else:
        assert raw.endswith(b"\n"), "the CSV ends in a torn row"
    return list(pd.read_csv(io.BytesIO(raw))["iteration"])


def state_iteration(path: Path) -> int:
    return json.loads(path.read_text())["iteration"]


FAST = ["--module", "RPN1", "--wait-min", "0.01", "--wait-max", "0.03"]


def test_full_disk_keeps_the_state_then_writes_everything_when_space_returns(tiny_fs):
    d = tiny_fs(512)
    state, log = d / "state.json", d / "log"
    node = NodeProc(node_cmd(state, log, *FAST))
    try:
        node.wait_for(lambda: node.iteration >= 20, label="20 iterations")
        filler = fill(d)
        full_at = node.iteration
        node.wait_for(lambda: node.iteration >= full_at + 60, label="60 iterations on the full disk")
        # loud once: one error line for the whole time the disk was full
        errors = [line for line in node.err if "ERROR" in line]
        assert (
            len(errors) == 1 and "No space left on device" in errors[0] and "keeping the state in memory" in errors[0]
        )
        # the state is still written on the full disk (the reserve): nothing of it lost if the power went now
        assert state_iteration(state) >= node.iteration - 3
        # the CSV stopped at a complete row (the last page of the file took a few more); the rows since are held in memory
        held_from = csv_iterations(log / "RPN1.csv")[-1]
        assert held_from <= full_at + 10 < node.iteration - 40
        freed_at = node.iteration
        filler.unlink()  # space returns
        node.wait_for(
            lambda: csv_iterations(log / "RPN1.csv", live=True)[-1] >= node.iteration - 1, label="the CSV to catch up"
        )
        rc = node.term()
    finally:
        node.kill()
    assert rc == 0 and "Traceback" not in "".join(node.err), "".join(node.err)
    assert sum("disk writes work again" in line for line in node.err) == 1
    stopped = int(node.out[-1].split("stopped after iteration ")[1])
    its = csv_iterations(log / "RPN1.csv")
    lost_rows = stopped - len(its)
    lost_state = stopped - state_iteration(state)
    print(
        f"full disk for {freed_at - full_at} of {stopped} iterations: CSV rows lost {lost_rows}, iterations of state lost {lost_state}"
    )
    assert its == list(range(1, stopped + 1)) and lost_rows == 0  # every row, once, in order
    assert lost_state == 0


def test_sigterm_on_a_full_disk_exits_cleanly_and_the_state_is_current(tiny_fs):
    d = tiny_fs(512)
    state, log = d / "state.json", d / "log"
    node = NodeProc(node_cmd(state, log, *FAST))
    try:
        node.wait_for(lambda: node.iteration >= 10, label="10 iterations")
        filler = fill(d)
        full_at = node.iteration
        node.wait_for(lambda: node.iteration >= full_at + 30, label="30 iterations on the full disk")
        rc = node.term()
    finally:
        node.kill()
    err = "".join(node.err)
    assert rc == 0 and "Traceback" not in err, err
    stopped = int(node.out[-1].split("stopped after iteration ")[1])
    assert state_iteration(state) == stopped  # 0 iterations of learning lost
    rows = csv_iterations(log / "RPN1.csv")
    assert rows == list(range(1, len(rows) + 1)) and rows[-1] <= full_at + 10
    assert f"{stopped - rows[-1]} CSV rows held in memory could not be written" in err  # said, not silent
    # space returns; the next start resumes where the last one stopped
    filler.unlink()
    r = subprocess.run(node_cmd(state, log, *FAST, "--iterations", "2"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert f"resume iteration {stopped} " in r.stdout and f"RPN1 #{stopped + 2} " in r.stdout
    assert csv_iterations(log / "RPN1.csv")[-2:] == [stopped + 1, stopped + 2]


def test_read_only_file_system_is_one_clear_error(tiny_fs, tmp_path):
    d = tiny_fs(256)
    state, log = d / "state.json", d / "log"
    r = subprocess.run(node_cmd(state, log, *FAST, "--iterations", "2"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert subprocess.run(["mount", "-o", "remount,ro", str(d)], capture_output=True).returncode == 0
    r = subprocess.run(node_cmd(state, log, *FAST, "--iterations", "2"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"vmcbraid: error: {state}: --state: cannot be written: read-only file system"
    )
    # a writable state folder but a read-only log folder
    r = subprocess.run(
        node_cmd(tmp_path / "state.json", log, *FAST, "--iterations", "2"), capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr == f"vmcbraid: error: {log}: --log: cannot be written: read-only file system in {log}\n"
    assert state_iteration(state) == 2  # untouched


def test_a_second_node_on_the_same_state_file_refuses(tmp_path):
    state, log = tmp_path / "state.json", tmp_path / "log"
    first = NodeProc(node_cmd(state, log, "--module", "RPN1", "--wait-min", "0.05", "--wait-max", "0.1"))
    try:
        first.wait_for(lambda: first.iteration >= 3, label="the first node to iterate")
        second = subprocess.run(
            node_cmd(state, log / "other", "--module", "RPN1", "--iterations", "1"),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 2, second.stdout + second.stderr
        assert second.stderr.splitlines() == [
            f"vmcbraid: error: {state}: another node (pid {first.p.pid}) is running on this state file "
            "(it holds state.json.lock); stop it first, or give this node its own --state"
        ]
        assert not (log / "other").exists()  # refused before anything was written
        at = first.iteration
        first.wait_for(lambda: first.iteration >= at + 3, label="the first node to go on")
        rc = first.term()
    finally:
        first.kill()
    assert rc == 0
    its = csv_iterations(log / "RPN1.csv")
    assert its == list(range(1, len(its) + 1))  # one node wrote, each iteration once
    # the lock goes with the process: now the second one may start
    r = subprocess.run(
        node_cmd(state, log, "--iterations", "1", "--wait-max", "0.01"), capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert f"RPN1 #{its[-1] + 1} " in r.stdout


@pytest.mark.parametrize("module, shown", [("../viaopt", "'../viaopt'"), ("x" * 300, "'" + "x" * 40 + "'...")])
def test_module_option_is_never_a_path(tmp_path, module, shown):
    r = subprocess.run(
        node_cmd(tmp_path / "state.json", tmp_path / "log", "--module", module, "--iterations", "1"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.splitlines() == [
        f"vmcbraid: error: --module: expected a module id (a letter, then up to 31 letters, digits, '_' or '.'), found {shown}"
    ]
    assert sorted(p.name for p in tmp_path.rglob("*")) == []  # nothing written, least of all ../viaopt.csv


def test_module_id_of_a_state_file_is_never_a_path(tmp_path):
    from vmcbraid.node.state import NodeState

    state, log = tmp_path / "var" / "state.json", tmp_path / "var" / "log"
    state.parent.mkdir()
    state.write_text(json.dumps({**NodeState("RPN1").to_json(), "module": "../pwned"}))
    r = subprocess.run(
        node_cmd(state, log, "--module", "RPN1", "--iterations", "1"), capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert not list(tmp_path.rglob("pwned*"))
    assert len(list(state.parent.glob("state.json.bad-*"))) == 1  # moved aside as any bad value
    assert "unreadable (" in r.stderr and "expected a module id" in r.stderr
    assert (log / "RPN1.csv").exists() and json.loads(state.read_text())["module"] == "RPN1"


def test_default_module_id_takes_only_valid_ids(tmp_path, monkeypatch):
    import socket

    from vmcbraid.model import ConfigError
    from vmcbraid.node.app import default_module_id

    state = tmp_path / "state.json"
    state.write_text(json.dumps({"module": "../pwned"}))
    monkeypatch.setattr(socket, "gethostname", lambda: "rpn7.local")
    assert default_module_id(state) == "rpn7"  # not the state's invalid id
    monkeypatch.setattr(socket, "gethostname", lambda: "my-pi")
    with pytest.raises(ConfigError, match=r"host name 'my-pi' is not one .*give --module ID"):
        default_module_id(state)
    state.write_text(json.dumps({"module": "RPN4"}))
    assert default_module_id(state) == "RPN4"


def test_state_store_and_csv_log_on_a_full_disk(tiny_fs):
    """The parts alone: the state store takes turns between its file and its reserve while the
    disk is full (every save lands, nothing new is allocated); the log never ends torn and
    writes the rows it held once there is room."""
    from vmcbraid.node import CsvLog, NodeState, StateStore
    from vmcbraid.telemetry.schema import IterationRecord

    d = tiny_fs(256)
    store = StateStore(d / "state.json")
    assert store.locked and store.has_reserve and (d / "state.json.reserve").stat().st_size == 64 * 1024
    store.save(NodeState("RPN1", iteration=1))
    log = CsvLog(d / "log", "RPN1", fsync=True)

    def record(i):
        return IterationRecord(
            module="RPN1",
            boot_id="b",
            iteration=i,
            time=float(i),
            genome_checksum="g",
            R_in=[None] * 3,
            R=1.0,
            generated=True,
            S=[0.0, 0.0],
            V=[1.0, 1.0],
            R_out=[0.5, 0.5],
            S_m=0.0,
            S_out=[None] * 3,
            parent_connected=[False] * 3,
            child_connected=[False] * 2,
            light_raw=[[0.0] * 4] * 2,
            light=[0.0, 0.0],
            accel=[[0.0, 0.0, 1.0]] * 2,
            tilt=[1.0, 1.0],
        )

    log.append(record(1))
    filler = fill(d)
    i = 1
    while True:  # the last page of the file takes a few more rows
        i += 1
        try:
            log.append(record(i))
        except OSError:
            break
        assert i < 100
    written = i - 1
    free = os.statvfs(d).f_bavail
    for j in range(i, i + 10):
        store.save(NodeState("RPN1", iteration=j))  # on the full disk
        if j > i:
            with pytest.raises(OSError):
                log.append(record(j))
        assert csv_iterations(log.path) == list(range(1, written + 1)) and log.pending_rows == j - written
    assert os.statvfs(d).f_bavail == free and not store.has_reserve
    loaded, events = store.load()
    assert loaded is not None and loaded.iteration == i + 9 and events == []
    filler.unlink()
    store.save(NodeState("RPN1", iteration=i + 10))
    assert store.has_reserve  # room again: the reserve is back
    log.flush()
    assert csv_iterations(log.path) == list(range(1, i + 10)) and log.pending_rows == 0
    log.close()
    store.close()
    assert StateStore(d / "state.json").load()[0].iteration == i + 10
