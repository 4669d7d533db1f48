"""``vmcbraid node run`` and ``calibrate`` as real processes: runs, restarts, bad input, kill -9."""

from __future__ import annotations

import json
import random
import re
import signal
import subprocess
import time

import pandas as pd
import pytest

from conftest import EXAMPLES, VMCBRAID, wait_for
from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring
from vmcbraid.node.state import NodeState

GENOME = str(EXAMPLES / "genome-paper.toml")
FAST = ["--wait-min", "0", "--wait-max", "0.002"]


def node_run(tmp_path, *extra, timeout=60):
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(tmp_path / "state.json"),
        "--log",
        str(tmp_path / "log"),
        "--mock",
        *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(120)
def test_run_and_resume(tmp_path):
    genome_before = (EXAMPLES / "genome-paper.toml").read_bytes()
    r = node_run(tmp_path, "--module", "RPN3", "--iterations", "3", *FAST)
    assert r.returncode == 0, r.stderr
    assert "RPN3 #3" in r.stdout and "boot 1" in r.stdout
    r = node_run(tmp_path, "--iterations", "2", *FAST)  # module id from the state file
    assert r.returncode == 0, r.stderr
    assert "boot 2" in r.stdout and "RPN3 #5" in r.stdout
    df = pd.read_csv(tmp_path / "log" / "RPN3.csv")
    assert list(df["iteration"]) == [1, 2, 3, 4, 5]
    assert set(df["generated"]) == {1} and (df["R_out_1"] + df["R_out_2"]).round(9).eq(1.0).all()
    assert df["light_1"].iloc[-1] == pytest.approx(0.6, abs=0.01)  # the mock environment
    cal = df[[f"light_cal_1_{k}" for k in range(1, 5)]].iloc[-1]
    assert cal.mean() == pytest.approx(df["light_1"].iloc[-1]) and cal.max() - cal.min() > 0.02
    assert json.loads((tmp_path / "state.json").read_text())["iteration"] == 5
    assert (EXAMPLES / "genome-paper.toml").read_bytes() == genome_before  # never written


@pytest.mark.timeout(60)
def test_sigterm_stops_cleanly(tmp_path):
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(tmp_path / "s.json"),
        "--log",
        str(tmp_path),
        "--mock",
        "--module",
        "M",
        "--quiet",
        "--wait-min",
        "0.05",
        "--wait-max",
        "0.1",
    ]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(
            lambda: (tmp_path / "M.csv").exists() and len((tmp_path / "M.csv").read_text().splitlines()) >= 3,
            what="two rows of M.csv",
            check=lambda: p.poll() is None or pytest.fail(f"the node exited: {p.stderr.read()}"),
        )
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    assert p.returncode == 0, err
    n = json.loads((tmp_path / "s.json").read_text())["iteration"]
    assert f"stopped after iteration {n}" in out


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "make, expect",
    [
        (
            lambda d: ("--wiring", _write(d / "w.toml", default_wiring_text().replace("tx = 22\n", "tx = 17\n"))),
            r"w.toml:\d+: parent\[2\].tx: GPIO17 is already used by parent 1 tx",
        ),
        (
            lambda d: ("--wiring", _write(d / "w.toml", "format = 'vmcbraid.wiring'\nversion = 1\n[[parent]]\n")),
            r"expected exactly 3 \[\[parent\]\] tables",
        ),
        (
            lambda d: ("--genome", _write(d / "g.toml", "format = 'vmcbraid.genome'\nversion = 1\nalpha = 2\n")),
            r"g.toml: .*missing key",
        ),
        (lambda d: ("--genome", str(d / "nope.toml")), r"nope.toml: file not found"),
        (
            lambda d: ("--l-max", "0"),
            r"^vmcbraid: error: --l-max: 0 is out of range; expected an integer in \[1, 1000000\][^\n]*\n$",
        ),
    ],
)
def test_bad_input_is_one_clear_message(tmp_path, make, expect):
    import re

    args = list(make(tmp_path))
    base = {"--genome": GENOME}
    if args[0] == "--genome":
        base["--genome"] = args[1]
        args = []
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        base["--genome"],
        "--state",
        str(tmp_path / "s.json"),
        "--log",
        str(tmp_path / "log"),
        "--mock",
        "--module",
        "M",
        "--iterations",
        "1",
        *args,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert re.search(expect, r.stderr), r.stderr
    assert not (tmp_path / "s.json").exists()


def _write(path, text):
    path.write_text(text)
    return str(path)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_changed_genome_refused_then_accepted(tmp_path):
    assert node_run(tmp_path, "--module", "M", "--iterations", "1", *FAST).returncode == 0
    g = tmp_path / "g2.toml"
    g.write_text((EXAMPLES / "genome-paper.toml").read_text().replace("alpha = 0.9", "alpha = 0.5"))
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        str(g),
        "--state",
        str(tmp_path / "state.json"),
        "--log",
        str(tmp_path / "log"),
        "--mock",
        "--iterations",
        "1",
        *FAST,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "genome changed" in r.stderr and "--accept-genome" in r.stderr
    r = subprocess.run(cmd + ["--accept-genome"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "genome changed" in r.stdout


@pytest.mark.timeout(60)
def test_calibrate_writes_dark_and_bright(tmp_path):
    w = tmp_path / "wiring.toml"
    w.write_text(default_wiring_text())
    r = subprocess.run(
        VMCBRAID + ["node", "calibrate", "--wiring", str(w), "--dark", "--mock", "--samples", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        VMCBRAID + ["node", "calibrate", "--wiring", str(w), "--bright", "--leaf", "2", "--mock", "--samples", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    wiring = parse_wiring(w.read_text())
    for leaf, dark in zip(wiring.leaves, (0.03, 0.04)):
        assert leaf.dark == pytest.approx((dark,) * 4, abs=0.02)
    assert wiring.leaves[0].bright == (1.0,) * 4
    assert wiring.leaves[1].bright == pytest.approx((0.94,) * 4, abs=0.02)
    assert "# Wiring of the RN root board" in w.read_text()  # comments kept


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_kill_9_fifty_times(tmp_path):
    """Kill the node at random moments, restart: state always loads, the iteration count never
    goes backwards, the CSV stays readable, and in the end it holds iterations 1..N once each."""
    rng = random.Random(2018)
    state, log = tmp_path / "state.json", tmp_path / "log"
    csv_path = log / "RPN1.csv"
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(state),
        "--log",
        str(log),
        "--mock",
        "--module",
        "RPN1",
        "--quiet",
        *FAST,
    ]
    # how long a start takes on this machine (import, mock board, first iteration)
    t0 = time.monotonic()
    first = subprocess.run(cmd + ["--iterations", "1"], capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    startup = time.monotonic() - t0
    last = 1
    progressed = 0
    for k in range(50):
        p = subprocess.Popen(cmd + ["--seed", str(k)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if k % 2:
            # at a random moment: before, during or after the start-up
            time.sleep(rng.uniform(0.3 * startup, startup + 0.5))
        else:
            # once this run has iterated (whatever the machine's speed), then a little later:
            # in the middle of a later iteration, its CSV row or its state write
            _wait_for_iteration_after(state, last, p)
            time.sleep(rng.uniform(0.0, 0.1))
        p.kill()
        _, err = p.communicate(timeout=20)
        assert p.returncode == -signal.SIGKILL, err.decode()
        if state.exists():
            st = NodeState.from_json(json.loads(state.read_text()), str(state))
            assert st.iteration >= last
            progressed += st.iteration > last
            last = st.iteration
        if csv_path.exists():
            df = pd.read_csv(csv_path)
            raw = csv_path.read_bytes()
            complete = df if raw.endswith(b"\n") else df.iloc[:-1]
            its = list(complete["iteration"])
            assert its == list(range(1, len(its) + 1))
            assert not its or its[-1] >= last
    assert progressed >= 25  # every other run was killed only after it had iterated
    r = subprocess.run(cmd + ["--iterations", "3"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(csv_path)
    assert list(df["iteration"]) == list(range(1, len(df) + 1))
    assert df["iteration"].iloc[-1] == json.loads(state.read_text())["iteration"] >= last + 3
    assert not list(tmp_path.glob(".state.json.*.tmp"))
    assert df["boot_id"].nunique() >= 26  # those runs, the first and the last left rows


def _wait_for_iteration_after(state, last: int, proc) -> None:
    def iterated() -> bool:
        try:
            return json.loads(state.read_text())["iteration"] > last
        except (OSError, ValueError, KeyError):
            return False  # not written yet

    def running() -> None:
        if proc.poll() is not None:
            raise AssertionError(f"node exited early: {proc.stderr.read().decode()}")

    wait_for(iterated, what=f"the node iterating past {last}", check=running)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_init_writes_shipped_files_that_run(tmp_path):
    from vmcbraid.files import load_genome
    from vmcbraid.model import Genome

    r = subprocess.run(VMCBRAID + ["node", "init", str(tmp_path / "etc")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert load_genome(tmp_path / "etc" / "genome.toml") == Genome.PAPER
    assert parse_wiring((tmp_path / "etc" / "wiring.toml").read_text()).board == "RN"
    (tmp_path / "etc" / "genome.toml").write_text("edited")
    r = subprocess.run(VMCBRAID + ["node", "init", str(tmp_path / "etc")], capture_output=True, text=True, timeout=60)
    assert "kept" in r.stdout and (tmp_path / "etc" / "genome.toml").read_text() == "edited"
    r = subprocess.run(
        VMCBRAID
        + [
            "node",
            "run",
            "--genome",
            str(EXAMPLES / "genome-paper.toml"),
            "--wiring",
            str(tmp_path / "etc" / "wiring.toml"),
            "--state",
            str(tmp_path / "s.json"),
            "--log",
            str(tmp_path / "log"),
            "--mock",
            "--module",
            "M",
            "--iterations",
            "2",
            "--decoder",
            "paper",
            *FAST,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr


@pytest.mark.timeout(60)
def test_no_gpio_on_a_pc_is_a_clear_message(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("GPIOZERO_")}
    cmd = VMCBRAID + [
        "node",
        "run",
        "--genome",
        GENOME,
        "--state",
        str(tmp_path / "s.json"),
        "--log",
        str(tmp_path / "log"),
        "--module",
        "M",
        "--iterations",
        "1",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
    if r.returncode == 0:
        pytest.skip("this machine has GPIO pins")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "no GPIO pin factory could be loaded" in r.stderr and "--mock" in r.stderr


def test_run_constants_from_options_and_experiment(tmp_path):
    import argparse

    from vmcbraid.cli.node import constants_from_args
    from vmcbraid.model import ConfigError

    def args(**kw):
        base = dict(experiment=None, R0=None, V0=None, wait_min=None, wait_max=None, l_max=None, sigma=None)
        base.update(kw)
        return argparse.Namespace(**base)

    c = constants_from_args(args())
    assert (c.R0, c.sigma, c.V0, c.wait_min, c.wait_max) == (1.0, 1 / 16, 1.0, 1.0, 3.0)
    c = constants_from_args(args(wait_max=0.1))
    assert (c.wait_min, c.wait_max) == (0.1, 0.1)
    c = constants_from_args(args(wait_min=5.0))
    assert (c.wait_min, c.wait_max) == (5.0, 5.0)
    e = tmp_path / "e.toml"
    e.write_text(
        'format = "vmcbraid.experiment"\nversion = 1\n[constants]\nl_max = 4\nV0 = 0.5\nwait_min = 0\nwait_max = 0.5\n'
    )
    c = constants_from_args(args(experiment=str(e), V0=0.25))
    assert (c.sigma, c.V0, c.wait_min, c.wait_max) == (0.25, 0.25, 0.0, 0.5)
    assert constants_from_args(args(experiment=str(e), sigma=0.5)).sigma == 0.5
    with pytest.raises(ConfigError, match="wait_max must be >= wait_min"):
        constants_from_args(args(wait_min=2.0, wait_max=1.0))
    # a structure file's [constants] serve too; anything else is refused by its format
    s = tmp_path / "s.toml"
    s.write_text('format = "vmcbraid.structure"\nversion = 1\n[constants]\nl_max = 8\n[[module]]\nid = "RPN1"\n')
    assert constants_from_args(args(experiment=str(s))).sigma == 1 / 8
    for text, words in [
        ("[constants]\nl_max = 4\n", 'missing key; expected format = "vmcbraid.experiment"'),
        ('format = "vmcbraid.genome"\nversion = 1\n', "this is not an experiment file"),
        ('format = "vmcbraid.experiment"\nversion = 1\n[constants]\nl_max = 4\nlmax = 3\n', "unknown key 'lmax'"),
        ('format = "vmcbraid.experiment"\nversion = 1\n[constant]\nl_max = 4\n', "unknown key 'constant'"),
    ]:
        e.write_text(text)
        with pytest.raises(ConfigError, match=re.escape(words)) as info:
            constants_from_args(args(experiment=str(e)))
        assert info.value.source == str(e)
