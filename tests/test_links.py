"""PWM links over gpiozero's MockFactory: time-based waveforms from the transmitter pin,
both decoders, plug and unplug."""

from __future__ import annotations

import itertools
import time

import pytest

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
    rig.tx.send(0.5)
    assert pin.state == pytest.approx(0.6)
    rig.tx.send(2.0)
    assert pin.state == pytest.approx(1.0)


def test_wire_level_follows_duty_in_time(rig):
    import random

    rig.receiver("edge", 27)
    wire = rig.plug(27, jitter=IDEAL)
    rig.tx.send(0.5)  # duty 0.6
    pin = rig.fb.pin(27)
    time.sleep(0.15)
    # the waveform as a function of time: exactly 60 % high, rising every 10 ms
    t_end = time.monotonic() - 0.01
    grid = [t_end - 0.1 + k * 1e-4 for k in range(1000)]
    levels = [wire.level_at(t) for t in grid]
    assert sum(levels) / len(levels) == pytest.approx(0.6, abs=0.01)
    rises = sum(1 for a, b in itertools.pairwise(levels) if b and not a)
    assert rises in (9, 10, 11)
    # and the pin reads it at the moment it is read (sampled at random moments)
    rnd = random.Random(5)
    highs = []
    for _ in range(300):
        highs.append(bool(pin.state))
        time.sleep(rnd.uniform(0, 0.002))
    assert sum(highs) / len(highs) == pytest.approx(0.6, abs=0.12)


def wait_value(rx, target, tol, timeout):
    end = time.monotonic() + timeout
    v = rx.receive()
    while time.monotonic() < end:
        v = rx.receive()
        if v is not None and abs(v - target) <= tol:
            return v
        time.sleep(0.01)
    return v


@pytest.mark.parametrize("value", [0.0, 0.25, 0.5, 0.9, 1.0])
def test_edge_decoder_round_trip(rig, value):
    rx = rig.receiver("edge", 27)
    rig.plug(27)
    rig.tx.send(value)
    time.sleep(0.25)
    got = [rx.receive() for _ in range(3)]
    for g in got:
        assert g is not None
        assert g == pytest.approx(value, abs=0.01)


def test_edge_decoder_rejects_late_edges(rig):
    heavy = JitterModel(edge_sd=20e-6, late_probability=0.1, late_max=3e-3)
    rx = rig.receiver("edge", 27)
    plain = rig.receiver("edge", 22, period_tolerance=1.0, min_spread=1.0)  # no rejection
    rig.plug(27, jitter=heavy, seed=3)
    rig.plug(22, jitter=heavy, seed=3)  # the same edges
    rig.tx.send(0.4)
    time.sleep(0.3)
    errors, plain_errors = [], []
    for _ in range(10):
        errors.append(abs(rx.receive() - 0.4))
        plain_errors.append(abs(plain.receive() - 0.4))
        time.sleep(0.03)
    assert max(errors) < 0.01
    assert sum(plain_errors) > 2 * sum(errors)


def test_paper_decoder_round_trip(rig):
    # samples spread out (sample_wait) so the queue spans many PWM periods at random phases;
    # the precision of the paper's 5000-sample setting is measured in benchmarks/link.py
    rx = rig.receiver("paper", 22, queue_len=2000, sample_wait=0.0002)
    rig.plug(22)
    q = rx.device._queue
    for value in (0.1, 0.7):
        rig.tx.send(value)
        time.sleep(0.02)
        q.queue.clear()
        end = time.monotonic() + 30
        while len(q.queue) < q.queue.maxlen and time.monotonic() < end:
            time.sleep(0.02)
        assert rx.receive() == pytest.approx(value, abs=0.05)


@pytest.mark.parametrize("kind", ["edge", "paper"])
def test_plug_and_unplug_are_detected(rig, kind):
    pin = 27 if kind == "edge" else 22
    kw = {} if kind == "edge" else {"queue_len": 500, "sample_wait": 0.0002}
    rx = rig.receiver(kind, pin, **kw)
    rig.tx.send(0.0)  # the lowest value still shows a connection
    time.sleep(0.1)
    assert rx.receive() is None
    wire = rig.plug(pin)
    assert wait_value(rx, 0.0, 0.05, 10) == pytest.approx(0.0, abs=0.05)
    wire.unplug()
    rig.wires.remove(wire)
    end = time.monotonic() + 10
    while rx.receive() is not None and time.monotonic() < end:
        time.sleep(0.01)
    assert rx.receive() is None


def test_port_logs_plug_and_unplug_events():
    fa, fb = BraidMockFactory(), BraidMockFactory()
    fb.pin(27, pin_class=WirePin)
    fa.pin(6, pin_class=WirePin)
    here = PwmLink(PwmTransmitter(17, pin_factory=fb), EdgeReceiver(27, pin_factory=fb))
    there = PwmLink(PwmTransmitter(5, pin_factory=fa), EdgeReceiver(6, pin_factory=fa))
    port = Parent(here, 1)
    try:
        events: list[str] = []
        assert port.receive_R(events) is None and events == []
        wire = MockWire(there.tx.device.pin, fb.pin(27))
        there.send(0.8)
        time.sleep(0.25)
        assert port.receive_R(events) == pytest.approx(0.8, abs=0.01)
        assert events == ["plug parent 1"]
        wire.unplug()
        time.sleep(0.1)
        assert port.receive_R(events) is None
        assert events == ["plug parent 1", "unplug parent 1"]
    finally:
        here.close()
        there.close()
