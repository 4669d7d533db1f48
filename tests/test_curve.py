"""CurveZMQ: only publishers with an admitted key get messages accepted (real rogue processes)."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest
from stationproc import publisher, wait_for

from vmcbraid.model import ConfigError
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.curve import load_public, load_secret, new_keypair

pytestmark = [pytest.mark.timeout(90)]


def test_keys_new_command(tmp_path: Path) -> None:
    run = [sys.executable, "-m", "vmcbraid", "keys", "new", "RPN1", "--dir", str(tmp_path)]
    out = subprocess.run(run, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    public, (pub2, secret) = load_public(tmp_path / "RPN1.key"), load_secret(tmp_path / "RPN1.key_secret")
    assert public == pub2 and len(secret) == 40
    assert (tmp_path / "RPN1.key_secret").stat().st_mode & 0o077 == 0
    again = subprocess.run(run, capture_output=True, text=True, timeout=30)
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr and "Traceback" not in again.stderr
    bad = subprocess.run(run[:-3] + ["../x", "--dir", str(tmp_path)], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "not valid" in bad.stderr


def test_only_admitted_keys_get_in(tmp_path: Path, endpoint: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="vmcbraid.station")
    keys, admitted = tmp_path / "keys", tmp_path / "admitted"
    new_keypair(keys, "station")
    new_keypair(keys, "RPN1")
    new_keypair(keys, "ROGUE")
    admitted.mkdir()
    (admitted / "RPN1.key").write_bytes((keys / "RPN1.key").read_bytes())
    station = Station(
        StationConfig(endpoint=endpoint, curve_secret=keys / "station.key_secret", curve_admit=admitted, interval=0.2, infer_every=0)
    )
    server = str(keys / "station.key")
    good = publisher(tmp_path, endpoint, "RPN1", "--curve-secret", str(keys / "RPN1.key_secret"), "--curve-server", server)
    rogue = publisher(tmp_path, endpoint, "RPN66", "--curve-secret", str(keys / "ROGUE.key_secret"), "--curve-server", server)
    plain = publisher(tmp_path, endpoint, "RPN67")  # no CURVE at all
    try:
        wait_for(lambda: (station.poll(0.1), "RPN1" in station.snapshot().records)[1], what="the admitted module")
        wait_for(lambda: (station.poll(0.1), station.counters["rejected_handshake"] >= 2)[1], what="refused handshakes")
        # the rogues run all along and keep sending (the station polls meanwhile)
        wait_for(
            lambda: (station.poll(0.1), "iteration 20" in rogue.text() and "iteration 20" in plain.text())[1],
            timeout=60,
            what="the rogue publishers' 20th iteration",
        )
        assert rogue.alive() and plain.alive()
        assert set(station.snapshot().records) == {"RPN1"}
        assert set(station.snapshot().status) == {"RPN1"}
        assert station.counters["rejected"] == 0  # nothing of theirs even reached the decoder
        # admit the rogue's key while the station runs: a publisher started with it from then on
        # gets in (libzmq does not retry a connection whose handshake was refused)
        (admitted / "ROGUE.key").write_bytes((keys / "ROGUE.key").read_bytes())
        wait_for(
            lambda: (station.poll(0.1), "CURVE: admitted keys re-read (2 key(s))" in caplog.text)[1],
            timeout=30,
            what="the station re-reading its admitted keys",
        )
        late = publisher(tmp_path, endpoint, "RPN66", "--curve-secret", str(keys / "ROGUE.key_secret"), "--curve-server", server, name="late")
        wait_for(lambda: (station.poll(0.1), "RPN66" in station.snapshot().records)[1], timeout=20, what="newly admitted key")
        assert "RPN67" not in station.snapshot().records
    finally:
        for p in (good, rogue, plain) + ((late,) if "late" in dir() else ()):
            p.term()
        station.close()


def test_curve_needs_both_files(tmp_path: Path, endpoint: str) -> None:
    new_keypair(tmp_path, "station")
    with pytest.raises(ConfigError, match="admitted"):
        Station(StationConfig(endpoint=endpoint, curve_secret=tmp_path / "station.key_secret"))
    with pytest.raises(ConfigError, match="holds no secret key"):
        Station(StationConfig(endpoint=endpoint, curve_secret=tmp_path / "station.key", curve_admit=tmp_path))
