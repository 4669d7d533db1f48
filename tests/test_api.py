"""The Python API (docs/api.md): the notebook session as written there, and each function
against the command line it stands for, with its bad-input error."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest

import vmcbraid
from conftest import EXAMPLES, ROOT, VMCBRAID
from vmcbraid.cli import main
from vmcbraid.model import ConfigError, Genome, Solution, Structure
from vmcbraid.telemetry.schema import RECORD_COLUMNS, STATION_CSV_COLUMNS, TEXT_COLUMNS

SESSION_MARK = "<!-- the notebook session: tests/test_api.py runs this block"
API_NAMES = [
    "load_structure",
    "load_genome",
    "solve",
    "steady_states",
    "load_scenario",
    "run_scenario",
    "read_log",
    "module_figure",
    "growth_figure",
    "save_figure",
]


def python_block_after(text: str, mark: str | None = None) -> str:
    """The ```python block right after the line starting with ``mark`` (or the only one)."""
    lines = text.splitlines()
    if mark is None:
        starts = [i for i, ln in enumerate(lines) if ln.strip() == "```python"]
        assert len(starts) == 1, f"expected one python block, found {len(starts)}"
        i = starts[0]
    else:
        [m] = [i for i, ln in enumerate(lines) if ln.startswith(mark)]
        i = m + 1
        assert lines[i].strip() == "```python", f"the line after the mark is {lines[i]!r}, not a python block"
    end = lines.index("```", i + 1)
    return "\n".join(lines[i + 1 : end]) + "\n"


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Run docs/api.md's notebook session as it is written, in an empty folder."""
    block = python_block_after((ROOT / "docs" / "api.md").read_text(encoding="utf-8"), SESSION_MARK)
    folder = tmp_path_factory.mktemp("notebook")
    ns: dict = {}
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(block, "docs/api.md (the notebook session)", "exec"), ns)
    finally:
        os.chdir(cwd)
    return {"block": block, "folder": folder, "ns": ns, "stdout": out.getvalue()}


# --- the session of docs/api.md -----------------------------------------------------------------


@pytest.mark.slow
def test_the_notebook_session_of_docs_api_md_runs_and_makes_what_it_says(session):
    block, folder, ns = session["block"], session["folder"], session["ns"]
    code = [ln for ln in block.splitlines() if ln.strip()]
    assert len(code) == 5 and code[0] == "import vmcbraid"
    df = ns["df"]
    assert len(df) > 100 and list(df.columns) == STATION_CSV_COLUMNS
    assert set(df["module"]) == {"RPN1", "RPN2", "RPN3", "RPN4", "RPN5"}  # auto-grow to 5 in 10 minutes
    assert df["station_time"].max() <= 600.0 + 1e-9 and df["R"].between(0.0, 3.0).all()
    # the printed column: each module's last resource, the root's R0 = 1
    printed = dict(re.findall(r"^(RPN\d)\s+([0-9.]+)$", session["stdout"], re.M))
    assert sorted(printed) == ["RPN1", "RPN2", "RPN3", "RPN4", "RPN5"] and float(printed["RPN1"]) == pytest.approx(1.0)
    run = ns["run"]
    assert run.out == Path("run") and run.station_csv == Path("run/station.csv")
    assert (folder / "run" / "station.csv").is_file() and run.summary["time"] == 600.0
    png = folder / "growth.png"
    w, h = png_size(png)
    assert w == round(7.2 * 150) and 300 <= h <= 3000  # two journal columns at dpi 150
    assert png.stat().st_size > 20_000


def test_the_readme_shows_the_same_session():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    docs = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    assert python_block_after(readme) == python_block_after(docs, SESSION_MARK)
    assert "(docs/api.md)" in readme and "(api.md)" in (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")


def test_docs_api_md_names_every_function_and_each_has_a_docstring_example():
    docs = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    for name in API_NAMES:
        assert f"`{name}(" in docs, name
        doc = getattr(vmcbraid, name).__doc__
        assert doc and "Example::" in doc and f"vmcbraid.{name}(" in doc, name


# --- import vmcbraid ----------------------------------------------------------------------------


def test_import_vmcbraid_is_cheap_and_its_names_load_on_use():
    heavy = ["numpy", "pandas", "matplotlib", "dash", "zmq", "vmcbraid.api", "vmcbraid.twin", "vmcbraid.views"]
    code = (
        "import sys, json, vmcbraid\n"
        f"heavy = {heavy!r}\n"
        "before = [m for m in heavy if m in sys.modules]\n"
        "names = dir(vmcbraid)\n"
        "solve = vmcbraid.solve\n"
        "after = [m for m in heavy if m in sys.modules]\n"
        "try:\n    vmcbraid.nosuch\n    missing = None\n"
        "except AttributeError as exc:\n    missing = str(exc)\n"
        "print(json.dumps({'before': before, 'after': after, 'names': names, 'all': vmcbraid.__all__,"
        " 'missing': missing, 'same': solve is vmcbraid.api.solve}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["before"] == []
    assert "vmcbraid.api" in doc["after"] and "pandas" not in doc["after"] and "matplotlib" not in doc["after"]
    assert set(API_NAMES) <= set(doc["all"]) and set(doc["all"]) <= set(doc["names"])
    assert doc["missing"] == "module 'vmcbraid' has no attribute 'nosuch'" and doc["same"] is True


# --- structures and genomes ---------------------------------------------------------------------


def _cli_json(capsys, *argv: str) -> dict:
    capsys.readouterr()
    main(list(argv))
    return json.loads(capsys.readouterr().out)


def test_solve_and_steady_states_give_what_vmcbraid_solve_prints(capsys):
    path = EXAMPLES / "paper-five-modules.toml"
    sol = vmcbraid.solve(str(path))
    assert isinstance(sol, Solution)
    cli = _cli_json(capsys, "solve", str(path), "--json")
    assert sol.free_leaf_R == pytest.approx(cli["free_leaf_R"]) and sol.suggestion.port == cli["suggestion"]["port"]
    loops = EXAMPLES / "two-parents.toml"
    res = vmcbraid.steady_states(loops, starts=64, seed=1)
    cli = _cli_json(capsys, "solve", str(loops), "--json", "--starts", "64", "--seed", "1")
    mine = res.to_json()
    assert res.history_dependent and len(res.states) == 2
    for key in ("states", "suggestions", "reached", "starts", "method", "free_leaf_R"):
        assert mine[key] == cli[key], key


def test_load_structure_and_its_constants_reach_solve(tmp_path):
    structure, constants = vmcbraid.load_structure(EXAMPLES / "paper-five-modules.toml")
    assert isinstance(structure, Structure) and structure.ids[0] == "RPN1" and constants.sigma == pytest.approx(1 / 16)
    # a file's own [constants] are used: l_max = 4 with six free leaves also warns, as `solve` does
    text = (EXAMPLES / "paper-five-modules.toml").read_text().replace("l_max = 16", "l_max = 4")
    small = tmp_path / "small.toml"
    small.write_text(text)
    st, c4 = vmcbraid.load_structure(small)
    assert c4.sigma == pytest.approx(1 / 4)
    with pytest.warns(UserWarning, match=r"small\.toml: .*l_max"):
        from_file = vmcbraid.solve(small)
    assert pytest.approx(vmcbraid.solve(st, constants=c4).S) == from_file.S
    # a Structure object alone follows the default rule (sigma 1/16): a quarter of the success
    assert vmcbraid.solve(st).S["RPN1"] == pytest.approx(from_file.S["RPN1"] / 4)


def test_bad_structure_or_genome_is_one_error_naming_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "vmcbraid.structure"\nversion = 1\n[[module]]\nid = "RPN1"\nlevel = "L9"\n')
    for call in (vmcbraid.load_structure, vmcbraid.solve, vmcbraid.steady_states):
        with pytest.raises(ConfigError) as err:
            call(bad)
        assert str(err.value).startswith(f"{bad}:5: module[0].level: level 'L9'")
    with pytest.raises(ConfigError, match=r"nosuch\.toml: file not found"):
        vmcbraid.solve(tmp_path / "nosuch.toml")
    loops = EXAMPLES / "two-parents.toml"
    with pytest.raises(ConfigError, match=r"^starts: 0 is out of range; expected an integer in \[1, 1000000\]"):
        vmcbraid.steady_states(loops, starts=0)
    with pytest.raises(ConfigError, match=r"^seed: expected an integer .*found 1\.5"):
        vmcbraid.steady_states(loops, seed=1.5)
    with pytest.raises(ConfigError, match=r"^max_iterations: 0 is out of range"):
        vmcbraid.solve(loops, max_iterations=0)
    genome = tmp_path / "g.toml"
    genome.write_text((EXAMPLES / "genome-paper.toml").read_text().replace("format", "formt", 1))
    with pytest.raises(ConfigError, match=re.escape(str(genome))):
        vmcbraid.solve(EXAMPLES / "paper-five-modules.toml", genome)


def test_load_genome_is_the_papers_by_default_and_reads_a_file(tmp_path):
    assert vmcbraid.load_genome() is Genome.PAPER
    assert vmcbraid.load_genome(EXAMPLES / "genome-paper.toml") == Genome.PAPER
    assert vmcbraid.load_genome(str(EXAMPLES / "genome-paper.toml")) == Genome.PAPER
    bad = tmp_path / "genome.toml"
    bad.write_text('format = "vmcbraid.genome"\nversion = 1\nbeta = "two"\n')
    with pytest.raises(ConfigError) as err:
        vmcbraid.load_genome(bad)
    assert str(err.value).startswith(f"{bad}:")


# --- the twin -----------------------------------------------------------------------------------


def test_load_scenario_by_name_or_file_and_its_errors(tmp_path):
    sc = vmcbraid.load_scenario("autogrow")
    assert sc.name == "autogrow" and [m.id for m in sc.modules] == ["RPN1"]
    assert vmcbraid.load_scenario(EXAMPLES / "scenarios" / "autogrow.toml").duration == sc.duration
    with pytest.raises(
        ConfigError,
        match=r"^autogro: file not found; .*built-in scenario \(autogrow, calibration-room, characterisation",
    ):
        vmcbraid.load_scenario("autogro")
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (EXAMPLES / "scenarios" / "autogrow.toml").read_text().replace("duration = 3600.0", "duration = -1.0")
    )
    with pytest.raises(ConfigError) as err:
        vmcbraid.load_scenario(bad)
    assert str(err.value).startswith(f"{bad}:8: duration:")


@pytest.mark.slow
def test_run_scenario_writes_what_twin_run_writes(session, tmp_path):
    r = subprocess.run(
        VMCBRAID + ["twin", "run", "autogrow", "--until", "600", "--out", "cli", "--json", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    api, cli = session["folder"] / "run", tmp_path / "cli"
    assert sorted(p.name for p in api.iterdir()) == sorted(p.name for p in cli.iterdir())
    mine, theirs, printed = (
        json.loads((api / "summary.json").read_text()),
        json.loads((cli / "summary.json").read_text()),
        json.loads(r.stdout),
    )
    for s in (mine, theirs, printed):
        s.pop("wall_seconds")
    assert mine == theirs == printed and mine == {
        k: v for k, v in session["ns"]["run"].summary.items() if k != "wall_seconds"
    }
    for name in ("structure.toml", "connectivity.toml", "world.jsonl"):
        assert (api / name).read_text() == (cli / name).read_text(), name
    # the same station log, but for each boot's random id and the folder named in the events
    a, c = vmcbraid.read_log(api), vmcbraid.read_log(cli)
    same = [k for k in a.columns if k not in ("boot_id", "events")]
    assert a[same].equals(c[same])
    assert (a["events"].str.replace("run/", "X/") == c["events"].str.replace("cli/", "X/")).all()


def test_run_scenario_without_files_with_a_genome_and_its_errors(tmp_path):
    sc = vmcbraid.load_scenario("autogrow")
    genome = tmp_path / "genome.toml"
    genome.write_text((EXAMPLES / "genome-paper.toml").read_text())
    run = vmcbraid.run_scenario(sc, genome=genome, until=30)
    assert run.out is None and run.station_csv is None and run.summary["time"] == 30.0 and run.twin.finished
    assert run.twin.scenario.genome == Genome.PAPER and run.summary["modules"] and list(tmp_path.iterdir()) == [genome]
    with pytest.raises(ConfigError, match=r"^until: -1 is out of range; expected a number in \[0, 1000000000\]"):
        vmcbraid.run_scenario(sc, until=-1)
    with pytest.raises(ConfigError, match=r"^until: expected a number .*found the string '600'"):
        vmcbraid.run_scenario(sc, until="600")
    with pytest.raises(ConfigError, match=r"^speed: 0 is out of range; expected a number in \(0, 1000000\]"):
        vmcbraid.run_scenario(sc, speed=0)
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'none.toml'}: file not found")):
        vmcbraid.run_scenario(sc, genome=tmp_path / "none.toml")
    with pytest.raises(ConfigError, match=r"^autogro: file not found"):
        vmcbraid.run_scenario("autogro", out=tmp_path / "never")
    assert not (tmp_path / "never").exists()


# --- logs ---------------------------------------------------------------------------------------


def test_read_log_keeps_every_column_with_text_as_text(session, tmp_path):
    station = vmcbraid.read_log(EXAMPLES / "logs" / "growth-station.csv")
    assert list(station.columns) == STATION_CSV_COLUMNS and len(station) == 425
    assert station.attrs["kind"] == "station" and station["parents"].iloc[-1] != ""
    # a module CSV of the twin: the node's extra columns (calibration, sensor health) are kept
    module = vmcbraid.read_log(session["folder"] / "run" / "RPN1.csv")
    assert list(module.columns[: len(RECORD_COLUMNS)]) == RECORD_COLUMNS and "light_ok_1" in module.columns
    assert module.attrs["kind"] == "module" and (module["module"] == "RPN1").all()
    # ids and checksums that look like numbers stay text; empty text is "", an empty number NaN
    text = (EXAMPLES / "logs" / "growth-RPN1.csv").read_text().replace("52e6b438", "00012345")
    digits = tmp_path / "digits.csv"
    digits.write_text(text)
    df = vmcbraid.read_log(digits)
    assert (df["boot_id"] == "00012345").all() and df["genome_checksum"].iloc[0] == "8c637de1d389ac32"
    assert (df["events"] != "").any() and (df["events"] == "").any() and df["R_in_1"].isna().all()
    assert all(df[c].map(type).eq(str).all() for c in df.columns if c in TEXT_COLUMNS)


def test_read_log_reads_a_recording_and_a_run_folder(session, tmp_path):
    from vmcbraid.views.logs import load_log as entries
    from vmcbraid.views.logs import write_recording

    csv_path = EXAMPLES / "logs" / "growth-station.csv"
    rec = tmp_path / "growth.jsonl"
    write_recording(rec, entries(csv_path).entries)
    a, b = vmcbraid.read_log(rec), vmcbraid.read_log(csv_path)
    assert a.attrs["kind"] == "recording" and list(a.columns) == STATION_CSV_COLUMNS and len(a) == len(b)
    assert (a["R"] == b["R"]).all() and (a["parents"] == b["parents"]).all()
    kept = [c for c in STATION_CSV_COLUMNS if c not in ("inferred_parents", "seq", "messages", "late", "clock_step")]
    assert (a[kept].dtypes == b[kept].dtypes).all()  # what a recording carries, typed as the CSV's
    folder = vmcbraid.read_log(session["folder"] / "run")
    assert folder.equals(session["ns"]["df"])


def test_bad_logs_give_the_readers_own_error(session, tmp_path):
    from vmcbraid.views.logs import load_log as checked

    cut = tmp_path / "cut.csv"
    cut.write_bytes((session["folder"] / "run" / "station.csv").read_bytes()[:200_000])
    with pytest.raises(ConfigError) as mine:
        vmcbraid.read_log(cut)
    with pytest.raises(ConfigError) as theirs:
        checked(cut)
    assert str(mine.value) == str(theirs.value) and re.match(
        rf"{re.escape(str(cut))}:\d+: truncated or malformed row", str(mine.value)
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(empty))}: is a folder without station.csv"):
        vmcbraid.read_log(empty)
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(foreign))}:1: not a vmcbraid module or station CSV"):
        vmcbraid.read_log(foreign)


# --- figures ------------------------------------------------------------------------------------


def test_module_figure_from_a_log_with_slots(session):
    fig = vmcbraid.module_figure(
        EXAMPLES / "logs" / "growth-RPN1.csv", slots=str(EXAMPLES / "logs" / "growth-slots.toml")
    )
    assert len(fig.axes) == 5
    assert {"lamp left", "lamp right"} <= {t.get_text() for ax in fig.axes for t in ax.texts}
    fig = vmcbraid.module_figure(EXAMPLES / "logs" / "growth-RPN1.csv", slots="A=0:50,B=50:100", title="mine")
    assert {"A", "B"} <= {t.get_text() for ax in fig.axes for t in ax.texts} and fig._suptitle.get_text() == "mine"
    from vmcbraid.views.slots import Slot

    fig = vmcbraid.module_figure(session["folder"] / "run", "RPN2", slots=[Slot("early", 130, 200)])
    assert "early" in {t.get_text() for ax in fig.axes for t in ax.texts}


def test_module_figure_errors_name_the_file_and_the_choice(session):
    run = session["folder"] / "run"
    with pytest.raises(ConfigError, match=r"station\.csv: the log holds modules RPN1, .*; choose one with module="):
        vmcbraid.module_figure(run)
    with pytest.raises(ConfigError, match=r"station\.csv: module 'RPN9' is not in the log"):
        vmcbraid.module_figure(run, "RPN9")
    with pytest.raises(ConfigError, match=r"slots"):
        vmcbraid.module_figure(run / "RPN1.csv", slots="A=5:1")


def test_growth_figure_at_times_and_its_errors(tmp_path):
    log = EXAMPLES / "logs" / "growth-station.csv"
    for at in ("30,100,200", [30, 100, 200]):
        fig = vmcbraid.growth_figure(log, at=at)
        panels = [ax.get_title() for ax in fig.axes if ax.get_title()]
        assert [p.split("\n")[0] for p in panels] == ["t = 30 s", "t = 100 s", "t = 200 s"]
    with pytest.raises(ConfigError, match=r"growth-RPN1\.csv: the growth figure needs a station CSV"):
        vmcbraid.growth_figure(EXAMPLES / "logs" / "growth-RPN1.csv")
    with pytest.raises(ConfigError, match=r"^at: expected seconds, mm:ss or h:mm:ss"):
        vmcbraid.growth_figure(log, at="soon")


@pytest.mark.slow
def test_save_figure_writes_each_format_and_refuses_others(tmp_path):
    fig = vmcbraid.growth_figure(
        EXAMPLES / "logs" / "growth-station.csv", style=vmcbraid.FigureStyle(width=3.5, dpi=100)
    )
    png = vmcbraid.save_figure(fig, tmp_path / "g.png", vmcbraid.FigureStyle(width=3.5, dpi=100))
    assert png_size(png)[0] == 350
    assert vmcbraid.save_figure(fig, str(tmp_path / "g.svg")).read_text().lstrip().startswith(("<?xml", "<svg"))
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'g.gif'}: unknown figure format '.gif'")):
        vmcbraid.save_figure(fig, tmp_path / "g.gif")


def test_steady_states_from_a_state_that_is_not_there_is_one_clear_error(tmp_path):
    with pytest.raises(vmcbraid.ConfigError) as e:
        vmcbraid.steady_states(EXAMPLES / "two-parents.toml", from_state=tmp_path / "no-such-run")
    assert "no-such-run" in str(e.value)
