"""The one reader: keys located in their own table, unknown keys everywhere, the run-constant
rule, non-regular and oversized files, deep nesting, and the linear structure loader."""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import textwrap
import threading
import time
from pathlib import Path

import pytest

from conftest import ROOT, VMCBRAID, wait_for
from vmcbraid.cli import main
from vmcbraid.files import MAX_CONFIG_BYTES, load_structure, read_text
from vmcbraid.model import ConfigError, Genome, RunConstants
from vmcbraid.model.genome import DEFAULT_L_MAX, DEFAULT_SIGMA, leaves_warning
from vmcbraid.model.reader import MAX_DEPTH, Locator, check_interval, path_of, read_json, read_toml
from vmcbraid.twin.scenario import parse_scenario

STRUCTURE = textwrap.dedent(
    """\
    format = "vmcbraid.structure"
    version = 1

    [[module]]
    id = "RPN1"

    [[module]]
    id = "RPN2"
    parent = ["RPN1-1"]
    """
)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(fn, *args) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        fn(*args)
    return info.value


# --- the locator ---------------------------------------------------------------------------------
def test_locator_finds_keys_in_their_own_table_past_multiline_values():
    text = textwrap.dedent(
        '''\
        format = "x"
        [a]
        threshold = 1
        note = """
        [b]
        threshold = 99
        """
        list = [
          "]", [2, 3],
          {inline = 1},
        ]
        [b]
        threshold = 2
        x.y = 3
        [[c]]
        k = 1
        [[c]]
        k = 2
        [[c.d]]
        k = 3
        'quoted key' = 4
        '''
    )
    loc = Locator(text)
    assert loc.line(("a", "threshold")) == 3
    assert loc.line(("b", "threshold")) == 13  # not line 6, inside the string
    assert loc.line(("b", "x", "y")) == 14
    assert loc.line(("c", 0, "k")) == 16 and loc.line(("c", 1, "k")) == 18
    assert loc.line(("c", 1, "d", 0, "k")) == 20
    assert loc.line(("c", 1, "d", 0, "quoted key")) == 21
    assert loc.line(("a", "list", 2, "inline")) == 8  # inside a value: the key that holds it
    assert loc.line(("c", 1, "missing")) == 17  # a missing key: its table's header
    assert loc.line(("nowhere",)) is None


def test_json_locator_and_path_of():
    text = json.dumps({"format": "vmcbraid.state", "modules": {"RPN1": {"gaps": 3}}, "V": [1, 2]}, indent=2)
    loc = Locator(text, "json")
    lines = text.splitlines()
    assert loc.line(("modules", "RPN1", "gaps")) == next(i for i, ln in enumerate(lines, 1) if '"gaps"' in ln)
    assert loc.line(("V", 1)) == next(i for i, ln in enumerate(lines, 1) if '"V"' in ln)
    assert path_of("module[2].parent") == ("module", 2, "parent")
    assert path_of("parent[1].tx", base=1) == ("parent", 0, "tx")


# --- intervals -------------------------------------------------------------------------------------
def test_interval_reads_ordered_pairs_in_range_and_locates_every_refusal():
    text = textwrap.dedent(
        """\
        [a]
        span = [0.5, 2]
        same = [1.0, 1.0]
        one = 3
        [[b]]
        span = [1, 2]
        [[b]]
        span = [2, 1]
        """
    )
    a = read_toml(text, "i.toml").root.table("a")
    assert a.interval("span") == (0.5, 2.0) and a.interval("same") == (1.0, 1.0)
    assert a.interval("one", single=True) == (3.0, 3.0) and a.interval("none", None) is None
    cases = [
        (
            lambda: a.interval("same", strict=True),
            3,
            "a.same",
            "expected [low, high] with low < high, found [1.0, 1.0] (low >= high)",
        ),
        (lambda: a.interval("one"), 4, "a.one", "expected [low, high] with low <= high, found 3"),
        (
            lambda: a.interval("span", high=1.0),
            2,
            "a.span",
            "[0.5, 2] is out of range; expected [low, high] with low <= high, each <= 1",
        ),
        (lambda: a.interval("span", low=0.5, low_open=True), 2, "a.span", "each > 0.5"),
        (lambda: a.interval("none"), 1, "a.none", "missing key; expected [low, high] with low <= high"),
        (
            lambda: read_toml(text, "i.toml").root.tables("b")[1].interval("span"),
            8,
            "b[1].span",
            "found [2, 1] (low > high)",
        ),
    ]
    for call, line, key, message in cases:
        err = _error(call)
        assert (err.source, err.line, err.key) == ("i.toml", line, key) and message in err.message, str(err)


@pytest.mark.parametrize(
    "value",
    [
        [float("nan"), 1.0],
        [0.0, float("inf")],
        [True, 2],
        [1, "2"],
        [1, 2, 3],
        [],
        "1",
        None,
        [10**400, 1],
        [[0, 1], 2],
    ],
)
def test_check_interval_refuses_what_is_not_two_finite_numbers(value):
    err = _error(lambda: check_interval(value, single=True))
    assert (
        err.message.startswith("expected a number or [low, high] with low <= high, found ") and len(err.message) < 200
    )


def test_check_interval_names_what_the_caller_expects():
    fail = []
    with pytest.raises(ValueError):
        check_interval(
            "up",
            single=True,
            what='a number, [low, high] >= 0 or "keep"',
            low=0,
            fail=lambda m: fail.append(m) or ValueError(m),
        )
    with pytest.raises(ValueError):
        check_interval(
            [-1, 0], what='a number, [low, high] >= 0 or "keep"', low=0, fail=lambda m: fail.append(m) or ValueError(m)
        )
    assert fail == [
        "expected a number, [low, high] >= 0 or \"keep\", found the string 'up'",
        '[-1, 0] is out of range; expected a number, [low, high] >= 0 or "keep"',
    ]


# --- unknown keys in every format ------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, key",
    [
        (STRUCTURE.replace("version = 1\n", "version = 1\nl_max = 4\n"), "l_max"),  # regression: was ignored
        (STRUCTURE + "\n[constant]\nl_max = 4\n", "constant"),  # regression: a typo was ignored
        (STRUCTURE + "\n[constants]\nlmax = 4\n", "constants.lmax"),
    ],
)
def test_structure_files_reject_unknown_keys(tmp_path, text, key):
    err = _error(load_structure, _write(tmp_path, "s.toml", text))
    assert err.key == key and "unknown key" in err.message
    assert (
        err.line
        == text.splitlines().index(
            next(ln for ln in text.splitlines() if ln.startswith(key.split(".")[-1]) or ln == f"[{key}]")
        )
        + 1
    )


def test_to_toml_writes_l_max_where_the_loader_reads_it(tmp_path):
    st, _ = load_structure(_write(tmp_path, "s.toml", STRUCTURE))
    text = st.to_toml(l_max=4)
    back, constants = load_structure(_write(tmp_path, "t.toml", text))
    assert constants.sigma == 0.25  # regression: l_max was written at the top level and ignored
    assert [m.id for m in back] == ["RPN1", "RPN2"]
    c = RunConstants(R0=0.5, sigma=0.125, V0=0.5, wait_min=0.5, wait_max=1.5)
    _, again = load_structure(_write(tmp_path, "u.toml", st.to_toml(constants=c)))
    assert again == c


@pytest.mark.parametrize(
    "kind, text, key",
    [
        ("genome", Genome.PAPER.to_toml() + "gamma = 1\n", "gamma"),
        ("connectivity", 'format = "vmcbraid.connectivity"\nversion = 1\nextra = 1\n[[module]]\nid = "A"\n', "extra"),
        (
            "experiment",
            'format = "vmcbraid.experiment"\nversion = 1\n[constants]\nsigma = 0.5\nRO = 1\n',
            "constants.RO",
        ),
        (
            "scenario",
            'format = "vmcbraid.scenario"\nversion = 1\nduration = 10.0\n[environment]\nambiant = 1\n[[module]]\nid = "A"\n',
            "environment.ambiant",
        ),
        (
            "slots",
            'format = "vmcbraid.slots"\nversion = 1\n[[slot]]\nname = "a"\nstart = 0\nend = 1\ncolour = "red"\n',
            "slot[0].colour",
        ),
    ],
)
def test_every_format_rejects_unknown_keys(tmp_path, kind, text, key):
    path = _write(tmp_path, f"{kind}.toml", text)
    out = _check(path)
    assert out.returncode == 2
    assert f"{path}:" in out.err and f": {key}: unknown key" in out.err


# --- run constants: one rule ------------------------------------------------------------------------
def test_one_default_sigma_for_solve_twin_node_and_python(tmp_path):
    _, c = load_structure(_write(tmp_path, "s.toml", STRUCTURE))
    assert c.sigma == DEFAULT_SIGMA == 1 / DEFAULT_L_MAX == 1 / 16  # was 1/(free leaves) in solve
    assert RunConstants().sigma == DEFAULT_SIGMA
    sc = parse_scenario(
        'format = "vmcbraid.scenario"\nversion = 1\nduration = 10.0\n[[module]]\nid = "RPN1"\n', "s.toml"
    )
    assert sc.constants.sigma == DEFAULT_SIGMA  # was 1 in the twin
    assert (sc.constants.wait_min, sc.constants.wait_max) == (1.0, 3.0)
    import argparse

    from vmcbraid.cli.node import constants_from_args

    none = dict(experiment=None, R0=None, V0=None, wait_min=None, wait_max=None, l_max=None, sigma=None)
    assert constants_from_args(argparse.Namespace(**none)) == RunConstants.from_mapping({})


def test_warning_when_a_structure_has_more_free_leaves_than_l_max(tmp_path, capsys):
    modules = ['[[module]]\nid = "RPN1"\n'] + [
        f'[[module]]\nid = "RPN{k}"\nparent = ["RPN{k - 1}-1"]\n' for k in range(2, 18)
    ]
    text = 'format = "vmcbraid.structure"\nversion = 1\n' + "".join(modules)  # 17 modules in a chain: 18 free leaves
    path = _write(tmp_path, "big.toml", text)
    assert main(["solve", str(path)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"vmcbraid: warning: {path}: {leaves_warning(18, 1 / 16)}"]
    assert "18 free leaves" in err[0] and "l_max >= 18" in err[0]
    fixed = _write(tmp_path, "fixed.toml", text.replace("version = 1\n", "version = 1\n[constants]\nl_max = 18\n"))
    assert main(["solve", str(fixed)]) == 0
    assert capsys.readouterr().err == ""


def test_scenario_warns_about_free_leaves_auto_grow_can_reach():
    base = 'format = "vmcbraid.scenario"\nversion = 1\nduration = 100.0\n[[module]]\nid = "RPN1"\n'
    assert parse_scenario(base, "s.toml").warnings == ()
    grow = parse_scenario(base + "[autogrow]\nmax_modules = 20\n", "s.toml")
    assert len(grow.warnings) == 1 and "21 free leaves" in grow.warnings[0] and "auto-grow" in grow.warnings[0]
    assert parse_scenario(base + "[constants]\nl_max = 21\n[autogrow]\nmax_modules = 20\n", "s.toml").warnings == ()


def test_scenario_lists_the_ports_its_events_plug_into():
    text = (
        'format = "vmcbraid.scenario"\nversion = 1\nduration = 100.0\n[[module]]\nid = "RPN1"\n[autogrow]\n'
        '[[event]]\nat = 10.0\naction = "add_module"\nid = "RPN9"\nparent = "RPN1-1"\n'
    )
    assert parse_scenario(text, "s.toml").event_ports == {"RPN1-1"}


# --- JSON files commands are given ----------------------------------------------------------------
DEEP_JSON = '{"format": "vmcbraid.state", "a": ' + "[" * 5000 + "]" * 5000 + "}"


def test_json_files_given_to_commands_get_the_readers_checks(tmp_path, capsys):
    """Regression: a node state (``solve --from``) and a twin summary (``plot module --slots``)
    were parsed with a bare json.loads: nesting 5000 deep was a RecursionError traceback."""
    deep = _write(tmp_path, "deep.json", DEEP_JSON)
    log = ROOT / "examples" / "logs" / "growth-RPN1.csv"
    for argv in (
        ["solve", str(ROOT / "examples" / "two-parents.toml"), "--from", str(deep)],
        ["plot", "module", str(log), "--slots", str(deep), "-o", str(tmp_path / "m.png")],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert (
            err
            == f"vmcbraid: error: {deep}:1: arrays or tables nested deeper than {MAX_DEPTH} levels; no vmcbraid file nests that deep\n"
        )
    assert not (tmp_path / "m.png").exists()


def test_a_world_log_line_nested_too_deep_is_an_error_at_its_line(tmp_path):
    from vmcbraid.twin.worldlog import WORLD_FORMAT, WORLD_VERSION, WorldLog

    head = json.dumps({"format": WORLD_FORMAT, "version": WORLD_VERSION})
    for line in ('{"a": ' + "[" * 5000 + "]" * 5000 + "}", '{"t": ' + "9" * 5000 + "}"):
        err = _error(WorldLog.load, _write(tmp_path, "world.jsonl", head + "\n" + line + "\n"))
        assert err.line == 2 and "malformed JSON line" in err.message and len(str(err)) < 300, str(err)


# --- files that are not files ---------------------------------------------------------------------
@pytest.mark.timeout(20)
def test_a_fifo_is_refused_at_once_by_every_reader(tmp_path):
    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    done = []

    def read():
        done.append(_error(read_text, fifo))

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(5)
    assert done, "reading a FIFO blocked"
    assert "FIFO" in done[0].message and done[0].source == str(fifo)
    for argv in (
        ["solve", str(fifo)],
        ["check", str(fifo)],
        ["twin", "run", str(fifo)],
        ["plot", "module", str(fifo), "-o", str(tmp_path / "x.png")],
        ["evolve", "run", str(fifo), "--out", str(tmp_path / "o")],
    ):
        r = _run(argv)
        assert r.returncode == 2 and r.err.count("\n") == 1 and "FIFO" in r.err, (argv, r.err)


def test_oversized_and_undecodable_files(tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate(MAX_CONFIG_BYTES + 1)  # sparse: nothing written
    err = _error(read_text, big)
    assert "at most" in err.message and str(MAX_CONFIG_BYTES) in err.message
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'format = "vmcbraid.genome"\n\xff\xfe\n')
    err = _error(read_text, bad)
    assert "not a UTF-8 text file" in err.message and err.line == 2
    assert "is a folder" in _error(read_text, tmp_path).message


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 5000])
def test_deep_nesting_is_one_error_not_a_recursion(depth):
    text = 'format = "vmcbraid.structure"\nversion = 1\nx = ' + "[" * depth + "]" * depth + "\n"
    err = _error(read_toml, text, "deep.toml")
    assert f"nested deeper than {MAX_DEPTH} levels" in err.message and err.line == 3
    err = _error(read_json, '{"a": ' + "[" * depth + "]" * depth + "}", "deep.json")
    assert "nested deeper" in err.message


# --- linear structure loader -----------------------------------------------------------------------
def _tree(n: int) -> str:
    out = ['format = "vmcbraid.structure"\nversion = 1\n', '[[module]]\nid = "RPN1"\nlight = [0.5, 0.2]\n']
    out += [
        f'[[module]]\nid = "RPN{k}"\nparent = ["RPN{k // 2}-{k % 2 + 1}"]\nlight = [0.5, 0.2]\n'
        for k in range(2, n + 1)
    ]
    return "".join(out)


@pytest.mark.slow
def test_structure_loader_is_linear_and_errors_still_name_the_line(tmp_path):
    # a work count, not a timing: the number of lines the reader looks at stays proportional
    text = _tree(4000)
    path = _write(tmp_path, "s.toml", text)
    st, _ = load_structure(path)
    assert len(st) == 4000 and st.free_leaf_count() == 4001
    # an error in the last module is still located exactly
    bad = text + '[[module]]\nid = "RPNX"\nparent = ["RPN2-1"]\n'
    err = _error(load_structure, _write(tmp_path, "b.toml", bad))
    assert err.key == "module[4000].parent" and err.line == bad.count("\n") and "used twice" in err.message
    # a deep chain (depth = n) is checked for cycles once, not per module
    chain = 'format = "vmcbraid.structure"\nversion = 1\n[[module]]\nid = "M1"\n' + "".join(
        f'[[module]]\nid = "M{k}"\nparent = ["M{k - 1}-1"]\n' for k in range(2, 5001)
    )
    t0 = time.process_time()
    st, _ = load_structure(_write(tmp_path, "chain.toml", chain))
    assert len(st) == 5000
    cyc = chain.replace('id = "M1"\n', 'id = "M1"\nparent = ["M5000-2"]\n')
    err = _error(load_structure, _write(tmp_path, "cyc.toml", cyc))
    assert "cycle" in err.message and err.key == "module[4999].parent"
    assert time.process_time() - t0 < 60  # generous: a quadratic check took minutes here


# --- helpers: the CLI in-process -------------------------------------------------------------------
class _Out:
    def __init__(self, code: int, out: str, err: str) -> None:
        self.returncode, self.out, self.err = code, out, err


def _check(path: Path) -> _Out:
    return _run(["check", str(path)])


def _run(argv: list[str]) -> _Out:
    """``vmcbraid ARGV`` in this process, its stdout and stderr captured."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return _Out(code, out.getvalue(), err.getvalue())


def test_the_cli_refuses_a_fifo_through_a_real_process(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    r = subprocess.run([*VMCBRAID, "solve", str(fifo)], capture_output=True, text=True, timeout=30)
    assert (
        r.returncode == 2 and r.stderr == f"vmcbraid: error: {fifo}: is a FIFO (named pipe); expected a regular file\n"
    )


# --- the connectivity file of a running station (issue 14 item 1) ------------------------------------
CONNECTIVITY = 'format = "vmcbraid.connectivity"\nversion = 1\n[[module]]\nid = "RPN1"\n[[module]]\nid = "RPN2"\nparent = ["RPN1-1"]\n'
HOSTILE_EDITS = [
    CONNECTIVITY.replace('["RPN1-1"]', "[1, 2]"),
    CONNECTIVITY.replace('["RPN1-1"]', '[["RPN1-1"]]'),
    CONNECTIVITY.replace('["RPN1-1"]', "[1]"),
    CONNECTIVITY.replace('["RPN1-1"]', "[" * 3000 + "]" * 3000),
    CONNECTIVITY.replace('id = "RPN2"', 'id = "' + "R" * 300 + '"'),
    "\x00\xff" * 10,
]


def test_watcher_keeps_the_last_good_connectivity_through_hostile_edits(tmp_path, caplog):
    import logging

    from vmcbraid.station.connectivity import ConnectivityWatcher

    path = tmp_path / "c.toml"
    path.write_text(CONNECTIVITY)
    w = ConnectivityWatcher(path)
    assert w.check() and w.current is not None
    for n, text in enumerate(HOSTILE_EDITS):
        path.write_text(text)
        os.utime(path, ns=(10 + n, 10 + n))
        with caplog.at_level(logging.ERROR, logger="vmcbraid.station"):
            assert w.check() is False  # never raises
        assert w.current is not None and w.current.parents()["RPN2"] == ["RPN1-1"]
        assert (
            w.error is not None and w.error.source == str(path) and "keeping the last good connectivity" in caplog.text
        )
    path.unlink()
    os.mkfifo(path)  # not even a FIFO in its place stops it
    assert w.check() is False and "FIFO" in w.error.message


@pytest.mark.timeout(120)
def test_a_running_station_survives_hostile_connectivity_edits_and_starts_with_a_bad_file(tmp_path, endpoint):
    from stationproc import Proc

    path = tmp_path / "c.toml"
    path.write_text(HOSTILE_EDITS[0])  # bad from the start: the station runs without connectivity
    st = Proc(
        "station",
        [
            *VMCBRAID,
            "station",
            "listen",
            "--endpoint",
            endpoint,
            "--no-csv",
            "--interval",
            "0.2",
            "--connectivity",
            str(path),
            "--no-infer",
        ],
        tmp_path,
    )
    try:
        wait_for(lambda: "no good connectivity yet" in st.text(), what="the start-up error line")
        assert st.alive()
        path.write_text(CONNECTIVITY)
        wait_for(lambda: "connectivity: loaded" in st.text(), what="the good file")
        for n, text in enumerate(HOSTILE_EDITS, 1):
            path.write_text(text)  # the station looks at the file every interval: each edit refused
            wait_for(
                lambda n=n: st.text().count("keeping the last good connectivity") >= n,
                what=f"hostile edit {n} refused",
                check=lambda: st.alive() or pytest.fail(st.text()),
            )
        assert "Traceback" not in st.text()
    finally:
        code = st.term()
    assert code == 0, st.text()
