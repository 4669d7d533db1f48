"""A real publisher process for the station tests: sends records as a node would.

Run as ``python tests/helpers/publish.py --endpoint tcp://127.0.0.1:PORT --module RPN2``.
Uses the real :class:`~vmcbraid.telemetry.zmqpub.ZmqPublisher`; picks a new boot id at each
start; prints ``iteration N dropped D`` lines to stdout (flushed) so a test can see that it
keeps running while the station is down; stops on SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from telemetry_records import make_record
from vmcbraid.telemetry.zmqpub import ZmqPublisher, load_curve_client


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--module", required=True)
    ap.add_argument("--rate", type=float, default=20.0, help="iterations per second")
    ap.add_argument("--count", type=int, default=0, help="stop after this many iterations (0: run until SIGTERM)")
    ap.add_argument("--heartbeat-every", type=int, default=5)
    ap.add_argument("--parent", help="send R_in on parent port 1 (module is a child)")
    ap.add_argument("--R", type=float, default=1.0)
    ap.add_argument("--curve-secret")
    ap.add_argument("--curve-server")
    args = ap.parse_args()
    stop = False

    def _stop(*_a: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    curve = load_curve_client(args.curve_secret, args.curve_server) if args.curve_secret else None
    pub = ZmqPublisher(args.endpoint, curve=curve)
    boot = uuid.uuid4().hex
    print(f"boot {boot}", flush=True)
    i = 0
    while not stop and (args.count == 0 or i < args.count):
        R_in = [args.R, None, None] if args.parent else [None, None, None]
        rec = make_record(args.module, boot, i, time.time(), R=args.R, R_in=R_in)
        rec.dropped = pub.dropped
        pub.publish(rec)
        if args.heartbeat_every and i % args.heartbeat_every == 0:
            pub.heartbeat(args.module, boot, i, time.time())
        if i % 10 == 0:
            print(f"iteration {i} dropped {pub.dropped} sent {pub.sent}", flush=True)
        i += 1
        time.sleep(1.0 / args.rate)
    print(f"done {i} dropped {pub.dropped} sent {pub.sent}", flush=True)
    pub.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
