"""The dashboard under a flood (issue 21, item 2): a real ``station dashboard --replay`` process,
400 hostile connections on loopback from 20 client addresses (idle, trickling headers one byte
at a time, trickling a body, sending large bodies, requesting and never reading), and a normal
client from another address that must be served while the flood is on; after the flood the
server's memory must come back to its level before. The figures (latencies, resident memory
before, during and after) go to ``test-artifacts/dashboard-flood.json``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from conftest import ROOT, free_port, wait_for

pytestmark = pytest.mark.timeout(300)
SAMPLE = ROOT / "examples" / "logs" / "growth-station.csv"
ARTIFACT = Path(os.environ.get("VMCBRAID_FLOOD_REPORT", ROOT / "test-artifacts" / "dashboard-flood.json"))
ATTACKERS = 20
PER_ATTACKER = 20  # 400 connections in all
FLOOD_SECONDS = 20.0
KINDS = ("idle", "headers", "body", "large", "reader")
HELPER = ROOT / "tests" / "helpers" / "flood.py"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def get(port: int, path: str, timeout: float = 60.0) -> tuple[int, float, int]:
    """A normal client's GET from 127.0.0.1: (status, seconds, bytes)."""
    t0 = time.monotonic()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=timeout) as r:
        body = r.read()
        return r.status, time.monotonic() - t0, len(body)


class Flood:
    """The hostile connections, from another process (tests/helpers/flood.py), so that the
    normal client here does not share a Python process (and its lock) with 400 threads."""

    def __init__(self, port: int, kinds: tuple[str, ...] = KINDS) -> None:
        self.p = subprocess.Popen(
            [sys.executable, str(HELPER), str(port), str(ATTACKERS), str(PER_ATTACKER), ",".join(kinds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        self.opened = 0

    def wait_open(self, n: int, timeout: float = 120) -> None:
        assert self.p.stdout is not None
        end = time.monotonic() + timeout
        while self.opened < n and time.monotonic() < end:
            line = self.p.stdout.readline()
            if not line:
                break
            self.opened = int(line.split()[0])
        assert self.opened >= n, f"only {self.opened} hostile connections opened"

    def end(self) -> int:
        self.p.terminate()
        out, _ = self.p.communicate(timeout=60)
        lines = [ln for ln in out.splitlines() if ln.strip()]
        return int(lines[-1].split()[0]) if lines else self.opened


@pytest.fixture
def dashboard(tmp_path):
    """A real ``station dashboard --replay`` process; (process, port, its stderr file)."""
    port = free_port()
    argv = [sys.executable, "-m", "vmcbraid", "station", "dashboard", "--replay", str(SAMPLE), "--loop"]
    with open(tmp_path / "dashboard.err", "wb") as err:
        p = subprocess.Popen([*argv, "--port", str(port)], stdout=subprocess.DEVNULL, stderr=err)
    try:
        wait_for(lambda: _up(port) or p.poll() is not None, "the dashboard", 120)
        assert p.poll() is None, (tmp_path / "dashboard.err").read_text()
        yield p, port, tmp_path / "dashboard.err"
    finally:
        p.terminate()
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


def _up(port: int) -> bool:
    try:
        return get(port, "/", timeout=5)[0] == 200
    except OSError:
        return False


@pytest.mark.slow
def test_a_normal_client_is_served_during_a_flood_of_400_and_memory_comes_back(dashboard):
    proc, port, err = dashboard
    for _ in range(5):  # warm: the page, its layout and assets
        get(port, "/")
        get(port, "/_dash-layout")
    time.sleep(2)
    before = rss_mb(proc.pid)
    flood = Flood(port)
    served: list[tuple[str, int, float]] = []
    peak = before
    try:
        flood.wait_open(ATTACKERS * PER_ATTACKER)
        t_end = time.monotonic() + FLOOD_SECONDS
        while time.monotonic() < t_end:
            for path in ("/", "/_dash-layout"):
                status, seconds, _ = get(port, path)
                served.append((path, status, seconds))
            peak = max(peak, rss_mb(proc.pid))
            time.sleep(0.5)
    finally:
        opened = flood.end()
    # after the flood: the shed and timed-out connections are gone, memory handed back
    after = [rss_mb(proc.pid)]
    for _ in range(23):  # polled: memory handed back as soon as it is, up to 23 s
        if after[-1] <= before + 25:
            break
        time.sleep(1)
        after.append(rss_mb(proc.pid))
    status, seconds, _ = get(port, "/")
    slowest = max(s for _, _, s in served)
    report = {
        "hostile_connections": ATTACKERS * PER_ATTACKER,
        "connections_opened_in_all": opened,
        "client_requests_during_flood": len(served),
        "client_slowest_s": round(slowest, 3),
        "client_median_s": round(sorted(s for _, _, s in served)[len(served) // 2], 3),
        "rss_before_mb": round(before, 1),
        "rss_peak_mb": round(peak, 1),
        "rss_after_mb": round(after[-1], 1),
        "load": os.getloadavg(),
    }
    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    ARTIFACT.write_text(json.dumps(report, indent=2) + "\n")
    assert all(st == 200 for _, st, _ in served) and len(served) >= 10, served
    assert status == 200
    # served, not starved: each request of the normal client came back while the flood was on
    # (its latency is a figure of the report and of docs/security.md, not a pass mark here)
    assert slowest < 60, report
    assert after[-1] <= before + 25, report
    assert proc.poll() is None and "Traceback" not in err.read_text()
