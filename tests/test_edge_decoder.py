"""The adaptive edge decoder on recorded edge histories: synthetic PWM edges (the periods and
jitter of the mock wire, laid out at once by ``pwm_edge_history``) replayed into the decoder
as the mock wire delivers them, every 5 ms. Virtual time: no thread, no clock, no sleeping.

Today's fixed 0.1 s window is the same decoder with ``max_window = window``; the figures of
both over time are in docs/performance.md (benchmarks/link.py)."""

from __future__ import annotations

import statistics

import pytest

from vmcbraid.hardware.links import EdgeDecoder, duty_to_value, value_to_duty
from vmcbraid.hardware.mock import IDEAL, JITTER_MODELS, pwm_edge_history, replay

STEPS = [(0.2, 0.7), (0.7, 0.1), (0.1, 0.55), (0.55, 0.9)]
"""The steps of benchmarks/link.py."""
T_STEP = 2.0
"""When the sent value steps: after 2 s of the value before (200 periods: a long window at rest)."""


FIRST = T_STEP - 0.005
"""The first period of the new value starts at the step (its rising edge jittered by a few µs),
the last one of the value before 10 ms earlier."""


def fixed() -> EdgeDecoder:
    """Today's decoder: every period of the last 0.1 s, whatever the signal does."""
    return EdgeDecoder(window=0.1, max_window=0.1)


def step_run(decoder, model, v0, v1, seed, after=1.5, t_step=T_STEP):
    """The readings ``(seconds since the step, value, estimate)`` from 1 s before the step of
    the sent value from ``v0`` to ``v1`` until ``after`` seconds after it."""
    edges = pwm_edge_history(
        [(0.0, value_to_duty(v0)), (t_step, value_to_duty(v1))],
        t_step + after + 0.05,
        jitter=JITTER_MODELS[model] if model != "ideal" else IDEAL,
        seed=seed,
    )
    return [
        (t - t_step, None if e is None else duty_to_value(e.duty), e)
        for t, e in replay(decoder, edges, t_step + after)
        if t >= t_step - 1.0
    ]


def settled(run, target, tol):
    """Seconds after the step from which every reading is within ``tol`` of ``target``."""
    out = [t for t, v, _ in run if t > 0 and (v is None or abs(v - target) > tol)]
    return max(out, default=0.0)


def test_steady_signal_reaches_the_precision_under_rough_jitter():
    errors = {"adaptive": [], "fixed": []}
    for seed, value in enumerate((0.1, 0.37, 0.8)):
        edges = pwm_edge_history([(0.0, value_to_duty(value))], 30.0, jitter=JITTER_MODELS["rough"], seed=seed)
        for name, decoder in (("adaptive", EdgeDecoder()), ("fixed", fixed())):
            run = replay(decoder, edges, 30.0)
            # from one long window (8 s) after the start on: at rest
            errors[name] += [duty_to_value(e.duty) - value for t, e in run if t >= 8.5]
    adaptive, today = errors["adaptive"], errors["fixed"]
    share = sum(abs(e) <= 0.0005 for e in adaptive) / len(adaptive)
    assert share >= 0.999, f"only {share:.2%} of the readings at rest within ±0.0005"
    assert max(map(abs, adaptive)) <= 0.002
    assert abs(statistics.fmean(adaptive)) <= 0.0001  # no bias
    # today's 0.1 s window is nowhere near: its noise floor is ±0.0025
    assert sum(abs(e) <= 0.0005 for e in today) / len(today) < 0.5
    assert max(map(abs, today)) > 0.002


def test_a_step_is_followed_to_0002_within_a_quarter_second_under_rough_jitter():
    times, today = [], []
    for seed in range(10):
        for v0, v1 in STEPS:
            times.append(settled(step_run(EdgeDecoder(), "rough", v0, v1, seed), v1, 0.002))
            today.append(settled(step_run(fixed(), "rough", v0, v1, seed), v1, 0.002))
    within = sum(t <= 0.25 for t in times) / len(times)
    # the mean of n periods after the step has a standard error of 0.0035/√n (value units):
    # ±0.002 is 2.8 of them at 0.25 s, so a step in about a hundred comes in later
    assert within >= 0.95, sorted(times)
    assert max(times) <= 0.6
    assert statistics.median(times) <= 0.1
    assert sum(t <= 0.25 for t in today) / len(today) <= 0.1  # today: 1.1-1.5 s, or never


@pytest.mark.parametrize("model", ["typical", "rough", "ideal"])
def test_a_step_is_never_smeared_longer_than_the_fixed_window(model):
    # from the fixed window (0.1 s) after the step on, no reading averages a period of the
    # value before: for every step that the window's own noise cannot hide
    for seed in range(6):
        for v0, v1 in [*STEPS, (0.5, 0.52), (0.5, 0.48), (0.3, 0.33)]:
            run = step_run(EdgeDecoder(), model, v0, v1, seed, after=0.6)
            late = [(round(t, 3), round(e.since - T_STEP, 3)) for t, _, e in run if t >= 0.1 and e.since < FIRST]
            assert late == [], (seed, v0, v1, late[:3])


def test_a_step_too_small_to_tell_from_noise_stays_within_its_bound_of_the_fixed_window():
    # rough jitter: a step of 0.003 is less than 5 standard errors of the 0.1 s window's mean
    # (5 × 0.0035/√10 = 0.0056); the adaptive window follows it slowly, but never strays
    # further than 5 standard errors of today's reading (σ/√n of its n periods) from it
    for seed in range(4):
        for v0, v1 in [(0.5, 0.503), (0.5, 0.497)]:
            adaptive = step_run(EdgeDecoder(), "rough", v0, v1, seed)
            today = step_run(fixed(), "rough", v0, v1, seed)
            for (t, a, ea), (_, b, eb) in zip(adaptive, today, strict=True):
                if t >= 0.0:
                    assert abs(a - b) <= 5 * ea.sigma / (0.8 * eb.periods**0.5), (seed, v1, t)
            assert abs(adaptive[-1][1] - v1) <= 0.001  # 1.5 s after: the new value, precisely


def test_the_typical_model_is_no_worse_than_today():
    for seed in range(10):
        for v0, v1 in STEPS:
            adaptive = settled(step_run(EdgeDecoder(), "typical", v0, v1, seed), v1, 0.002)
            today = settled(step_run(fixed(), "typical", v0, v1, seed), v1, 0.002)
            # today's real-time figure is 0.07-0.08 s; the same edges here: never later than it
            assert adaptive <= max(today, 0.08), (seed, v0, v1, adaptive, today)


def test_a_silence_starts_a_new_window():
    # the neighbour unplugged for a second, then plugged in sending another value: the periods
    # after the silence are averaged alone, from the first on
    edges = pwm_edge_history([(0.0, value_to_duty(0.3))], 9.0, jitter=JITTER_MODELS["typical"], seed=1)
    later = pwm_edge_history([(10.0, value_to_duty(0.302))], 10.5, jitter=JITTER_MODELS["typical"], seed=2)
    decoder = EdgeDecoder()
    run = replay(decoder, edges + later, 10.5)
    e = run[-1][1]
    assert e.since >= 10.0 and duty_to_value(e.duty) == pytest.approx(0.302, abs=0.0005)


def test_no_jitter_follows_steps_exactly_and_rejects_nothing():
    # an ideal line: σ is the tick resolution's floor, any real step is one
    run = step_run(EdgeDecoder(), "ideal", 0.4, 0.401, 0, after=0.3)
    assert [v for t, v, _ in run if t >= 0.06] == pytest.approx(
        [0.401] * len([1 for t, *_ in run if t >= 0.06]), abs=1e-9
    )
    assert all(v == pytest.approx(0.4, abs=1e-9) for t, v, _ in run if t < 0)


def test_the_wiring_file_sets_the_windows_of_every_edge_receiver():
    from vmcbraid.hardware.links import EdgeReceiver
    from vmcbraid.hardware.mock import open_mock_board
    from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring
    from vmcbraid.model.errors import ConfigError

    text = default_wiring_text()
    assert "max_window = 8.0" in text and "change_z = 5.0" in text
    wiring = parse_wiring(
        text.replace("max_window = 8.0", "max_window = 2.5").replace("change_z = 5.0", "change_z = 4")
    )
    mb = open_mock_board(wiring)
    try:
        receivers = [link.rx for link in (*mb.board.parent_links, *mb.board.leaf_links)]
        assert receivers and all(isinstance(rx, EdgeReceiver) for rx in receivers)
        assert {(rx.decoder.max_window, rx.decoder.change_z) for rx in receivers} == {(2.5, 4.0)}
    finally:
        mb.close()
    with pytest.raises(ConfigError) as err:
        parse_wiring(text.replace("max_window = 8.0", "max_window = 0.05"), "w.toml")
    assert err.value.key == "decoder.edge.max_window"
    assert "0.05 s is shorter than window (0.1 s)" in str(err.value) and str(err.value).startswith("w.toml:")
