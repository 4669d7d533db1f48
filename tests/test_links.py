"""PWM links over gpiozero's MockFactory: time-based waveforms from the transmitter pin,
both decoders, plug and unplug."""

from __future__ import annotations

import bisect
import itertools
import time

import pytest

from conftest import pwm_periods, quiet_for, wait_for
from vmcbraid.hardware.links import (
    WHOLE_PERCENT_FACTORIES,
    EdgeReceiver,
    PaperReceiver,
    PwmLink,
    PwmTransmitter,
    duty_step_of,
    duty_to_value,
    value_to_duty,
)
from vmcbraid.hardware.mock import IDEAL, BraidMockFactory, JitterModel, MockWire, WirePin
from vmcbraid.node.ports import Parent

pytestmark = pytest.mark.timeout(60)


def test_duty_mapping_is_paper_encoding_and_clamped():
    assert value_to_duty(0.0) == pytest.approx(0.2)
    assert value_to_duty(1.0) == pytest.approx(1.0)
    assert value_to_duty(0.5) == pytest.approx(0.6)
    assert value_to_duty(-3) == pytest.approx(0.2)
    assert value_to_duty(7) == pytest.approx(1.0)
    assert value_to_duty(float("nan")) == pytest.approx(0.2)
    for v in (0.0, 0.1, 0.37, 0.99, 1.0):
        assert duty_to_value(value_to_duty(v)) == pytest.approx(v)
    assert duty_to_value(0.05) == 0.0 and duty_to_value(1.2) == 1.0


def test_whole_percent_pins_get_the_nearest_percent_not_one_cut_down():
    # gpiozero's lgpio pins keep int(duty * 100): 0.2 + 0.8 * 0.1125 = 0.29 became 28 %
    from importlib.metadata import entry_points

    from gpiozero.pins.mock import MockFactory

    names = {e.name: e.value.rsplit(":", 1)[1] for e in entry_points(group="gpiozero_pin_factories")}
    assert names["lgpio"] in WHOLE_PERCENT_FACTORIES and names["mock"] not in WHOLE_PERCENT_FACTORIES
    factory = MockFactory(pin_class="mockpwmpin")
    assert duty_step_of(factory) is None
    tx = PwmTransmitter(18, pin_factory=factory, duty_step=0.01)
    plain = PwmTransmitter(19, pin_factory=factory, duty_step=None)
    try:
        worst, worst_plain = 0.0, 0.0
        for i in range(801):
            v = i / 800
            tx.send(v)
            plain.send(v)
            kept = int(tx.device.pin.state * 100) / 100  # what a whole-percent pin puts on the wire
            assert duty_to_value(kept) == pytest.approx(tx.value, abs=1e-12)
            worst = max(worst, abs(duty_to_value(kept) - v))
            worst_plain = max(worst_plain, abs(duty_to_value(int(plain.device.pin.state * 100) / 100) - v))
        assert worst <= 0.00625 + 1e-9  # half a percent of duty: inside the edge decoder's ±0.01
        assert worst_plain > 0.01  # handed as it is, the same pin cuts it by up to 0.0125
        tx.send(1.0)
        assert tx.device.pin.state == 1.0 and tx.value == 1.0
    finally:
        tx.close()
        plain.close()


class Rig:
    """A transmitter on one mock board and receivers on another, joined by mock wires."""

    def __init__(self):
        self.fa, self.fb = BraidMockFactory(), BraidMockFactory()
        self.tx = PwmTransmitter(17, pin_factory=self.fa)
        self.parts = [self.tx]
        self.wires = []

    def receiver(self, kind, pin, **kw):
        self.fb.pin(pin, pin_class=WirePin)
        rx = (EdgeReceiver if kind == "edge" else PaperReceiver)(pin, pin_factory=self.fb, **kw)
        self.parts.append(rx)
        return rx

    def plug(self, pin, jitter=None, seed=0):
        w = MockWire(self.tx.device.pin, self.fb.pin(pin), jitter=jitter or JitterModel(), seed=seed)
        self.wires.append(w)
        return w

    def close(self):
        for w in self.wires:
            w.unplug()
        for p in self.parts:
            p.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_transmitter_drives_pwm_pin_at_100hz(rig):
    pin = rig.tx.device.pin
    assert pin.frequency == 100
    pin.clear_states()
    rig.tx.send(0.5)
    rig.tx.send(2.0)
    rig.tx.send(7.0)  # the same duty again: the pin is not set again
    assert [s.state for s in pin.states] == pytest.approx([0.2, 0.6, 1.0])


def carried(pin, duty, periods, tolerance=0.01):
    """Wait until ``pin`` has recorded ``periods`` complete PWM periods of ``duty`` since its
    ``clear_states()``; return them."""

    def seen():
        got = [p for p in pwm_periods(pin.edge_history()) if abs(p[1] - duty) <= tolerance]
        return got if len(got) >= periods else None

    return wait_for(seen, what=f"{periods} periods of duty {duty:g} on {pin.info.name}")


def test_the_wire_carries_the_duty_in_edges_one_period_apart(rig):
    rig.receiver("edge", 27)
    rig.plug(27, jitter=IDEAL)
    pin = rig.fb.pin(27)
    pin.clear_states()
    rig.tx.send(0.5)  # duty 0.2 -> 0.6
    carried(pin, 0.6, 20)
    edges = pin.edge_history()
    assert all(a.state != b.state for a, b in itertools.pairwise(edges))  # every edge changes the level
    periods = pwm_periods(edges)
    duties = [d for _, d in periods]
    n_old = duties.index(next(d for d in duties if d != pytest.approx(0.2)))
    # the old duty, then the new one from one period on: every period 10 ms long, none between
    assert duties == pytest.approx([0.2] * n_old + [0.6] * (len(duties) - n_old), abs=1e-9)
    assert [T for T, _ in periods] == pytest.approx([0.01] * len(periods), abs=1e-9)
    # the line's level between two edges is the level of the first, at any moment
    recent = pin.edge_history()[-20:]
    wire = rig.wires[0]
    for a, b in itertools.pairwise(recent):
        mid = (a.timestamp + b.timestamp) / 2
        assert [wire.level_at(a.timestamp), wire.level_at(mid)] == [a.state, a.state]
    # and the pin reads it at the moment it is read: a read with no edge while it lasted
    # gives the level of the edge before it
    n = len(pin.edge_history())
    reads = []
    while len(pin.edge_history()) < n + 10:
        t0 = time.monotonic()
        level = bool(pin.state)
        reads.append((t0, level, time.monotonic()))
    wait_for(lambda: pin.edge_history()[-1].timestamp > reads[-1][2], what="the edges past the last read")
    edges = pin.edge_history()
    times = [e.timestamp for e in edges]
    checked = 0
    for t0, level, t1 in reads:
        i = bisect.bisect_right(times, t0)
        if i and i == bisect.bisect_right(times, t1):
            assert level == edges[i - 1].state, (t0, t1, edges[i - 1])
            checked += 1
    assert checked >= 1


@pytest.mark.parametrize("value", [0.0, 0.25, 0.5, 0.9, 1.0])
def test_edge_decoder_round_trip(rig, value):
    rx = rig.receiver("edge", 27)
    rig.plug(27)
    pin = rig.fb.pin(27)
    pin.clear_states()
    rig.tx.send(value)
    if value < 1.0:
        # half a second of the new duty: more than the decoder keeps of the line
        carried(pin, value_to_duty(value), int(0.5 / rx.period))
    else:  # duty 1: the line rises once and stays high, longer than the decoder waits for an edge
        wait_for(
            lambda: (e := pin.edge_history()) and e[-1].state and quiet_for(pin, rx.timeout),
            what="the line high for longer than the decoder's timeout",
        )
    for _ in range(3):
        assert rx.receive() == pytest.approx(value, abs=0.01)


def test_edge_decoder_rejects_late_edges(rig):
    heavy = JitterModel(edge_sd=20e-6, late_probability=0.1, late_max=3e-3)
    rx = rig.receiver("edge", 27)
    plain = rig.receiver("edge", 22, period_tolerance=1.0, min_spread=1.0)  # no rejection
    rig.plug(27, jitter=heavy, seed=3)
    rig.plug(22, jitter=heavy, seed=3)  # the same edges
    pins = [rig.fb.pin(27), rig.fb.pin(22)]
    for pin in pins:
        pin.clear_states()
    rig.tx.send(0.4)
    duty = value_to_duty(0.4)
    carried(pins[0], duty, int(0.5 / rx.period), tolerance=0.05)
    errors, plain_errors = [], []
    for _ in range(10):
        errors.append(abs(rx.receive() - 0.4))
        plain_errors.append(abs(plain.receive() - 0.4))
        # the next reading over a window of new periods
        n = len(pwm_periods(pins[0].edge_history()))
        wait_for(lambda n=n: len(pwm_periods(pins[0].edge_history())) >= n + 10, what="10 more periods")
    # the line did carry late edges: periods off their 10 ms, high times off 3.36 ms
    periods = pwm_periods(pins[0].edge_history())
    late = [p for p in periods if abs(p[0] - rx.period) > 0.1 * rx.period or abs(p[1] - duty) > 0.05]
    assert len(late) >= 0.05 * len(periods) and len(periods) >= 100
    assert max(errors) < 0.01
    assert sum(plain_errors) > 2 * sum(errors)


class SampledPin(WirePin):
    """A :class:`WirePin` that records every read of its level (monotonic time, level): the
    samples a polling decoder took, as the pin records the edges it delivered."""

    def __init__(self, factory, info):
        super().__init__(factory, info)
        self.reads = []

    def _get_state(self):
        wire = self.wire
        t = time.monotonic()
        level = wire.level_at(t) if wire is not None else self._state
        self.reads.append((t, bool(level)))
        return level


def level_from_edges(edges, t):
    """The line's level at ``t`` from a recorded edge history (None before its first edge)."""
    i = bisect.bisect_right([e.timestamp for e in edges], t)
    return edges[i - 1].state if i else None


def test_paper_decoder_round_trip(rig):
    """The paper's decoder averages its samples of the line: its value is the share of its
    samples that found the line high, decoded; each sample is the level the line's recorded
    edges had then. (How close that share comes to the duty depends on when the sampling
    thread ran: on a busy machine its wake-ups line up with the kernel's timer tick and alias
    with the 100 Hz PWM; its precision is measured in benchmarks/link.py.)"""
    # samples spread out (sample_wait) so the queue spans many PWM periods
    pin = rig.fb.pin(22, pin_class=SampledPin)
    rx = rig.receiver("paper", 22, queue_len=2000, sample_wait=0.0002)
    rig.plug(22)
    for value in (0.1, 0.7):
        pin.clear_states()
        rig.tx.send(value)
        periods = carried(pin, value_to_duty(value), 2)  # the line carries the new value ...
        assert all(abs(d - value_to_duty(value)) <= 0.01 for _, d in periods)
        rx.clear()  # ... and the decoder averages samples of it alone
        n0 = len(pin.reads)
        wait_for(lambda: rx.samples >= rx.queue_len, what="a full queue of samples")
        got = rx.receive()
        taken = pin.reads[n0:]
        assert len(taken) >= rx.queue_len and taken[-1][0] - taken[0][0] >= 0.2  # >= 20 periods
        edges = pin.edge_history()  # (the reads after its last edge: edges the wire still had to deliver)
        checked = [(t, level) for t, level in taken if edges[0].timestamp < t < edges[-1].timestamp]
        wrong = [(t, level) for t, level in checked if level != level_from_edges(edges, t)]
        assert len(checked) >= rx.queue_len // 2 and not wrong, (len(checked), wrong[:5], edges[:3])
        # the queue is the last queue_len samples; the thread may have taken one more meanwhile
        share = sum(level for _, level in taken[-rx.queue_len :]) / rx.queue_len
        assert got == pytest.approx(duty_to_value(share), abs=2 / rx.queue_len / 0.8)


@pytest.mark.parametrize("kind", ["edge", "paper"])
def test_plug_and_unplug_are_detected(rig, kind):
    pin = 27 if kind == "edge" else 22
    kw = {} if kind == "edge" else {"queue_len": 500, "sample_wait": 0.0002}
    rx = rig.receiver(kind, pin, **kw)
    rig.tx.send(0.0)  # the lowest value still shows a connection
    if kind == "paper":
        wait_for(lambda: rx.samples >= rx.queue_len, what="a full queue of samples of the loose pin")
    assert rx.receive() is None
    wire = rig.plug(pin)
    # (just plugged, before its first edge came, the edge decoder may take the line for duty 1)
    wait_for(lambda: (v := rx.receive()) is not None and abs(v) <= 0.05, what="the neighbour seen sending 0")
    line = rig.fb.pin(pin)
    assert pwm_periods(line.edge_history())[-1][1] == pytest.approx(0.2, abs=0.01)  # what it decoded
    wire.unplug()
    rig.wires.remove(wire)
    wait_for(lambda: rx.receive() is None, what="the neighbour gone")
    edges = line.edge_history()
    assert rx.receive() is None and not edges[-1].state  # the line fell with the wire ...
    assert line.edge_history() == edges  # ... and no edge came after


def test_port_logs_plug_and_unplug_events():
    fa, fb = BraidMockFactory(), BraidMockFactory()
    pin = fb.pin(27, pin_class=WirePin)
    fa.pin(6, pin_class=WirePin)
    here = PwmLink(PwmTransmitter(17, pin_factory=fb), EdgeReceiver(27, pin_factory=fb))
    there = PwmLink(PwmTransmitter(5, pin_factory=fa), EdgeReceiver(6, pin_factory=fa))
    port = Parent(here, 1)
    try:
        events: list[str] = []
        assert port.receive_R(events) is None and events == []
        there.send(0.8)
        wire = MockWire(there.tx.device.pin, pin)
        carried(pin, value_to_duty(0.8), int(0.5 / here.rx.period))
        assert port.receive_R(events) == pytest.approx(0.8, abs=0.01)
        assert events == ["plug parent 1"]
        wire.unplug()
        wait_for(lambda: port.receive_R(events) is None, what="the unplugged port")
        assert events == ["plug parent 1", "unplug parent 1"]
    finally:
        here.close()
        there.close()
