"""The node runtime: the loop's order, state file, CSV log, resume, bad input, dead sensors."""

from __future__ import annotations

import json
import random

import pandas as pd
import pytest

from conftest import fresh_periods, quiet_for, wait_for
from vmcbraid.clock import VirtualClock
from vmcbraid.hardware.interfaces import LightReading, SensorError, TiltReading
from vmcbraid.model import ConfigError, Genome, ModuleState, RunConstants, StepInputs, step
from vmcbraid.node import COLUMNS, Child, GenomeChanged, Node, NodeState, Parent
from vmcbraid.node.app import node_for_board
from vmcbraid.node.csvlog import clean_event
from vmcbraid.telemetry.schema import RECORD_COLUMNS, row_to_record

pytestmark = pytest.mark.timeout(60)

CONSTANTS = RunConstants(R0=1.0, sigma=0.25, V0=1.0, wait_min=0.5, wait_max=1.5)


# --- in-memory parts, as the digital twin provides them ----------------------------------
class MemoryLink:
    """A value link whose incoming value the test sets; calls go to a shared journal."""

    def __init__(self, name, journal, value=None):
        self.name, self.journal, self.value, self.sent = name, journal, value, None

    def send(self, value):
        self.journal.append(("send", self.name))
        self.sent = value

    def receive(self):
        self.journal.append(("receive", self.name))
        return self.value

    def is_connected(self):
        return self.value is not None

    def close(self):
        pass


class MemoryLight:
    def __init__(self, name, journal, light=0.5):
        self.name, self.journal, self.light, self.fail = name, journal, light, False

    def read(self):
        self.journal.append(("light", self.name))
        if self.fail:
            raise SensorError("channel 3: reading 1.7 is out of range, expected 0..1", source="MCP3008")
        return LightReading((self.light,) * 4, (self.light,) * 4, self.light)

    def close(self):
        pass


class MemoryTilt:
    def __init__(self, name, journal, tilt=1.0):
        self.name, self.journal, self.tilt, self.fail = name, journal, tilt, False

    def read(self):
        self.journal.append(("tilt", self.name))
        if self.fail:
            raise SensorError("no LIS3DH answered", source="I2C bus 1 address 0x18")
        return TiltReading((0.0, 0.0, 1.0), self.tilt)

    def close(self):
        pass


class RecordingClock(VirtualClock):
    """Virtual time from 1000 s that records every wait."""

    def __init__(self, t=1000.0):
        super().__init__(t)
        self.sleeps = []

    def sleep(self, seconds, stop=None):
        self.sleeps.append(seconds)
        super().sleep(seconds, stop)


class ListPublisher:
    def __init__(self):
        self.records, self.heartbeats, self.dropped, self.closed = [], [], 0, False

    def publish(self, record):
        self.records.append(record)

    def heartbeat(self, module, boot_id, iteration, time):
        self.heartbeats.append((module, iteration, time))

    def close(self):
        self.closed = True


class Parts:
    def __init__(self, R_in=(None, None, None), S_child=(None, None), light=(0.8, 0.3), tilt=(0.9, 0.6)):
        self.journal = []
        self.plinks = [MemoryLink(f"parent {p + 1}", self.journal, R_in[p]) for p in range(3)]
        self.clinks = [MemoryLink(f"leaf {i + 1}", self.journal, S_child[i]) for i in range(2)]
        self.lights = [MemoryLight(f"leaf {i + 1}", self.journal, light[i]) for i in range(2)]
        self.tilts = [MemoryTilt(f"leaf {i + 1}", self.journal, tilt[i]) for i in range(2)]

    def node(self, genome=Genome.PAPER, constants=CONSTANTS, module="RPN1", state_path=None, log_dir=None, **kw):
        parents = [Parent(link, p + 1) for p, link in enumerate(self.plinks)]
        children = [Child(self.clinks[i], i + 1, self.lights[i], self.tilts[i]) for i in range(2)]
        kw.setdefault("clock", RecordingClock())
        kw.setdefault("rng", random.Random(1))
        if state_path is None and log_dir is None:
            return Node(genome, constants, module, parents, children, **kw)
        return Node.from_files(
            genome, constants, module, parents, children, state_path=state_path, log_dir=log_dir, **kw
        )


# --- the loop ---------------------------------------------------------------------------------
def test_iteration_follows_the_papers_order():
    parts = Parts(R_in=(0.5, None, 0.2), S_child=(0.1, None))
    node = parts.node()
    parts.journal.clear()
    node.iterate()
    kinds = [(k, n.split()[0]) for k, n in parts.journal]
    expected = (
        [("receive", "parent")] * 3  # 1. R in
        + [("receive", "leaf")] * 2  # 2. S in
        + [("send", "leaf")] * 2  # 4. R out (after 3. V)
        + [("send", "parent")] * 3  # 5. S out
        + [("light", "leaf"), ("tilt", "leaf")] * 2  # then the sensors
    )
    assert kinds == expected


def test_iteration_computes_the_models_step():
    parts = Parts(R_in=(0.5, None, 0.2), S_child=(0.1, None))
    pub = ListPublisher()
    node = parts.node(publisher=pub)
    rec = node.iterate()
    # sensors read at start-up are the inputs of the first iteration
    _, out = step(
        Genome.PAPER,
        CONSTANTS,
        ModuleState((1.0, 1.0)),
        StepInputs([0.5, None, 0.2], [0.1, None], [0.9, 0.6], [0.8, 0.3]),
    )
    assert pytest.approx(0.7) == rec.R and not rec.generated
    assert pytest.approx(list(out.S)) == rec.S and pytest.approx(list(out.V)) == rec.V
    assert rec.R_out == pytest.approx(list(out.R_out))
    assert rec.S_out[0] == pytest.approx(out.S_out[0]) and rec.S_out[1] is None
    assert [c.V for c in node.children] == pytest.approx(list(out.V))
    assert parts.clinks[0].sent == pytest.approx(out.R_out[0])
    assert parts.plinks[0].sent == pytest.approx(out.S_out[0]) and parts.plinks[1].sent == 0.0
    assert rec.parent_connected == [True, False, True] and rec.child_connected == [True, False]
    assert rec.light == [0.8, 0.3] and rec.tilt == [0.9, 0.6]
    assert rec.iteration == 1 and rec.time == 1000.0 and rec.genome_checksum == Genome.PAPER.checksum()
    assert pub.records == [rec]
    assert "boot 1" in rec.events and "plug parent 1" in rec.events and "plug leaf 1" in rec.events


def test_root_generates_R0_and_plug_events():
    parts = Parts()
    node = parts.node()
    rec = node.iterate()
    assert rec.generated and rec.R == 1.0 and sum(rec.R_out) == pytest.approx(1.0)
    parts.plinks[1].value = 0.4
    rec = node.iterate()
    assert rec.events == ["plug parent 2"] and pytest.approx(0.4) == rec.R
    parts.plinks[1].value = None
    assert node.iterate().events == ["unplug parent 2"]


def test_next_wait_and_run_on_a_virtual_clock():
    parts = Parts()
    clock = RecordingClock()
    pub = ListPublisher()
    node = parts.node(clock=clock, rng=random.Random(7), publisher=pub)
    waits = [node.next_wait() for _ in range(200)]
    assert all(0.5 <= w <= 1.5 for w in waits) and max(waits) - min(waits) > 0.5
    twin = parts.node(rng=random.Random(7))
    assert waits == [twin.next_wait() for _ in range(200)]  # reproducible from the seed
    done = node.run(iterations=5, heartbeat_interval=0.25)
    assert done == 5 and node.iteration == 5
    assert len(pub.records) == 5
    assert [r.time for r in pub.records] == sorted(r.time for r in pub.records)
    assert clock.now() > 1000.0 + 4 * 0.5 - 1e-9
    assert pub.heartbeats and all(h[0] == "RPN1" for h in pub.heartbeats)
    n = {"count": 0}

    def stop():
        n["count"] += 1
        return n["count"] > 3

    assert node.run(stop=stop) >= 1


def test_numpy_generator_as_rng():
    np = pytest.importorskip("numpy")
    node = Parts().node(rng=np.random.default_rng(3))
    w = node.next_wait()
    assert isinstance(w, float) and 0.5 <= w <= 1.5


# --- state and log ------------------------------------------------------------------------
def test_state_and_csv_and_resume(tmp_path):
    state = tmp_path / "state.json"
    logs = tmp_path / "log"
    parts = Parts(R_in=(0.6, None, None))
    node = parts.node(state_path=state, log_dir=logs)
    for _ in range(4):
        last = node.iterate()
    node.close()
    doc = json.loads(state.read_text())
    assert doc["format"] == "vmcbraid.state" and doc["version"] == 1
    assert doc["iteration"] == 4 and doc["boot_count"] == 1 and doc["module"] == "RPN1"
    assert doc["V"] == pytest.approx(last.V) and doc["genome_checksum"] == Genome.PAPER.checksum()
    df = pd.read_csv(logs / "RPN1.csv")
    assert list(df.columns) == COLUMNS and list(df.columns[: len(RECORD_COLUMNS)]) == RECORD_COLUMNS
    assert list(df["iteration"]) == [1, 2, 3, 4]
    back = row_to_record(df.iloc[-1].to_dict())
    assert pytest.approx(last.V) == back.V and back.R_in == [pytest.approx(0.6), None, None]

    # restart: resumes iteration count and vessels
    parts2 = Parts(R_in=(0.6, None, None))
    node2 = parts2.node(state_path=state, log_dir=logs)
    assert node2.iteration == 4 and node2.boot_count == 2
    assert [c.V for c in node2.children] == pytest.approx(last.V)
    rec = node2.iterate()
    assert rec.iteration == 5 and "boot 2" in rec.events
    node2.close()
    df = pd.read_csv(logs / "RPN1.csv")
    assert list(df["iteration"]) == [1, 2, 3, 4, 5]
    assert df["boot_id"].nunique() == 2


def test_replacement_pi_resumes_from_copied_state(tmp_path):
    a, b = tmp_path / "pi-a", tmp_path / "pi-b"
    node = Parts().node(module="RPN7", state_path=a / "state.json", log_dir=a / "log")
    for _ in range(3):
        node.iterate()
    node.close()
    b.mkdir()
    (b / "state.json").write_bytes((a / "state.json").read_bytes())
    node2 = Parts().node(module=None, state_path=b / "state.json", log_dir=b / "log")
    assert node2.module == "RPN7" and node2.iteration == 3
    assert node2.iterate().iteration == 4


@pytest.mark.parametrize(
    "content, why",
    [
        ("{not json", "Expecting property name"),
        ('{"format": "vmcbraid.genome", "version": 1}', "this is not a state file: expected format = 'vmcbraid.state'"),
        ("", "Expecting value"),
        (
            json.dumps({**NodeState("RPN1").to_json(), "iteration": -3}),
            "iteration: -3 is out of range; expected an integer in [0",
        ),
        (
            json.dumps({**NodeState("RPN1").to_json(), "V": [0.5]}),
            "V: expected a list of 2 numbers in [0, 1], found [0.5]",
        ),
        (json.dumps({**NodeState("RPN1").to_json(), "R": 7}), "R: 7 is out of range; expected a number in [0, 3]"),
        # hostile: nesting deeper than any state file, a module id that is a path, an integer of 5000 digits
        (
            '{"format": "vmcbraid.state", "version": 1, "V": ' + "[" * 5000 + "]" * 5000 + "}",
            "nested deeper than 16 levels",
        ),
        (json.dumps({**NodeState("RPN1").to_json(), "module": "../pwned"}), "module: expected a module id"),
        ('{"format": "vmcbraid.state", "version": 1, "iteration": ' + "9" * 5000 + "}", "not valid JSON"),
    ],
)
def test_corrupt_state_is_moved_aside(tmp_path, content, why):
    state = tmp_path / "state.json"
    state.write_text(content)
    node = Parts().node(state_path=state)
    rec = node.iterate()
    aside = list(tmp_path.glob("state.json.bad-*"))
    assert len(aside) == 1 and aside[0].read_text() == content
    msg = [e for e in rec.events if "unreadable" in e]
    assert msg and clean_event(why) in msg[0] and aside[0].name in msg[0]
    assert rec.iteration == 1
    assert json.loads(state.read_text())["iteration"] == 1


def test_changed_genome_is_reported_not_mixed(tmp_path):
    state = tmp_path / "state.json"
    node = Parts().node(state_path=state)
    node.iterate()
    node.close()
    other = Genome(0.1, 0.5, 0.4, 0.9, 0.1, 0.0, 0.9, 2.0)
    with pytest.raises(GenomeChanged, match=r"genome changed.*--accept-genome"):
        Parts().node(genome=other, state_path=state)
    node2 = Parts().node(genome=other, state_path=state, accept_genome=True)
    rec = node2.iterate()
    assert any("genome changed" in e and "accepted" in e for e in rec.events)
    assert rec.genome_checksum == other.checksum() and rec.iteration == 2


def test_state_of_another_module_is_refused(tmp_path):
    state = tmp_path / "state.json"
    node = Parts().node(module="RPN1", state_path=state)
    node.iterate()
    node.close()
    with pytest.raises(ConfigError, match="belongs to module 'RPN1', not 'RPN2'"):
        Parts().node(module="RPN2", state_path=state, log_dir=tmp_path / "log")
    assert not (tmp_path / "log" / "RPN2.csv").exists()  # refused before the log was opened
    # the constructor checks it too, for a store handed in as an object
    from vmcbraid.node import StateStore

    store = StateStore(state)
    with pytest.raises(ConfigError, match="belongs to module 'RPN1', not 'RPN2'"):
        Parts().node(module="RPN2", store=store)
    store.close()


def test_torn_csv_line_is_cut_and_log_ahead_of_state(tmp_path):
    state, logs = tmp_path / "state.json", tmp_path / "log"
    node = Parts().node(state_path=state, log_dir=logs)
    for _ in range(3):
        node.iterate()
    node.close()
    csv_path = logs / "RPN1.csv"
    good = csv_path.read_bytes()
    last_line = good.splitlines(keepends=True)[-1]
    # a crash after the CSV row of iteration 4 was written but before its state ...
    row4 = last_line.replace(b",3,", b",4,", 1)
    # ... and a crash in the middle of the row of iteration 5
    csv_path.write_bytes(good + row4 + last_line[:37])
    assert len(pd.read_csv(csv_path)) == 5  # pandas reads it even torn
    node2 = Parts().node(state_path=state, log_dir=logs)
    assert node2.iteration == 4
    rec = node2.iterate()
    assert rec.iteration == 5
    assert any("torn last line" in e for e in rec.events) and any("ahead of the state" in e for e in rec.events)
    node2.close()
    df = pd.read_csv(csv_path)
    assert list(df["iteration"]) == [1, 2, 3, 4, 5]


def test_csv_with_other_columns_is_renamed(tmp_path):
    logs = tmp_path / "log"
    logs.mkdir()
    (logs / "RPN1.csv").write_text("time,iteration\n1,1\n")
    node = Parts().node(log_dir=logs)
    rec = node.iterate()
    node.close()
    assert any("other columns" in e for e in rec.events)
    assert len(list(logs.glob("RPN1.*.csv"))) == 1
    assert list(pd.read_csv(logs / "RPN1.csv").columns) == COLUMNS


def test_events_never_break_the_csv(tmp_path):
    parts = Parts()
    node = parts.node(log_dir=tmp_path, extra_events=lambda: ['odd, "quoted"; event\nwith newline'])
    node.iterate()
    node.close()
    df = pd.read_csv(tmp_path / "RPN1.csv")
    assert len(df) == 1 and "odd" in df["events"][0] and "," not in df["events"][0]


# --- dead sensors -------------------------------------------------------------------------
def test_dead_sensor_keeps_last_good_value(tmp_path):
    parts = Parts(light=(0.8, 0.3), tilt=(0.9, 0.6))
    node = parts.node(log_dir=tmp_path)
    node.iterate()
    parts.lights[0].fail = True
    parts.tilts[1].fail = True
    parts.lights[0].light = 0.1  # would be read if the sensor worked
    recs = [node.iterate() for _ in range(3)]
    assert [r.light[0] for r in recs] == [0.8, 0.8, 0.8]
    assert [r.tilt[1] for r in recs] == [0.6, 0.6, 0.6]
    assert any("sensor light leaf 1 failed" in e and "out of range" in e for e in recs[0].events)
    assert any("sensor tilt leaf 2 failed" in e and "0x18" in e for e in recs[0].events)
    assert recs[1].events == [] and recs[2].events == []  # logged once, not every iteration
    parts.lights[0].fail = False
    rec = node.iterate()
    assert rec.light[0] == 0.1 and "sensor light leaf 1 recovered" in rec.events
    node.close()
    df = pd.read_csv(tmp_path / "RPN1.csv")
    assert list(df["light_ok_1"]) == [1, 0, 0, 0, 1]
    assert list(df["tilt_ok_2"]) == [1, 0, 0, 0, 0]


def test_missing_accelerometer_on_mock_board(tmp_path, wiring, mock_boards):
    mb = mock_boards(wiring, accelerometers=False)
    assert any("no LIS3DH answered" in p and "0x18" in p for p in mb.board.problems)
    node = node_for_board(mb.board, Genome.PAPER, CONSTANTS, "RPN1", tmp_path / "s.json", tmp_path / "log")
    recs = [node.iterate() for _ in range(3)]
    assert recs[-1].iteration == 3 and recs[-1].tilt == [1.0, 1.0]
    assert any("hardware:" in e and "0x19" in e for e in recs[0].events)
    assert recs[-1].light[0] == pytest.approx(0.6, abs=0.01)  # light still works
    # the accelerometer is plugged in: the node picks it up
    mb.bus.devices = {lf.accel_address: dev for lf, dev in zip(wiring.leaves, mb.accels)}
    rec = node.iterate()
    assert rec.tilt[0] == pytest.approx(1 - 30 / 180, abs=0.01)
    assert "sensor tilt leaf 1 recovered" in rec.events


# --- two modules over mock PWM links -----------------------------------------------------------
def test_two_modules_settle_to_the_reference_solver(tmp_path, wiring, mock_boards):
    from vmcbraid.hardware.mock import MockEnvironment, connect
    from vmcbraid.model import Structure, solve

    env_a = MockEnvironment(light=[[0.7] * 4, [0.2] * 4], theta=[30.0, 60.0])
    env_b = MockEnvironment(light=[[0.9] * 4, [0.5] * 4], theta=[20.0, 45.0])
    a, b = mock_boards(wiring, environment=env_a), mock_boards(wiring, environment=env_b)
    connect(b, 1, a, 1)  # RPN2's parent port 1 into leaf RPN1-1
    constants = RunConstants(R0=1.0, sigma=1 / 3, V0=1.0)
    na = node_for_board(a.board, Genome.PAPER, constants, "RPN1", None, None)
    nb = node_for_board(b.board, Genome.PAPER, constants, "RPN2", None, None)
    for _ in range(25):
        ra, rb = na.iterate(), nb.iterate()
        fresh_periods([a.rx_pin("leaf", 1), b.rx_pin("parent", 1)])  # the values sent, on both wires
    st = Structure()
    st.add_module("RPN1", light=(0.7, 0.2), tilt=(1 - 30 / 180, 1 - 60 / 180))
    st.add_module("RPN2", light=(0.9, 0.5), tilt=(1 - 20 / 180, 1 - 45 / 180))
    st.attach("RPN2", "RPN1-1")
    sol = solve(st, Genome.PAPER, constants)
    got = {"RPN1-2": ra.R_out[1], "RPN2-1": rb.R_out[0], "RPN2-2": rb.R_out[1]}
    assert ra.child_connected == [True, False] and rb.parent_connected == [True, False, False]
    assert not rb.generated and ra.generated
    for port, R in sol.free_leaf_R.items():
        assert got[port] == pytest.approx(R, abs=0.02), port
    assert sum(got.values()) == pytest.approx(1.0, abs=0.02)


def test_failing_state_write_does_not_stop_the_loop(tmp_path):
    folder = tmp_path / "var"
    node = Parts().node(state_path=folder / "state.json")
    node.iterate()
    import shutil

    shutil.rmtree(folder)
    folder.write_text("not a folder")  # the state can no longer be written
    node.iterate()
    rec = node.iterate()
    assert rec.iteration == 3 and any("state write failed" in e for e in rec.events)
    assert not any("state write failed" in e for e in node.iterate().events)  # reported once
    folder.unlink()
    node.iterate()
    assert json.loads((folder / "state.json").read_text())["iteration"] == 5
    assert any("disk writes work again" in e for e in node.iterate().events)


def test_plug_unplug_and_button_on_mock_hardware(tmp_path, wiring, mock_boards):
    from vmcbraid.hardware.mock import connect, disconnect

    a, b = mock_boards(wiring), mock_boards(wiring)
    na = node_for_board(a.board, Genome.PAPER, CONSTANTS, "RPN1", None, tmp_path)
    nb = node_for_board(b.board, Genome.PAPER, CONSTANTS, "RPN2", None, None)
    assert na.iterate().child_connected == [False, False]
    wires = connect(b, 3, a, 2)  # RPN2's parent port 3 into leaf RPN1-2, while running
    down, up = a.rx_pin("leaf", 2), b.rx_pin("parent", 3)
    fresh_periods([down, up])
    nb.iterate()
    rec = na.iterate()
    assert "plug leaf 2" in rec.events and rec.child_connected == [False, True]
    assert a.board.leds[1].rate == 0.0 and a.board.leds[0].rate > 0  # only the free leaf blinks
    fresh_periods([up])  # RPN1's R out of leaf 2, on the wire to RPN2
    rec_b = nb.iterate()
    assert rec_b.parent_connected == [False, False, True] and pytest.approx(rec.R_out[1], abs=0.01) == rec_b.R
    a.factory.pin(wiring.leaves[0].button).drive_low()  # press leaf 1's button
    a.factory.pin(wiring.leaves[0].button).drive_high()
    disconnect(wires)
    timeout = max(a.board.leaf_links[1].rx.timeout, b.board.parent_links[2].rx.timeout)
    wait_for(lambda: quiet_for(down, timeout) and quiet_for(up, timeout), what="both lines quiet")
    rec = na.iterate()
    assert "unplug leaf 2" in rec.events and "button leaf 1" in rec.events
    assert "unplug parent 3" in nb.iterate().events
    na.close()
    df = pd.read_csv(tmp_path / "RPN1.csv")
    assert list(df["child_connected_2"]) == [0, 1, 0]


def test_run_hands_its_stop_event_to_any_clock():
    """Node.run waits on the injected clock, whatever its class: the stop event goes with
    every wait, so a real-time clock can return at once when it is set."""
    import threading

    class EventClock(RecordingClock):
        def __init__(self):
            super().__init__()
            self.events = []

        def sleep(self, seconds, stop=None):
            self.events.append(stop)
            super().sleep(seconds)
            if len(self.events) == 7:
                stop.set()  # as a signal handler would, in the middle of a wait

    clock = EventClock()
    stop = threading.Event()
    node = Parts().node(clock=clock)
    done = node.run(stop, heartbeat_interval=0.25)
    assert clock.events and all(e is stop for e in clock.events)
    assert len(clock.events) == 7 and 1 <= done <= 7  # stopped in that wait, not after it
