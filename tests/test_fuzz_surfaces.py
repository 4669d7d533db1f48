"""The fuzz suite for the surfaces of issue 21: fake Dask schedulers and service unit names.

Seeded, bounded (the whole file takes seconds to tens of seconds): each case must end in a
value or one located error, never a traceback, a hang or a write outside the output folder.

* ``--scheduler``: a seeded corpus of replies built from a real Dask handshake (truncated,
  bytes flipped, lengths changed, junk appended or alone) served by a fake server on loopback;
  :func:`~vmcbraid.evolve.executors.check_scheduler` gives one ``ConfigError`` naming the address
  and ``--scheduler``, within its time bound.
* ``install-service --name``: any text (hypothesis) gives a unit file directly in ``--output``
  whose name follows systemd's unit-name rules, or one ``--name`` error line (exit 2).

The dashboard flood (tests/test_dashboard_flood.py), the output paths (tests/test_output_paths.py)
and the forged ids (tests/test_station_hostile.py) are tested where they are built.
"""

from __future__ import annotations

import random
import re
import struct
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_evolve_scheduler import HELLO, FakeServer, _message
from vmcbraid.cli import main
from vmcbraid.evolve.executors import check_scheduler
from vmcbraid.model import ConfigError

SEED = 20261222
TIMEOUT = 0.5
EXE = str(Path(sys.executable).parent / "vmcbraid")


def _replies(n: int) -> list[bytes]:
    """``n`` hostile replies, the same on every machine."""
    rnd = random.Random(SEED)
    identity = _message({"type": "Scheduler", "id": "s"})
    out: list[bytes] = []
    for k in range(n):
        base = rnd.choice([HELLO, HELLO + identity, identity])
        kind = k % 6
        if kind == 0:  # truncated
            data = base[: rnd.randrange(len(base))]
        elif kind == 1:  # bytes flipped
            b = bytearray(base)
            for _ in range(rnd.randint(1, 8)):
                b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
            data = bytes(b)
        elif kind == 2:  # the length prefix changed
            data = struct.pack("<Q", rnd.choice([0, 1, 7, 2**31, 2**63, rnd.getrandbits(64)])) + base[8:]
        elif kind == 3:  # junk appended
            data = base + rnd.randbytes(rnd.randint(1, 512))
        elif kind == 4:  # junk alone
            data = rnd.randbytes(rnd.randint(1, 2048))
        else:  # a well-framed message of a random msgpack value
            data = _message(rnd.choice([None, 1, "x" * rnd.randint(0, 100), [1, 2], {"op": "x"}, {"type": 5}]))
        out.append(data)
    return out


REPLIES = _replies(36)


@pytest.mark.timeout(300)
def test_a_hostile_scheduler_reply_is_one_located_error_within_the_bound():
    reply = {"data": b""}

    def behave(conn):
        conn.sendall(reply["data"])

    srv = FakeServer(behave)
    seen: dict[str, int] = {}
    try:
        for k, data in enumerate(REPLIES):
            reply["data"] = data
            t0 = time.monotonic()
            with pytest.raises(ConfigError) as e:  # no fake can pass for a scheduler with workers
                check_scheduler(srv.address, timeout=TIMEOUT)
            msg = str(e.value)
            assert e.value.key == "--scheduler" and srv.address in msg and "\n" not in msg, (k, data[:40], msg)
            # bounded: the connection, the handshake and the reply within the timeout, some slack for the load
            assert time.monotonic() - t0 < 30 * TIMEOUT + 10, (k, data[:40])
            what = re.sub(r"\d+", "N", msg.split(": ", 1)[-1])[:60]
            seen[what] = seen.get(what, 0) + 1
    finally:
        srv.close()
    assert len(seen) >= 3  # the corpus reaches several of the checks, not one


_NAMES = st.one_of(
    st.text(max_size=300),
    st.text(alphabet=st.sampled_from("aZ09_.:-@/ \\\n\t\x00é$;`'\""), max_size=40),
    st.sampled_from(["..", ".", "-x", "a/../b", "x" * 247, "x" * 248, "ok.service", ".service", "a@b", "tpl@"]),
)
_UNIT = re.compile(r"\A[A-Za-z0-9_.:][A-Za-z0-9_.:-]*\.service\Z")


@settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(name=_NAMES)
def test_any_unit_name_gives_a_unit_in_the_folder_or_one_error_line(tmp_path_factory, capsys, name):
    if name.startswith("-"):
        name_args = [f"--name={name}"]  # how a name starting with '-' is given at all
    else:
        name_args = ["--name", name]
    out = tmp_path_factory.mktemp("units")
    code = main(["node", "install-service", *name_args, "--exec", EXE, "--output", str(out)])
    captured = capsys.readouterr()
    written = [p for p in out.rglob("*")]
    if code == 0:
        assert len(written) == 1 and written[0].parent == out and _UNIT.match(written[0].name), (name, written)
        assert len(written[0].name) <= 255
        for line in captured.out.splitlines():  # the printed hints: no line a pasted name could add
            assert "\r" not in line and "\x00" not in line
    else:
        assert code == 2 and written == [], (name, code, written)
        errors = captured.err.strip().splitlines()
        assert len(errors) == 1 and errors[0].startswith("vmcbraid: error: --name: expected a unit name"), (
            name,
            captured.err,
        )
