"""Real `vmcbraid node run --mock --station ...` processes and one `vmcbraid station listen`.

Kill the station and restart it: the nodes keep running (their own CSV logs grow) and the
restarted station reports the outage and, per module, what was lost or arrived late. Kill a
node and restart it on its state file: the station sees the new boot id and the iterations
go on. A node with a CURVE key the station does not admit gets nothing accepted.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from conftest import EXAMPLES, VMCBRAID, wait_for
from stationproc import Proc
from vmcbraid.telemetry.curve import new_keypair

pytestmark = [pytest.mark.timeout(150), pytest.mark.slow]

GENOME = str(EXAMPLES / "genome-paper.toml")


def _latest(csv: Path) -> dict[str, dict]:
    if not csv.exists() or csv.stat().st_size == 0:
        return {}
    df = pd.read_csv(csv)
    return {m: g.iloc[-1].to_dict() for m, g in df.groupby("module")}


def _node(tmp: Path, module: str, endpoint: str, *extra: str, name: str | None = None) -> Proc:
    cmd = [
        *VMCBRAID,
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(tmp / f"{module}.json"),
        "--log",
        str(tmp / "logs"),
        "--mock",
        "--module",
        module,
        "--quiet",
        "--wait-min",
        "0.05",
        "--wait-max",
        "0.1",
        "--station",
        endpoint,
        *extra,
    ]
    return Proc(name or module, cmd, tmp)


def _log_rows(tmp: Path, module: str) -> int:
    p = tmp / "logs" / f"{module}.csv"
    return sum(1 for _ in open(p)) - 1 if p.exists() else 0


def test_nodes_and_station_survive_each_others_restarts(tmp_path: Path, endpoint: str) -> None:
    csv = tmp_path / "station.csv"
    listen = [
        *VMCBRAID,
        "station",
        "listen",
        "--endpoint",
        endpoint,
        "--csv",
        str(csv),
        "--interval",
        "0.2",
        "--stale-after",
        "1.5",
    ]
    station = Proc("station1", listen, tmp_path)
    modules = ["RPN1", "RPN2", "RPN3"]
    nodes = {m: _node(tmp_path, m, endpoint) for m in modules}
    procs = [station, *nodes.values()]
    try:
        wait_for(lambda: set(_latest(csv)) == set(modules), timeout=40, what="station rows of all nodes")
        first = _latest(csv)

        # --- the station dies; the nodes go on ----------------------------------------------
        station.kill()
        rows_before = {m: _log_rows(tmp_path, m) for m in modules}
        wait_for(
            lambda: all(_log_rows(tmp_path, m) > rows_before[m] + 5 for m in modules),
            timeout=60,
            what="nodes going on without a station",
        )
        assert all(n.alive() for n in nodes.values())
        station = Proc("station2", listen, tmp_path)
        procs.append(station)
        # what the nodes sent meanwhile arrives late (queued by libzmq) or is a gap
        wait_for(
            lambda: all(r["gaps"] > 0 or r["late"] > 0 for r in _latest(csv).values()),
            timeout=30,
            what="the outage accounted for in every module's row",
        )
        log2 = station.text()
        assert "resumed from" in log2 and "the station was down for" in log2
        for m in modules:
            assert f"{m}: gap of" in log2 or f"{m}: nothing lost while the station was down" in log2
        after = _latest(csv)
        for m in modules:
            assert after[m]["boot_id"] == first[m]["boot_id"] and after[m]["restarts"] == 0
            assert after[m]["iteration"] > first[m]["iteration"]

        # --- a node dies and comes back on its state file: new boot id, iterations go on ------
        old = _latest(csv)["RPN2"]
        nodes["RPN2"].kill()
        wait_for(lambda: _latest(csv)["RPN2"]["stale"] == 1, timeout=15, what="RPN2 stale")
        nodes["RPN2"] = _node(tmp_path, "RPN2", endpoint, name="RPN2b")
        procs.append(nodes["RPN2"])
        wait_for(lambda: _latest(csv)["RPN2"]["restarts"] == 1, timeout=40, what="RPN2 restart seen")
        row = _latest(csv)["RPN2"]
        assert row["boot_id"] != old["boot_id"] and row["stale"] == 0
        assert row["iteration"] > old["iteration"]  # resumed from its state, never going back
        assert "RPN2: restarted" in station.text()
        for m in ("RPN1", "RPN3"):
            assert _latest(csv)[m]["restarts"] == 0 and _latest(csv)[m]["stale"] == 0
        assert station.term() == 0
        for n in nodes.values():
            assert n.term() == 0
    finally:
        for p in procs:
            p.kill()


def test_node_with_curve_keys(tmp_path: Path, endpoint: str) -> None:
    keys, admitted = tmp_path / "keys", tmp_path / "admitted"
    for name in ("station", "RPN1", "RPN9"):
        new_keypair(keys, name)
    admitted.mkdir()
    (admitted / "RPN1.key").write_bytes((keys / "RPN1.key").read_bytes())
    csv = tmp_path / "station.csv"
    station = Proc(
        "station",
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--csv",
            str(csv),
            "--interval",
            "0.2",
            "--curve-secret",
            str(keys / "station.key_secret"),
            "--curve-admit",
            str(admitted),
        ],
        tmp_path,
    )
    server = str(keys / "station.key")
    good = _node(tmp_path, "RPN1", endpoint, "--curve-secret", str(keys / "RPN1.key_secret"), "--curve-server", server)
    rogue = _node(tmp_path, "RPN9", endpoint, "--curve-secret", str(keys / "RPN9.key_secret"), "--curve-server", server)
    try:
        wait_for(lambda: "RPN1" in _latest(csv), timeout=40, what="the admitted node")
        wait_for(lambda: _log_rows(tmp_path, "RPN9") > 20, timeout=40, what="the rogue node running")
        assert set(_latest(csv)) == {"RPN1"}
        assert "CURVE handshake failed" in station.text()
        assert station.term() == 0
    finally:
        for p in (good, rogue, station):
            p.kill()


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (
            ["--station", "nonsense"],
            "--station: expected an address tcp://STATION:5556 (with its scheme, tcp://), found 'nonsense'",
        ),
        (
            ["--station", "tcp://127.0.0.1:9", "--curve-secret", "x.key_secret"],
            "needs both --curve-secret and --curve-server",
        ),
        (
            ["--station", "tcp://127.0.0.1:9", "--curve-secret", "x.key_secret", "--curve-server", "s.key"],
            "key file not found",
        ),
    ],
)
def test_node_station_options_fail_cleanly(tmp_path: Path, extra: list[str], words: str) -> None:
    import subprocess

    cmd = [
        *VMCBRAID,
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(tmp_path / "s.json"),
        "--log",
        str(tmp_path / "log"),
        "--mock",
        "--module",
        "RPN1",
        "--iterations",
        "1",
        "--wait-max",
        "0.1",
        *extra,
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and words in out.stderr and "Traceback" not in out.stderr, out.stderr
