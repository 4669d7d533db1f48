"""Publisher and station over real ZeroMQ sockets on loopback."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
import zmq

from conftest import StepClock, wait_for
from stationproc import publisher
from telemetry_records import make_record
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.codec import encode, iteration_envelope
from vmcbraid.telemetry.publisher import Publisher
from vmcbraid.telemetry.schema import STATION_CSV_COLUMNS, row_to_record
from vmcbraid.telemetry.zmqpub import ZmqPublisher

pytestmark = pytest.mark.timeout(60)


def test_publisher_without_station_drops_and_counts(endpoint: str) -> None:
    pub: Publisher = ZmqPublisher(endpoint)
    for i in range(500):
        pub.publish(make_record(iteration=i))
        pub.heartbeat("RPN1", "boot-a", i, 1.0)
    assert pub.dropped == 1000
    pub.close()
    pub.close()
    pub.publish(make_record())  # after close: counted, not raised
    assert pub.dropped == 1001


@pytest.mark.slow
def test_publisher_counts_drops_at_the_high_water_mark(endpoint: str) -> None:
    # a station that binds but never reads: queues fill up and sends start to fail
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVHWM, 10)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.bind(endpoint)
    pub = ZmqPublisher(endpoint, sndhwm=10)
    # a bound socket takes new connections (and sends its subscription) only when touched
    wait_for(
        lambda: (sub.getsockopt(zmq.EVENTS), pub.heartbeat("RPN1", "b", 0, 0.0), pub.subscribed)[2], what="subscription"
    )
    n = 20_000
    sent0, dropped0 = pub.sent, pub.dropped
    rec = make_record()
    for _ in range(n):
        pub.publish(rec)
    assert pub.dropped - dropped0 > 0
    assert (pub.sent - sent0) + (pub.dropped - dropped0) == n
    pub.close()
    sub.close(linger=0)
    ctx.term()


def test_station_collects_writes_csv_and_serves_snapshots(endpoint: str, tmp_path: Path) -> None:
    csv = tmp_path / "station.csv"
    station = Station(StationConfig(endpoint=endpoint, csv_path=csv, interval=0.2, history=5, infer_every=0.5))
    stop = threading.Event()
    runner = threading.Thread(target=station.run, args=(stop,))
    runner.start()
    procs = [
        publisher(tmp_path, endpoint.replace("*", "127.0.0.1"), "RPN1", "--count", "40", "--rate", "50"),
        publisher(tmp_path, endpoint, "RPN2", "--count", "40", "--rate", "50", "--parent", "RPN1-1", "--R", "0.5"),
    ]
    try:
        snaps = []

        def both() -> bool:
            s = station.snapshot()
            snaps.append(s)
            return {"RPN1", "RPN2"} <= set(s.records) and all(r.iteration >= 30 for r in s.records.values())

        wait_for(both, what="records of both modules")
        for p in procs:
            p.p.wait(timeout=15)
            assert "done 40" in p.text()
    finally:
        stop.set()
        runner.join(timeout=10)
    snap = station.snapshot()
    assert set(snap.status) == {"RPN1", "RPN2"}
    assert all(st.gaps == 0 and st.restarts == 0 for st in snap.status.values())
    hist = station.history("RPN1", limit=3)
    assert [r.iteration for r in hist] == [37, 38, 39]
    assert len(station.history("RPN1")) == 5 and station.history("nobody") == []
    assert station.counters["heartbeats"] >= 10 and station.counters["rejected"] == 0
    # a snapshot is a copy: changing it does not change the station
    snap.status["RPN1"].gaps = 99
    assert station.snapshot().status["RPN1"].gaps == 0
    df = pd.read_csv(csv)
    assert list(df.columns) == STATION_CSV_COLUMNS
    assert set(df["module"]) == {"RPN1", "RPN2"}
    last = df[df["module"] == "RPN2"].iloc[-1].to_dict()
    rec = row_to_record(last)
    assert rec.iteration == 39 and rec.R_in[0] == 0.5 and rec.module == "RPN2"
    assert last["gaps"] == 0 and last["restarts"] == 0 and last["messages"] >= 40
    assert df.groupby("station_time")["module"].count().max() == 2  # one row per module per interval
    # the dashboard's and figures' reader takes the station's CSV as it is
    from vmcbraid.views.logs import load_log

    log = load_log(csv)
    assert log.kind == "station" and log.modules == ["RPN1", "RPN2"]
    last_rpn2 = [e for e in log.entries if e.record.module == "RPN2"][-1]
    assert last_rpn2.record == rec and last_rpn2.status is not None and last_rpn2.status.gaps == 0
    state = json.loads((tmp_path / "station.state.json").read_text())
    assert state["modules"]["RPN2"]["iteration"] == 39


def test_bad_messages_are_counted_and_dropped(endpoint: str, caplog: pytest.LogCaptureFixture) -> None:
    station = Station(StationConfig(endpoint=endpoint, interval=0.2, infer_every=0))
    ctx = zmq.Context()
    rogue = ctx.socket(zmq.PUB)
    rogue.connect(endpoint)
    good = encode(iteration_envelope(make_record("RPN7"), 0, time.time()))
    bad = [
        [b"\x00\xff garbage"],
        [b'{"hello": "world"}'],
        [json.dumps({"format": "vmcbraid.telemetry", "version": 99}).encode()],
        [good + b" " * 70_000],
        [b"frame one", good],
        [good.replace(b'"R":1.0', b'"R":"one"')],
    ]
    try:

        def deliver() -> bool:
            for frames in bad:
                rogue.send_multipart(frames)
            rogue.send(good)
            station.poll(0.05)
            return station.counters["accepted"] > 0

        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            wait_for(deliver, what="messages through")
            for _ in range(5):
                station.poll(0.05)
        c = station.counters
        for reason in ("malformed", "foreign", "version", "oversized", "multipart", "invalid"):
            assert c[f"rejected_{reason}"] >= 1, (reason, c)
        assert c["received"] == c["accepted"] + c["rejected"]
        assert "dropped a malformed message" in caplog.text
        assert set(station.snapshot().records) == {"RPN7"}
    finally:
        rogue.close(linger=0)
        ctx.term()
        station.close()


def test_two_stations_cannot_share_an_endpoint(endpoint: str) -> None:
    from vmcbraid.model import ConfigError

    first = Station(StationConfig(endpoint=endpoint))
    try:
        with pytest.raises(ConfigError, match="is another station running"):
            Station(StationConfig(endpoint=endpoint))
    finally:
        first.close()


def test_station_outage_longer_than_the_queue_shows_as_drops_and_gaps(endpoint: str, tmp_path: Path) -> None:
    from zmq.utils.monitor import recv_monitor_message

    cfg = dict(endpoint=endpoint, csv_path=tmp_path / "s.csv", interval=0.1, infer_every=0)
    first = Station(StationConfig(**cfg))
    ctx = zmq.Context()
    sock = ctx.socket(zmq.XPUB)
    events = sock.get_monitor_socket(zmq.EVENT_DISCONNECTED)  # the publisher's side of the outage
    pub = ZmqPublisher(endpoint, socket=sock, sndhwm=5)
    i = 0

    def seen() -> bool:
        nonlocal i
        pub.publish(make_record(iteration=i, time=time.time()))
        i += 1
        first.poll(0.02)
        return "RPN1" in first.snapshot().records

    try:
        wait_for(seen, what="first message")
        for _ in range(5):
            first.poll(0.02)
        first.close()  # the station goes away; the publisher's queue holds 5, the rest is dropped
        # once ZeroMQ has seen the connection go (before, a message may still go into the socket)
        assert events.poll(60_000) and recv_monitor_message(events)["event"] == zmq.EVENT_DISCONNECTED
        dropped0 = pub.dropped
        for _ in range(50):
            pub.publish(make_record(iteration=i, time=time.time()))
            i += 1
        dropped = pub.dropped - dropped0
        assert dropped >= 40  # counted on the publisher's side
        second = Station(StationConfig(**cfg))  # resumes from s.state.json
        try:

            def caught_up() -> bool:
                pub.publish(make_record(iteration=i, time=time.time()))
                second.poll(0.05)
                h = second.health("RPN1")
                return h is not None and h.messages > h.late > 0  # the queued ones, then fresh ones

            wait_for(caught_up, what="the queued and then fresh messages")
            h = second.health("RPN1")
            assert h is not None
            assert h.status.gaps >= dropped  # every dropped message is a gap in the sequence
            assert h.late >= 1  # what the publisher queued arrived after the restart
        finally:
            second.close()
    finally:
        pub.close()
        events.close()
        ctx.term()


def test_station_infers_connectivity_and_reports_a_wrong_file(
    endpoint: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from test_station_pure import EXAMPLE, records_of_structure

    hist = records_of_structure(EXAMPLE, t0=time.time(), n=12, noise=0.003)
    # the hand-kept file has RPN3 and RPN4 swapped
    conn = tmp_path / "c.toml"
    conn.write_text(
        'format = "vmcbraid.connectivity"\nversion = 1\n'
        '[[module]]\nid = "RPN1"\n[[module]]\nid = "RPN2"\nparent = ["RPN1-1"]\n'
        '[[module]]\nid = "RPN3"\nparent = ["RPN2-2"]\n[[module]]\nid = "RPN4"\nparent = ["RPN2-1"]\n'
        '[[module]]\nid = "RPN5"\nparent = ["RPN3-2"]\n'
    )
    station = Station(
        StationConfig(
            endpoint=endpoint, csv_path=tmp_path / "s.csv", interval=0.2, infer_every=0.3, connectivity_path=conn
        )
    )
    pubs = {m: ZmqPublisher(endpoint) for m in hist}
    try:
        wait_for(
            lambda: (
                station.poll(0.05),
                [p.heartbeat(m, "b", 0, 0.0) for m, p in pubs.items()],
                all(p.subscribed for p in pubs.values()),
            )[2],
            what="subscriptions",
        )
        for k in range(12):
            for m, p in pubs.items():
                p.publish(hist[m][k])
            station.poll(0.02)
        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            wait_for(
                lambda: (station.poll(0.1), station.inferred_links())[1] and station.disagreements, what="inference"
            )
        from vmcbraid.station.inference import inferred_parents

        assert inferred_parents(station.inferred_links()) == {
            "RPN2": ["RPN1-1"],
            "RPN3": ["RPN2-1"],
            "RPN4": ["RPN2-2"],
            "RPN5": ["RPN3-2"],
        }
        assert any("RPN3: inferred plugged into RPN2-1, not in the file" in d for d in station.disagreements)
        assert "connectivity: RPN3: inferred plugged into RPN2-1" in caplog.text
        assert station.snapshot().parents["RPN3"] == ["RPN2-2"]  # the file wins in the snapshot
    finally:
        for p in pubs.values():
            p.close()
        station.close()
    df = pd.read_csv(tmp_path / "s.csv")
    last = {m: g.iloc[-1] for m, g in df.groupby("module")}
    assert last["RPN3"]["parents"] == "RPN2-2" and last["RPN3"]["inferred_parents"] == "RPN2-1"


def test_station_says_when_the_plant_has_more_free_leaves_than_one_over_sigma(
    endpoint: str, tmp_path: Path, caplog
) -> None:
    # 9 modules with both leaves free: 18 growing tips, more than 1/sigma = 16 of the default rule
    station = Station(StationConfig(endpoint=endpoint, csv_path=None, interval=0.2))
    pub = ZmqPublisher(endpoint.replace("*", "127.0.0.1"))
    try:

        def send(n: int, k: int) -> None:
            for i in range(1, n + 1):
                pub.publish(make_record(f"RPN{i}", "b", k, 1.0 + k))

        wait_for(lambda: (send(1, 0), station.poll(0.05), station.health("RPN1"))[2], what="a first record")
        with caplog.at_level("INFO", logger="vmcbraid.station"):
            wait_for(
                lambda: (send(8, 1), station.poll(0.05), len(station.snapshot().records) == 8)[2], what="8 modules"
            )
            station.tick()
            assert "free leaves, more than 1/sigma" not in caplog.text  # 16 tips fit
            wait_for(
                lambda: (send(9, 2), station.poll(0.05), len(station.snapshot().records) == 9)[2], what="9 modules"
            )
            station.tick()
            station.tick()
        warned = [r for r in caplog.records if "free leaves, more than 1/sigma" in r.getMessage()]
        assert len(warned) == 1 and warned[0].levelname == "WARNING"  # said once, not every interval
        assert warned[0].getMessage().startswith("18 free leaves") and "--l-max >= 18" in warned[0].getMessage()
    finally:
        pub.close()
        station.close()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_correct_twin_run_replayed_through_a_station_raises_no_connectivity_alarm(endpoint, tmp_path, caplog):
    """The interactive growth (modules braided on at the suggested leaves, one branch bent over)
    run in the twin, then its module records published in their order over ZeroMQ to a real
    station holding the twin's own connectivity file: the station infers every link the file
    has and never reports a disagreement. (A leaf's R changes at every iteration, as its vessel
    follows a noisy small S; matching each record with the parent's record nearest in time
    raised a false alarm on RPN3 here.)"""
    import vmcbraid
    from vmcbraid.views.logs import load_log

    run = vmcbraid.run_scenario("interactive-growth", out=tmp_path / "run")
    records = sorted(
        (e.record for f in sorted(run.out.glob("RPN*.csv")) for e in load_log(f).entries), key=lambda r: r.time
    )
    conn = run.out / "connectivity.toml"
    assert "RPN4" in conn.read_text()
    # the station's clocks are the test's: an inference round per chunk of records, once the
    # station has them all, however long receiving takes on this machine
    clock = StepClock()
    station = Station(
        StationConfig(endpoint=endpoint, interval=0.2, infer_every=0.2, connectivity_path=conn, max_rate=0.0),
        clock=clock,
    )
    pubs = {m: ZmqPublisher(endpoint) for m in sorted({r.module for r in records})}

    def holds(latest: dict[str, int]) -> bool:
        got = station.snapshot().records
        return all(m in got and got[m].iteration == it for m, it in latest.items())

    links_seen: set[tuple[str, str]] = set()
    rpn3_from = min(r.time for r in records if r.module == "RPN3") + 60.0
    rpn3_found: list[bool] = []  # per chunk once RPN3 has been on for a minute: its link inferred
    try:
        wait_for(
            lambda: (
                station.poll(0.05),
                [p.heartbeat(m, "b", 0, 0.0) for m, p in pubs.items()],
                all(p.subscribed for p in pubs.values()),
            )[2],
            what="subscriptions",
        )
        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            chunk = 120  # about 30 s of the run (4 modules, one record each per second or so)
            for k in range(0, len(records), chunk):
                for r in records[k : k + chunk]:
                    pubs[r.module].publish(r)
                latest = {r.module: r.iteration for r in records[k : k + chunk]}
                wait_for(lambda latest=latest: (station.poll(0.02), holds(latest))[1], what="the chunk received")
                clock.sleep(0.25)  # an inference round (every 0.2 s)
                station.poll(0)
                assert station.disagreements == [], (records[k].time, station.disagreements)
                links = {(link.child, link.leaf) for link in station.inferred_links()}
                links_seen |= links
                if records[k].time >= rpn3_from:
                    rpn3_found.append(("RPN3", "RPN2-2") in links)
        assert "connectivity:" not in caplog.text
        assert len(rpn3_found) > 20 and sum(rpn3_found) >= 0.9 * len(rpn3_found)  # the inference kept running
        final = {(link.child, link.leaf) for link in station.inferred_links()}
        assert final == {("RPN2", "RPN1-1"), ("RPN3", "RPN2-2"), ("RPN4", "RPN2-1")}
        assert links_seen == final  # never a link the file does not have
    finally:
        for p in pubs.values():
            p.close()
        station.close()
