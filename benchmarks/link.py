#!/usr/bin/env python3
"""Benchmark of the PWM links and the node loop (a script, not a test; prints figures).

1. Step response of the link decoders, side by side on one simulated wire pair: the same
   transmitter (gpiozero PWMOutputDevice on MockFactory, 100 Hz, duty 0.2 + 0.8·v) feeds the
   paper's decoder (SmoothedInputDevice, queue 5000, mean), today's edge-timing decoder with
   its fixed 0.1 s window (benchmarks/_link_before.py, unchanged) and the adaptive one
   (vmcbraid.hardware.links.EdgeReceiver) through wires with the same jitter model, in real
   time. Before each step the value is held for a long window (8 s), the last second of it
   measured at rest (mean and largest error); after the step the time until the decoded value
   stays within ±0.01, ±0.002 and ±0.0005. Also the paper decoder's sampling rate here.
2. The same edge decoder, fixed window (max_window = window = 0.1 s) and adaptive, on recorded
   edge histories in virtual time (hardware.mock.pwm_edge_history and replay: no threads, no
   clock), many steps and a long rest: percentiles of the settling times, the error at rest,
   how often the window is cut at rest (false alarms), the CPU time per edge and per reading.
3. The node loop's CPU time per iteration without waits (``time.thread_time`` of the loop's
   thread), with in-memory parts (as in the digital twin) and on full mock hardware, with
   and without the CSV row and state file (fsync'd) per iteration.

Usage: python benchmarks/link.py [--quick] [--queue-len N] [--seed S] [--steps N] [--rest S] [--json]
"""

from __future__ import annotations

import argparse
import itertools
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _link_before import FixedWindowEdgeReceiver  # beside this file
from _report import Report, add_json_option  # beside this file
from vmcbraid.hardware.interfaces import LightReading, TiltReading
from vmcbraid.hardware.links import (
    EdgeDecoder,
    EdgeReceiver,
    PaperReceiver,
    PwmTransmitter,
    duty_to_value,
    value_to_duty,
)
from vmcbraid.hardware.mock import (
    JITTER_MODELS,
    BraidMockFactory,
    JitterModel,
    MockWire,
    WirePin,
    open_mock_board,
    pwm_edge_history,
    replay,
)
from vmcbraid.hardware.wiring import default_wiring_text, parse_wiring
from vmcbraid.model import Genome, RunConstants
from vmcbraid.node import Child, Node, Parent
from vmcbraid.node.app import node_for_board

STEPS = [(0.2, 0.7), (0.7, 0.1), (0.1, 0.55), (0.55, 0.9)]
BANDS = (0.01, 0.002, 0.0005)
REPORT = Report("link")


def settle_time(trace: list[tuple[float, float | None]], target: float, tol: float) -> float | None:
    """Seconds after the step from which every decoded value stays within ``tol`` (None: the
    last one is still outside)."""
    last_out = None
    for t, v in trace:
        if v is None or abs(v - target) > tol:
            last_out = t
    if last_out is None:
        return 0.0
    after = [t for t, _ in trace if t > last_out]
    return after[0] if after else None


def fmt(x: float | None) -> str:
    return "never" if x is None else f"{x:.3f}"


def describe(j: JitterModel) -> str:
    return (
        f"every edge displaced by N(0, {j.edge_sd * 1e6:.0f} us), {j.late_probability:.0%} of edges "
        f"late by U(0, {j.late_max * 1e3:.0f} ms)"
    )


def bench_links(queue_len: int, quick: bool, seed: int) -> None:
    fa, fb = BraidMockFactory(), BraidMockFactory()
    tx = PwmTransmitter(17, pin_factory=fa)
    pins = {"paper": 22, "fixed 0.1 s": 27, "adaptive": 23}
    for p in pins.values():
        fb.pin(p, pin_class=WirePin)
    rx: dict[str, PaperReceiver | FixedWindowEdgeReceiver | EdgeReceiver] = {
        "paper": PaperReceiver(pins["paper"], queue_len=queue_len, pin_factory=fb),
        "fixed 0.1 s": FixedWindowEdgeReceiver(pins["fixed 0.1 s"], pin_factory=fb),
        "adaptive": EdgeReceiver(pins["adaptive"], pin_factory=fb),
    }
    paper = rx["paper"]
    assert isinstance(paper, PaperReceiver)
    q = paper.device._queue
    adaptive = rx["adaptive"]
    assert isinstance(adaptive, EdgeReceiver)
    hold = adaptive.decoder.max_window + 0.5  # a whole long window of the value before a step
    print(
        "100 Hz PWM; the simulated wire lays out edges one period ahead and delivers them every 5 ms with their timestamps"
    )
    print(
        f"edge decoders: the fixed 0.1 s window of before (benchmarks/_link_before.py) and the adaptive one "
        f"(window 0.1 s .. max_window {adaptive.decoder.max_window:g} s, change_z {adaptive.decoder.change_z:g}); "
        f"each value held {hold:.1f} s before its step, its last second measured at rest"
    )
    steps = STEPS[:2] if quick else STEPS
    for name, jitter in JITTER_MODELS.items():
        wires = [MockWire(tx.device.pin, fb.pin(p), jitter, seed) for p in pins.values()]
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
        print(
            f"{'step':>10} {'decoder':>12} | {'t(±0.01)':>8} {'t(±0.002)':>9} {'t(±0.0005)':>10} | "
            f"{'rest: mean err':>14} {'max|err|':>8}"
        )
        for v0, v1 in steps:
            tx.send(v0)
            end = time.monotonic() + hold
            time.sleep(max(0.0, hold - 1.0))
            rest: dict[str, list[float]] = {k: [] for k in rx}
            while time.monotonic() < end:
                for k, r in rx.items():
                    v = r.receive()
                    rest[k].append(float("nan") if v is None else v - v0)
                time.sleep(0.01)
            tx.send(v1)
            start = time.monotonic()
            traces: dict[str, list[tuple[float, float | None]]] = {k: [] for k in rx}
            while (t := time.monotonic() - start) < horizon:
                for k, r in rx.items():
                    traces[k].append((t, r.receive()))
                time.sleep(0.005)
            for k in rx:
                times = {band: settle_time(traces[k], v1, band) for band in BANDS}
                mean_err, max_err = statistics.fmean(rest[k]), max(map(abs, rest[k]))
                REPORT.add(
                    "steps",
                    jitter=name,
                    decoder=k,
                    step=[v0, v1],
                    paper_samples_per_s=queue_len / fill,
                    **{f"t_{band:g}_s": times[band] for band in BANDS},
                    rest_mean_err=mean_err,
                    rest_max_abs_err=max_err,
                )
                print(
                    f"{v0:4.2f}->{v1:4.2f} {k:>12} | {fmt(times[0.01]):>8} {fmt(times[0.002]):>9} "
                    f"{fmt(times[0.0005]):>10} | {mean_err:+14.5f} {max_err:8.5f}"
                )
        print(
            f"(t: seconds after the step from which the decoded value stays within the band, observed for {horizon:.1f} s; "
            f"'never': not within that time. rest: errors in value units over the last second of the {hold:.1f} s "
            "before the step)"
        )
        for w in wires:
            w.unplug()
        time.sleep(0.1)
    for r in rx.values():
        r.close()
    tx.close()


def quantiles(xs: list[float]) -> dict[str, float]:
    s = sorted(xs)
    return {f"p{p}": s[min(len(s) - 1, int(p / 100 * len(s)))] for p in (50, 90, 99)} | {"max": s[-1]}


def bench_virtual(seeds: int, rest_seconds: float) -> None:
    """Fixed and adaptive window on the same recorded edge histories, in virtual time."""
    decoders = {"fixed 0.1 s": {"max_window": 0.1}, "adaptive": {}}
    t_step = 2.0  # 200 periods of the value before: the adaptive window is long at the step
    print()
    print(
        f"recorded edge histories in virtual time: {seeds} seeds x {len(STEPS)} steps per jitter model, "
        f"read every 5 ms (the wire's delivery), and {rest_seconds:.0f} s at rest; the fixed window is this decoder "
        "with max_window = window = 0.1 s"
    )
    print(
        f"{'jitter':>8} {'decoder':>12} | {'t(±0.01) p50/p99/max':>22} | {'t(±0.002) p50/p90/p99/max':>27} "
        f"{'<=0.25s':>7} | {'rest sd':>8} {'p99.9|err|':>10} {'in ±0.0005':>10} {'cuts/h':>6} | {'us/edge':>7} {'us/read':>7}"
    )
    for name, jitter in JITTER_MODELS.items():
        for label, kw in decoders.items():
            t01: list[float] = []
            t002: list[float] = []
            for seed in range(seeds):
                for v0, v1 in STEPS:
                    edges = pwm_edge_history(
                        [(0.0, value_to_duty(v0)), (t_step, value_to_duty(v1))], t_step + 1.55, jitter=jitter, seed=seed
                    )
                    run = replay(EdgeDecoder(**kw), edges, t_step + 1.5)
                    trace = [(t - t_step, None if e is None else duty_to_value(e.duty)) for t, e in run if t > t_step]
                    for band, out in ((0.01, t01), (0.002, t002)):
                        st = settle_time(trace, v1, band)
                        out.append(float("inf") if st is None else st)
            # at rest: one long history of a steady value
            edges = pwm_edge_history([(0.0, value_to_duty(0.37))], rest_seconds, jitter=jitter, seed=seeds)
            decoder = EdgeDecoder(**kw)
            c0 = time.process_time()
            for t, level in edges:
                decoder.add(t, level)
            per_edge = (time.process_time() - c0) / len(edges)
            decoder = EdgeDecoder(**kw)
            c0 = time.process_time()
            run = replay(decoder, edges, rest_seconds)
            per_read = (time.process_time() - c0) / len(run) - per_edge * len(edges) / len(run)
            warm = decoder.max_window + 0.5
            errs = [duty_to_value(e.duty) - 0.37 for t, e in run if t >= warm]
            sizes = [e.periods for t, e in run if t >= warm]
            # the adaptive window cut short at rest (a false alarm): it drops to a few periods
            cuts = sum(b < a / 2 for a, b in itertools.pairwise(sizes)) if label == "adaptive" else None
            abs_errs = sorted(map(abs, errs))
            q01, q002 = quantiles(t01), quantiles(t002)
            row = {
                "jitter": name,
                "decoder": label,
                "steps": len(t002),
                "t_0.01_s": q01,
                "t_0.002_s": q002,
                "share_0.002_within_0.25_s": sum(t <= 0.25 for t in t002) / len(t002),
                "rest_seconds": rest_seconds - warm,
                "rest_sd": statistics.pstdev(errs),
                "rest_mean_err": statistics.fmean(errs),
                "rest_p999_abs_err": abs_errs[int(0.999 * len(abs_errs))],
                "rest_max_abs_err": abs_errs[-1],
                "rest_share_0.0005": sum(e <= 0.0005 for e in abs_errs) / len(abs_errs),
                "rest_cuts_per_hour": None if cuts is None else cuts * 3600 / (rest_seconds - warm),
                "cpu_us_per_edge": 1e6 * per_edge,
                "cpu_us_per_reading": 1e6 * per_read,
            }
            REPORT.add("virtual", **row)
            print(
                f"{name:>8} {label:>12} | {q01['p50']:6.3f}/{q01['p99']:6.3f}/{q01['max']:6.3f}   | "
                f"{q002['p50']:6.3f}/{q002['p90']:6.3f}/{q002['p99']:6.3f}/{q002['max']:6.3f} "
                f"{row['share_0.002_within_0.25_s']:7.1%} | {row['rest_sd']:8.5f} {row['rest_p999_abs_err']:10.5f} "
                f"{row['rest_share_0.0005']:10.2%} {'-' if cuts is None else format(cuts * 3600 / (rest_seconds - warm), '.1f'):>6} | {row['cpu_us_per_edge']:7.1f} "
                f"{row['cpu_us_per_reading']:7.1f}"
            )
    print(
        "(t: seconds after the step from which every reading stays within the band, over 1.5 s; inf = not by then. rest: "
        "value errors from one long window after the start on; cuts/h: the window cut short at rest, a false alarm)"
    )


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
        "--queue-len", type=int, default=5000, help="queue of the paper decoder, 1..1000000 (default 5000, the paper's)"
    )
    ap.add_argument("--seed", type=int, default=1, help="seed of the wires' jitter (default 1)")
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="seeds of recorded steps in virtual time, 1..10000 (default 50; 10 quick)",
    )
    ap.add_argument(
        "--rest",
        type=float,
        default=None,
        help="seconds at rest in virtual time, 20..36000 (default 600; 120 quick)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    seeds = args.steps if args.steps is not None else (10 if args.quick else 50)
    rest = args.rest if args.rest is not None else (120.0 if args.quick else 600.0)
    if not 1 <= seeds <= 10000:
        ap.error(f"--steps: expected 1..10000, got {seeds}")
    if not 20 <= rest <= 36000:
        ap.error(f"--rest: expected 20..36000 seconds, got {rest:g}")
    REPORT.start("vmcbraid benchmark: the PWM links and the node loop")
    bench_links(args.queue_len, args.quick, args.seed)
    bench_virtual(seeds, rest)
    bench_loop(args.quick)
    REPORT.finish(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
