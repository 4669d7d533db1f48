"""A new user's path through the commands (issue 10): the twin run table, Ctrl-C on a real
process, busy ports held by another socket, the bounded demo, quiet stations after the
twin's own events."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from conftest import ROOT, VMCBRAID, StepClock, free_port, wait_for
from vmcbraid.cli import main
from vmcbraid.cli._story import describe_event
from vmcbraid.cli.demo import fitting_speed

# whole journeys through the CLI in real processes: left out of make test-fast
pytestmark = pytest.mark.slow

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _cli(*args: str) -> list[str]:
    return [*VMCBRAID, *args]


def test_twin_table_has_a_header_and_stays_aligned(capsys):
    assert main(["twin", "run", "autogrow", "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = lines[1]
    assert re.match(r"\s*at\s+shares at\s+event\s+suggestion\s+free-leaf shares", head)
    col = head.index("suggestion")
    rows = [ln for ln in lines[2:] if not ln.startswith("auto-grow")]
    assert len(rows) == 2 and any("[lamp moves right]" in r for r in rows)
    for r in rows:  # the suggestion column starts at the same place in every row
        assert re.match(r"RPN\d+-\d ", r[col:]), r
    # the start row says when its shares were taken (after modules were grown), not "0 s"
    assert rows[0].split()[:2] == ["00:00", "30:00"]
    assert main(["twin", "run", "interactive-growth", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "[D] tilt RPN3 by 120°" in out and "[B] add L1 module RPN2 at RPN1-1 (suggested)" in out


def test_describe_events():
    assert describe_event("tilt", {"module": "RPN3", "lean": 120.0}) == "tilt RPN3 by 120°"
    assert describe_event("lamp", {"id": "left", "on": True}) == "lamp left on"
    assert describe_event("ambient", {"value": 0.25}) == "room light 0.25"
    assert describe_event("crash", {"module": "RPN2", "down": 30.0}) == "crash RPN2, back after 30 s"


def test_ctrl_c_on_twin_run_keeps_what_ran(tmp_path):
    """A real SIGINT to a real `twin run --out` process: summary, structure, tables and CSVs stay."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        _cli("twin", "run", "interactive-growth", "--speed", "150", "--out", str(out), "--no-progress"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=tmp_path,
    )
    try:
        station = out / "station.csv"
        wait_for(  # until RPN2 (braided on at 10:00) has run a while
            lambda: station.exists() and station.read_text().count(",RPN2,") >= 30,
            what="the run reaching RPN2",
            check=lambda: proc.poll() is None or pytest.fail(f"the run ended: {proc.stderr.read()}"),
        )
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert re.search(r"vmcbraid twin: interrupted at \d+ s of 3000 s", stderr), stderr
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 600 < summary["time"] < 3000
    assert [e["label"] for e in summary["events"]][:2] == ["A", "B"]
    assert "INTERRUPTED" in stdout and "[B] add L1 module RPN2" in stdout
    assert (out / "structure.toml").read_text().count("[[module]]") == 2
    df = pd.read_csv(out / "station.csv")
    assert df["station_time"].max() == pytest.approx(summary["time"], abs=1.0)
    assert set(df["module"]) == {"RPN1", "RPN2"}
    assert len(pd.read_csv(out / "RPN2.csv")) > 10


def _held_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s


def test_a_busy_port_given_is_one_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where the demo would keep its run
    held = _held_port()
    port = str(held.getsockname()[1])
    try:
        assert (
            main(
                [
                    "twin",
                    "run",
                    "characterisation",
                    "--dashboard",
                    "--port",
                    port,
                    "--linger",
                    "0",
                    "--no-progress",
                    "--out",
                    str(tmp_path / "r"),
                ]
            )
            == 2
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"vmcbraid: error: --port: cannot listen on 127.0.0.1:{port}")
        assert "pick another --port" in err[0]
        assert not (tmp_path / "r").exists()  # nothing written before the error
        assert (
            main(
                [
                    "station",
                    "dashboard",
                    "--replay",
                    str(ROOT / "examples/logs/growth-station.csv"),
                    "--port",
                    port,
                    "--duration",
                    "1",
                ]
            )
            == 2
        )
        assert "vmcbraid: error: --port: cannot listen" in capsys.readouterr().err
        assert main(["demo", "--port", port, "--duration", "1", "--speed", "100"]) == 2
        assert "vmcbraid: error: --port: cannot listen" in capsys.readouterr().err
        assert not (tmp_path / "runs").exists()  # the demo created no run folder before the error
    finally:
        held.close()


def test_a_busy_default_port_takes_a_free_one(monkeypatch, tmp_path, capsys):
    import vmcbraid.views.dashboard as dashboard

    monkeypatch.chdir(tmp_path)  # where the demo keeps its run
    held = _held_port()
    busy = held.getsockname()[1]
    monkeypatch.setattr(dashboard, "DEFAULT_PORT", busy)  # the default port, held by another socket
    try:
        assert main(["twin", "run", "characterisation", "--dashboard", "--linger", "0", "--no-progress", "--json"]) == 0
        err = capsys.readouterr().err
        m = re.search(rf"vmcbraid twin: port {busy} is busy; the dashboard is on http://127.0.0.1:(\d+)/ instead", err)
        assert m and int(m.group(1)) != busy, err
        assert (
            main(
                ["station", "dashboard", "--replay", str(ROOT / "examples/logs/growth-station.csv"), "--duration", "1"]
            )
            == 0
        )
        cap = capsys.readouterr()
        assert f"port {busy} is busy" in cap.err and re.search(r"dashboard on http://127.0.0.1:\d+/", cap.out)
        assert main(["demo", "--duration", "2", "--speed", "100"]) == 0
        cap = capsys.readouterr()
        assert f"vmcbraid demo: port {busy} is busy" in cap.err
        assert "live dashboard on http://127.0.0.1:" in cap.out and f":{busy}/" not in cap.out
    finally:
        held.close()


def test_fitting_speed():
    assert fitting_speed(3000, None, None) == 25.0
    assert fitting_speed(3000, 60, None) == pytest.approx(3000 / 57)
    assert fitting_speed(3000, 60, 10.0) == 10.0  # a speed given is kept


@pytest.mark.slow
def test_bounded_demo_shows_the_whole_story(capsys, tmp_path, monkeypatch):
    """The demo plays all of the interactive growth: the tilt (D) and the last module (E); without a
    dashboard it ends with the scenario (a generous --duration: a loaded machine only takes longer).
    It keeps the run in a fresh runs/demo-YYYYmmdd-HHMMSS/, says so at the start and the end, and
    that folder opens as it is in plot, export and the dashboard's replay."""
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--speed", "1000", "--duration", "300", "--no-dashboard"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0] == "vmcbraid demo: scenario interactive-growth (50:00 of virtual time at 1e+03x: about 3 s)"
    (folder,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"demo-\d{8}-\d{6}", folder.name)
    rel = f"runs/{folder.name}"
    assert (
        f"vmcbraid demo: writing the run to {rel}/ (--out DIR for another folder, --no-out to keep nothing)"
        in lines[:4]
    )
    assert "event D: tilt RPN3 by 120°" in out and "event E: add L2 module RPN4" in out
    decisions = next(ln for ln in lines if ln.startswith("vmcbraid demo: the whole scenario: "))
    assert decisions.startswith("vmcbraid demo: the whole scenario: RPN2 at RPN1-1 (suggested) 10:00")
    assert (
        "tilt RPN3 by 120° 30:00" in decisions
        and "RPN4 at RPN2-1 (suggested) 40:00" in decisions
        and "final suggestion RPN4-" in decisions
    )
    # the end says where the run is and how to open it; each command it names works on the folder
    end = lines[lines.index(decisions) + 1 :]
    assert end[0] == f"vmcbraid demo: the run is kept in {rel}/; open it with"
    commands = [ln.strip() for ln in end[1:]]
    assert [c.split()[1] for c in commands] == ["station", "plot", "export"]
    names = {p.name for p in folder.iterdir()}
    assert {"station.csv", "world.jsonl", "summary.json", "structure.toml", "connectivity.toml"} <= names
    assert {f"RPN{i}.csv" for i in range(1, 5)} <= names
    summary = json.loads((folder / "summary.json").read_text())
    added = [e["result"]["module"] for e in summary["events"] if e["action"] == "add_module"]
    assert added == ["RPN2", "RPN3", "RPN4"] and "interrupted" not in summary
    for command in commands:
        argv = command.split()[1:]
        if argv[0] == "station":
            argv += ["--port", str(free_port()), "--duration", "1"]
        assert main(argv) == 0, command
        printed = capsys.readouterr().out
        if argv[0] == "plot":
            # the start, each module braided on, the tilt
            assert (folder / "growth.png").stat().st_size > 10_000 and "5 snapshots" in printed
        elif argv[0] == "export":
            assert "4 modules" in printed and "poses from the twin" in printed
        else:
            assert "replaying 1 file" in printed and "world.jsonl" in printed and "stopped at" in printed


def test_demo_no_out_keeps_nothing_and_out_chooses_the_folder(capsys, tmp_path, monkeypatch):
    """--no-out keeps nothing, --out names the folder; --duration alone picks the speed that fits
    the whole scenario into it (checked by the speed it announces, not by the time it took)."""
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--duration", "3", "--no-dashboard", "--no-out"]) == 0
    out = capsys.readouterr().out
    speed = fitting_speed(3000, 3, None)
    assert out.splitlines()[0] == (
        f"vmcbraid demo: scenario interactive-growth (50:00 of virtual time at {speed:.3g}x: about {3000 / speed:.0f} s)"
    )
    assert "vmcbraid demo: keeping nothing (--no-out)" in out and "kept in" not in out
    assert list(tmp_path.iterdir()) == []
    assert main(["demo", "--duration", "2", "--speed", "400", "--no-dashboard", "--out", "mine"]) == 0
    out = capsys.readouterr().out
    assert "writing the run to mine/" in out and "the run is kept in mine/" in out
    assert (tmp_path / "mine" / "station.csv").is_file() and not (tmp_path / "runs").exists()
    # --out and --no-out together are one error
    assert main(["demo", "--out", "x", "--no-out"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_station_quiet_after_an_expected_change(endpoint, tmp_path, caplog):
    """The twin's own change (Station.expect_change): no disagreement while values settle; a
    lasting one is reported once the settling time is over."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_station_pure import EXAMPLE, records_of_structure
    from vmcbraid.station.aggregator import Station, StationConfig
    from vmcbraid.telemetry.zmqpub import ZmqPublisher

    hist = records_of_structure(EXAMPLE, t0=time.time(), n=12, noise=0.003)
    conn = tmp_path / "c.toml"  # RPN3 and RPN4 swapped: a real disagreement
    conn.write_text(
        'format = "vmcbraid.connectivity"\nversion = 1\n'
        '[[module]]\nid = "RPN1"\n[[module]]\nid = "RPN2"\nparent = ["RPN1-1"]\n'
        '[[module]]\nid = "RPN3"\nparent = ["RPN2-2"]\n[[module]]\nid = "RPN4"\nparent = ["RPN2-1"]\n'
        '[[module]]\nid = "RPN5"\nparent = ["RPN3-2"]\n'
    )
    # the station's clocks are the test's: its seconds pass when the test says so, however
    # long receiving takes on this machine
    clock = StepClock()
    station = Station(
        StationConfig(endpoint=endpoint, interval=0.2, infer_every=0.3, connectivity_path=conn), clock=clock
    )
    pubs = {m: ZmqPublisher(endpoint) for m in hist}

    def round_(seconds: float = 0.3) -> list[str]:
        """One inference round later (0.3 s of the station's time)."""
        clock.sleep(seconds)
        station.poll(0)
        return station.disagreements

    try:
        wait_for(
            lambda: (
                station.poll(0.05),
                [p.heartbeat(m, "b", 0, 0.0) for m, p in pubs.items()],
                all(p.subscribed for p in pubs.values()),
            )[2],
            what="subscriptions",
        )
        station.expect_change(settle=2.0)
        for k in range(12):
            for m, p in pubs.items():
                p.publish(hist[m][k])
        wait_for(
            lambda: (
                station.poll(0.02),
                all(
                    m in (r := station.snapshot().records) and r[m].iteration == h[-1].iteration
                    for m, h in hist.items()
                ),
            )[1],
            what="every record received",
        )
        with caplog.at_level("WARNING", logger="vmcbraid.station"):
            assert [round_() for _ in range(6)] == [[]] * 6  # 1.8 s: still settling
            assert station.inferred_links()  # it did infer meanwhile
            assert "connectivity:" not in caplog.text
            round_()  # 2.1 s: settled; one round sees the disagreement ...
            assert round_()  # ... and the next confirms it
        assert "connectivity: RPN3: inferred plugged into RPN2-1" in caplog.text
    finally:
        for p in pubs.values():
            p.close()
        station.close()


def test_node_run_on_a_pc_without_mock_is_one_line_and_creates_nothing(tmp_path):
    env = {k: v for k, v in ENV.items() if k != "GPIOZERO_PIN_FACTORY"}
    if importlib.util.find_spec("lgpio") is not None:  # pragma: no cover - a machine with a GPIO library
        pytest.skip("lgpio is installed here: this is not a PC without GPIO")
    r = subprocess.run(
        _cli(
            "node",
            "run",
            "--genome",
            str(ROOT / "examples/genome-paper.toml"),
            "--state",
            str(tmp_path / "state" / "s.json"),
            "--log",
            str(tmp_path / "log"),
            "--module",
            "RPN1",
            "--iterations",
            "1",
        ),
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vmcbraid: error: ") and "use --mock" in lines[0], r.stderr
    assert "PinFactoryFallback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no log folder, no state file


def test_files_are_written_with_the_users_umask(tmp_path):
    def umask_022() -> None:
        os.umask(0o022)

    r = subprocess.run(
        _cli("node", "init", str(tmp_path / "cfg")),
        capture_output=True,
        text=True,
        env=ENV,
        preexec_fn=umask_022,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    for name in ("wiring.toml", "genome.toml"):
        assert (tmp_path / "cfg" / name).stat().st_mode & 0o777 == 0o644
    # a replaced file keeps its mode (calibrate rewrites the wiring file)
    wiring = tmp_path / "cfg" / "wiring.toml"
    wiring.chmod(0o640)
    assert main(["node", "calibrate", "--mock", "--dark", "--wiring", str(wiring), "--samples", "1"]) == 0
    assert wiring.stat().st_mode & 0o777 == 0o640


def test_keys_new_hints_name_the_real_paths(tmp_path, capsys):
    keys = tmp_path / "keys"
    assert main(["keys", "new", "RPN1", "--dir", str(keys)]) == 0
    out = capsys.readouterr().out
    assert f"cp {keys / 'RPN1.key'} admitted/" in out
    assert f"--curve-secret {keys / 'RPN1.key_secret'} --curve-server {keys / 'station.key'}" in out
    assert main(["keys", "new", "station", "--dir", str(keys)]) == 0
    assert f"--curve-secret {keys / 'station.key_secret'} --curve-admit admitted" in capsys.readouterr().out


def test_main_commands_help_ends_with_examples_that_parse(capsys):
    """Every main command's --help ends with two or three examples, each a command the parser
    takes as it is written (the options exist, the values are in range)."""
    import shlex

    from vmcbraid.cli import EXAMPLES, build_parser

    assert {(), ("solve",), ("twin", "run"), ("demo",), ("plot",), ("station",), ("evolve", "run")} <= set(EXAMPLES)
    for path in EXAMPLES:
        assert main([*path, "--help"]) == 0
        help_text = capsys.readouterr().out.rstrip().splitlines()
        start = max(i for i, ln in enumerate(help_text) if ln == "examples:")
        shown = [ln.strip() for ln in help_text[start + 1 :]]
        assert 2 <= len(shown) <= 3, (path, shown)
        for example in shown:
            argv = shlex.split(example, comments=True)
            assert argv[: 1 + len(path)] == ["vmcbraid", *path], example
            args = build_parser().parse_args(argv[1:])  # exits (fails the test) on an unknown option
            assert callable(args.handler), example


def test_counts_read_as_words(capsys):
    assert main(["check", str(ROOT / "src/vmcbraid/data/scenarios/interactive-growth.toml")]) == 0
    out = capsys.readouterr().out
    assert "1 module, 5 events," in out and "1 modules" not in out
