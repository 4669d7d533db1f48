"""The fuzz suite for files, CSV logs and command-line values (issue 14).

Every reader gets a seeded corpus of hostile inputs built from a good file of its kind (each
value replaced by hostile ones, unknown keys in every table, lines deleted and doubled,
truncations, flipped bytes, binary junk, deep nesting) plus hypothesis-generated documents and
text. Each case must end in exactly one of:

* one ``vmcbraid: error: FILE[:LINE]: [KEY: ]message`` line on stderr and exit 2, or
* documented acceptance (``FILE: ok``, exit 0), which is refused where the input is never
  valid: an unknown key, a non-finite or astronomically large number, a nesting deeper than
  any file has, a 300-character value where no such text is allowed;

never a traceback (an exception out of ``vmcbraid.cli.main``), never a hang (a case taking
longer than :data:`HANG_SECONDS`). Command-line values are checked against the range that
each option's ``--help`` documents.

Most cases run in this process through ``vmcbraid.cli.main([...])``; a few run through a real
``python -m vmcbraid``. ``VMCBRAID_FUZZ_SCALE=N`` makes the corpus and the hypothesis runs N
times larger (a benchmark run; the default keeps the whole suite about a minute). The figures
(inputs tried, clean errors, accepted, crashes, hangs) are written as JSON to
``test-artifacts/fuzz-files.json`` at every run (``VMCBRAID_FUZZ_REPORT=FILE`` elsewhere);
the figures in docs/security.md come from there.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import re
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import EXAMPLES, ROOT, VMCBRAID
from vmcbraid.cli import build_parser, main
from vmcbraid.cli._args import parse_args
from vmcbraid.hardware.wiring import default_wiring_text
from vmcbraid.model import ConfigError, Genome
from vmcbraid.node.state import NodeState

SCALE = max(1, int(os.environ.get("VMCBRAID_FUZZ_SCALE", "1")))
# thousands of hostile inputs and real processes: left out of make test-fast
pytestmark = pytest.mark.slow
HANG_SECONDS = 120.0
"""A case still running after this long counts as a hang: a bound for a case that never returns,
not a measure of speed (a `plot growth` case takes 2.4 s on an idle machine and took 16.2 s in
a full suite at load 20)."""
FIGURES: Counter[str] = Counter()
FREE_TEXT_KEYS = {"description", "note"}  # the only keys where a 300-character text is valid

# --- the corpus ------------------------------------------------------------------------------------
NEVER_VALID = [
    "nan",
    "inf",
    "-inf",
    "+inf",
    "1e308",
    "-1e308",
    "100000000000000000000000000000",
    "-100000000000000000000000000000",
    "[" * 40 + "]" * 40,
    '"' + "A" * 300 + '"',
]
"""TOML values that no key of any vmcbraid file accepts (the long text only in FREE_TEXT_KEYS)."""
MAYBE = [
    "-1",
    "0",
    "1",
    "0.5",
    "2",
    "-0.0",
    "1e-320",
    '"x"',
    '""',
    "true",
    "[]",
    "[1]",
    "[1, 2]",
    '[["RPN1-1"]]',
    "{}",
    "{a = 1}",
    '"RPN1-1"',
    '"../pwned"',
    '"RPN1\\n"',
    '"RPN9-1"',
    "1979-05-27T07:32:00Z",
    "9223372036854775807",
]
"""TOML values that some keys accept: the reader must decide cleanly either way."""
JUNK = [
    b"",
    b"\x00" * 64,
    b"\xef\xbb\xbf",
    b"\xff\xfe\xfd",
    b"[" * 100_000,
    b"a = " + b"[" * 5000,
    b"=\n" * 1000,
    b'format = "vmcbraid.' + b"x" * 10_000 + b'"\n',
    b"\n" * 100_000,
    b"# only a comment\n",
    b'"""\n' * 3,
]

_KEY_LINE = re.compile(r'^(\s*)([A-Za-z0-9_."\'-]+)(\s*=\s*)(.*?)(\s*#.*)?$')
_HEADER = re.compile(r"^\s*\[")
_ERROR = re.compile(r"^vmcbraid: error: (?P<file>.+?)(?::(?P<line>\d+))?: (?P<rest>.+)$")


def _connectivity_text() -> str:
    return (
        'format = "vmcbraid.connectivity"\nversion = 1\nnote = "braided by hand"\n\n[[module]]\nid = "RPN1"\n\n'
        '[[module]]\nid = "RPN2"\nparent = ["RPN1-1"]\n\n[[module]]\nid = "RPN3"\nparent = ["RPN2-1", "RPN1-2"]\nnote = "two parents"\n'
    )


def _experiment_text() -> str:
    return 'format = "vmcbraid.experiment"\nversion = 1\nname = "lamp-left"\ndescription = "x"\n\n[constants]\nR0 = 1.0\nl_max = 16\nV0 = 1.0\nwait_min = 0.5\nwait_max = 1.5\n'


def _state_text() -> str:
    s = NodeState(
        "RPN1",
        iteration=12,
        boot_count=2,
        boot_id="ab12cd34",
        genome_checksum=Genome.PAPER.checksum(),
        time=1780272000.0,
        V=[0.2, 0.1],
        R=1.0,
        R_in=[None, 0.5, None],
        S=[0.05, 0.02],
        R_out=[0.6, 0.4],
        S_m=0.06,
        S_out=[None, 0.06, None],
    )
    return json.dumps(s.to_json(), indent=2, sort_keys=True) + "\n"


TOML_BASES = {
    "genome": lambda: Genome.PAPER.to_toml(name="paper"),
    "structure": lambda: (EXAMPLES / "paper-five-modules.toml").read_text(),
    "wiring": default_wiring_text,
    "scenario": lambda: (EXAMPLES / "scenarios" / "interactive-growth.toml").read_text(),
    "autogrow": lambda: (EXAMPLES / "scenarios" / "autogrow.toml").read_text(),
    "connectivity": _connectivity_text,
    "experiment": _experiment_text,
    "slots": lambda: (EXAMPLES / "logs" / "growth-slots.toml").read_text(),
    "evolve": lambda: (EXAMPLES / "evolve" / "reach.toml").read_text(),  # its environment: the built-in "shelf"
}


def _mutations(text: str, rng: random.Random, per_line: int) -> list[tuple[str, bytes, bool, str | None]]:
    """(what, bytes, must_fail, key) cases for one good TOML text."""
    lines = text.splitlines()
    out: list[tuple[str, bytes, bool, str | None]] = []

    def put(what: str, new_lines: list[str], must_fail: bool, key: str | None = None) -> None:
        out.append((what, ("\n".join(new_lines) + "\n").encode(), must_fail, key))

    for i, ln in enumerate(lines):
        m = _KEY_LINE.match(ln)
        if not m or _HEADER.match(ln):
            continue
        key = m.group(2).strip("\"'").split(".")[-1]
        values = NEVER_VALID + rng.sample(MAYBE, min(per_line, len(MAYBE)))
        for v in values:
            never = v in NEVER_VALID and not (v.startswith('"') and key in FREE_TEXT_KEYS)
            put(
                f"line {i + 1}: {key} = {v[:20]}",
                lines[:i] + [f"{m.group(1)}{m.group(2)}{m.group(3)}{v}"] + lines[i + 1 :],
                never,
                key,
            )
        put(f"line {i + 1} deleted", lines[:i] + lines[i + 1 :], False)
        put(f"line {i + 1} doubled", lines[: i + 1] + [ln] + lines[i + 1 :], True)  # a key defined twice is never TOML
    # an unknown key at the top and in every table
    put("unknown top-level key", ["zz_unknown = 1"] + lines, True)
    for i, ln in enumerate(lines):
        if _HEADER.match(ln):
            put(f"unknown key in the table at line {i + 1}", lines[: i + 1] + ["zz_unknown = 1"] + lines[i + 1 :], True)
    raw = text.encode()
    for _ in range(4 * per_line):
        cut = rng.randrange(len(raw))
        out.append((f"truncated at byte {cut}", raw[:cut], False, None))
        b = bytearray(raw)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        out.append(("flipped bytes", bytes(b), False, None))
    for j, junk in enumerate(JUNK):
        out.append((f"junk {j}", junk, False, None))
    return out


def _json_mutations(text: str, rng: random.Random) -> list[tuple[str, bytes, bool, str | None]]:
    doc = json.loads(text)
    out: list[tuple[str, bytes, bool, str | None]] = []
    hostile = [
        float("nan"),
        float("inf"),
        1e308,
        -1,
        10**30,
        -(10**30),
        "x",
        "A" * 300,
        None,
        True,
        [],
        {},
        [1],
        "../pwned",
        "RPN1\n",
        0.5,
        3,
        2**53 + 1,
    ]
    for key in doc:
        for v in hostile:
            d = dict(doc)
            d[key] = v
            never = (
                (isinstance(v, float) and (v != v or abs(v) == float("inf") or abs(v) >= 1e300))
                or (isinstance(v, int) and abs(v) >= 10**30)
                or v in ("../pwned", "RPN1\n", "A" * 300)
            )
            out.append((f"{key} = {str(v)[:20]}", json.dumps(d).encode(), never, key))
        d = dict(doc)
        del d[key]
        out.append((f"{key} missing", json.dumps(d).encode(), key not in ("format", "version") and True, key))
    out.append(("unknown key", json.dumps({**doc, "zz_unknown": 1}).encode(), True, "zz_unknown"))
    out.append(
        (
            "deep nesting",
            ('{"format": "vmcbraid.state", "version": 1, "V": ' + "[" * 5000 + "]" * 5000 + "}").encode(),
            True,
            None,
        )
    )
    out.append(
        (
            "huge integer",
            ('{"format": "vmcbraid.state", "version": 1, "iteration": ' + "9" * 5000 + "}").encode(),
            True,
            None,
        )
    )
    raw = text.encode()
    for _ in range(20):
        cut = rng.randrange(len(raw))
        out.append((f"truncated at byte {cut}", raw[:cut], True, None))
    for j, junk in enumerate(JUNK):
        out.append((f"junk {j}", junk, False, None))
    return out


def _csv_mutations(path: Path, rows: int, rng: random.Random, n: int) -> list[tuple[str, bytes, bool, str | None]]:
    lines = path.read_text().splitlines()[: rows + 1]
    header = lines[0].split(",")
    numeric = [
        i
        for i, c in enumerate(header)
        if c not in ("module", "boot_id", "genome_checksum", "events", "parents", "inferred_parents")
    ]
    never_cells = ["inf", "-inf", "nan", "1e308", "-1e308", "-5", "7", "1e400", "x", "1e18"]
    out: list[tuple[str, bytes, bool, str | None]] = [("good", ("\n".join(lines) + "\n").encode(), False, None)]
    for _ in range(n):
        r = rng.randrange(1, len(lines))
        c = rng.choice(numeric)
        v = rng.choice(never_cells)
        cells = lines[r].split(",")
        if header[c] in ("seq", "messages", "late") and v in ("-5", "7"):
            continue  # station bookkeeping columns the figures do not read
        if v in ("7", "-5") and (
            header[c] in ("station_time", "time", "last_seen", "iteration", "dropped", "gaps", "restarts")
            or header[c].startswith("accel_")
        ):
            continue  # 7 is a fine time, count or acceleration (g), -5 a fine acceleration
        cells[c] = v
        out.append(
            (
                f"row {r} {header[c]} = {v}",
                ("\n".join(lines[:r] + [",".join(cells)] + lines[r + 1 :]) + "\n").encode(),
                header[c] not in ("seq", "messages", "late"),
                header[c],
            )
        )
    for _ in range(n // 4):
        cut = rng.randrange(len(lines[0]) + 1, len("\n".join(lines)))
        out.append((f"truncated at {cut}", "\n".join(lines).encode()[:cut], False, None))
    out.append(("short row", ("\n".join(lines[:3] + [",".join(lines[3].split(",")[:-4])]) + "\n").encode(), True, None))
    out.append(("foreign header", b"a,b,c\n1,2,3\n", True, None))
    out.append(("header only", (lines[0] + "\n").encode(), True, None))
    out.append(("huge cell", (lines[0] + "\n" + "9" * 200_000 + "\n").encode(), True, None))
    return out


# --- running one case ------------------------------------------------------------------------------
def _run_cli(argv: list[str]) -> tuple[int | None, str, str, BaseException | None]:
    out, err = io.StringIO(), io.StringIO()
    exc: BaseException | None = None
    code: int | None = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except BaseException as e:
            exc = e
    return code, out.getvalue(), err.getvalue(), exc


def _judge(case: str, path: Path, argv: list[str], must_fail: bool, problems: list[str]) -> None:
    t0 = time.perf_counter()
    code, _out, err, exc = _run_cli(argv)
    took = time.perf_counter() - t0
    FIGURES["inputs"] += 1
    if took > HANG_SECONDS:
        FIGURES["hangs"] += 1
        problems.append(f"{case}: took {took:.1f} s")
    if exc is not None or "Traceback" in err:
        FIGURES["crashes"] += 1
        problems.append(f"{case}: crashed: {exc!r} {err[-300:]}")
        return
    errors = [ln for ln in err.splitlines() if not ln.startswith("vmcbraid: warning: ")]
    if code == 0:
        FIGURES["accepted"] += 1
        if must_fail:
            FIGURES["silently accepted"] += 1
            problems.append(f"{case}: accepted a value that is never valid")
        elif errors:
            problems.append(f"{case}: exit 0 but stderr {errors}")
        return
    if code != 2 or len(errors) != 1:
        FIGURES["unclean"] += 1
        problems.append(f"{case}: exit {code}, stderr {err!r}")
        return
    m = _ERROR.match(errors[0])
    if not m or m.group("file") != str(path) or not (m.group("line") or ": " in m.group("rest")):
        FIGURES["unclean"] += 1
        problems.append(f"{case}: the error does not name the file and a line or key: {errors[0]!r}")
        return
    FIGURES["clean errors"] += 1


def _cases_for(kind: str, rng: random.Random) -> list[tuple[str, bytes, bool, str | None]]:
    if kind == "state":
        return _json_mutations(_state_text(), rng)
    return _mutations(TOML_BASES[kind](), rng, per_line=3 * SCALE)


# --- the file corpus -------------------------------------------------------------------------------
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", [*TOML_BASES, "state"])
def test_every_config_reader_under_a_hostile_corpus(tmp_path, kind):
    rng = random.Random(f"vmcbraid-fuzz-{kind}")
    problems: list[str] = []
    suffix = ".json" if kind == "state" else ".toml"
    cases = _cases_for(kind, rng)
    for n, (what, data, must_fail, _key) in enumerate(cases):
        path = tmp_path / f"case{n}{suffix}"
        path.write_bytes(data)
        _judge(f"{kind}: {what}", path, ["check", str(path)], must_fail, problems)
    FIGURES[f"inputs: {kind}"] += len(cases)
    assert not problems, "\n".join(problems[:20])


@pytest.mark.timeout(300)
def test_the_commands_that_read_the_files_under_the_same_corpus(tmp_path):
    """``solve`` (structure and --genome) and ``node run --experiment`` reject the same
    inputs as ``check``, with the same one line."""
    rng = random.Random("vmcbraid-fuzz-commands")
    problems: list[str] = []
    good_structure = tmp_path / "good.toml"
    good_structure.write_text(TOML_BASES["structure"]())
    runs = [
        ("structure", lambda p: ["solve", str(p)]),
        ("genome", lambda p: ["solve", str(good_structure), "--genome", str(p)]),
    ]
    for kind, argv in runs:
        cases = [c for c in _mutations(TOML_BASES[kind](), rng, per_line=SCALE)]
        cases = rng.sample(cases, min(len(cases), 150 * SCALE))
        for n, (what, data, must_fail, _key) in enumerate(cases):
            path = tmp_path / f"{kind}{n}.toml"
            path.write_bytes(data)
            _judge(f"{' '.join(argv(path)[:1])} {kind}: {what}", path, argv(path), must_fail, problems)
    assert not problems, "\n".join(problems[:20])


@pytest.mark.timeout(300)
@pytest.mark.parametrize("log, rows", [("growth-station.csv", 40), ("growth-RPN1.csv", 30)])
def test_log_readers_under_hostile_cells(tmp_path, log, rows):
    rng = random.Random(f"vmcbraid-fuzz-{log}")
    problems: list[str] = []
    cases = _csv_mutations(EXAMPLES / "logs" / log, rows, rng, 120 * SCALE)
    for n, (what, data, must_fail, _key) in enumerate(cases):
        path = tmp_path / f"case{n}.csv"
        path.write_bytes(data)
        _judge(f"{log}: {what}", path, ["check", str(path)], must_fail, problems)
    FIGURES[f"inputs: {log}"] += len(cases)
    # the commands that crashed on such cells (plot module, plot growth, dashboard --replay)
    station = log.startswith("growth-station")
    picked = [c for c in cases if c[2]][: 4 * SCALE] + [cases[0]]
    for n, (what, data, must_fail, _key) in enumerate(picked):
        path = tmp_path / f"plot{n}.csv"
        path.write_bytes(data)
        out = tmp_path / f"plot{n}.png"
        _judge(
            f"plot module {log}: {what}",
            path,
            ["plot", "module", str(path), "-o", str(out), "--module", "RPN1"],
            must_fail,
            problems,
        )
        if station:
            _judge(
                f"plot growth {log}: {what}", path, ["plot", "growth", str(path), "-o", str(out)], must_fail, problems
            )
        if must_fail:  # a good log would be served until stopped: only bad ones go to the CLI
            _judge(
                f"dashboard --replay {log}: {what}",
                path,
                ["station", "dashboard", "--replay", str(path), "--port", "1"],
                True,
                problems,
            )
    assert not problems, "\n".join(problems[:20])


def test_recordings_under_hostile_messages(tmp_path):
    from vmcbraid.views.logs import load_log, write_recording

    good = tmp_path / "good.jsonl"
    write_recording(good, load_log(EXAMPLES / "logs" / "growth-station.csv").entries[:10])
    lines = good.read_text().splitlines()
    problems: list[str] = []
    hostile = [
        '{"record": 1}',
        '{"record": {"module": "RPN1"}}',
        "[1, 2]",
        "{",
        "NaN",
        '{"station_time": Infinity, "record": {}}',
        "[" * 5000,
        '{"parents": 5, "record": ' + json.dumps(json.loads(lines[1])["record"]) + "}",
    ]
    rec = json.loads(lines[1])
    for field, v in [
        ("time", float("inf")),
        ("R", -5),
        ("V", [1e308, 0]),
        ("iteration", 1e18),
        ("module", "../x"),
        ("S_m", "x"),
    ]:
        r = {**rec, "record": {**rec["record"], field: v}}
        hostile.append(json.dumps(r))
    for n, h in enumerate(hostile):
        path = tmp_path / f"r{n}.jsonl"
        path.write_text("\n".join(lines[:3] + [h] + lines[3:]) + "\n")
        _judge(f"recording: {h[:40]}", path, ["check", str(path)], True, problems)
    assert not problems, "\n".join(problems)


# --- hypothesis: any document, any text --------------------------------------------------------------
_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=40),
    st.sampled_from(
        [
            "RPN1",
            "RPN1-1",
            "RPN2-2",
            "paper",
            "edge",
            "L0",
            "L2",
            "suggested",
            "tilt",
            "add_module",
            "shelf",
            "window",
            "reach",
        ]
    ),
)
_values = st.recursive(
    _scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(["id", "x", "parent", "at"]), inner, max_size=3)
    ),
    max_leaves=12,
)
_KEYS = [
    "id",
    "parent",
    "level",
    "light",
    "tilt",
    "at",
    "action",
    "module",
    "tx",
    "rx",
    "led",
    "threshold",
    "queue_len",
    "l_max",
    "sigma",
    "R0",
    "V0",
    "wait_min",
    "wait_max",
    "duration",
    "seed",
    "name",
    "start",
    "end",
    "x",
    "environment",
    "budget",
    "weights",
    "target",
    "count",
    "position",
    "generations",
    "alpha",
]


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


@st.composite
def _documents(draw: st.DrawFn) -> tuple[str, str]:
    kind = draw(
        st.sampled_from(["genome", "structure", "wiring", "scenario", "connectivity", "experiment", "slots", "evolve"])
    )
    top = draw(st.dictionaries(st.sampled_from(_KEYS), _values, max_size=4))
    out = [f'format = "vmcbraid.{kind}"', "version = 1"] + [
        f"{k} = {_toml_value(v)}" for k, v in top.items() if k not in ("format", "version")
    ]
    for table in draw(
        st.lists(
            st.sampled_from(
                [
                    "module",
                    "event",
                    "parent",
                    "leaf",
                    "slot",
                    "constants",
                    "link",
                    "decoder.edge",
                    "environment",
                    "evaluation",
                    "objective.weights",
                    "variants.lamp",
                    "optimiser.fixed",
                ]
            ),
            max_size=4,
        )
    ):
        body = draw(st.dictionaries(st.sampled_from(_KEYS), _values, min_size=1, max_size=4))
        header = (
            f"[[{table}]]" if table in ("module", "event", "parent", "leaf", "slot", "variants.lamp") else f"[{table}]"
        )
        out += [header] + [f"{k} = {_toml_value(v)}" for k, v in body.items()]
    return kind, "\n".join(out) + "\n"


_EMPTY = tempfile.TemporaryDirectory(prefix="vmcbraid-fuzz-")  # removed when the run ends
_EMPTY_FOLDER = Path(_EMPTY.name)


def _parse(kind: str, text: str, source: str) -> object:
    from vmcbraid.evolve.config import parse_evolve_config
    from vmcbraid.hardware.wiring import parse_wiring
    from vmcbraid.model.genome import Experiment
    from vmcbraid.model.structure import parse_structure
    from vmcbraid.station.connectivity import parse_connectivity
    from vmcbraid.twin.scenario import parse_scenario
    from vmcbraid.views.slots import parse_slots_file

    return {
        "genome": Genome.from_toml,
        "structure": parse_structure,
        "wiring": parse_wiring,
        "scenario": parse_scenario,
        "connectivity": parse_connectivity,
        "experiment": Experiment.from_toml,
        "slots": parse_slots_file,
        "evolve": lambda t, s: parse_evolve_config(t, s, base_dir=_EMPTY_FOLDER),  # its file names resolve to nothing
        "state": NodeState.from_text,
    }[kind](text, source)


def _only_config_errors(kind: str, text: str) -> None:
    FIGURES["inputs"] += 1
    FIGURES["inputs: hypothesis"] += 1
    try:
        _parse(kind, text, "h.toml")
    except ConfigError as exc:
        line = f"vmcbraid: error: {exc}"
        assert "\n" not in line and line.startswith("vmcbraid: error: h.toml"), line
        assert len(line) < 600, line
        FIGURES["clean errors"] += 1
    else:
        FIGURES["accepted"] += 1


@settings(
    max_examples=150 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
@given(_documents())
def test_any_document_gives_a_value_or_one_located_error(doc):
    _only_config_errors(*doc)


@settings(max_examples=100 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(
        ["genome", "structure", "wiring", "scenario", "connectivity", "experiment", "slots", "evolve", "state"]
    ),
    st.text(max_size=300),
)
def test_any_text_gives_a_value_or_one_located_error(kind, text):
    _only_config_errors(kind, text)


# --- command-line values ------------------------------------------------------------------------------
_RANGE = re.compile(
    r"(?:in |, )(?P<lo_b>[\[(])(?P<lo>-?[\d.e+]+), (?P<hi>-?[\d.e+]+)(?P<hi_b>[\])])"
    r"|(?P<a>-?[\d.e+_]+)\.\.(?P<b>2\*\*63-1|[\d.e+_]+)"
    r"|N >= (?P<n>\d+)"
    r"|(?P<one>1) or (?P<two>2)"
)
HOSTILE_NUMBERS = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e400",
    "-1",
    "0",
    "1",
    "0.5",
    "70000",
    "65535",
    "100000000000000000000000000000",
    "x",
    "",
    "0x10",
    "1_000",
    " 5 ",
    "-0",
    "3.0",
    "1e-9",
    "99999999999",
]


def _numeric_options() -> list[tuple[list[str], str, str, object]]:
    """(command path, option, help, type) of every option with a type= function."""
    import argparse

    out = []

    def walk(p: argparse.ArgumentParser, path: list[str]) -> None:
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, path + [name])
            elif a.type in (int, float):
                raise AssertionError(
                    f"{' '.join(path)} {a.option_strings}: a bare {a.type.__name__} type has no range; use vmcbraid.cli._args"
                )
            elif a.type is not None and a.option_strings and getattr(a.type, "__name__", "") in ("number", "integer"):
                out.append((path, a.option_strings[-1], a.help or "", a.type))

    walk(build_parser(), [])
    return out


def _documented_range(help_text: str) -> tuple[float, float, bool, bool]:
    m = _RANGE.search(help_text)
    assert m, f"no documented range in {help_text!r}"
    if m.group("lo") is not None:
        return float(m.group("lo")), float(m.group("hi")), m.group("lo_b") == "(", m.group("hi_b") == ")"
    if m.group("a") is not None:
        b = m.group("b")
        return (
            float(m.group("a").replace("_", "")),
            float(2**63 - 1 if b == "2**63-1" else b.replace("_", "")),
            False,
            False,
        )
    if m.group("n") is not None:
        return float(m.group("n")), float(2**53), False, False
    return 1.0, 2.0, False, False


def test_every_numeric_option_has_a_documented_range_and_keeps_to_it():
    options = _numeric_options()
    assert len(options) >= 25  # every subcommand's numbers
    problems = []
    required = {  # what each command needs so that only the option under test can fail
        ("node", "run"): ["--genome", "g", "--state", "s", "--log", "l"],
        ("node", "calibrate"): ["--wiring", "w", "--dark"],
        ("station", "dashboard"): ["--replay", "r"],
        ("solve",): ["s.toml"],
        ("twin", "run"): ["s.toml"],
        ("plot", "module"): ["l.csv", "-o", "o.png"],
        ("plot", "growth"): ["l.csv", "-o", "o.png"],
        ("station", "next"): ["--csv", "x.csv"],
        ("evolve", "run"): ["c.toml", "--out", "o"],
        ("evolve", "check"): ["d"],
        ("twin", "from-run"): ["r", "-o", "o.toml"],
        ("twin", "fit"): ["r", "--scenario", "s.toml", "-o", "o.toml"],
        ("plot", "evolution"): ["d", "-o", "o.png"],
        ("evolve", "explain"): ["d"],
        ("evolve", "map"): ["c.toml", "--out", "o"],
        ("evolve", "front"): ["c.toml", "--out", "o"],
    }
    parser = build_parser()  # one parser for every case: parsing never changes it
    for path, opt, help_text, _type in options:
        lo, hi, lo_open, hi_open = _documented_range(help_text)
        for value in HOSTILE_NUMBERS:
            argv = [*path, *required.get(tuple(path), []), f"{opt}={value}"]
            err = io.StringIO()
            FIGURES["inputs"] += 1
            FIGURES["inputs: command-line values"] += 1
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                parsed = parse_args(parser, argv)
            if isinstance(parsed, int):
                lines = err.getvalue().splitlines()
                ok = parsed == 2 and len(lines) == 1 and lines[0].startswith(f"vmcbraid: error: {opt}: ")
                FIGURES["clean errors" if ok else "unclean"] += 1
                if not ok:
                    problems.append(f"{argv}: {err.getvalue()!r}")
                continue
            FIGURES["accepted"] += 1
            got = getattr(parsed, opt.lstrip("-").replace("-", "_"))
            got = got[-1] if isinstance(got, list) else got
            inside = (lo < got if lo_open else lo <= got) and (got < hi if hi_open else got <= hi)
            if not inside:
                FIGURES["silently accepted"] += 1
                problems.append(f"{argv}: accepted {got!r} outside the documented {lo}..{hi} ({help_text})")
    assert not problems, "\n".join(problems[:20])


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "argv, words",
    [
        (["station", "listen", "--duration", "inf", "--no-csv"], "--duration: expected a finite number"),
        (
            ["station", "dashboard", "--replay", "x.csv", "--port", "70000"],
            "--port: 70000 is out of range; expected an integer in [1, 65535]",
        ),
        (["station", "dashboard", "--replay", "x.csv", "--port", "-1"], "--port: -1 is out of range"),
        (
            ["solve", "examples/paper-five-modules.toml", "--tolerance", "inf"],
            "--tolerance: expected a finite number in [0, 1]",
        ),
        (
            ["node", "run", "--genome", "g", "--state", "s", "--log", "l", "--module", "R" * 300],
            "--module: expected a module id",
        ),
        (["twin", "run", "x.toml", "--speed", "nan"], "--speed: expected a finite number in [0.001, 1000000]"),
    ],
)
def test_cli_values_through_a_real_process(argv, words):
    r = subprocess.run([*VMCBRAID, *argv], capture_output=True, text=True, timeout=60, cwd=ROOT)  # a hang raises
    FIGURES["inputs"] += 1
    FIGURES["inputs: real processes"] += 1
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("vmcbraid: error: ") and words in lines[0], r.stderr
    FIGURES["clean errors"] += 1


@pytest.mark.timeout(120)
def test_hostile_files_through_a_real_process(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    deep = tmp_path / "deep.toml"
    deep.write_text(
        'format = "vmcbraid.connectivity"\nversion = 1\n[[module]]\nid = "A"\nparent = '
        + "[" * 3000
        + "]" * 3000
        + "\n"
    )
    bad_parent = tmp_path / "p.toml"
    bad_parent.write_text(
        'format = "vmcbraid.structure"\nversion = 1\n[[module]]\nid = "A"\n[[module]]\nid = "B"\nparent = [1]\n'
    )
    csv = tmp_path / "inf.csv"
    lines = (EXAMPLES / "logs" / "growth-RPN1.csv").read_text().splitlines()[:5]
    header = lines[0].split(",")
    cells = lines[2].split(",")
    cells[header.index("iteration")] = "inf"
    csv.write_text("\n".join(lines[:2] + [",".join(cells)] + lines[3:]) + "\n")
    for argv, words in [
        (["solve", str(fifo)], "is a FIFO"),
        (["check", str(deep)], "nested deeper than 16 levels"),
        (["solve", str(bad_parent)], "module[1].parent: expected a list of leaf ports"),
        (["plot", "module", str(csv), "-o", str(tmp_path / "x.png")], "column 'iteration': 'inf' is out of range"),
        (
            ["plot", "module", str(EXAMPLES / "logs" / "growth-RPN1.csv"), "-o", "/proc/no/such/x.png"],
            "/proc/no/such/x.png: -o: cannot be written",
        ),
    ]:
        r = subprocess.run([*VMCBRAID, *argv], capture_output=True, text=True, timeout=60)
        FIGURES["inputs"] += 1
        FIGURES["inputs: real processes"] += 1
        assert r.returncode == 2 and "Traceback" not in r.stderr, (argv, r.stderr)
        assert len(r.stderr.splitlines()) == 1 and words in r.stderr, (argv, r.stderr)
        FIGURES["clean errors"] += 1


# --- the figures --------------------------------------------------------------------------------------
@pytest.fixture(scope="module", autouse=True)
def _report():
    t0 = time.perf_counter()
    yield
    for k in ("crashes", "hangs", "silently accepted", "unclean"):
        FIGURES[k] += 0  # present in the report even when none happened
    FIGURES["seconds"] = round(time.perf_counter() - t0, 1)
    FIGURES["scale"] = SCALE
    target = Path(os.environ.get("VMCBRAID_FUZZ_REPORT") or ROOT / "test-artifacts" / "fuzz-files.json")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(dict(sorted(FIGURES.items())), indent=2) + "\n")
