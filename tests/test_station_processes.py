"""`vmcbraid station listen` as a real process with real publisher processes.

Kill the station and restart it: the publishers keep running, the station resumes from its
state file and reports the gap. Kill a publisher and restart it: the station sees the new
boot id. Edit the connectivity file while it runs: good edits are taken, a bad edit is
reported with its line and the last good connectivity is kept.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from conftest import VMCBRAID, wait_for
from stationproc import Proc, last_iteration, publisher

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]

CONNECTIVITY = """format = "vmcbraid.connectivity"
version = 1

[[module]]
id = "RPN1"

[[module]]
id = "RPN2"
parent = ["RPN1-1"]

[[module]]
id = "RPN3"
parent = ["RPN1-2"]
"""


def _rows(csv: Path) -> pd.DataFrame:
    return pd.read_csv(csv) if csv.exists() and csv.stat().st_size > 0 else pd.DataFrame()


def _latest(csv: Path) -> dict[str, dict]:
    df = _rows(csv)
    if df.empty:
        return {}
    return {m: g.iloc[-1].to_dict() for m, g in df.groupby("module")}


def test_station_and_publishers_survive_each_others_restarts(tmp_path: Path, endpoint: str) -> None:
    csv = tmp_path / "station.csv"
    conn = tmp_path / "connectivity.toml"
    conn.write_text(CONNECTIVITY)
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
        "1.0",
        "--connectivity",
        str(conn),
        "--infer-every",
        "1",
    ]
    station = Proc("station1", listen, tmp_path)
    pubs = {
        "RPN1": publisher(tmp_path, endpoint, "RPN1"),
        "RPN2": publisher(tmp_path, endpoint, "RPN2", "--parent", "RPN1-1", "--R", "0.5"),
        "RPN3": publisher(tmp_path, endpoint, "RPN3", "--parent", "RPN1-2", "--R", "0.5"),
    }
    procs = [station, *pubs.values()]
    try:
        wait_for(lambda: set(_latest(csv)) == set(pubs), what="rows of all three modules")
        first = _latest(csv)
        assert first["RPN2"]["parents"] == "RPN1-1" and first["RPN1"]["gaps"] == 0

        # --- kill the station hard; the publishers keep going ------------------------------
        # (once its state file knows all three: the CSV rows of an interval are written first)
        state = tmp_path / "station.state.json"
        wait_for(
            lambda: state.exists() and set(json.loads(state.read_text())["modules"]) == set(pubs), what="the state file"
        )
        station.kill()
        before = {m: last_iteration(p) for m, p in pubs.items()}
        wait_for(
            lambda: all(last_iteration(p) >= before[m] + 20 for m, p in pubs.items()),
            timeout=60,
            what="publishers going on without a station",
        )
        assert all(p.alive() for p in pubs.values())
        station = Proc("station2", listen, tmp_path)
        procs.append(station)
        # every message sent during the outage either arrives late (libzmq queued it on the
        # publisher's side, up to its high-water mark) or is missing from the sequence (a gap)
        wait_for(
            lambda: all(r["gaps"] > 0 or r["late"] > 0 for r in _latest(csv).values()),
            what="the outage accounted for in every module's row",
        )
        log2 = station.text()
        assert "resumed from" in log2 and "the station was down for" in log2
        for m in pubs:
            assert f"{m}: gap of" in log2 or f"{m}: nothing lost while the station was down" in log2
        after = _latest(csv)
        assert all(after[m]["restarts"] == 0 and after[m]["boot_id"] == first[m]["boot_id"] for m in pubs)
        assert pd.read_csv(csv)["station_time"].is_monotonic_increasing

        # --- kill a publisher; the station sees it stale, then a new boot id ---------------
        old_boot = after["RPN2"]["boot_id"]
        pubs["RPN2"].kill()
        wait_for(lambda: _latest(csv)["RPN2"]["stale"] == 1, what="RPN2 stale")
        pubs["RPN2"] = publisher(tmp_path, endpoint, "RPN2", "--parent", "RPN1-1", "--R", "0.5", name="RPN2b")
        procs.append(pubs["RPN2"])
        wait_for(lambda: _latest(csv)["RPN2"]["restarts"] == 1, what="RPN2 restart")
        row = _latest(csv)["RPN2"]
        assert row["boot_id"] != old_boot and row["stale"] == 0
        assert "RPN2: stale" in station.text() and "RPN2: restarted" in station.text()

        # --- edit the connectivity file while running ---------------------------------------
        conn.write_text(CONNECTIVITY.replace('parent = ["RPN1-2"]', 'parent = ["RPN1-1"]'))  # port used twice
        wait_for(lambda: "keeping the last good connectivity" in station.text(), what="bad edit reported")
        assert f"{conn}:13" in station.text() and "used twice" in station.text()
        rows = len(_rows(csv))
        wait_for(lambda: len(_rows(csv)) >= rows + 6, what="two intervals' rows after the bad edit")
        assert _latest(csv)["RPN3"]["parents"] == "RPN1-2"  # the last good connectivity
        conn.write_text(CONNECTIVITY.replace('id = "RPN3"\nparent = ["RPN1-2"]', 'id = "RPN3"\nparent = ["RPN2-2"]'))
        wait_for(lambda: _latest(csv)["RPN3"]["parents"] == "RPN2-2", what="good edit taken")

        # --- growth advice from the CSV while the station runs --------------------------------
        nxt = subprocess.run(
            [*VMCBRAID, "station", "next", "--csv", str(csv), "--json"], capture_output=True, text=True, timeout=30
        )
        assert nxt.returncode == 0, nxt.stderr
        doc = json.loads(nxt.stdout)
        assert doc["modules"] == ["RPN1", "RPN2", "RPN3"]
        assert doc["suggestion"] == doc["ranking"][0]["port"]
        assert {r["port"] for r in doc["ranking"]} == {f"{m}-{i}" for m in pubs for i in (1, 2)}
        assert station.term() == 0
        assert "stopped:" in station.text()
    finally:
        for p in procs:
            p.kill()


def test_station_next_listens_live(tmp_path: Path, endpoint: str) -> None:
    pub = publisher(tmp_path, endpoint, "RPN1", "--R", "1.0")
    try:
        # the publisher is up and sending before the listening window opens
        wait_for(lambda: last_iteration(pub) >= 1, timeout=60, what="the publisher's first messages")
        out = subprocess.run(
            [*VMCBRAID, "station", "next", "--endpoint", endpoint, "--wait", "3"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        pub.kill()
    assert out.returncode == 0, out.stderr
    assert "1 module(s)" in out.stdout
    assert "add the next module at RPN1-1 (50.0% of the resource)" in out.stdout


def test_station_listen_refuses_bad_setup_cleanly(tmp_path: Path, endpoint: str) -> None:
    missing = subprocess.run(
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--no-csv",
            "--connectivity",
            str(tmp_path / "nope.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert (
        missing.returncode == 2
        and "connectivity file not found" in missing.stderr
        and "Traceback" not in missing.stderr
    )
    (tmp_path / "other.csv").write_text("x,y\n1,2\n")
    other = subprocess.run(
        [*VMCBRAID, "station", "listen", "--endpoint", endpoint, "--csv", str(tmp_path / "other.csv")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert other.returncode == 2 and "other columns" in other.stderr
    ok = subprocess.run(
        [*VMCBRAID, "station", "listen", "--endpoint", endpoint, "--no-csv", "--duration", "0.5"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert ok.returncode == 0, ok.stderr
    assert "stopped: 0 messages received" in ok.stderr


def test_station_listen_serves_the_live_dashboard(tmp_path: Path, endpoint: str) -> None:
    import urllib.request

    from conftest import free_port

    port = free_port()
    station = Proc(
        "station",
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--no-csv",
            "--interval",
            "0.2",
            "--dashboard",
            "--dashboard-port",
            str(port),
        ],
        tmp_path,
    )
    pub = publisher(tmp_path, endpoint, "RPN1")
    try:
        wait_for(lambda: "dashboard on http" in station.text(), what="dashboard started")
        wait_for(lambda: "RPN1: first message" in station.text(), what="a message")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        assert station.term() == 0
    finally:
        pub.kill()
        station.kill()
