"""``evolve run --scheduler`` against bad addresses and fake servers on loopback (issue 21,
item 1): the address is checked before anything is made; a refused, silent, trickling, junk,
oversized or wrong server is one located error within the time bound, reading a bounded
number of bytes and unpickling nothing; a real scheduler without workers is refused; a
cluster that stops answering mid-generation is an error, not a hang."""

from __future__ import annotations

import pickle
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgpack
import pytest

from test_evolve import small_config
from vmcbraid.cli import main
from vmcbraid.evolve.config import load_evolve_config
from vmcbraid.evolve.executors import MAX_SCHEDULER_REPLY, DaskExecutor, check_scheduler
from vmcbraid.evolve.problem import Batch, Problem
from vmcbraid.model import ConfigError


def _message(obj, frames: list[bytes] | None = None) -> bytes:
    parts = [msgpack.packb(obj, use_bin_type=True), *(frames or [])]
    body = struct.pack(f"<Q{len(parts)}Q", len(parts), *map(len, parts)) + b"".join(parts)
    return struct.pack("<Q", len(body)) + body


HELLO = _message({"compression": None, "python": (3, 11, 7), "pickle-protocol": 5})


class FakeServer:
    """A TCP server on 127.0.0.1 that treats each connection with ``behave(conn)``."""

    def __init__(self, behave: Callable[[socket.socket], None]) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.behave = behave
        self.stop = threading.Event()
        self.conns: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        self.sock.settimeout(0.1)
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.conns.append(conn)
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn: socket.socket) -> None:
        try:
            self.behave(conn)
            self.stop.wait(30)  # keep the connection open, answering nothing more
        except OSError:
            pass

    def close(self) -> None:
        self.stop.set()
        self.sock.close()
        for c in self.conns:
            c.close()


def _silent(conn):
    pass


def _closes(conn):
    conn.close()


def _http(conn):
    conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")


def _huge(conn):
    conn.sendall(struct.pack("<Q", 3 << 60))  # a reply of 3 EiB announced


def _just_over(conn):
    conn.sendall(struct.pack("<Q", MAX_SCHEDULER_REPLY + 1))


def _trickle(conn):
    for b in HELLO[:6]:  # one byte every 0.3 s: each read gets something, the whole never comes
        if b is None:
            return
        conn.sendall(bytes([b]))
        time.sleep(0.3)


def _many_frames(conn):
    body = struct.pack("<Q", 2**40) + b"\0" * 16
    conn.sendall(struct.pack("<Q", len(body)) + body)


def _msgpack_bomb(conn):  # an array of 2**32 - 1 items announced in a 5-byte frame
    frame = b"\xdd\xff\xff\xff\xff"
    body = struct.pack("<QQ", 1, len(frame)) + frame
    conn.sendall(struct.pack("<Q", len(body)) + body)


def _hello_then_silent(conn):
    conn.sendall(HELLO)


def _a_worker(conn):
    conn.sendall(HELLO)
    conn.recv(65536)
    conn.sendall(_message({"type": "Worker", "id": "w"}))


MARKER = Path("/tmp") / f"vmcbraid-scheduler-test-{time.time_ns()}"


class _Crafted:
    def __reduce__(self):
        return (Path.write_text, (MARKER, "pwned"))


def _pickled_hello(conn):
    """Dask's own loads() would unpickle this handshake's second frame."""
    sub = msgpack.packb({"pickled-obj": pickle.dumps(_Crafted()), "num-sub-frames": 0}, use_bin_type=True)
    conn.sendall(_message({"__Pickled__": 1}, [sub]))
    conn.recv(65536)
    conn.sendall(_message({"__Pickled__": 1}, [sub]))


FAKES = [
    (_silent, "did not send a handshake within 1 s"),
    (_closes, "closed the connection before sending a handshake"),
    (_http, "announced a handshake of"),
    (_huge, "announced a handshake of 3458764513820540928 bytes"),
    (_just_over, f"a Dask scheduler's is at most {MAX_SCHEDULER_REPLY}"),
    (_trickle, "did not send a handshake within 1 s (got "),  # before the 6th byte: a trickle does not extend it
    (_many_frames, "not a Dask message"),
    (_msgpack_bomb, "not a Dask message"),
    (_hello_then_silent, "did not send its identity within 1 s"),
    (_a_worker, "answered as 'Worker', not as a scheduler"),
    (_pickled_hello, "sent a handshake without Dask's keys"),
]


@pytest.mark.parametrize("behave,words", FAKES, ids=[f[0].__name__.strip("_") for f in FAKES])
def test_a_fake_server_is_one_located_error_within_the_bound(behave, words):
    srv = FakeServer(behave)
    try:
        t0 = time.monotonic()
        with pytest.raises(ConfigError) as e:
            check_scheduler(srv.address, timeout=1.0)
        assert e.value.key == "--scheduler" and srv.address in str(e.value) and words in str(e.value), str(e.value)
        assert time.monotonic() - t0 < 30  # bounded: a hang would stop at the test's timeout instead
    finally:
        srv.close()
    assert not MARKER.exists()


def test_nothing_listening_and_an_unresolvable_name_are_located_errors():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match=r"cannot connect \(Connection refused\)") as e:
        check_scheduler(f"tcp://127.0.0.1:{port}", timeout=2)
    assert e.value.key == "--scheduler"
    with pytest.raises(ConfigError, match=r"cannot resolve no-such-host\.invalid|did not resolve within"):
        check_scheduler("tcp://no-such-host.invalid:8786", timeout=2)


BAD_ADDRESSES = [
    ("", "expected an address tcp://HOST:8786, found ''"),
    ("tcp://127.0.0.1:99999", "port 99999 is out of range"),
    ("tcp://127.0.0.1:0", "port 0 is out of range"),
    ("tcp://127.0.0.1", "the port is missing"),
    ("http://127.0.0.1:8786", "unsupported scheme http://"),
    ("tcp://exa mple:8786", "expected a host"),
    ("tcp://127.0.0.1:8786\nrm -rf", "expected"),
    ("tcp://" + "a" * 400 + ":1", "at most 300 characters"),
]


@pytest.mark.parametrize("address,words", BAD_ADDRESSES, ids=[a[:24] for a, _ in BAD_ADDRESSES])
def test_a_bad_address_is_refused_before_anything_is_made(tmp_path, capsys, address, words):
    cfg = small_config(tmp_path)
    out = tmp_path / "out"
    assert main(["evolve", "run", str(cfg), "--out", str(out), "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vmcbraid: error: --scheduler: ") and words in err[0], err
    assert not out.exists()


@pytest.mark.slow
def test_the_cli_names_a_silent_server_in_one_line_and_creates_no_run(tmp_path, capsys):
    srv = FakeServer(_silent)
    try:
        out = tmp_path / "out"
        code = main(["evolve", "run", str(small_config(tmp_path)), "--out", str(out), "--scheduler", srv.address])
    finally:
        srv.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith(f"vmcbraid: error: --scheduler: the Dask scheduler at {srv.address}: ")
    assert "did not send a handshake within 10 s" in err[-1] and "Traceback" not in "\n".join(err)
    assert not (out / "checkpoint.json").exists()


@pytest.fixture
def scheduler_only():
    """A real Dask scheduler on loopback, in this process, without workers."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None)
    yield cluster
    cluster.close()


def test_a_real_scheduler_is_recognised_and_one_without_workers_refused(scheduler_only, tmp_path):
    addr = scheduler_only.scheduler_address
    with pytest.raises(ConfigError, match="has no workers; start some with `dask worker"):
        check_scheduler(addr, timeout=5)
    scheduler_only.scale(1)
    scheduler_only.wait_for_workers(1, timeout=30)
    assert check_scheduler(addr, timeout=5) == 1


def _stalled(problem, batch, work=None):
    time.sleep(20)


def _batch(problem, cfg, value, generation):
    return Batch((dict.fromkeys(cfg.searched, value),), problem.training_rooms(generation), generation)


@pytest.mark.slow
def test_a_cluster_that_stalls_or_loses_its_workers_mid_run_is_an_error_not_a_hang(
    scheduler_only, tmp_path, monkeypatch
):
    from vmcbraid.evolve import executors

    scheduler_only.scale(1)
    scheduler_only.wait_for_workers(1, timeout=30)
    cfg = load_evolve_config(small_config(tmp_path))
    problem = Problem.from_config(cfg)
    ex = DaskExecutor(problem, scheduler_only.scheduler_address, progress_timeout=3)
    try:
        assert ex.workers == 1 and len(ex.map(_batch(problem, cfg, 0.5, 1))) == 1
        # the workers run in this process: an evaluation that never ends stalls the generation
        monkeypatch.setattr(executors, "_evaluate_on_dask", _stalled)
        with pytest.raises(ConfigError, match=r"no evaluation came back for 3 s .* run the same command again"):
            ex.map(_batch(problem, cfg, 0.4, 2))
        monkeypatch.undo()
        scheduler_only.scale(0)  # every worker leaves, and the problem they held with them
        deadline = time.monotonic() + 30
        while scheduler_only.workers and time.monotonic() < deadline:
            time.sleep(0.1)
        with pytest.raises(ConfigError, match=r"the evaluations were lost .* run the same command again") as e:
            ex.map(_batch(problem, cfg, 0.3, 3))
        assert e.value.key == "--scheduler" and "\n" not in str(e.value)
    finally:
        ex.close()
