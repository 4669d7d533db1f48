"""One time format: the ticks and tooltips that read as the dashboard header's clock."""

from __future__ import annotations

import time

from vmcbraid.views.timefmt import clock_axis_label, clock_ticks, header_text, mark_text, seconds_text

WALL = 1_780_272_000.0  # 2026-06-01 00:00:00 UTC


def test_run_time_ticks_fall_on_whole_minutes_and_read_as_the_header():
    vals, texts = clock_ticks(3.2, 2998.9, 0.0)
    assert vals == [600.0, 1200.0, 1800.0, 2400.0]
    assert texts == ["10:00", "20:00", "30:00", "40:00"]
    assert header_text(1685.1) == "run time 28:05"
    assert seconds_text(1685.1, 0.0) == "1685.1 s since the run's start"
    assert clock_axis_label(0.0) == "run time (hover: seconds since the run's start)"


def test_a_short_span_gets_second_ticks_and_an_hour_long_one_hour_clocks():
    vals, texts = clock_ticks(0.0, 9.0, 0.0)
    assert vals == [0.0, 2.0, 4.0, 6.0, 8.0] and texts[-1] == "00:08"
    vals, texts = clock_ticks(0.0, 4 * 3600.0, 0.0)
    assert vals == [0.0, 3600.0, 7200.0, 10800.0, 14400.0]
    assert texts == ["00:00", "1:00:00", "2:00:00", "3:00:00", "4:00:00"]
    # about five ticks at most, whatever the span
    for span in (0.5, 7.0, 95.0, 1000.0, 5e4, 3e5, 2e6):
        v, t = clock_ticks(0.0, span, 0.0)
        assert 1 <= len(v) <= 6 and len(v) == len(t), (span, v)


def test_wall_time_ticks_count_seconds_from_the_first_record_and_show_the_local_clock():
    origin = WALL + 7.0  # the first record, 7 s past a minute
    vals, texts = clock_ticks(0.0, 240.0, origin)
    # whole minutes of the wall clock, as seconds since the first record
    assert vals == [53.0, 113.0, 173.0, 233.0]
    assert texts == [time.strftime("%H:%M:%S", time.localtime(origin + v)) for v in vals]
    assert mark_text(origin + 53.0).endswith(":01:00")
    assert (
        seconds_text(origin + 35.0, origin)
        == f"35.0 s since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(origin))}"
    )
