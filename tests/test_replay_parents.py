"""The ``parents`` column of a replayed station CSV is checked like a connectivity file (issue
21, item 10): what a station never writes (a fourth parent, a module on itself, a bad leaf
port, a leaf listed twice) is one located error; what a log can claim but no plant can be (a
cycle, an unknown module, a leaf held by two modules) is left out with a warning per row naming
the file and line — in ``check``, ``plot growth``, ``export`` and ``station dashboard --replay``
alike, and the structure drawn is always one that can be braided."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from vmcbraid.cli import main
from vmcbraid.model import Structure
from vmcbraid.views.logs import MAX_LOG_WARNINGS, load_log
from vmcbraid.views.replay import RecordedStation

# twin runs replayed as recordings: left out of make test-fast
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
STATION = ROOT / "examples" / "logs" / "growth-station.csv"


def _rows() -> tuple[list[str], list[dict[str, str]]]:
    with STATION.open(newline="") as f:
        r = csv.DictReader(f)
        return list(r.fieldnames or []), list(r)


def _write(tmp_path: Path, change) -> tuple[Path, list[int]]:
    """The example with ``change(rows)`` applied; the file lines of the rows it returns."""
    header, rows = _rows()
    changed = change(rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, header, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    p = tmp_path / "station.csv"
    p.write_text(buf.getvalue())
    return p, [i + 2 for i in changed]


def _last(rows, module):
    return max(i for i, r in enumerate(rows) if r["module"] == module)


def _set(module, parents, last=True):
    def change(rows):
        i = _last(rows, module) if last else next(i for i, r in enumerate(rows) if r["module"] == module)
        rows[i]["parents"] = parents
        return [i]

    return change


ERRORS = [
    ("four parents", _set("RPN5", "RPN1-2;RPN2-2;RPN3-2;RPN4-1"), "4 parents; a module has at most 3 parent ports"),
    ("on itself", _set("RPN3", "RPN3-2"), "RPN3 is plugged into its own leaf 'RPN3-2'"),
    ("bad leaf port", _set("RPN3", "RPN2-3"), "expected a leaf port such as 'RPN1-1'"),
    ("a path", _set("RPN3", "../x-1"), "expected a leaf port such as 'RPN1-1'"),
    ("twice", _set("RPN3", "RPN2-1;RPN2-1"), "leaf port 'RPN2-1' is listed twice"),
]


@pytest.mark.parametrize("change,words", [e[1:] for e in ERRORS], ids=[e[0] for e in ERRORS])
def test_what_a_station_never_writes_is_one_located_error(tmp_path, capsys, change, words):
    p, lines = _write(tmp_path, change)
    for argv in (
        ["check", str(p)],
        ["plot", "growth", str(p), "-o", str(tmp_path / "g.png")],
        ["export", str(p), "--at", "end", "-o", str(tmp_path / "g.json")],
        ["station", "dashboard", "--replay", str(p), "--port", "1"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"vmcbraid: error: {p}:{lines[0]}: bad row: column 'parents': {err[0].split(': ', 5)[-1]}"]
        assert words in err[0], err
    assert not (tmp_path / "g.png").exists() and not (tmp_path / "g.json").exists()


def _cycle(rows):
    i = _last(rows, "RPN1")
    rows[i]["parents"] = "RPN5-1"  # RPN5 grows (through RPN4, RPN3, RPN2) from RPN1
    return [i]


def _unknown(rows):
    i = _last(rows, "RPN3")
    rows[i]["parents"] = "RPN2-1;RPN9-2"
    return [i]


def _taken(rows):
    i = _last(rows, "RPN4")
    rows[i]["parents"] = "RPN2-1"  # RPN3 holds it
    return [i]


WARNINGS = [
    ("cycle", _cycle, "plugging 'RPN1' into 'RPN5-1' makes a cycle: 'RPN5' already grows from 'RPN1'", ("RPN1", [])),
    ("unknown module", _unknown, "unknown module 'RPN9' in leaf port 'RPN9-2'", ("RPN3", ["RPN2-1"])),
    ("leaf taken", _taken, "leaf port 'RPN2-1' is used twice: it already holds 'RPN3'", ("RPN4", [])),
]


@pytest.mark.parametrize("change,words,kept", [w[1:] for w in WARNINGS], ids=[w[0] for w in WARNINGS])
def test_what_no_plant_can_be_is_left_out_with_a_warning_per_row(tmp_path, capsys, change, words, kept):
    p, lines = _write(tmp_path, change)
    log = load_log(p)
    assert log.warnings == [f"{p}:{lines[0]}: parents: {words}; that link is left out"]
    module, parents = kept
    last = [e for e in log.entries if e.record.module == module][-1]
    assert last.parents == parents
    # the structure at the end can be built by the connectivity rule itself
    st = Structure()
    latest = {e.record.module: e.parents for e in log.entries}
    for m in latest:
        st.add_module(m)
    for m, ps in latest.items():
        for port in ps or []:
            st.attach(m, port)
    assert not st.has_cycle()
    for argv in (
        ["check", str(p)],
        ["plot", "growth", str(p), "-o", str(tmp_path / "g.png")],
        ["export", str(p), "--at", "end", "-o", str(tmp_path / "g.json")],
    ):
        assert main(argv) == 0, argv
        err = capsys.readouterr().err
        assert f"vmcbraid: warning: {p}:{lines[0]}: parents: {words}" in err, (argv, err)
    station = RecordedStation.from_file(p)
    assert station.warnings == log.warnings


def test_a_link_left_out_comes_back_once_it_can_be(tmp_path):
    """RPN4 claims RPN2-1 while RPN3 holds it; once RPN3 moves to RPN2-2 the claim stands."""

    def change(rows):
        i4 = [i for i, r in enumerate(rows) if r["module"] == "RPN4"]
        i3 = [i for i, r in enumerate(rows) if r["module"] == "RPN3"]
        for i in i4:
            rows[i]["parents"] = "RPN2-1"
        half = i3[len(i3) // 2]
        for i in i3:
            if i >= half:
                rows[i]["parents"] = "RPN2-2"
        return [i4[0]]

    p, _ = _write(tmp_path, change)
    log = load_log(p)
    rpn4 = [e.parents for e in log.entries if e.record.module == "RPN4"]
    assert rpn4[0] == [] and rpn4[-1] == ["RPN2-1"] and log.warnings


def test_warnings_are_bounded(tmp_path):
    def change(rows):
        idx = [i for i, r in enumerate(rows) if r["module"] == "RPN2"]
        for k, i in enumerate(idx):
            rows[i]["parents"] = "RPN9-1" if k % 2 else "RPN8-1"  # a new claim each row
        return idx

    p, lines = _write(tmp_path, change)
    log = load_log(p)
    assert len(log.warnings) == MAX_LOG_WARNINGS + 1
    assert log.warnings[-1] == f"{p}: parents: {len(lines) - MAX_LOG_WARNINGS} more links left out"
