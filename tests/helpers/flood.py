"""Hostile HTTP connections for the dashboard flood test: ``flood.py PORT ATTACKERS EACH KINDS``.

ATTACKERS client addresses (127.0.0.2 on) each hold EACH connections, of the KINDS in turn
(comma-separated): ``idle`` (sends nothing), ``headers`` (a request line and headers one byte
every 0.5 s), ``body`` (headers announcing 4 MB, then one byte every 0.5 s), ``large`` (all
but the end of a 4 MB body at once, then nothing), ``reader`` (requests the layout once and reads
one byte of the answer every 2 s). A connection the server closes is opened again. Prints the number of
connections opened so far, one line whenever it grows by 50 or more; runs until SIGTERM.
"""

from __future__ import annotations

import signal
import socket
import sys
import threading

port, attackers, each, kinds = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(",")
stop = threading.Event()
opened = 0
lock = threading.Lock()
POST = b"POST /_dash-update-component HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"


def connect(attacker: int) -> socket.socket:
    global opened
    s = socket.socket()
    s.bind((f"127.0.0.{2 + attacker}", 0))
    s.settimeout(30)
    s.connect(("127.0.0.1", port))
    with lock:
        opened += 1
    return s


def one(attacker: int, kind: str) -> None:
    while not stop.is_set():
        try:
            s = connect(attacker)
        except OSError:
            stop.wait(0.2)
            continue
        try:
            if kind == "idle":
                stop.wait()
            elif kind == "headers":
                for b in b"GET / HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 100_000:
                    if stop.wait(0.5):
                        break
                    s.send(bytes([b]))
            elif kind == "body":
                s.send(POST + b"Content-Length: 4000000\r\n\r\n")
                while not stop.wait(0.5):
                    s.send(b"{")
            elif kind == "large":
                s.send(POST + b"Content-Length: 4000000\r\n\r\n")
                s.sendall(b"[" * (4_000_000 - 1000))
                stop.wait()
            elif kind == "reader":  # one request, then one byte of the answer every 2 s
                s.send(b"GET /_dash-layout HTTP/1.1\r\nHost: x\r\n\r\n")
                while not stop.wait(2.0):
                    if not s.recv(1):
                        break
        except OSError:
            pass  # closed by the server: open another
        finally:
            s.close()


def main() -> None:
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    threads = [
        threading.Thread(target=one, args=(a, kinds[k % len(kinds)]), daemon=True)
        for a in range(attackers)
        for k in range(each)
    ]
    for t in threads:
        t.start()
    shown = 0
    while not stop.wait(0.2):
        if opened >= shown + 50 or (opened >= attackers * each > shown):
            shown = opened
            print(shown, flush=True)
    print(opened, flush=True)


main()
