"""Issue 21, items 4, 6 and 9: one station per CSV and state file (a lock, held by real
processes); evolve config names and sigma0 within what pycma takes; ports 1..65535 and
checked addresses everywhere; periods and speeds that always make progress."""

from __future__ import annotations

import re
import time

import pytest

from conftest import VMCBRAID, free_port, wait_for
from stationproc import Proc
from test_evolve import small_config
from vmcbraid.cli import main
from vmcbraid.evolve.config import MIN_SIGMA0, load_evolve_config, parse_evolve_config
from vmcbraid.model import ConfigError
from vmcbraid.model.addresses import parse_address
from vmcbraid.model.limits import MIN_PERIOD, MIN_SPEED


# --- item 4: the station's lock -----------------------------------------------------------------
def _station(tmp_path, name, csv, *extra):
    port = free_port()
    return Proc(
        name,
        [*VMCBRAID, "station", "listen", "--endpoint", f"tcp://127.0.0.1:{port}", "--csv", str(csv), *extra],
        tmp_path,
    )


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_second_station_on_the_same_csv_or_state_file_is_refused(tmp_path):
    csv = tmp_path / "log" / "station.csv"
    first = _station(tmp_path, "first", csv)
    try:
        wait_for(lambda: csv.exists() or not first.alive(), "the first station's CSV", 60)
        assert first.alive(), first.text()
        second = _station(tmp_path, "second", csv)
        assert second.p.wait(timeout=60) == 2
        errors = [ln for ln in second.err.read_text().splitlines() if ln.startswith("vmcbraid: error: ")]
        assert errors == [
            f"vmcbraid: error: {csv}: another station (pid {first.p.pid}) is running on this station CSV "
            "(it holds station.csv.lock); stop it first, or give this station its own --csv and --state"
        ], second.text()
        # another CSV but the same state file: refused too
        third = _station(tmp_path, "third", tmp_path / "other.csv", "--state", str(csv.with_suffix(".state.json")))
        assert third.p.wait(timeout=60) == 2 and "running on this state file" in third.err.read_text()
        # a station of its own files runs beside the first
        fourth = _station(tmp_path, "fourth", tmp_path / "own" / "station.csv", "--duration", "1")
        assert fourth.p.wait(timeout=60) == 0, fourth.text()
    finally:
        first.kill()  # kill -9: the kernel drops the lock with the process
    again = _station(tmp_path, "again", csv, "--duration", "1")
    assert again.p.wait(timeout=60) == 0, again.text()


# --- item 6: evolve config values ----------------------------------------------------------
@pytest.mark.parametrize(
    "name",
    ['"a\\nb"', '"../../x"', '""', '".hidden"', '"a/b"', '"with space"', '"' + "n" * 65 + '"', '"ünï"', '"-x"'],
)
def test_an_evolve_name_outside_the_safe_set_is_a_located_error(tmp_path, name):
    path = small_config(tmp_path)
    text = path.read_text().replace('name = "small"', f"name = {name}")
    with pytest.raises(ConfigError) as e:
        parse_evolve_config(text, str(path), base_dir=tmp_path)
    assert e.value.key == "name" and e.value.line == 3 and "expected a name of 1 to 64 letters" in str(e.value)


def test_a_name_from_the_file_name_is_made_safe(tmp_path):
    path = small_config(tmp_path, name="my search (v2).toml")
    text = path.read_text().replace('name = "small"\n', "")
    assert parse_evolve_config(text, str(path), base_dir=tmp_path).name == "my-search--v2-"


@pytest.mark.parametrize("sigma0", ["5e-324", "1e-300", "1e-12", "0.0", "1.5"])
def test_a_sigma0_pycma_cannot_work_with_is_refused(tmp_path, sigma0):
    path = small_config(tmp_path, extra="[optimiser.bounds]\nbeta = [0.5, 4.0]\n")
    text = path.read_text().replace("[optimiser]\n", f"[optimiser]\nsigma0 = {sigma0}\n")
    with pytest.raises(ConfigError, match=r"optimiser\.sigma0: .*expected a number in \[1e-06, 1\]") as e:
        parse_evolve_config(text, str(path), base_dir=tmp_path)
    assert e.value.line is not None


def test_the_smallest_sigma0_runs_a_generation(tmp_path):
    path = small_config(tmp_path, generations=1, population=4, budget=4)
    path.write_text(path.read_text().replace("[optimiser]\n", f"[optimiser]\nsigma0 = {MIN_SIGMA0}\n"))
    assert load_evolve_config(path).sigma0 == MIN_SIGMA0
    out = tmp_path / "o"
    assert main(["evolve", "run", str(path), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    assert (out / "best-genome.toml").exists()


# --- item 9: ports, addresses, periods and speeds -----------------------------------------
PORT_OPTIONS = [
    ["station", "dashboard", "--replay", "x.csv", "--port"],
    ["station", "listen", "--dashboard-port"],
    ["demo", "--port"],
    ["twin", "run", "autogrow", "--port"],
]


@pytest.mark.parametrize("argv", PORT_OPTIONS, ids=[a[-1] + " " + a[0] for a in PORT_OPTIONS])
@pytest.mark.parametrize("value", ["0", "65536", "99999", "-1"])
def test_every_port_option_takes_1_to_65535(capsys, argv, value):
    assert main([*argv, value]) == 2
    err = capsys.readouterr().err.strip()
    assert re.search(r"out of range; expected an integer in \[1, 65535\]|expected an integer", err), err


ENDPOINTS = [
    (["station", "listen", "--endpoint"], "tcp://*:99999"),
    (["station", "listen", "--endpoint"], "tcp://*:0"),
    (["station", "listen", "--endpoint"], ""),
    (["station", "next", "--endpoint"], "tcp://*"),
    (["node", "run", "--genome", "g", "--state", "s", "--log", "l", "--station"], "tcp://station:70000"),
    (["node", "run", "--genome", "g", "--state", "s", "--log", "l", "--station"], "tcp://*:5556"),
    (["twin", "run", "autogrow", "--station"], "udp://h:1"),
    (["node", "install-service", "--station"], "tcp://a b:1"),
    (["station", "install-service", "--endpoint"], "tcp://*:65536"),
]


@pytest.mark.parametrize("argv,value", ENDPOINTS, ids=[f"{a[0]} {a[-1]} {v!r}" for a, v in ENDPOINTS])
def test_every_endpoint_is_checked_before_anything_runs(capsys, argv, value):
    assert main([*argv, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"vmcbraid: error: {argv[-1]}: "), err


def test_the_station_and_the_publisher_check_their_endpoints_as_libraries():
    from vmcbraid.station.aggregator import Station, StationConfig
    from vmcbraid.telemetry.zmqpub import ZmqPublisher

    with pytest.raises(ConfigError, match=r"endpoint: port 99999 is out of range"):
        Station(StationConfig(endpoint="tcp://*:99999"))
    with pytest.raises(ConfigError, match=r"endpoint: expected a host"):
        ZmqPublisher("tcp://*:5556")
    assert str(parse_address("tcp://[::1]:8786")) == "tcp://[::1]:8786"


PERIODS = [
    ["station", "listen", "--interval", "1e-9"],
    ["station", "listen", "--stale-after", "0.001"],
    ["station", "listen", "--infer-every", "1e-300"],
    ["twin", "run", "autogrow", "--speed", "1e-300"],
    ["demo", "--speed", "1e-4"],
    ["station", "dashboard", "--replay", "x.csv", "--speed", "0.0009"],
]


@pytest.mark.parametrize("argv", PERIODS, ids=[" ".join(a[-2:]) for a in PERIODS])
def test_a_period_or_speed_that_cannot_make_progress_is_refused(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert f"{argv[-2]}: " in err and ("[0.01, " in err or "[0.001, 1000000]" in err), err


def test_the_station_config_refuses_a_period_that_cannot_make_progress():
    from vmcbraid.station.aggregator import Station, StationConfig

    for key in ("interval", "stale_after", "infer_every"):
        with pytest.raises(ConfigError, match=rf"{key}: .* expected a number in \[0.01, "):
            Station(StationConfig(endpoint="tcp://127.0.0.1:1", **{key: 1e-9}))


SCENARIO = """format = "vmcbraid.scenario"
version = 1
duration = 60
[[module]]
id = "RPN1"
"""


@pytest.mark.parametrize(
    "extra,key",
    [
        ("[autogrow]\nenabled = true\ncheck_every = 1e-9\n", "autogrow.check_every"),
        ("[constants]\nwait_min = 0.0\nwait_max = 1e-300\n", "constants.wait_max"),
        (
            "[environment.sun]\nlatitude = 48.2\nlongitude = 16.4\ndate = 2024-06-21\nspeed = 1e-300\n",
            "environment.sun.speed",
        ),
    ],
)
def test_scenario_periods_and_speeds_that_stall_are_located_errors(extra, key):
    from vmcbraid.twin.scenario import parse_scenario

    with pytest.raises(ConfigError) as e:
        parse_scenario(SCENARIO + extra, "stall.toml")
    assert e.value.key == key and e.value.line is not None, str(e.value)
    assert f"{MIN_PERIOD:g}" in str(e.value) or f"{MIN_SPEED:g}" in str(e.value), str(e.value)


def test_the_smallest_period_still_runs_a_twin(tmp_path):
    """autogrow.check_every at its bound grows within the scenario (progress, not a stall)."""
    from vmcbraid.twin.engine import Twin
    from vmcbraid.twin.scenario import parse_scenario

    sc = parse_scenario(
        SCENARIO.replace("duration = 60", "duration = 20")
        + "[constants]\nwait_min = 0.01\nwait_max = 0.01\n[autogrow]\nenabled = true\ncheck_every = 0.01\n"
        + "stable_for = 1.0\nmax_modules = 2\n",
        "fast.toml",
    )
    t0 = time.monotonic()
    twin = Twin(sc)
    twin.run()
    assert twin.now() >= 20.0 and time.monotonic() - t0 < 600
