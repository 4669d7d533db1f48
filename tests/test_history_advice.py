"""Advice everywhere says the same (issue 12 item 3): ``station next``, the dashboard's
badge and the twin's summary use the plant's current vessels and flag a suggestion that
depends on the plant's history.

The plant is the asynchronous twin's bridge (RPN3 on RPN2-1 and RPN1-1, see
test_twin_bridge.py) recorded as a station would keep it; the tree is the shipped sample log.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from conftest import ROOT, VMCBRAID
from test_twin_bridge import SCENARIO
from vmcbraid.model import Genome
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.scenario import load_scenario
from vmcbraid.views.logs import LogEntry, write_station_csv
from vmcbraid.views.plant import HistoryAdvisor, history_text
from vmcbraid.views.replay import RecordedStation

TREE_CSV = ROOT / "examples" / "logs" / "growth-station.csv"


def _cli(*args):
    return subprocess.run([*VMCBRAID, *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    """The bridge run as a station's entries (every record, with the connectivity), and a
    station CSV of its last 60 s."""
    folder = tmp_path_factory.mktemp("bridge")
    (folder / "bridge.toml").write_text(SCENARIO.format(duration=400.0, seed=1))
    entries: list[LogEntry] = []
    twin = Twin(load_scenario(folder / "bridge.toml"))
    twin.on_record = lambda rec: entries.append(
        LogEntry(rec.time, rec, parents=[str(p) for p in twin.structure.module(rec.module).parents])
    )
    twin.run()
    summary = twin.summary()
    twin.close()
    csv = folder / "station.csv"
    write_station_csv(csv, [e for e in entries if e.station_time > 340.0])
    return entries, csv, summary


def test_station_next_flags_the_bridge_and_says_where_it_settles(bridge):
    _, csv, _ = bridge
    r = _cli("station", "next", "--csv", str(csv), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    h = doc["history"]
    assert doc["history_dependent"] is True and h["several_parents"] == ["RPN3"]
    assert h["states"] == 2 and h["reached_from"] == "plant" and h["settled"]
    # from the plant's own vessels: the state the twin is in (RPN2-1 carries no flow)
    assert h["starved_links"] == ["RPN2-1"]
    assert h["settled_suggestion"] == doc["suggestion"] == "RPN3-1"
    assert h["suggestion_same_in_all"] is True
    t = _cli("station", "next", "--csv", str(csv))
    assert t.returncode == 0, t.stderr
    assert "WARNING: RPN3 on several parents: 2 possible steady states" in t.stdout
    assert "the plant settles in state" in t.stdout and "(no flow from RPN2-1)" in t.stdout
    assert "The suggested leaf is the same in all of them." in t.stdout


def test_station_next_on_a_tree_is_not_history_dependent():
    doc = json.loads(_cli("station", "next", "--csv", str(TREE_CSV), "--json").stdout)
    assert doc["history_dependent"] is False and doc["history"]["uniqueness"] == "proved"
    t = _cli("station", "next", "--csv", str(TREE_CSV))
    assert "WARNING" not in t.stdout and "several parents" not in t.stdout


def test_station_next_without_connectivity_says_it_cannot_tell(bridge, tmp_path):
    _, csv, _ = bridge
    # the same rows without the parents column's content
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    k = header.index("parents")
    stripped = [lines[0]] + [",".join(c if i != k else "" for i, c in enumerate(line.split(","))) for line in lines[1:]]
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(stripped) + "\n")
    doc = json.loads(_cli("station", "next", "--csv", str(bare), "--json").stdout)
    assert doc["history_dependent"] is None and doc["history"] is None
    assert any("RPN3 report several parents connected" in n and "--connectivity" in n for n in doc["notes"])
    conn = tmp_path / "connectivity.toml"
    conn.write_text(
        'format = "vmcbraid.connectivity"\nversion = 1\n[[module]]\nid = "RPN1"\n'
        '[[module]]\nid = "RPN2"\nparent = ["RPN1-2"]\n[[module]]\nid = "RPN3"\nparent = ["RPN2-1", "RPN1-1"]\n'
    )
    doc = json.loads(_cli("station", "next", "--csv", str(bare), "--connectivity", str(conn), "--json").stdout)
    assert doc["history_dependent"] is True and doc["history"]["starved_links"] == ["RPN2-1"]


def test_the_twin_summary_flags_history_with_the_state_it_settles_in(bridge):
    _, _, summary = bridge
    assert summary["history_dependent"] is True
    h = summary["events"][-1]["history"]
    assert h["several_parents"] == ["RPN3"] and h["starved_links"] == ["RPN2-1"] and h["reached_from"] == "plant"


def test_history_advisor_reads_snapshots_and_caches(bridge):
    entries, _, _ = bridge
    station = RecordedStation(entries)
    station.seek(station.end_time)
    adv = HistoryAdvisor(Genome.PAPER, every=5.0)
    snap = station.snapshot()
    h = adv(snap)
    assert h["history_dependent"] and h["starved_links"] == ["RPN2-1"]
    assert adv(snap) is h  # the same structure within 5 s: not recomputed
    text = history_text(h)
    assert (
        text.startswith("⚠ 2 possible steady states") and "settles in state" in text and "no flow from RPN2-1" in text
    )
    tree = RecordedStation.from_files([str(TREE_CSV)])
    tree.seek(tree.end_time)
    assert history_text(HistoryAdvisor()(tree.snapshot())) == ""


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_dashboard_shows_the_history_badge_in_chromium(bridge):
    from playwright.sync_api import sync_playwright

    from vmcbraid.views.dashboard import start_server

    entries, _, _ = bridge
    station = RecordedStation(entries)
    station.seek(station.end_time)
    tree = RecordedStation.from_files([str(TREE_CSV)])
    tree.seek(tree.end_time)
    servers = [start_server(s, host="127.0.0.1", port=0, interval_ms=500, genome=Genome.PAPER) for s in (station, tree)]
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (make test runs scripts/ensure-chromium)"
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu"])
            page = b.new_page()
            page.goto(servers[0].url)
            page.wait_for_function(
                "() => { const el = document.getElementById('history');"
                " return el && el.textContent.includes('possible steady states'); }",
                timeout=20_000,
            )
            assert page.is_visible("#history")
            text = page.text_content("#history")
            assert "2 possible steady states" in text and "settles in state" in text, text
            assert "RPN3-1" in page.text_content("#suggestion")
            page.goto(servers[1].url)
            page.wait_for_function(
                "() => { const el = document.getElementById('suggestion'); return el && el.textContent.includes('RPN'); }",
                timeout=20_000,
            )
            assert not page.is_visible("#history")
            b.close()
    finally:
        for s in servers:
            s.stop()
