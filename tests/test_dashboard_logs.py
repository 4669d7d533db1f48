"""Reading and writing module / station CSVs and recordings; the recorded station replay."""

from __future__ import annotations

import csv

import pytest

from conftest import ROOT
from helpers.sample import run_sample
from vmcbraid.clock import VirtualClock
from vmcbraid.model.errors import ConfigError
from vmcbraid.telemetry.schema import RECORD_COLUMNS, STATION_CSV_COLUMNS
from vmcbraid.views.logs import (
    load_log,
    write_module_csv,
    write_recording,
    write_station_csv,
)
from vmcbraid.views.replay import RecordedStation

EXAMPLES = ROOT / "examples" / "logs"


@pytest.fixture(scope="module")
def run():
    return run_sample()


def test_station_csv_round_trip(run, tmp_path):
    p = tmp_path / "station.csv"
    write_station_csv(p, run.entries)
    with open(p, newline="") as f:
        assert next(csv.reader(f)) == STATION_CSV_COLUMNS
    log = load_log(p)
    assert log.kind == "station"
    assert [e.record for e in log.entries] == [e.record for e in run.entries]
    assert [e.parents for e in log.entries] == [e.parents for e in run.entries]
    assert [e.status for e in log.entries] == [e.status for e in run.entries]
    assert log.entries[0].line == 2


def test_module_csv_with_extra_columns(run, tmp_path):
    p = tmp_path / "RPN1.csv"
    write_module_csv(p, run.records["RPN1"])
    lines = p.read_text().splitlines()
    assert lines[0].split(",") == RECORD_COLUMNS
    # a node may log more columns after the shared ones
    p.write_text("\n".join([lines[0] + ",wait_s,cpu_temp"] + [ln + ",1.5,48.2" for ln in lines[1:]]) + "\n")
    log = load_log(p)
    assert log.kind == "module" and [e.record for e in log.entries] == run.records["RPN1"]


def test_recording_round_trip(run, tmp_path):
    p = tmp_path / "run.jsonl"
    write_recording(p, run.entries)
    log = load_log(p)
    assert log.kind == "recording"
    assert [(e.station_time, e.record, e.parents, e.status) for e in log.entries] == [
        (e.station_time, e.record, e.parents, e.status) for e in run.entries
    ]


def test_shipped_logs_are_the_sample_run(run, tmp_path):
    """The example logs come from the model (scripts/make-example-logs), not from a hand."""
    write_station_csv(tmp_path / "s.csv", run.entries)
    write_module_csv(tmp_path / "m.csv", run.records["RPN1"])
    assert (EXAMPLES / "growth-station.csv").read_text() == (tmp_path / "s.csv").read_text()
    assert (EXAMPLES / "growth-RPN1.csv").read_text() == (tmp_path / "m.csv").read_text()


def _set_cell(line: str, column: str, value: str) -> str:
    cells = line.split(",")
    cells[RECORD_COLUMNS.index(column)] = value
    return ",".join(cells)


@pytest.mark.parametrize(
    "mutate, line, words",
    [
        (lambda ls: ls[:5] + [ls[5][: len(ls[5]) // 3]], 6, "truncated"),
        (lambda ls: ls[:3] + [_set_cell(ls[3], "R", "abc")] + ls[4:], 4, "column 'R': expected a number, found 'abc'"),
        (lambda ls: ["name,age,city", "ann,33,york"], 1, "not a vmcbraid module or station CSV"),
        (lambda ls: [], 1, "empty file"),
        (lambda ls: ls[:1], 2, "no rows"),
    ],
    ids=["truncated", "bad-number", "foreign", "empty", "header-only"],
)
def test_bad_csv_names_file_and_line(run, tmp_path, mutate, line, words):
    p = tmp_path / "RPN1.csv"
    write_module_csv(p, run.records["RPN1"][:10])
    p.write_text("\n".join(mutate(p.read_text().splitlines())))
    with pytest.raises(ConfigError) as exc:
        load_log(p)
    assert exc.value.source == str(p) and exc.value.line == line
    assert words in str(exc.value) and str(exc.value).startswith(f"{p}:{line}: ")


def test_bad_recording_names_line(run, tmp_path):
    p = tmp_path / "run.jsonl"
    write_recording(p, run.entries[:5])
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:4] + [lines[4][:50]]))
    with pytest.raises(ConfigError, match="truncated") as exc:
        load_log(p)
    assert exc.value.line == 5
    p.write_text('{"format": "something.else", "version": 1}\n')
    with pytest.raises(ConfigError, match=r"vmcbraid\.recording") as exc:
        load_log(p)
    assert exc.value.line == 1


def test_replay_snapshot_and_history(run):
    st = RecordedStation(run.entries)
    sc = run.script
    t = sc.start + 50 * sc.period + 1.5
    st.seek(t)
    snap = st.snapshot()
    assert snap.time == t
    assert sorted(snap.records) == ["RPN1", "RPN2", "RPN3", "RPN4"]  # RPN5 is braided on at iteration 85
    for m, rec in snap.records.items():
        latest = max(
            (e for e in run.entries if e.record.module == m and e.station_time <= t), key=lambda e: e.station_time
        )
        assert rec == latest.record and snap.parents[m] == latest.parents
    hist = st.history("RPN2")
    assert [r.iteration for r in hist] == list(range(0, snap.records["RPN2"].iteration + 1))
    assert st.history("RPN2", limit=5) == hist[-5:]
    assert st.history("RPN5") == []


def test_replay_plays_on_its_clock_and_holds_at_the_end(run):
    now = VirtualClock(100.0)
    st = RecordedStation(run.entries, speed=10.0, clock=now)
    assert st.now() == st.start_time
    n0 = len(st.snapshot().records)
    now.sleep(20.0)  # 200 recorded seconds
    assert st.now() == pytest.approx(st.start_time + 200.0)
    assert len(st.snapshot().records) > n0
    now.sleep(1000.0)
    assert st.now() == st.end_time
    looping = RecordedStation(run.entries, speed=10.0, loop=True, clock=now)
    now.sleep((looping.end_time - looping.start_time) / 10.0 + 3.0)
    assert looping.start_time <= looping.now() < looping.start_time + 31.0


def test_replay_of_module_csv_counts_gaps_and_restarts(run, tmp_path):
    recs = list(run.records["RPN1"][:30])
    del recs[10:13]  # three iterations lost
    import dataclasses

    recs[20:] = [dataclasses.replace(r, boot_id="newboot", iteration=r.iteration + 1) for r in recs[20:]]
    p = tmp_path / "RPN1.csv"
    write_module_csv(p, recs)
    st = RecordedStation.from_file(p)
    st.seek(st.end_time)
    status = st.snapshot().status["RPN1"]
    assert (status.gaps, status.restarts, status.stale) == (3, 1, False)
    assert st.snapshot().parents == {}  # a module CSV does not know the connectivity
    st.seek(st.end_time + 100.0)
    assert st.snapshot().status["RPN1"].stale  # nothing for 100 s: stale
