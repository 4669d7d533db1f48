"""Light (MCP3008 over mock SPI), tilt (LIS3DH at register level), LED."""

from __future__ import annotations

import gc
import threading

import pytest
from gpiozero import MCP3008
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import wait_for
from vmcbraid.hardware.interfaces import SensorError
from vmcbraid.hardware.led import BlinkLed, blink_rate
from vmcbraid.hardware.light import Mcp3008Light
from vmcbraid.hardware.mock import (
    BraidMockFactory,
    FakeI2CBus,
    FakeLIS3DH,
    FakeMCP3008,
    MockEnvironment,
    accel_for_tilt,
)
from vmcbraid.hardware.tilt import Lis3dhTilt, tilt_from_accel

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def spi():
    from gpiozero import Device

    f = BraidMockFactory()
    # gpiozero's software SPI bus asks for the default pin factory even when given its own
    # (it claims no pin there): a mock one, as on a node run with --mock
    old = Device.pin_factory
    Device.pin_factory = BraidMockFactory()
    levels = [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0, 0.333]
    adc = FakeMCP3008(levels, pin_factory=f)
    yield f, adc, levels
    adc.close()
    Device.pin_factory = old


def test_fake_mcp3008_answers_gpiozero_on_every_channel(spi):
    f, adc, levels = spi
    for ch, level in enumerate(levels):
        dev = MCP3008(channel=ch, pin_factory=f)
        try:
            assert dev.raw_value == round(level * 1023)
            assert dev.value == pytest.approx(level, abs=1 / 1023)
        finally:
            dev.close()
    assert adc.conversions >= len(levels)


def test_a_closed_adc_taken_later_by_the_garbage_collector_leaves_its_successor_alone(spi):
    """A closed light sensor is collected at some later moment; by then another one may share
    the same bus (same factory, same pins). Collecting the first must not unregister the
    second: the next sensor on the bus would build a second bus ("GPIO11 is already in use")."""
    f, adc, _ = spi
    adc.channels = [0.25] * 8
    gc.collect()
    gc.disable()  # the collector runs when the test says so
    try:
        first = Mcp3008Light(1, [0, 1, 2, 3], dark=[0.0] * 4, bright=[1.0] * 4, samples=1, pin_factory=f)
        first.close()
        second = Mcp3008Light(1, [0, 1, 2, 3], dark=[0.0] * 4, bright=[1.0] * 4, samples=1, pin_factory=f)
        gc.collect()  # takes the first one's closed bus
        third = Mcp3008Light(2, [4, 5, 6, 7], dark=[0.0] * 4, bright=[1.0] * 4, samples=1, pin_factory=f)
    finally:
        gc.enable()
    try:
        assert second.read_raw() == third.read_raw() == pytest.approx((0.25,) * 4, abs=1 / 1023)
    finally:
        second.close()
        third.close()


def test_light_is_calibrated_mean(spi):
    f, adc, _ = spi
    adc.channels = [0.2, 0.6, 0.4, 0.4, 0, 0, 0, 0]
    light = Mcp3008Light(
        1, [0, 1, 2, 3], dark=[0.2, 0.2, 0.2, 0.2], bright=[0.6, 0.6, 0.6, 0.6], samples=1, pin_factory=f
    )
    try:
        r = light.read()
        assert r.raw == pytest.approx((0.2, 0.6, 0.4, 0.4), abs=1e-3)
        assert r.calibrated == pytest.approx((0.0, 1.0, 0.5, 0.5), abs=5e-3)
        assert r.light == pytest.approx(0.5, abs=5e-3)
        # slightly outside the calibration: clamped
        adc.channels = [0.19, 0.65, 0.4, 0.4, 0, 0, 0, 0]
        assert light.read().calibrated[:2] == pytest.approx((0.0, 1.0))
        # far outside: a fault naming the sensor and channel
        adc.channels = [0.2, 0.2, 1.0, 0.4, 0, 0, 0, 0]
        with pytest.raises(SensorError, match=r"leaf 1 sensor 3 \(channel 2\).*out of range"):
            light.read()
    finally:
        light.close()


@pytest.mark.parametrize("theta, phi", [(0, 1.0), (30, 1 - 30 / 180), (90, 0.5), (135, 0.25), (180, 0.0)])
@pytest.mark.parametrize("range_g", [2, 8])
def test_lis3dh_tilt(theta, phi, range_g):
    axis = (0.0, 1.0, 0.0)
    dev = FakeLIS3DH(lambda: accel_for_tilt(theta, axis))
    bus = FakeI2CBus(1, {0x19: dev})
    t = Lis3dhTilt(2, bus, 1, 0x19, axis=axis, samples=3, range_g=range_g, rate_hz=50)
    r = t.read()
    assert r.tilt == pytest.approx(phi, abs=0.01)
    assert sum(c * c for c in r.accel) == pytest.approx(1.0, abs=0.03)
    # configured: 50 Hz, XYZ on; BDU, range, high resolution
    fs = {2: 0, 8: 2}[range_g]
    assert (0x20, 0x47) in dev.writes
    assert (0x23, 0x80 | fs << 4 | 0x08) in dev.writes


def test_lis3dh_absent_or_wrong_chip_is_a_clear_error():
    bus = FakeI2CBus(1, {})
    with pytest.raises(SensorError, match=r"I2C bus 1 address 0x18: leaf 1: no LIS3DH answered"):
        Lis3dhTilt(1, bus, 1, 0x18)
    other = FakeLIS3DH(lambda: (0, 0, 1), who_am_i=0x32)
    bus.devices[0x18] = other
    with pytest.raises(SensorError, match=r"WHO_AM_I = 0x32, expected 0x33"):
        Lis3dhTilt(1, bus, 1, 0x18)


def test_lis3dh_missing_at_start_comes_back():
    bus = FakeI2CBus(1, {})
    t = Lis3dhTilt(1, bus, 1, 0x18, strict=False)
    assert "no LIS3DH answered" in t.problem
    with pytest.raises(SensorError):
        t.read()
    bus.devices[0x18] = FakeLIS3DH(lambda: accel_for_tilt(90))
    assert t.read().tilt == pytest.approx(0.5, abs=0.01)
    del bus.devices[0x18]
    with pytest.raises(SensorError, match="no LIS3DH answered"):
        t.read()


def test_lis3dh_reading_out_of_range():
    g = [0.0, 0.0, 1.0]
    bus = FakeI2CBus(1, {0x18: FakeLIS3DH(lambda: g)})
    t = Lis3dhTilt(1, bus, 1, 0x18, range_g=4)
    assert t.read().tilt == pytest.approx(1.0)
    g[2] = 2.5  # shaken, or a broken sensor
    with pytest.raises(SensorError, match=r"2\.50 g is out of range"):
        t.read()


def test_tilt_from_accel():
    assert tilt_from_accel((0, 0, 1), (0, 0, 1)) == pytest.approx(1.0)
    assert tilt_from_accel((1, 0, 0), (0, 0, 1)) == pytest.approx(0.5)
    assert tilt_from_accel((0, 0, -2), (0, 0, 1)) == pytest.approx(0.0)


def test_blink_rate_rises_with_resource():
    rates = [blink_rate(r) for r in (0.0, 0.01, 0.0625, 0.25, 0.5, 1.0)]
    assert rates == sorted(rates) and len(set(rates)) == len(rates)
    assert rates[0] == pytest.approx(0.5) and rates[-1] == pytest.approx(10.0)
    assert blink_rate(None) == 0.0 and blink_rate(3.0) == pytest.approx(10.0)


def test_led_blinks_at_rate():
    f = BraidMockFactory()
    before = set(threading.enumerate())
    led = BlinkLed(12, pin_factory=f)
    try:
        pin = f.pin(12)
        pin.clear_states()
        led.show_resource(1.0)  # 10 Hz: a change every 50 ms
        assert led.rate == pytest.approx(blink_rate(1.0))
        wait_for(lambda: len(pin.states) > 8, what="the LED's pin changing")
        # on and off in turn, each for at least its half period (how much longer depends on how
        # busy the machine is: no upper bound here; the rate is tested in the test above)
        changes = list(pin.states)[1:]
        assert [s.state for s in changes] == [1, 0] * (len(changes) // 2) + [1] * (len(changes) % 2)
        assert all(s.timestamp >= 0.05 - 1e-3 for s in changes[1:])
        led.show_resource(None)
        assert led.rate == 0.0
        # off, and the blinking thread stopped (gpiozero joins it): nothing is left to change the pin
        assert not pin.state and list(pin.states)[-1].state == 0
        assert set(threading.enumerate()) <= before
    finally:
        led.close()


def test_mock_environment_feeds_board(wiring, mock_boards):
    env = MockEnvironment(light=[[0.5] * 4, [0.25] * 4], theta=[0.0, 90.0])
    mb = mock_boards(wiring, environment=env)
    assert mb.board.light[0].read().light == pytest.approx(0.5, abs=2e-3)
    assert mb.board.light[1].read().light == pytest.approx(0.25, abs=2e-3)
    assert mb.board.tilt[0].read().tilt == pytest.approx(1.0, abs=0.01)
    assert mb.board.tilt[1].read().tilt == pytest.approx(0.5, abs=0.01)
    env.light[1] = [0.75] * 4
    assert mb.board.light[1].read().light == pytest.approx(0.75, abs=2e-3)


unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    theta=st.floats(min_value=0.0, max_value=180.0),
    axis=st.tuples(unit, unit, unit).filter(lambda a: sum(c * c for c in a) > 0.01),
)
def test_tilt_round_trips_through_the_register_level_fake(theta, axis):
    """For any arm axis and tilt, the LIS3DH fake and the driver give back φ = 1 − θ/180°."""
    bus = FakeI2CBus(1, {0x18: FakeLIS3DH(lambda: accel_for_tilt(theta, axis))})
    phi = Lis3dhTilt(1, bus, 1, 0x18, axis=axis, samples=1).read().tilt
    assert 0.0 <= phi <= 1.0
    assert phi == pytest.approx(1 - theta / 180, abs=0.01)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)  # the fake is reconfigured per example
@given(levels=st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=4, max_size=4))
def test_light_through_the_spi_fake_is_calibrated_mean(spi, levels):
    """Any ADC levels within the calibration margin come back as the mean of clamped
    (raw − dark)/(bright − dark), raw quantised to 10 bits."""
    f, adc, _ = spi
    dark, bright = [0.05, 0.1, 0.0, 0.2], [0.95, 0.9, 1.0, 0.8]
    adc.channels = list(levels) + [0.0] * 4
    light = Mcp3008Light(1, [0, 1, 2, 3], dark, bright, samples=1, pin_factory=f)
    try:
        cal = [(round(x * 1023) / 1023 - d) / (b - d) for x, d, b in zip(levels, dark, bright)]
        if all(-0.25 <= c <= 1.25 for c in cal):
            r = light.read()
            assert r.light == pytest.approx(sum(min(max(c, 0.0), 1.0) for c in cal) / 4, abs=1e-9)
            assert 0.0 <= r.light <= 1.0
        else:
            with pytest.raises(SensorError, match="out of range"):
                light.read()
    finally:
        light.close()
