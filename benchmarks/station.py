"""Station benchmark: many simulated publishers on loopback, one station.

Phase 1 ("steady"): N publishers (default 1000; real :class:`ZmqPublisher` sockets spread
over a few worker processes) each send one full iteration record at R Hz (default 10) for
D seconds. Reports the messages per second the station ingested, the end-to-end latency
(node's send time to the station's receive time, same clock) p50/p99/max, and the loss
(messages handed to ZeroMQ by the publishers but never accepted by the station, plus the
publishers' own dropped counts).

Phase 2 ("backlog"): the station stops reading while every publisher queues K more
messages (default 50, so 50,000); then the station drains the backlog. On a 2-core machine
publishers sending flat out would take the CPU from the station, so this measures what the
station itself can ingest at most (messages per second while draining), and the loss.

The station runs in this process: the real :class:`~vmcbraid.station.aggregator.Station`
with its CSV written each second into a temporary folder and inference on. By default it
runs twice, side by side in one table: with the station's bounds on (per-module rate limit,
module cap; docs/security.md) and off, each with fresh publishers. Never fails on a
timing. Bounded: about 2 x (D + 20) s.

    .venv/bin/python benchmarks/station.py [--publishers 1000] [--rate 10] [--duration 15] [--backlog 50] [--bounds both]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import zmq

from _report import Report, add_json_option  # beside this file
from vmcbraid.station import bounds
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.codec import Envelope, encode, iteration_envelope
from vmcbraid.telemetry.schema import IterationRecord
from vmcbraid.telemetry.zmqpub import DEFAULT_SNDHWM, ZmqPublisher

BURST_BASE = 1_000_000_000  # iteration numbers of the burst phase start here


def _record(module: str, boot: str) -> IterationRecord:
    return IterationRecord(
        module=module,
        boot_id=boot,
        iteration=0,
        time=0.0,
        genome_checksum="c0ffee",
        R_in=[0.25, None, None],
        R=0.25,
        generated=False,
        S=[0.05, 0.03],
        V=[0.0025, 0.0009],
        R_out=[0.18, 0.07],
        S_m=0.072,
        S_out=[0.072, None, None],
        parent_connected=[True, False, False],
        child_connected=[False, False],
        light_raw=[[0.61, 0.59, 0.6, 0.62], [0.3, 0.31, 0.29, 0.3]],
        light=[0.6, 0.3],
        accel=[[0.01, 0.02, 0.98], [0.0, 0.03, 0.99]],
        tilt=[0.83, 0.83],
        events=[],
    )


# stand-ins for the numbers that change from message to message (found in the encoded bytes)
_MARKS = {b"987654321098": "seq", b"8765432109.5": "sent", b"876543210987": "iteration", b"7654321098.25": "time"}


class SimPublisher(ZmqPublisher):
    """A real :class:`ZmqPublisher` (its XPUB socket, queue and drop counting) that sends the bytes
    its ``publish`` would send without encoding each record: 2,000 modules encode on 2,000 Pis,
    not on the station's 2 cores. The bytes come from a template of the module's encoded record
    with its message number, send time, iteration and time filled in (``_wire``), checked equal
    to :func:`~vmcbraid.telemetry.codec.encode`'s on the first message of every publisher."""

    def setup(self, record: IterationRecord) -> None:
        marked = dataclasses.replace(record, iteration=876543210987, time=7654321098.25)
        data = encode(iteration_envelope(marked, 987654321098, 8765432109.5))
        pieces = re.split(b"(" + b"|".join(re.escape(k) for k in _MARKS) + b")", data)
        self._fields = [_MARKS[x] for x in pieces[1::2]]
        self._format = b"%r".join(x.replace(b"%", b"%%") for x in pieces[0::2])
        self._record = record
        self._checked = False

    def _wire(self, iteration: int, t: float, sent: float) -> bytes:
        values = {"seq": self._seq, "sent": sent, "iteration": iteration, "time": t}
        return self._format % tuple(values[f] for f in self._fields)

    def publish_at(self, iteration: int, t: float) -> None:
        """What ``publish`` of the record at ``iteration`` and time ``t`` sends."""
        sent = self._clock()
        data = self._wire(iteration, t, sent)
        if not self._checked:
            self._checked = True
            want = encode(
                iteration_envelope(dataclasses.replace(self._record, iteration=iteration, time=t), self._seq, sent)
            )
            if data != want:
                raise SystemExit(f"the benchmark's message template differs from encode():\n{data!r}\n{want!r}")
        self._send(data)
        self._seq += 1


def worker(args: argparse.Namespace) -> int:
    """One worker process: ``count`` publishers, ids ``SIM<first>``..."""
    ctx = zmq.Context()
    pubs: list[SimPublisher] = []
    recs = []
    for k in range(args.count):
        m = f"SIM{args.first + k}"
        pubs.append(SimPublisher(args.endpoint, context=ctx, linger=2.0, sndhwm=args.sndhwm))
        recs.append(_record(m, uuid.uuid4().hex))
        pubs[-1].setup(recs[-1])
    each = args.encode_each
    go = Path(args.go)
    # warm-up: heartbeats until every socket has seen the station's subscription
    while not all(p.subscribed for p in pubs) or not go.exists():
        for p, r in zip(pubs, recs):
            if not p.subscribed:
                p.heartbeat(r.module, r.boot_id, 0, time.time())
        time.sleep(0.1)
        if all(p.subscribed for p in pubs):
            Path(args.ready).touch()
    start, duration, rate = json.loads(go.read_text()).values()
    base = [(p.sent, p.dropped) for p in pubs]
    cpu0 = time.process_time()  # this process's CPU in phase 1 (its libzmq I/O thread included)
    n = len(pubs)
    period = 1.0 / rate
    # phase 1: each publisher at `rate` Hz, spread evenly over the period
    i = 0
    total = int(duration * rate) * n
    while i < total:
        due = start + (i // n) * period + (i % n) * period / n
        delay = due - time.time()
        if delay > 0.001:  # send what is due in batches of about 1 ms, sleep in between
            time.sleep(delay)
        k = i % n
        if each:
            r = recs[k]
            r.iteration = i // n
            r.time = time.time()
            pubs[k].publish(r)
        else:
            pubs[k].publish_at(i // n, time.time())
        i += 1
    steady = {
        "sent": sum(p.sent - s for p, (s, _) in zip(pubs, base)),
        "dropped": sum(p.dropped - d for p, (_, d) in zip(pubs, base)),
        "cpu_s": time.process_time() - cpu0,
    }
    # phase 2: when told, queue `backlog` messages per publisher as fast as possible
    burst_go = Path(args.go + ".backlog")
    deadline = time.time() + 60
    while args.backlog > 0 and not burst_go.exists() and time.time() < deadline:
        time.sleep(0.05)
    base = [(p.sent, p.dropped) for p in pubs]
    for it in range(BURST_BASE, BURST_BASE + args.backlog):
        for p, r in zip(pubs, recs):
            if each:
                r.iteration = it
                r.time = time.time()
                p.publish(r)
            else:
                p.publish_at(it, time.time())
    burst = {
        "sent": sum(p.sent - s for p, (s, _) in zip(pubs, base)),
        "dropped": sum(p.dropped - d for p, (_, d) in zip(pubs, base)),
    }
    for p in pubs:
        p.close()
    ctx.term()
    Path(args.result).write_text(json.dumps({"steady": steady, "burst": burst}))
    return 0


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


BOUNDS = {
    # the station's defaults, with the module cap raised for 1000 publishers (the default 500
    # suits a few hundred real modules; a larger installation passes --max-modules)
    "bounds on": {"max_modules": 2000},
    # no rate limit, no cap (the range checks of the codec and the monotonic clock stay)
    "bounds off": {"max_modules": 10**9, "max_rate": 0.0},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--publishers", type=int, default=1000)
    ap.add_argument("--processes", type=int, default=2, help="worker processes the publishers are spread over")
    ap.add_argument("--rate", type=float, default=10.0, help="messages per second per publisher (phase 1)")
    ap.add_argument("--duration", type=float, default=15.0, help="seconds of phase 1")
    ap.add_argument("--backlog", type=int, default=50, help="messages per publisher queued in phase 2 (0: skip)")
    ap.add_argument("--port", type=int, default=0, help="loopback port (default: a free one)")
    ap.add_argument("--per-second", action="store_true", help="also print p50/p99 latency per second")
    ap.add_argument("--no-csv", action="store_true", help="write no station CSV (to compare)")
    ap.add_argument(
        "--rcvhwm",
        type=int,
        default=bounds.RCVHWM,
        help=f"messages libzmq queues per publisher at the station, 1..1000000 (default {bounds.RCVHWM}, the station's)",
    )
    ap.add_argument(
        "--max-modules",
        type=int,
        default=None,
        help="modules the station tracks, 1..1000000 (default: 2000 with the bounds on, so every publisher is tracked)",
    )
    ap.add_argument(
        "--rcvbuf",
        type=int,
        default=bounds.RCVBUF,
        help=f"kernel receive buffer per connection at the station, bytes, 0..1e9 (default {bounds.RCVBUF}; -1: the "
        "kernel's own, growing)",
    )
    ap.add_argument(
        "--sndhwm",
        type=int,
        default=DEFAULT_SNDHWM,
        help=f"messages each publisher queues, 1..1000000 (default {DEFAULT_SNDHWM}, a module's); smaller makes losses",
    )
    ap.add_argument(
        "--zero-copy",
        action="store_true",
        help="leave libzmq's zero-copy receive on (its default; the station turns it off) to compare memory",
    )
    ap.add_argument(
        "--history",
        type=int,
        default=60,
        help=f"messages kept per module, 1..100000 (default 60; the station's own default is {bounds.HISTORY})",
    )
    ap.add_argument(
        "--bounds",
        choices=["on", "off", "both"],
        default="both",
        help="run with the station's bounds (rate limit, module cap) on, off, or both side by side (default)",
    )
    ap.add_argument(
        "--encode-each",
        action="store_true",
        help="the publishers encode every record (ZmqPublisher.publish) instead of filling in a template of its "
        "bytes; they then take as much CPU as the station",
    )
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--first", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--count", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--go", help=argparse.SUPPRESS)
    ap.add_argument("--ready", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    add_json_option(ap)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    report = Report("station")
    import logging

    logging.basicConfig(level=logging.ERROR)  # the station's per-module log lines are not the point here
    labels = {"on": ["bounds on"], "off": ["bounds off"], "both": ["bounds on", "bounds off"]}[args.bounds]
    print(
        f"station benchmark: {args.publishers} publishers in {args.processes} processes, 127.0.0.1; "
        f"`{' '.join(['python', *sys.argv])}`"
    )
    print(
        f"machine: {os.cpu_count()} CPUs, {_cpu_model()}, Python {platform.python_version()}, pyzmq {zmq.__version__}, "
        f"libzmq {zmq.zmq_version()}; load average before {os.getloadavg()[0]:.1f}"
    )
    results = []
    for label in labels:
        limits = dict(BOUNDS[label])
        if args.max_modules is not None:
            limits["max_modules"] = args.max_modules
        res = run_once(args, label, limits)
        if res is None:
            return 1
        results.append(res)
    print()
    print(
        f"{'run':<11} {'phase':<28} {'offered/s':>10} {'ingested/s':>11} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
        f"{'lost':>8} {'pub-dropped':>12} {'refused':>8}"
    )
    for res in results:
        for row in res["rows"]:
            print(f"{res['label']:<11} {row}")
    print()
    for res in results:
        print(f"{res['label']}: {res['summary']}")
        for fig in res["figures"]:
            report.add("runs", run=res["label"], **fig)
    report.finish(args.json)
    return 0


def _rss_mb() -> float:
    """This process's resident memory (the station's, with libzmq's queues), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run_once(args: argparse.Namespace, label: str, limits: dict) -> dict | None:
    """One station, fresh publishers: phase 1 (steady) and phase 2 (backlog)."""
    import socket

    port = args.port
    if not port:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
    endpoint = f"tcp://127.0.0.1:{port}"
    tmp = Path(tempfile.mkdtemp(prefix="vmcbraid-bench-"))
    lat = {False: [], True: []}
    per_sec: dict = {}
    got = {False: 0, True: 0}
    first_last = {False: [None, None], True: [None, None]}

    def observe(env: Envelope, t: float) -> None:
        if env.kind == "heartbeat":
            return
        b = env.iteration >= BURST_BASE
        got[b] += 1
        lat[b].append(t - env.sent)
        if args.per_second:
            per_sec.setdefault((b, int(t)), []).append(t - env.sent)
        fl = first_last[b]
        if fl[0] is None:
            fl[0] = t
        fl[1] = t

    ctx = None
    if args.zero_copy:  # a context of the benchmark's: the station leaves a given context's options alone
        ctx = zmq.Context()
    station = Station(
        StationConfig(
            endpoint=endpoint,
            csv_path=None if args.no_csv else tmp / "station.csv",
            state_path=tmp / "station.state.json",
            interval=1.0,
            stale_after=5.0,
            history=args.history,
            infer_every=10.0,
            rcvhwm=args.rcvhwm,
            rcvbuf=args.rcvbuf,
            **limits,
        ),
        context=ctx,
        observer=observe,
    )
    per = [
        args.publishers // args.processes + (1 if k < args.publishers % args.processes else 0)
        for k in range(args.processes)
    ]
    go = tmp / "go.json"
    procs = []
    first = 0
    for k, count in enumerate(per):
        cmd = [
            sys.executable,
            __file__,
            "--worker",
            "--endpoint",
            endpoint,
            "--first",
            str(first),
            "--count",
            str(count),
            "--go",
            str(go),
            "--ready",
            str(tmp / f"ready{k}"),
            "--result",
            str(tmp / f"result{k}.json"),
            "--backlog",
            str(args.backlog),
            "--sndhwm",
            str(args.sndhwm),
            *(["--encode-each"] if args.encode_each else []),
        ]
        procs.append(subprocess.Popen(cmd))
        first += count
    t_setup = time.monotonic()
    while not all((tmp / f"ready{k}").exists() for k in range(len(per))):
        station.poll(0.05)
        if time.monotonic() - t_setup > 120 or any(p.poll() not in (None, 0) for p in procs):
            print("workers did not get ready", file=sys.stderr)
            for p in procs:
                p.kill()
            station.close()
            return None
    setup = time.monotonic() - t_setup
    start = time.time() + 1.0
    go.write_text(json.dumps({"start": start, "duration": args.duration, "rate": args.rate}))
    rss0 = _rss_mb()
    peak = {"rss": rss0, "at": 0.0}

    def poll(timeout: float) -> int:
        n = station.poll(timeout)
        now = time.monotonic()
        if now >= peak["at"]:  # the station's resident memory, twice a second
            peak["at"] = now + 0.5
            peak["rss"] = max(peak["rss"], _rss_mb())
        return n

    cpu0, main0 = time.process_time(), time.thread_time()
    # phase 1: receive while the publishers send at their rate
    t_end = start + args.duration + 0.5
    while time.time() < t_end or (
        time.time() < t_end + 10 and got[False] < args.publishers * args.rate * args.duration
    ):
        poll(0.05)
    for _ in range(10):  # stragglers
        poll(0.02)
    rss_steady = peak["rss"]
    cpu, cpu_main = time.process_time() - cpu0, time.thread_time() - main0
    load = os.getloadavg()[0]
    # phase 2: stop reading; let the publishers queue a backlog; then drain it
    drain = float("nan")
    if args.backlog > 0:
        Path(str(go) + ".backlog").touch()
        while not all((tmp / f"result{k}.json").exists() for k in range(len(per))):
            time.sleep(0.05)
        time.sleep(1.0)  # let libzmq move what it can while nobody reads
        peak["rss"] = max(peak["rss"], _rss_mb())
        want = args.publishers * args.backlog
        t0 = time.perf_counter()
        t_last = t0
        while got[True] < want and time.perf_counter() - t_last < 2.0:
            if poll(0.05):
                t_last = time.perf_counter()
        drain = t_last - t0
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
    results = [json.loads((tmp / f"result{k}.json").read_text()) for k in range(len(per))]
    station_lost = station.lost()
    station.close()
    if ctx is not None:
        ctx.term()
    sent = {b: sum(r["burst" if b else "steady"]["sent"] for r in results) for b in (False, True)}
    dropped = {b: sum(r["burst" if b else "steady"]["dropped"] for r in results) for b in (False, True)}
    pub_cpu = sum(r["steady"]["cpu_s"] for r in results)  # the publisher processes' CPU in phase 1
    c = station.counters
    refused = c["rejected"]
    rows = []
    figures = []
    for b, name in (
        (False, f"steady {args.rate:g} Hz x {args.duration:g} s"),
        (True, f"backlog {args.backlog} per publisher"),
    ):
        if b and args.backlog <= 0:
            continue
        lost = sent[b] - got[b]
        if not b:
            span = (first_last[b][1] or 0) - (first_last[b][0] or 0)
            rate = got[b] / span if span > 0 else float("nan")
            ms = [x * 1000 for x in lat[b]]
            figures.append(
                {
                    "phase": "steady",
                    "publishers": args.publishers,
                    "offered_per_s": args.publishers * args.rate,
                    "ingested_per_s": rate,
                    "p50_ms": _pct(ms, 0.5),
                    "p99_ms": _pct(ms, 0.99),
                    "max_ms": max(ms or [0]),
                    "lost": lost,
                    "publisher_dropped": dropped[b],
                    "refused": refused,
                    "station_cpu_s": cpu,
                    "receiving_thread_cpu_s": cpu_main,
                    "publishers_cpu_s": pub_cpu,
                    "rss_before_mb": rss0,
                    "rss_peak_mb": rss_steady,
                    "load": load,
                    # the stable figure on a shared machine: what one message costs the receiving thread
                    "receiving_thread_us_per_message": cpu_main / got[b] * 1e6 if got[b] else float("nan"),
                }
            )
            rows.append(
                f"{name:<28} {args.publishers * args.rate:>10.0f} {rate:>11.0f} {_pct(ms, 0.5):>8.2f} {_pct(ms, 0.99):>8.2f} "
                f"{max(ms or [0]):>8.1f} {lost:>8d} {dropped[b]:>12d} {refused:>8d}"
            )
        else:
            rate = got[b] / drain if drain > 0 else float("nan")
            figures.append(
                {
                    "phase": "backlog",
                    "publishers": args.publishers,
                    "backlog_per_publisher": args.backlog,
                    "drained_per_s": rate,
                    "drain_s": drain,
                    "lost": lost,
                    "publisher_dropped": dropped[b],
                    "refused": refused,
                    "rss_peak_mb": peak["rss"],
                    "station_counted_lost": station_lost,
                }
            )
            rows.append(
                f"{name:<28} {'-':>10} {rate:>11.0f} {'-':>8} {'-':>8} {'-':>8} {lost:>8d} {dropped[b]:>12d} {refused:>8d}"
                f"   ({got[b]} drained in {drain:.2f} s)"
            )
    if args.per_second:
        t0 = min(k[1] for k in per_sec)
        for (b, sec), xs in sorted(per_sec.items()):
            ms = [x * 1000 for x in xs]
            rows.append(
                f"  {'burst' if b else 'steady'} second {sec - t0:3d}: {len(ms):6d} msgs  p50 {_pct(ms, 0.5):8.2f} ms  p99 {_pct(ms, 0.99):8.2f} ms"
            )
    n_csv = 0
    if not args.no_csv:
        with open(tmp / "station.csv") as f:
            n_csv = sum(1 for _ in f) - 1
    steady_ms = [x * 1000 for x in lat[False]]
    summary = (
        f"setup {setup:.1f} s; station CPU in phase 1 {cpu:.1f} s ({cpu_main:.1f} s receiving thread, "
        f"{cpu_main / got[False] * 1e6 if got[False] else float('nan'):.0f} us per message); publisher processes' CPU "
        f"{pub_cpu:.1f} s; load average "
        f"{load:.1f}; {c['received']} received, {c['accepted']} accepted, {c['rejected']} rejected; CSV rows {n_csv}; "
        f"max_modules {station.config.max_modules}, rcvhwm {args.rcvhwm}, rcvbuf {args.rcvbuf}, sndhwm {args.sndhwm}, zero-copy receive {'on' if args.zero_copy else 'off'}, history {args.history}; station resident memory {rss0:.0f} MB before, peak "
        f"{rss_steady:.0f} MB in phase 1, {peak['rss']:.0f} MB with the backlog; lost by the station's count (gaps) "
        f"{station_lost}, by the publishers' count {sum(sent.values()) - sum(got.values())} "
        f"(+{sum(dropped.values())} dropped at the publishers)"
        + (f"; steady latency mean {statistics.fmean(steady_ms):.2f} ms" if steady_ms else "")
    )
    return {"label": label, "rows": rows, "summary": summary, "figures": figures}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


if __name__ == "__main__":
    raise SystemExit(main())
