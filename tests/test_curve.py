"""CurveZMQ: only publishers with an admitted key get messages accepted (real rogue processes)."""

from __future__ import annotations

import logging
import subprocess
from pathlib import Path

import pytest

from conftest import VMCBRAID, wait_for
from stationproc import publisher
from vmcbraid.model import ConfigError
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.curve import load_public, load_secret, new_keypair

pytestmark = [pytest.mark.timeout(90)]


def test_keys_new_command(tmp_path: Path) -> None:
    run = [*VMCBRAID, "keys", "new", "RPN1", "--dir", str(tmp_path)]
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
        StationConfig(
            endpoint=endpoint,
            curve_secret=keys / "station.key_secret",
            curve_admit=admitted,
            interval=0.2,
            infer_every=0,
        )
    )
    server = str(keys / "station.key")
    good = publisher(
        tmp_path, endpoint, "RPN1", "--curve-secret", str(keys / "RPN1.key_secret"), "--curve-server", server
    )
    rogue = publisher(
        tmp_path, endpoint, "RPN66", "--curve-secret", str(keys / "ROGUE.key_secret"), "--curve-server", server
    )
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
        # admit the rogue's key (as module RPN66) while the station runs: a publisher started
        # with it from then on gets in (libzmq does not retry a connection whose handshake was refused)
        (admitted / "RPN66.key").write_bytes((keys / "ROGUE.key").read_bytes())
        wait_for(
            lambda: (station.poll(0.1), "CURVE: admitted keys re-read (2 key(s))" in caplog.text)[1],
            timeout=30,
            what="the station re-reading its admitted keys",
        )
        late = publisher(
            tmp_path,
            endpoint,
            "RPN66",
            "--curve-secret",
            str(keys / "ROGUE.key_secret"),
            "--curve-server",
            server,
            name="late",
        )
        wait_for(
            lambda: (station.poll(0.1), "RPN66" in station.snapshot().records)[1], timeout=20, what="newly admitted key"
        )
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


def test_a_key_publishes_only_as_the_module_it_was_admitted_as(
    tmp_path: Path, endpoint: str, caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 14, item 6: an admitted key publishing under another module id is refused and counted;
    a module replaced by a new Pi (new key, same id) gets in, the old Pi's key is out at once."""
    caplog.set_level(logging.INFO, logger="vmcbraid.station")
    keys, admitted = tmp_path / "keys", tmp_path / "admitted"
    for name in ("station", "RPN1", "RPN2", "RPN2new"):
        new_keypair(keys, name)
    admitted.mkdir()
    for m in ("RPN1", "RPN2"):
        (admitted / f"{m}.key").write_bytes((keys / f"{m}.key").read_bytes())
    station = Station(
        StationConfig(
            endpoint=endpoint,
            curve_secret=keys / "station.key_secret",
            curve_admit=admitted,
            interval=0.2,
            infer_every=0,
        )
    )
    server = str(keys / "station.key")

    def curve(name: str) -> tuple[str, ...]:
        return ("--curve-secret", str(keys / f"{name}.key_secret"), "--curve-server", server)

    good = publisher(tmp_path, endpoint, "RPN1", *curve("RPN1"))
    forger = publisher(tmp_path, endpoint, "RPN7", *curve("RPN1"), name="forger")  # RPN1's key, another id
    thief = publisher(tmp_path, endpoint, "RPN2", *curve("RPN1"), name="thief")  # RPN1's key as RPN2
    old_pi = publisher(tmp_path, endpoint, "RPN2", *curve("RPN2"), name="oldpi")
    procs = [good, forger, thief, old_pi]
    try:
        wait_for(
            lambda: (station.poll(0.1), {"RPN1", "RPN2"} <= set(station.snapshot().records))[1], what="RPN1 and RPN2"
        )
        wait_for(
            lambda: (station.poll(0.1), station.counters["rejected_identity"] >= 40)[1],
            timeout=30,
            what="the forgers' messages refused",
        )
        assert set(station.snapshot().status) == {"RPN1", "RPN2"}
        assert "a CURVE key admitted as RPN1 (public key " in caplog.text
        assert "sent a message as RPN7" in caplog.text and "sent a message as RPN2" in caplog.text
        assert station.rejected()["reasons"]["identity"] == station.counters["rejected_identity"]
        # every RPN2 message accepted so far came from the old Pi (its boot id), none from the thief
        boot_old = next(ln.split()[1] for ln in old_pi.text().splitlines() if ln.startswith("boot "))
        assert station.snapshot().status["RPN2"].boot_id == boot_old and station.health("RPN2").status.restarts == 0

        # RPN2 gets a new Pi: its new public key replaces RPN2.key; the old Pi, still connected, is out
        (admitted / "RPN2.key").write_bytes((keys / "RPN2new.key").read_bytes())
        wait_for(
            lambda: (station.poll(0.1), "CURVE: admitted keys re-read" in caplog.text)[1], timeout=30, what="re-read"
        )
        refused0 = station.counters["rejected_identity"]
        new_pi = publisher(tmp_path, endpoint, "RPN2", *curve("RPN2new"), name="newpi")
        procs.append(new_pi)
        wait_for(
            lambda: (station.poll(0.1), station.health("RPN2").status.restarts >= 1)[1], timeout=30, what="the new Pi"
        )
        boot_new = next(ln.split()[1] for ln in new_pi.text().splitlines() if ln.startswith("boot "))
        wait_for(
            lambda: (station.poll(0.1), station.counters["rejected_identity"] >= refused0 + 20)[1],
            timeout=30,
            what="the old Pi refused",
        )
        assert station.snapshot().status["RPN2"].boot_id == boot_new
        assert station.health("RPN2").status.restarts == 1  # the old Pi never came back in
        assert "admitted under no module id (or since removed)" in caplog.text
        assert old_pi.alive() and forger.alive() and thief.alive()
    finally:
        for p in procs:
            p.term()
        station.close()


def test_key_ids_come_from_the_file_names(tmp_path: Path) -> None:
    from vmcbraid.telemetry.curve import key_ids

    new_keypair(tmp_path / "k", "A")
    new_keypair(tmp_path / "k", "B")
    (tmp_path / "adm").mkdir()
    a = (tmp_path / "k" / "A.key").read_bytes()
    (tmp_path / "adm" / "RPN1.key").write_bytes(a)
    (tmp_path / "adm" / "RPN9.key").write_bytes(a)  # one key, two modules (one Pi carrying two)
    (tmp_path / "adm" / "not-an-id.key").write_bytes((tmp_path / "k" / "B.key").read_bytes())
    (tmp_path / "adm" / "junk.key").write_text("not a certificate")
    ids, problems = key_ids(tmp_path / "adm")
    assert ids[load_public(tmp_path / "k" / "A.key").decode()] == {"RPN1", "RPN9"}
    assert ids[load_public(tmp_path / "k" / "B.key").decode()] == frozenset()
    assert any("not-an-id.key: the file name is not a module id" in p for p in problems)
    assert any("junk.key" in p for p in problems)
