#!/usr/bin/env python3
"""Benchmark of the PWM links and the node loop (a script, not a test; prints figures).

1. Step response of the two link decoders, side by side on one simulated wire pair: the
   same transmitter (gpiozero PWMOutputDevice on MockFactory, 100 Hz, duty 0.2 + 0.8·v)
   feeds the paper's decoder (SmoothedInputDevice, queue 5000, mean) and the edge-timing
   decoder through two wires with the same jitter model. After each step of the sent value:
   the time until the decoded value stays within ±0.01 and ±0.002, and the steady-state
   error afterwards. Also the paper decoder's sampling rate on this machine.
2. The node loop's CPU time per iteration without waits (``time.thread_time`` of the loop's
   thread), with in-memory parts (as in the digital twin) and on full mock hardware, with
   and without the CSV row and state file (fsync'd) per iteration.

Usage: python benchmarks/link.py [--quick] [--queue-len N] [--seed S]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import Report, add_json_option  # beside this file
from vmcbraid.hardware.interfaces import LightReading, TiltReading
from vmcbraid.hardware.links import EdgeReceiver, PaperReceiver, PwmTransmitter
from vmcbraid.hardware.mock import BraidMockFactory, JitterModel, MockWire, WirePin, open_mock_board
from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring
from vmcbraid.model import Genome, RunConstants
from vmcbraid.node import Child, Node, Parent
from vmcbraid.node.app import node_for_board

STEPS = [(0.2, 0.7), (0.7, 0.1), (0.1, 0.55), (0.55, 0.9)]
REPORT = Report("link")


def settle_time(trace: list[tuple[float, float | None]], target: float, tol: float) -> float | None:
    """Seconds after the step from which every decoded value stays within ``tol``."""
    last_out = None
    for t, v in trace:
        if v is None or abs(v - target) > tol:
            last_out = t
    if last_out is None:
        return 0.0
    after = [t for t, _ in trace if t > last_out]
    return after[0] if after else None


def fmt(x: float | None) -> str:
    return "   never" if x is None else f"{x:8.3f}"


JITTER_MODELS = {
    "typical": JitterModel(edge_sd=5e-6, late_probability=0.01, late_max=2e-3),
    "rough": JitterModel(edge_sd=20e-6, late_probability=0.01, late_max=2e-3),
}


def describe(j: JitterModel) -> str:
    return (
        f"every edge displaced by N(0, {j.edge_sd * 1e6:.0f} us), {j.late_probability:.0%} of edges "
        f"late by U(0, {j.late_max * 1e3:.0f} ms)"
    )


def bench_links(queue_len: int, quick: bool, seed: int) -> None:
    fa, fb = BraidMockFactory(), BraidMockFactory()
    tx = PwmTransmitter(17, pin_factory=fa)
    fb.pin(27, pin_class=WirePin)
    fb.pin(22, pin_class=WirePin)
    edge = EdgeReceiver(27, pin_factory=fb)
    paper = PaperReceiver(22, queue_len=queue_len, pin_factory=fb)
    q = paper.device._queue
    print(
        "100 Hz PWM; the simulated wire lays out edges one period ahead and delivers them every 5 ms with their timestamps"
    )
    steps = STEPS[:2] if quick else STEPS
    for name, jitter in JITTER_MODELS.items():
        wires = [MockWire(tx.device.pin, fb.pin(27), jitter, seed), MockWire(tx.device.pin, fb.pin(22), jitter, seed)]
        # sampling rate of the paper decoder's thread: time to fill the queue from empty
        tx.send(0.5)
        q.queue.clear()
        t0 = time.monotonic()
        while len(q.queue) < q.queue.maxlen:
            time.sleep(0.002)
        fill = time.monotonic() - t0
        print()
        print(f"jitter model '{name}': {describe(jitter)}")
        print(
            f"paper decoder: queue of {queue_len} samples filled in {fill:.2f} s = {queue_len / fill:.0f} samples/s here"
        )
        horizon = max(1.5, 3.0 * fill)
        rows = []
        for v0, v1 in steps:
            tx.send(v0)
            time.sleep(max(0.5, 1.5 * fill))
            tx.send(v1)
            start = time.monotonic()
            tr_e, tr_p = [], []
            while (t := time.monotonic() - start) < horizon:
                tr_e.append((t, edge.receive()))
                tr_p.append((t, paper.receive()))
                time.sleep(0.005)
            ss_e, ss_p = [], []  # steady state: the readings after the observed settling
            end = time.monotonic() + max(1.0, fill)
            while time.monotonic() < end:
                e, p_ = edge.receive(), paper.receive()
                ss_e.append(float("nan") if e is None else e - v1)
                ss_p.append(float("nan") if p_ is None else p_ - v1)
                time.sleep(0.01)
            rows.append((v0, v1, tr_e, tr_p, ss_e, ss_p))
        print(
            f"{'step':>10} | {'edge: t(±0.01)':>14} {'t(±0.002)':>9} {'mean err':>9} {'max|err|':>8} | "
            f"{'paper: t(±0.01)':>15} {'t(±0.002)':>9} {'mean err':>9} {'max|err|':>8}"
        )
        for v0, v1, tr_e, tr_p, ss_e, ss_p in rows:
            REPORT.add(
                "steps",
                jitter=name,
                step=[v0, v1],
                paper_samples_per_s=queue_len / fill,
                **{
                    f"{who}_{what}": value
                    for who, tr, ss in (("edge", tr_e, ss_e), ("paper", tr_p, ss_p))
                    for what, value in (
                        ("t_0.01_s", settle_time(tr, v1, 0.01)),
                        ("t_0.002_s", settle_time(tr, v1, 0.002)),
                        ("mean_err", statistics.fmean(ss)),
                        ("max_abs_err", max(map(abs, ss))),
                    )
                },
            )
            print(
                f"{v0:4.2f}->{v1:4.2f} | {fmt(settle_time(tr_e, v1, 0.01)):>14} {fmt(settle_time(tr_e, v1, 0.002)):>9} "
                f"{statistics.fmean(ss_e):+9.5f} {max(map(abs, ss_e)):8.5f} | {fmt(settle_time(tr_p, v1, 0.01)):>15} "
                f"{fmt(settle_time(tr_p, v1, 0.002)):>9} {statistics.fmean(ss_p):+9.5f} {max(map(abs, ss_p)):8.5f}"
            )
        print(
            f"(t: seconds after the step from which the decoded value stays within the band, observed for {horizon:.1f} s; "
            "'never': not within that time. errors in value units over the following second)"
        )
        for w in wires:
            w.unplug()
        time.sleep(0.1)
    edge.close()
    paper.close()
    tx.close()


class _Link:
    def __init__(self, value=None):
        self.value = value

    def send(self, value):
        self.sent = value

    def receive(self):
        return self.value

    def is_connected(self):
        return self.value is not None

    def close(self):
        pass


class _Light:
    def read(self):
        return LightReading((0.6,) * 4, (0.6,) * 4, 0.6)

    def close(self):
        pass


class _Tilt:
    def read(self):
        return TiltReading((0.5, 0.0, 0.866), 0.8333)

    def close(self):
        pass


def per_iteration(node: Node, n: int) -> tuple[float, float]:
    """Median thread CPU time and wall time per iteration (ms)."""
    cpu, wall = [], []
    for _ in range(n):
        c0, w0 = time.thread_time(), time.perf_counter()
        node.iterate()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return 1e3 * statistics.median(cpu), 1e3 * statistics.median(wall)


def bench_loop(quick: bool) -> None:
    n = 200 if quick else 1000
    constants = RunConstants(sigma=1 / 16)
    print()
    print(f"node loop, {n} iterations without waits; median per iteration (ms)")
    print(f"{'parts':<48} {'thread CPU':>10} {'wall':>8}")
    with tempfile.TemporaryDirectory() as d:
        for files in (False, True):
            parents = [Parent(_Link(0.5 if p == 0 else None), p + 1) for p in range(3)]
            children = [Child(_Link(0.05 if i == 0 else None), i + 1, _Light(), _Tilt()) for i in range(2)]
            node = Node.from_files(
                Genome.PAPER,
                constants,
                "B1",
                parents,
                children,
                rng=random.Random(1),
                state_path=Path(d, f"m{files}.json") if files else None,
                log_dir=Path(d, "log") if files else None,
            )
            cpu, wall = per_iteration(node, n)
            node.close()
            label = "in-memory links and sensors" + (" + CSV + state (fsync)" if files else "")
            print(f"{label:<48} {cpu:10.3f} {wall:8.3f}")
            REPORT.add("loop", parts=label, cpu_ms=cpu, wall_ms=wall)
        wiring = parse_wiring(default_wiring_text())
        for files in (False, True):
            mb = open_mock_board(wiring)
            node = node_for_board(
                mb.board,
                Genome.PAPER,
                constants,
                "B2",
                Path(d, f"h{files}.json") if files else None,
                Path(d, "log2") if files else None,
            )
            cpu, wall = per_iteration(node, n // 4)
            mb.close()
            label = "mock hardware (edge decoders, soft-SPI ADC, I2C)" + (" + files" if files else "")
            print(f"{label:<48} {cpu:10.3f} {wall:8.3f}")
            REPORT.add("loop", parts=label, cpu_ms=cpu, wall_ms=wall)
    print(
        "(mock hardware: 8 MCP3008 conversions x 2 samples bit-banged through Python mock pins per iteration;"
        " a Pi uses hardware SPI)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and iterations")
    ap.add_argument(
        "--queue-len", type=int, default=5000, help="queue of the paper decoder (default 5000, the paper's)"
    )
    ap.add_argument("--seed", type=int, default=1)
    add_json_option(ap)
    args = ap.parse_args()
    REPORT.start("vmcbraid benchmark: the PWM links and the node loop")
    bench_links(args.queue_len, args.quick, args.seed)
    bench_loop(args.quick)
    REPORT.finish(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
