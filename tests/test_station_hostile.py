"""The station under hostile input and bad luck (issue 14): forged ids, floods, clock steps,
out-of-range values, bad ids, a bad state file. Real ZeroMQ sockets on loopback and real
``vmcbraid station listen`` processes; clocks injected where time itself is the subject.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest
import zmq

from conftest import VMCBRAID, wait_for
from stationproc import Proc, publisher
from telemetry_records import make_record
from vmcbraid.clock import SystemClock
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.codec import encode, iteration_envelope
from vmcbraid.telemetry.zmqpub import ZmqPublisher

pytestmark = pytest.mark.timeout(120)


def _message(module: str = "RPN1", seq: int = 0, **record_changes: object) -> bytes:
    """A well-formed message, then changed as a forger would (record and envelope kept in step)."""
    obj = json.loads(encode(iteration_envelope(make_record(module, "forged", seq, time.time()), seq, time.time())))
    for k, v in record_changes.items():
        obj["record"][k] = v
        if k in obj:
            obj[k] = v
    return json.dumps(obj).encode()


class _Raw:
    """A raw PUB socket on loopback: sends any bytes, waits until the station has taken them."""

    def __init__(self, endpoint: str) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.XPUB)
        self.sock.setsockopt(zmq.SNDHWM, 100_000)
        self.sock.setsockopt(zmq.XPUB_NODROP, 1)
        self.sock.connect(endpoint)

    def wait_subscribed(self, poll=lambda: None, timeout: float = 20.0) -> None:
        def sub() -> bool:
            poll()
            try:
                return self.sock.recv(zmq.NOBLOCK)[:1] == b"\x01"
            except zmq.Again:
                return False

        wait_for(sub, timeout=timeout, what="the station's subscription")

    def send(self, data: bytes) -> None:
        self.sock.send(data)

    def close(self) -> None:
        self.sock.close(linger=0)
        self.ctx.term()


# --- item 4: a step of the wall clock ----------------------------------------------------------


class SteppedWall(SystemClock):
    """The wall clock as NTP would move it: the real time plus an offset the test steps."""

    def __init__(self) -> None:
        self.offset = 0.0

    def now(self) -> float:
        return time.time() + self.offset


def test_a_wall_clock_step_neither_stalls_nor_hides_the_intervals(
    endpoint: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    wall = SteppedWall()
    csv = tmp_path / "s.csv"
    station = Station(
        StationConfig(endpoint=endpoint, csv_path=csv, interval=0.1, stale_after=2.0, infer_every=0),
        clock=wall,
    )
    pub = ZmqPublisher(endpoint)
    i = 0

    def run_until(pred, what: str) -> None:
        def go() -> bool:
            nonlocal i
            pub.publish(make_record("RPN1", "b", i, time.time()))
            i += 1
            station.poll(0.02)
            station.flush()
            return pred()

        wait_for(go, what=what)

    def intervals() -> list[float]:
        return sorted(set(pd.read_csv(csv)["station_time"])) if csv.exists() and csv.stat().st_size > 0 else []

    try:
        caplog.set_level("INFO", logger="vmcbraid.station")
        run_until(lambda: len(intervals()) >= 3, "rows before the step")
        before = intervals()
        t_step = wall.now()
        wall.offset = -30.0  # as NTP does after a Pi boots without a real-time clock
        # the intervals go on at once (on main they stalled for the 30 s of the step)
        run_until(lambda: sum(t < t_step - 20 for t in intervals()) >= 5, "5 intervals after the backward step")
        wall.offset = +3600.0  # and forward: no module goes stale for it
        run_until(lambda: sum(t > t_step + 3000 for t in intervals()) >= 5, "5 intervals after the forward step")
    finally:
        pub.close()
        station.close()
    assert len(before) >= 3
    df = pd.read_csv(csv)
    steps = df[df["clock_step"] != 0]
    assert sorted(set(steps["clock_step"].round(0))) == [-30.0, 3630.0]  # one interval each, the step itself
    assert steps.groupby("station_time").ngroups == 2
    assert (df["stale"] == 0).all()  # neither step made RPN1 stale
    assert "the wall clock stepped by -30.0" in caplog.text and "the wall clock stepped by +3630.0" in caplog.text
    assert station.counters["clock_steps"] == 2
    # station_time shows both steps: it goes back once by about 30 s, and jumps ahead once
    diffs = df["station_time"].drop_duplicates().diff().dropna()
    assert (diffs < -25).sum() == 1 and (diffs > 3000).sum() == 1


# --- item 2: forged ids ---------------------------------------------------------------------------


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _state(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


@pytest.mark.slow
def test_ten_thousand_forged_ids_neither_fill_the_disk_nor_the_memory(endpoint: str, tmp_path: Path) -> None:
    csv, state = tmp_path / "station.csv", tmp_path / "station.state.json"
    cap = 200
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
            "--stale-after",
            "0.5",
            "--stale-rows-for",
            "1",
            "--max-modules",
            str(cap),
            "--no-infer",
        ],
        tmp_path,
    )
    raw = _Raw(endpoint)
    # big messages (64 events of 250 characters, about 17 kB): on main every id kept them
    events = [f"{k:03d}" + "x" * 246 for k in range(64)]
    sent = 0
    rss = {}
    try:
        wait_for(lambda: "listening on" in station.text(), what="the station")
        raw.wait_subscribed()
        for batch in range(10):
            for k in range(1000):
                raw.send(_message(f"FORGED{batch * 1000 + k}", 0, events=events))
            sent += 1000
            wait_for(
                lambda sent=sent: _state(state).get("counters", {}).get("received", 0) >= sent,
                timeout=60,
                what=f"the station taking {sent} forged messages",
            )
            if batch in (0, 9):
                rss[batch] = _rss_kb(station.p.pid)
        # stop forging: every forged id goes stale, is retired and gets no more rows
        wait_for(lambda: "no more CSV rows until it sends again" in station.text(), what="retired modules")
        wait_for(
            lambda: len(_state(state).get("modules", {})) <= cap and "bound hit:" in station.text(), what="the bound"
        )

        def saved() -> float:
            return _state(state).get("saved", 0.0)

        def rows_now() -> int:
            with open(csv) as f:
                return sum(1 for _ in f)

        def next_interval() -> None:
            s0 = saved()
            wait_for(lambda: saved() > s0, what="an interval of the station")

        # once every forged id is retired, the CSV stops growing: find the first interval
        # without new rows, then watch 5 more
        for _ in range(200):
            n_before = rows_now()
            next_interval()
            if rows_now() == n_before:
                break
        else:
            raise AssertionError("the CSV kept growing after the forger stopped")
        rows0 = rows_now()
        for _ in range(5):
            next_interval()
        assert rows_now() == rows0
        assert station.alive()
    finally:
        raw.close()
        station.term()
    log = station.text()
    st = _state(state)
    assert st["counters"]["received"] == sent == 10_000
    assert len(st["modules"]) <= cap
    assert (
        f"bound: {cap} modules tracked (--max-modules); forgot FORGED" in log
        or f"bound hit: {cap} modules tracked" in log
    )
    df = pd.read_csv(csv)
    assert df.groupby("station_time")["module"].count().max() <= cap  # rows per interval are capped
    # memory stays flat: the last 9,000 ids cost less than a few MB (on main: about 36 kB each, 320 MB)
    growth_mb = (rss[9] - rss[0]) / 1024
    print(f"station RSS after 1,000 forged ids {rss[0] / 1024:.1f} MB, after 10,000 {rss[9] / 1024:.1f} MB")
    assert growth_mb < 60, f"RSS grew by {growth_mb:.0f} MB from 1,000 to 10,000 forged ids"


def test_a_flooding_module_is_rate_limited_and_others_are_not(endpoint: str, caplog: pytest.LogCaptureFixture) -> None:
    class Frozen(SystemClock):  # the monotonic clock stands still unless the test moves it
        t = 1000.0

        def monotonic(self) -> float:
            return self.t

    mono = Frozen()
    station = Station(
        StationConfig(endpoint=endpoint, interval=1.0, infer_every=0, max_rate=10, max_burst=20), clock=mono
    )
    flood, calm = ZmqPublisher(endpoint, sndhwm=10_000), ZmqPublisher(endpoint)
    try:
        wait_for(
            lambda: (
                station.poll(0.02),
                flood.heartbeat("RPN1", "b", 0, 1.0),
                calm.heartbeat("RPN2", "c", 0, 1.0),
                flood.subscribed and calm.subscribed,
            )[3],
            what="subscriptions",
        )
        wait_for(lambda: (station.poll(0.02), station.health("RPN1") and station.health("RPN2"))[1], what="both known")
        base = {m: station.health(m).messages for m in ("RPN1", "RPN2")}
        received0 = station.counters["received"]
        for k in range(500):
            flood.publish(make_record("RPN1", "b", k + 1, 1.0))
        for k in range(5):
            calm.publish(make_record("RPN2", "c", k + 1, 1.0))
        wait_for(lambda: (station.poll(0.02), station.counters["received"] >= received0 + 505)[1], what="the flood")
        h1, h2 = station.health("RPN1"), station.health("RPN2")
        # the burst (20, one spent on the first heartbeat) and not one message more while no time passes
        assert h1.messages - base["RPN1"] == 19
        assert station.counters["rejected_rate"] == 500 - 19 == h1.refused
        assert h2.messages - base["RPN2"] == 5 and h2.refused == 0
        mono.t += 1.0  # one second later: 10 more
        for k in range(50):
            flood.publish(make_record("RPN1", "b", 600 + k, 1.0))
        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            wait_for(lambda: (station.poll(0.02), station.counters["received"] >= received0 + 555)[1], what="more")
            assert station.health("RPN1").messages - base["RPN1"] == 29
            station.tick()
        assert "bound hit: rate limit (10 messages/s per module, burst 20)" in caplog.text and "RPN1 " in caplog.text
    finally:
        flood.close()
        calm.close()
        station.close()


# --- items 5 and 8: ids and ranges, counted and shown --------------------------------------------


@pytest.mark.slow
def test_bad_ids_and_out_of_range_values_are_refused_counted_and_shown(endpoint: str, tmp_path: Path) -> None:
    csv, state = tmp_path / "station.csv", tmp_path / "station.state.json"
    station = Proc(
        "station",
        [*VMCBRAID, "station", "listen", "--endpoint", endpoint, "--csv", str(csv), "--interval", "0.2", "--no-infer"],
        tmp_path,
    )
    raw = _Raw(endpoint)
    hostile = {
        "id module": [_message("RPN1\n"), _message("RPN1\r\n"), _message("../pwned")],
        "range record.R": [_message("RPN3", R=-5.0), _message("RPN3", R=1e300)],
        "range record.light": [_message("RPN3", light=[5.0, 0.3])],
        "range record.tilt": [_message("RPN3", tilt=[7.0, 0.5])],
        "range record.V": [_message("RPN3", V=[-1.0, 0.0])],
        "range time": [_message("RPN3", time=-1e9), _message("RPN3", time=1e15)],
    }
    try:
        wait_for(lambda: "listening on" in station.text(), what="the station")
        raw.wait_subscribed()
        n = 0
        for msgs in hostile.values():
            for m in msgs:
                raw.send(m)
                n += 1
        raw.send(_message("RPN2", 0))
        wait_for(lambda: _state(state).get("counters", {}).get("received", 0) >= n + 1, what="all messages")
        wait_for(
            lambda: set(pd.read_csv(csv)["module"]) == {"RPN2"} if csv.stat().st_size > 600 else False,
            what="RPN2's row",
        )
    finally:
        raw.close()
        assert station.term() == 0
    st = _state(state)
    assert set(st["modules"]) == {"RPN2"}  # nothing of the hostile messages became a module
    assert st["rejected"]["reasons"] == {"id": 3, "range": 7}
    assert st["rejected"]["fields"] == {k: len(v) for k, v in hostile.items()}
    log = station.text()
    assert "dropped an id message: module: not a module id" in log
    assert "dropped a range message: record.R: outside its range 0..3" in log
    assert "rejected (range 7, id 3)" in log and "refused fields: id module 3, range record.R 2" in log
    assert "Traceback" not in log
    assert set(pd.read_csv(csv)["module"]) == {"RPN2"}


# --- item 9: a station state the station cannot use -------------------------------------------------


def _good_state() -> dict:
    return {
        "format": "vmcbraid.station-state",
        "version": 1,
        "saved": time.time() - 5,
        "modules": {
            "RPN1": {"boot_id": "b", "seq": 3, "iteration": 3, "gaps": 0, "restarts": 0, "last_seen": time.time() - 5}
        },
    }


def _with(path: str, value: object) -> str:
    doc = _good_state()
    target = doc
    keys = path.split(".")
    for k in keys[:-1]:
        target = target[k]
    target[keys[-1]] = value
    return json.dumps(doc, allow_nan=True)


BAD_STATES = {
    "saved NaN": _with("saved", math.nan),
    "saved x": _with("saved", "x"),
    "saved 1e18": _with("saved", 1e18),
    "saved -inf": _with("saved", -math.inf),
    "deep nesting": "[" * 100_000 + "]" * 100_000,
    "module id ../x": json.dumps({**_good_state(), "modules": {"../x": _good_state()["modules"]["RPN1"]}}),
    "gaps -1": _with("modules.RPN1.gaps", -1),
    "last_seen NaN": _with("modules.RPN1.last_seen", math.nan),
    "seq 1e30": _with("modules.RPN1.seq", 10**30),
    "modules a list": _with("modules", [1, 2]),
    "not UTF-8": "\udcff",
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(BAD_STATES))
def test_a_bad_station_state_is_moved_aside_and_the_station_starts(case: str, endpoint: str, tmp_path: Path) -> None:
    state = tmp_path / "station.state.json"
    text = BAD_STATES[case]
    state.write_bytes(text.encode("utf-8", "surrogateescape"))
    out = subprocess.run(
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--csv",
            str(tmp_path / "station.csv"),
            "--interval",
            "0.1",
            "--duration",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert (
        f"station state {state} cannot be used" in out.stderr and "moved aside to station.state.json.bad-" in out.stderr
    )
    aside = list(tmp_path.glob("station.state.json.bad-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == text.encode("utf-8", "surrogateescape")
    assert json.loads(state.read_text())["format"] == "vmcbraid.station-state"  # a new, good one was written


def test_a_good_station_state_is_resumed(endpoint: str, tmp_path: Path) -> None:
    state = tmp_path / "station.state.json"
    state.write_text(json.dumps(_good_state()))
    out = subprocess.run(
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--csv",
            str(tmp_path / "station.csv"),
            "--interval",
            "0.1",
            "--duration",
            "0.3",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and "resumed from" in out.stderr and "1 module(s)" in out.stderr
    assert not list(tmp_path.glob("*.bad-*"))


# --- item 13: a full disk ----------------------------------------------------------------------------


@pytest.fixture
def tiny_fs(tmp_path: Path):
    """A 384 kB tmpfs mounted for the test (root only), unmounted after it."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=384k,mode=0755", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}); the full-disk test needs root")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _complete_rows(csv_path: Path) -> pd.DataFrame:
    data = csv_path.read_bytes()
    assert data.endswith(b"\n"), f"torn last row: ...{data[-80:]!r}"
    df = pd.read_csv(csv_path)  # a short row would give NaN cells where a number belongs
    assert df["late"].notna().all() and df["clock_step"].notna().all()
    return df


@pytest.mark.slow
def test_a_full_disk_never_leaves_a_torn_row_and_nothing_is_lost(tiny_fs: Path, tmp_path: Path, endpoint: str) -> None:
    csv = tiny_fs / "station.csv"
    filler = tiny_fs / "filler"
    filler.write_bytes(b"\0" * 300 * 1024)  # freed later: the disk "gets space back"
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
            "0.1",
            "--no-infer",
            "--stale-after",
            "30",
        ],
        tmp_path,
    )
    pubs = [publisher(tmp_path, endpoint, f"RPN{k}", "--rate", "20") for k in (1, 2, 3)]
    try:
        wait_for(lambda: "cannot write (No space left on device)" in station.text(), timeout=90, what="the disk full")
        # while the disk stays full (rows fit only now and then, into the rest of a page), the
        # file ends with a full row whenever it is looked at
        for _ in range(20):
            full = _complete_rows(csv)
            time.sleep(0.05)
        filler.unlink()
        wait_for(lambda: "written again after" in station.text(), timeout=30, what="the CSV written again")
        df = _complete_rows(csv)
        assert len(df) > len(full)
        assert station.alive() and all(p.alive() for p in pubs)
    finally:
        for p in pubs:
            p.kill()
        station.term()
    df = _complete_rows(csv)
    log = station.text()
    assert "Traceback" not in log and "row(s) lost" not in log
    # the intervals while the disk was full were kept and caught up: no hole in station_time
    times = sorted(set(df["station_time"]))
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) < 5.0, f"a hole of {max(gaps):.1f} s in the station CSV"
    assert df.groupby("station_time")["module"].count().max() == 3


def test_history_is_bounded_in_messages_and_in_bytes(endpoint: str) -> None:
    from vmcbraid.station import bounds

    station = Station(StationConfig(endpoint=endpoint, interval=1.0, infer_every=0, history=20))
    raw = _Raw(endpoint)
    try:
        raw.wait_subscribed(lambda: station.poll(0.01))
        small = [_message("RPN1", k) for k in range(50)]
        big = [_message("RPN2", k, events=[f"{j:03d}" + "x" * 250 for j in range(60)]) for k in range(50)]
        for a, b in zip(small, big):
            raw.send(a)
            raw.send(b)
        wait_for(lambda: (station.poll(0.02), station.counters["received"] >= 100)[1], what="all messages")
        assert station.counters["accepted"] == 100
        assert len(station.history("RPN1", 1000)) == 20  # the newest 20
        kept = station.history("RPN2", 1000)
        assert 1 <= len(kept) < 20 and kept[-1].iteration == 49  # fewer of the big ones, the newest kept
        assert sum(len(b) for b in big[-len(kept) :]) <= 20 * bounds.HISTORY_BYTES_EACH
    finally:
        raw.close()
        station.close()


# --- issue 21, item 3: forged ids never lock out a real module -----------------------------------


@pytest.mark.slow
def test_forged_ids_never_lock_out_a_real_module(
    endpoint: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """10,000 forged ids of one message each fill the 500 slots; a real newcomer among them
    (its message numbers follow each other) still gets its slot and its rows. Then forgers that
    keep a consistent sequence take every other slot: a module of the connectivity file still
    gets one, and the newcomer, proven, keeps its own (the stated policy, docs/security.md)."""
    conn = tmp_path / "connectivity.toml"
    conn.write_text('format = "vmcbraid.connectivity"\nversion = 1\n\n[[module]]\nid = "RPN1"\n')
    csv = tmp_path / "station.csv"
    station = Station(
        StationConfig(endpoint=endpoint, csv_path=csv, connectivity_path=conn, interval=1000.0, infer_every=0)
    )
    raw = _Raw(endpoint)
    sent = 0

    def take(n: int) -> None:
        wait_for(lambda: (station.poll(0.02), station.counters["received"] >= n)[1], timeout=120, what=f"{n} messages")

    try:
        raw.wait_subscribed(lambda: station.poll(0.01))
        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            newcomer = 0
            for k in range(10_000):
                raw.send(_message(f"FORGED{k}", 0))
                sent += 1
                if k % 500 == 499:  # a real module at its pace: one message per 500 forged ones
                    raw.send(_message("NEW1", newcomer))
                    newcomer += 1
                    sent += 1
                if k % 2000 == 1999:
                    take(sent)
            take(sent)
            assert len(station.snapshot().status) == 500
            assert station.counters["rejected_max_modules"] >= 10_000 - 500
            h = station.health("NEW1")
            assert h is not None and station.history("NEW1")[-1].iteration == newcomer - 1
            assert "evicted FORGED0 (it never sent two messages in sequence) to make room for NEW1" in caplog.text
            station.tick()  # an interval: NEW1 has its row
            # forgers who keep a sequence going (two messages each) take every slot they can
            for k in range(600):
                raw.send(_message(f"SEQ{k}", 0))
                raw.send(_message(f"SEQ{k}", 1))
            sent += 1200
            take(sent)
            tracked = set(station.snapshot().status)
            assert "NEW1" in tracked and not any(m.startswith("FORGED") for m in tracked)
            # every other slot is now held by an id with a consistent sequence: a newcomer not in
            # the connectivity file waits (the stated limit), RPN1 of the file gets its slot
            for seq in range(3):
                raw.send(_message("NEW2", seq))
                raw.send(_message("RPN1", seq))
            sent += 6
            take(sent)
        tracked = set(station.snapshot().status)
        assert "RPN1" in tracked and "NEW2" not in tracked and "NEW1" in tracked and len(tracked) == 500
        assert station.history("RPN1")[-1].iteration == 2
        assert "to make room for RPN1 (it is in the connectivity file)" in caplog.text
    finally:
        raw.close()
        station.close()
    rows = pd.read_csv(csv)
    assert {"NEW1", "RPN1"} <= set(rows["module"])
    assert rows.groupby("station_time")["module"].count().max() <= 500


# --- issue 21, item 11: the station's memory under saturation ------------------------------------


def test_a_saturated_station_keeps_its_queues_small_and_counts_what_was_lost(endpoint: str) -> None:
    """The station's socket queues a bounded number of messages per publisher, copied out of
    libzmq's read buffers (docs/security.md, "Bounds"); a publisher that outruns a station which
    does not read drops what it cannot queue, and the station counts every one of them as lost."""
    from vmcbraid.station import bounds

    station = Station(StationConfig(endpoint=endpoint, interval=1000.0, infer_every=0, max_rate=0))
    pub = ZmqPublisher(endpoint, sndhwm=10)
    try:
        assert station._context.get(10) == 0  # ZMQ_ZERO_COPY_RECV off
        assert station._sub.getsockopt(zmq.RCVHWM) == bounds.RCVHWM
        assert station._sub.getsockopt(zmq.RCVBUF) == bounds.RCVBUF
        wait_for(lambda: (station.poll(0.02), pub.heartbeat("RPN1", "b", 0, 1.0), pub.subscribed)[2], what="subscribed")
        wait_for(lambda: (station.poll(0.02), station.health("RPN1") is not None)[1], what="RPN1 known")
        wait_for(lambda: station.poll(0.05) == 0, what="the heartbeats taken")
        r0, s0, d0 = station.counters["received"], pub.sent, pub.dropped  # (drops before the subscription)
        # the station stops reading; the publisher sends 20,000 records (15 MB) as fast as it can
        for k in range(20_000):
            pub.publish(make_record("RPN1", "b", k + 1, 1.0))
        assert pub.dropped > d0  # its queue, the kernel's buffers and the station's queue are full
        flood = pub.sent
        # the station reads again; one more record gets through once there is room: the drops
        # before it show as a gap
        wait_for(
            lambda: (station.poll(0.02), pub.publish(make_record("RPN1", "b", 99_999, 1.0)), pub.sent > flood)[2],
            timeout=120,
            what="room at the publisher",
        )
        wait_for(
            lambda: (station.poll(0.02), station.counters["received"] - r0 >= pub.sent - s0)[1],
            timeout=120,
            what="every message sent",
        )
        assert station.counters["received"] - r0 == pub.sent - s0
        assert station.lost() == pub.dropped - d0 == station.health("RPN1").status.gaps
    finally:
        pub.close()
        station.close()
