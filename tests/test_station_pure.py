"""Station logic without sockets: health, connectivity file, inference, advice, CSV."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import EXAMPLES
from telemetry_records import make_record
from vmcbraid.files import load_structure
from vmcbraid.model import ConfigError, Genome
from vmcbraid.model.solver import CompiledStructure, solve_arrays
from vmcbraid.station.advice import rank_from_records
from vmcbraid.station.connectivity import ConnectivityWatcher, parse_connectivity
from vmcbraid.station.inference import compare_connectivity, infer_links, inferred_parents
from vmcbraid.telemetry.codec import heartbeat_envelope, iteration_envelope
from vmcbraid.telemetry.health import ModuleHealth
from vmcbraid.telemetry.schema import (
    RECORD_COLUMNS,
    STATION_CSV_COLUMNS,
    STATION_EXTRA_COLUMNS,
    IterationRecord,
    row_to_record,
    station_row,
)
from vmcbraid.telemetry.stationcsv import StationCsv, read_latest

EXAMPLE = EXAMPLES / "paper-five-modules.toml"

# --- health --------------------------------------------------------------------------------


def test_gaps_restarts_and_stale() -> None:
    h = ModuleHealth.new("RPN1", 0.0)
    lines = h.observe(iteration_envelope(make_record(boot_id="A", iteration=0), 0, 0.0), 1.0)
    assert "first message" in lines[0]
    h.observe(heartbeat_envelope("RPN1", "A", 0, 1.0, 1, 1.0), 1.1)
    lines = h.observe(iteration_envelope(make_record(boot_id="A", iteration=5), 6, 0.0), 1.2)
    assert h.status.gaps == 4 and "gap of 4 messages" in lines[0]
    assert h.check_stale(3.0, stale_after=5.0) is None
    assert "stale" in (h.check_stale(7.0, stale_after=5.0) or "")
    assert h.status.stale
    lines = h.observe(iteration_envelope(make_record(boot_id="B", iteration=6), 0, 0.0), 8.0)
    assert not h.status.stale and h.status.restarts == 1 and h.status.boot_id == "B"
    assert any("back after" in x for x in lines) and any("restarted" in x for x in lines)
    assert h.status.gaps == 4  # a new boot starting at seq 0 adds no gap
    lines = h.observe(iteration_envelope(make_record(boot_id="B", iteration=7), 0, 0.0), 8.5)
    assert h.out_of_order == 1 and "same module id" in lines[0]


def test_health_state_round_trip_reports_gap_after_station_restart() -> None:
    h = ModuleHealth.new("RPN3", 0.0)
    h.observe(iteration_envelope(make_record("RPN3", "A", 10), 10, 0.0), 1.0)
    back = ModuleHealth.from_state("RPN3", h.to_state())
    assert back.resumed and back.seq == 10 and back.status.boot_id == "A"
    lines = back.observe(iteration_envelope(make_record("RPN3", "A", 50), 50, 0.0), 9.0)
    assert back.status.gaps == 39
    assert any("while the station was down" in x for x in lines)


def test_records_without_message_numbers_are_numbered_by_iteration_within_a_boot() -> None:
    """The twin's station log and a replayed module CSV have no seq: within a boot an iteration
    is the message number, so a missing one is a gap; a node resuming from its state file (a
    new boot, an earlier iteration) is a restart and nothing missed."""
    h = ModuleHealth.new("RPN1", 0.0)
    for it, t in ((40, 1.0), (41, 2.0), (44, 3.0)):
        h.observe_record(make_record(boot_id="A", iteration=it), t)
    assert h.status.gaps == 2 and h.seq == 4 and h.messages == 3
    lines = h.observe_record(make_record(boot_id="B", iteration=42), 4.0)  # resumed 2 back
    assert h.status.restarts == 1 and h.status.gaps == 2 and h.seq == 0
    assert not any("missed" in x for x in lines)
    h.observe_record(make_record(boot_id="B", iteration=45), 5.0)
    assert h.status.gaps == 4 and h.status.last_seen == 5.0


def test_the_twin_station_log_writes_the_station_health(tmp_path: Path) -> None:
    """One rule: the twin's station CSV has the gaps, restarts, stale and retired rows that
    ModuleHealth gives, and the station's columns and cells."""
    from vmcbraid.twin.stationlog import TwinStationLog

    path = tmp_path / "station.csv"
    path.write_text("left over from an earlier run\n")
    log = TwinStationLog(
        path,
        parents=lambda: {"RPN2": ["RPN1-1"]},
        present=lambda: {"RPN1", "RPN2"},
        stale_after=2.0,
        stale_rows_for=3.0,
    )
    for t, it in ((0.5, 0), (1.5, 1), (2.5, 4)):  # RPN1: iterations 2 and 3 never arrive
        log.record(make_record("RPN1", boot_id="A", iteration=it, time=t))
    log.record(make_record("RPN2", boot_id="C", iteration=0, time=2.6))
    log.record(make_record("RPN1", boot_id="B", iteration=3, time=3.5))  # a restart
    log.close(12.0)  # RPN2 sends nothing after 2.6: stale after 4.6, no rows after 7.6
    df = pd.read_csv(path, dtype={"parents": str}, keep_default_na=False)
    assert list(df.columns) == STATION_CSV_COLUMNS
    rpn1 = df[df.module == "RPN1"].set_index("station_time")
    assert rpn1.loc[3.0, "gaps"] == 2 and rpn1.loc[3.0, "restarts"] == 0
    assert rpn1.loc[4.0, "restarts"] == 1 and rpn1.loc[4.0, "gaps"] == 2 and rpn1.loc[4.0, "messages"] == 4
    assert (rpn1["seq"] == "").all()  # the twin has no message numbers
    rpn2 = df[df.module == "RPN2"].set_index("station_time")
    assert rpn2.loc[3.0, "parents"] == "RPN1-1" and rpn2.loc[3.0, "stale"] == 0
    assert rpn2.loc[5.0, "stale"] == 1 and rpn2.index.max() == 7.0  # retired as at a station
    assert rpn1.loc[6.0, "stale"] == 1 and rpn1.index.max() == 8.0  # silent since 3.5 s: retired after 8.5 s


# --- connectivity file -----------------------------------------------------------------------

GOOD = """format = "vmcbraid.connectivity"
version = 1

[[module]]
id = "RPN1"

[[module]]
id = "RPN2"
parent = ["RPN1-1"]

[[module]]
id = "RPN3"
parent = ["RPN2-1"]
"""


def test_connectivity_parses() -> None:
    c = parse_connectivity(GOOD, "c.toml")
    assert c.parents() == {"RPN1": [], "RPN2": ["RPN1-1"], "RPN3": ["RPN2-1"]}


@pytest.mark.parametrize(
    ("edit", "line", "words"),
    [
        (GOOD.replace('parent = ["RPN2-1"]', 'parent = ["RPN1-1"]'), 13, "used twice"),
        (GOOD.replace('parent = ["RPN2-1"]', 'parent = ["RPN9-1"]'), 13, "unknown module 'RPN9'"),
        (GOOD.replace('id = "RPN1"', 'id = "RPN1"\nparent = ["RPN3-1"]'), 14, "cycle"),
        (GOOD + '\n[[module]]\nid = "RPN4"\nparent = ["RPN1-2", "RPN2-2", "RPN3-1", "RPN3-2"]\n', 17, "fourth parent"),
        (GOOD.replace('id = "RPN3"', 'id = "RPN3"\nlight = [0.1, 0.2]'), 13, "unknown key 'light'"),
        (GOOD.replace("version = 1", "version = 7"), None, "unsupported version 7"),
        (GOOD.replace('"vmcbraid.connectivity"', '"vmcbraid.structure"'), None, "not a connectivity file"),
        (GOOD.replace('parent = ["RPN1-1"]', 'parent = ["RPN1-1]'), 9, "not valid TOML"),
    ],
)
def test_connectivity_errors_name_the_line(edit: str, line: int | None, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_connectivity(edit, "c.toml")
    assert words in str(info.value)
    assert info.value.source == "c.toml"
    if line is not None:
        assert info.value.line == line, str(info.value)


def test_watcher_rereads_and_keeps_last_good(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "c.toml"
    path.write_text(GOOD)
    w = ConnectivityWatcher(path)
    assert w.check() and w.current is not None
    assert not w.check()  # unchanged
    bad = GOOD.replace('parent = ["RPN2-1"]', 'parent = ["RPN1-1"]')
    path.write_text(bad)
    os.utime(path, ns=(1, 1))
    with caplog.at_level(logging.ERROR, logger="vmcbraid.station"):
        assert not w.check()
    assert "keeping the last good connectivity" in caplog.text and "c.toml:13" in caplog.text
    assert w.current.parents()["RPN3"] == ["RPN2-1"]
    assert w.error is not None
    path.write_text(GOOD.replace('parent = ["RPN2-1"]', 'parent = ["RPN2-2"]'))
    os.utime(path, ns=(2, 2))
    assert w.check() and w.error is None and w.current.parents()["RPN3"] == ["RPN2-2"]
    path.unlink()
    assert not w.check() and w.current.parents()["RPN3"] == ["RPN2-2"]


# --- inference -------------------------------------------------------------------------------


def records_of_structure(
    path: Path, t0: float = 1000.0, n: int = 5, noise: float = 0.0, seed: int = 0
) -> dict[str, list[IterationRecord]]:
    """Per module, ``n`` records of a solved structure's steady state, as the modules would send."""
    st, constants = load_structure(path)
    cs = CompiledStructure.from_structure(st)
    a = solve_arrays(cs, Genome.PAPER, constants)
    rng = np.random.default_rng(seed)
    out: dict[str, list[IterationRecord]] = {}
    for idx, m in enumerate(cs.ids):
        recs = []
        for k in range(n):
            R_in: list[float | None] = [None, None, None]
            S_out: list[float | None] = [None, None, None]
            for port, e in enumerate(cs.in_edges[idx]):
                R_in[port] = float(a.R_out[cs.e_parent[e], cs.e_leaf[e]]) + noise * rng.uniform(-1, 1)
                S_out[port] = float(a.S_out[e]) + noise * rng.uniform(-1, 1)
            recs.append(
                IterationRecord(
                    module=m,
                    boot_id="b",
                    iteration=k,
                    time=t0 + k + 0.1 * idx,
                    genome_checksum="g",
                    R_in=R_in,
                    R=float(a.R[idx]),
                    generated=not cs.in_edges[idx],
                    S=[float(x) for x in a.S_leaf[idx]],
                    V=[float(x) for x in a.V[idx]],
                    R_out=[float(x) for x in a.R_out[idx]],
                    S_m=float(a.S_m[idx]),
                    S_out=S_out,
                    parent_connected=[r is not None for r in R_in],
                    child_connected=[bool(cs.leaf_edge[idx, i] >= 0) for i in range(2)],
                )
            )
        out[m] = recs
    return out


def test_inference_recovers_the_structure() -> None:
    hist = records_of_structure(EXAMPLE, noise=0.004)
    links = infer_links(hist, tolerance=0.02)
    st, _ = load_structure(EXAMPLE)
    want = {m.id: [str(p) for p in m.parents] for m in st if m.parents}
    assert inferred_parents(links) == want
    latest = {m: h[-1] for m, h in hist.items()}
    assert compare_connectivity({m.id: [str(p) for p in m.parents] for m in st}, links, latest) == []


def test_inference_reports_a_wrong_file() -> None:
    hist = records_of_structure(EXAMPLE)
    links = infer_links(hist)
    latest = {m: h[-1] for m, h in hist.items()}
    st, _ = load_structure(EXAMPLE)
    file_parents = {m.id: [str(p) for p in m.parents] for m in st}
    # swap RPN3 and RPN4 in the "hand-kept" file: both ports are occupied, but the values disagree
    file_parents["RPN3"], file_parents["RPN4"] = file_parents["RPN4"], file_parents["RPN3"]
    dis = compare_connectivity(file_parents, links, latest)
    assert any(d.startswith("RPN3: inferred plugged into RPN2-1") for d in dis), dis
    assert any("the file has RPN3 on RPN2-2" in d for d in dis), dis
    file_parents.pop("RPN5")
    assert any(
        "RPN5 publishes but is not in the connectivity file" in d
        for d in compare_connectivity(file_parents, links, latest)
    )


def test_inference_finds_nothing_for_unrelated_values() -> None:
    hist = {
        "A": [make_record("A", R_out=[0.5, 0.5], child_connected=[True, False])],
        "B": [make_record("B", R_in=[0.9, None, None], R=0.9)],
    }
    assert infer_links(hist) == []


# --- advice ------------------------------------------------------------------------------------


def test_advice_ranks_free_leaves_of_live_modules() -> None:
    hist = records_of_structure(EXAMPLE)
    latest = {m: h[-1] for m, h in hist.items()}
    ranking = rank_from_records(latest)
    total = sum(r.R for r in ranking)
    assert total == pytest.approx(1.0, abs=1e-9)  # resource conserved over the free leaves of a tree
    assert max(r.R for r in ranking) == ranking[0].R
    without = rank_from_records(latest, exclude={ranking[0].port.split("-")[0]})
    assert ranking[0].port not in {r.port for r in without}


# --- CSV ---------------------------------------------------------------------------------------


def test_csv_rows_read_back_with_pandas_and_survive_a_half_written_line(tmp_path: Path) -> None:
    path = tmp_path / "station.csv"
    w = StationCsv(path)
    recs = [make_record("RPN1", iteration=3), make_record("RPN2", R_in=[0.5, None, None], R=0.5, iteration=4)]
    rows = [
        station_row(
            r,
            station_time=100.0,
            parents=["RPN1-1"] if r.module == "RPN2" else [],
            inferred_parents=[],
            last_seen=5.0,
            stale=False,
            gaps=2,
            restarts=1,
            seq=9,
            messages=10,
        )
        for r in recs
    ]
    assert w.write_interval(rows) == 2
    w.close()
    with open(path, "a") as f:  # a crash in the middle of a row
        f.write("101.000,17650,RPN1,boot-a,")
    df = pd.read_csv(path)
    assert list(df.columns) == STATION_CSV_COLUMNS
    assert list(df.columns[1 : 1 + len(RECORD_COLUMNS)]) == RECORD_COLUMNS
    assert df.columns[-len(STATION_EXTRA_COLUMNS) :].tolist() == STATION_EXTRA_COLUMNS
    assert row_to_record(df.iloc[1].to_dict()) == recs[1]
    # reopening cuts the half row and appends cleanly
    w = StationCsv(path)
    w.write_interval([{**rows[0], "station_time": 102.0}])
    w.close()
    df = pd.read_csv(path)
    assert df["station_time"].tolist() == [100.0, 100.0, 102.0]
    assert df.loc[1, "parents"] == "RPN1-1" and df.loc[0, "gaps"] == 2
    t, latest, extra = read_latest(path)
    assert t == 102.0 and latest["RPN1"] == recs[0] and extra["RPN2"]["parents"] == "RPN1-1"


def test_csv_with_other_header_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "station.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ConfigError) as info:
        StationCsv(path)
    assert "other columns" in str(info.value) and info.value.line == 1


def test_watcher_with_a_bad_file_from_the_start(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "c.toml"
    path.write_text(GOOD.replace('parent = ["RPN2-1"]', 'parent = ["RPN2-3"]'))
    w = ConnectivityWatcher(path)
    with caplog.at_level(logging.ERROR, logger="vmcbraid.station"):
        assert not w.check()
    assert w.current is None and w.error is not None and w.error.line == 13
    assert "no good connectivity yet" in caplog.text and "RPN2-3" in caplog.text
    path.write_text(GOOD)
    os.utime(path, ns=(5, 5))
    assert w.check() and w.current is not None and w.error is None


def test_a_disagreement_is_reported_once_two_rounds_see_it() -> None:
    from vmcbraid.station.inference import DisagreementFilter

    f = DisagreementFilter()
    assert f.update(["a", "b"]) == ([], [])  # first sighting: maybe a transient
    assert f.update(["a"]) == (["a"], ["a"])  # seen twice: confirmed and new; b was a transient
    assert f.update(["a", "b"]) == (["a"], [])  # still confirmed, not new; b seen once again
    assert f.update(["b"]) == (["b"], ["b"])
    assert f.update([]) == ([], [])


@pytest.mark.parametrize(
    "column, value",
    [
        ("R", "-5"),
        ("R", "1e300"),
        ("light_1", "5"),
        ("tilt_2", "7"),
        ("V_1", "-1"),
        ("iteration", "inf"),
        ("time", "-1e9"),
        ("module", "RPN9\n"),
        ("module", "../x"),
        ("station_time", "inf"),
        ("station_time", "nan"),
    ],
)
def test_station_next_skips_a_row_no_station_writes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, column: str, value: str
) -> None:
    path = tmp_path / "station.csv"
    w = StationCsv(path)
    good = make_record("RPN1", iteration=3)
    hostile = make_record("RPN2", R_in=[0.5, None, None], R=0.5, iteration=4)
    rows = [
        station_row(
            r,
            station_time=100.0,
            parents=[],
            inferred_parents=[],
            last_seen=5.0,
            stale=False,
            gaps=0,
            restarts=0,
            seq=1,
            messages=1,
        )
        for r in (good, hostile)
    ]
    w.write_interval(rows)
    w.close()
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df.loc[1, column] = value  # a hand edit of RPN2's row
    df.to_csv(path, index=False)
    with caplog.at_level(logging.WARNING):
        t, latest, _ = read_latest(path)
    assert t == 100.0 and latest == {"RPN1": good}
    assert "skipped" in caplog.text
