"""Fuzz suite, HTTP part: junk requests to a real dashboard server over real sockets.

The dashboard (waitress serving the Dash app, fed by a replayed station) gets a seeded corpus
of hostile requests (bad request lines, methods, paths, headers, sizes, bodies, callback
payloads) and hypothesis-made ones. For each: a 4xx (or a documented 2xx/3xx for a request
that is valid), or the connection closed by the server for requests over its size limits;
never a 5xx, never a traceback in the log, never a hang (a socket timeout fails the test);
the page is still served afterwards. 300 idle connections do not make 300 threads.
The figures go to ``test-artifacts/fuzz-http.json`` and into docs/security.md.
"""

from __future__ import annotations

import collections
import json
import logging
import random
import socket
import threading
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ARTIFACTS
from helpers.sample import run_sample
from vmcbraid.views.dashboard import SERVER_THREADS, start_server
from vmcbraid.views.replay import RecordedStation

# hypothesis runs against a real server: left out of make test-fast
pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

SEED = 20261214
UPDATE = "/_dash-update-component"


@pytest.fixture(scope="module")
def server():
    station = RecordedStation(run_sample().entries)
    srv = start_server(station, host="127.0.0.1", port=0, interval_ms=1000)
    yield srv
    srv.stop()


@pytest.fixture
def log_text():
    """Everything logged while the test runs (any logger), to look for tracebacks."""
    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(self.format(record))

    h = Keep(logging.DEBUG)
    h.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s"))
    root = logging.getLogger()
    old = root.level
    root.addHandler(h)
    root.setLevel(logging.INFO)
    yield records
    root.removeHandler(h)
    root.setLevel(old)


def request(port: int, raw: bytes, timeout: float = 20.0) -> str:
    """Send raw bytes, half-close, read the answer: ``"200"``... or ``"closed"`` (no answer)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        try:
            s.sendall(raw)
            s.shutdown(socket.SHUT_WR)
        except (BrokenPipeError, ConnectionResetError):
            return "closed"
        data = b""
        try:
            while len(data) < 64:
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
        except ConnectionResetError:
            pass
        except TimeoutError:
            raise AssertionError(f"no answer within {timeout} s (a hang) to {raw[:200]!r}") from None
    if not data:
        return "closed"
    first = data.split(b"\r\n", 1)[0].split()
    assert len(first) >= 2 and first[0].startswith(b"HTTP/"), f"not an HTTP answer: {data[:80]!r} to {raw[:120]!r}"
    return first[1].decode()


def http(
    method: str, path: str, body: bytes | str = b"", headers: dict[str, str] | None = None, version: str = "HTTP/1.1"
) -> bytes:
    body = body.encode() if isinstance(body, str) else body
    hs = {
        "Host": "127.0.0.1",
        "Connection": "close",
        **({"Content-Length": str(len(body))} if body else {}),
        **(headers or {}),
    }
    head = f"{method} {path} {version}\r\n" + "".join(f"{k}: {v}\r\n" for k, v in hs.items()) + "\r\n"
    return head.encode("latin-1", "replace") + body


def update(payload: Any) -> bytes:
    text = payload if isinstance(payload, str) else json.dumps(payload)
    return http("POST", UPDATE, text, {"Content-Type": "application/json"})


def _callbacks(srv) -> list[dict]:
    """The app's real callbacks as the page calls them (output spec, inputs, states)."""
    out = []
    for key, cb in srv.app.callback_map.items():
        outputs = (
            [{"id": o.component_id, "property": o.component_property} for o in cb["output"]]
            if isinstance(cb.get("output"), list)
            else None
        )
        out.append({"output": key, "inputs": cb["inputs"], "state": cb.get("state", []), "outputs": outputs})
    return out


def _valid_body(cb: dict, values: list[Any], state_values: list[Any]) -> dict:
    def parse(key: str) -> list[dict]:
        parts = key.strip(".").split("...")
        return [{"id": p.rsplit(".", 1)[0], "property": p.rsplit(".", 1)[1]} for p in parts]

    outputs = parse(cb["output"])
    return {
        "output": cb["output"],
        "outputs": outputs if len(outputs) > 1 else outputs[0],
        "inputs": [{**i, "value": v} for i, v in zip(cb["inputs"], values)],
        "state": [{**s, "value": v} for s, v in zip(cb["state"], state_values)],
        "changedPropIds": [f"{cb['inputs'][0]['id']}.{cb['inputs'][0]['property']}"] if cb["inputs"] else [],
    }


HOSTILE_JSON: list[Any] = [
    None,
    True,
    0,
    -1,
    2**70,
    1e308,
    "",
    "x",
    "RPN1\n",
    "../../etc/passwd",
    [],
    [1, [2, [3]]],
    {},
    {"module": 5},
    {"module": [1]},
    {"module": "RPN1", "leaf": "x"},
    {"module": "RPN1", "leaf": 10**20},
    {"module": "NOPE", "node": None},
    {"id": {"$ne": 1}},
    "\u0000" * 10,
    "é" * 1000,
]


def corpus(srv, seed: int = SEED, n_random: int = 200) -> list[tuple[str, bytes]]:
    """Seeded junk: the same requests on every run."""
    rng = random.Random(seed)
    cases: list[tuple[str, bytes]] = [
        ("page", http("GET", "/")),
        ("layout", http("GET", "/_dash-layout")),
        ("dependencies", http("GET", "/_dash-dependencies")),
        ("update: not JSON", update("not json")),
        ("update: an array", update("[1,2]")),
        ("update: empty object", update("{}")),
        ("update: output a number", update({"output": 5})),
        (
            "update: unknown output",
            update(
                {
                    "output": "nope.children",
                    "outputs": {"id": "nope", "property": "children"},
                    "inputs": [],
                    "changedPropIds": [],
                }
            ),
        ),
        ("update: deep nesting", update("[" * 100_000)),
        ("update: not UTF-8", http("POST", UPDATE, b"\xff\xfe{}", {"Content-Type": "application/json"})),
        ("update: form body", http("POST", UPDATE, "a=b", {"Content-Type": "application/x-www-form-urlencoded"})),
        ("update: GET", http("GET", UPDATE)),
        ("layout: POST", http("POST", "/_dash-layout", "{}", {"Content-Type": "application/json"})),
        ("suite: unknown package", http("GET", "/_dash-component-suites/nope/x.js")),
        ("suite: traversal", http("GET", "/_dash-component-suites/dash/../../../etc/passwd")),
        ("suite: encoded traversal", http("GET", "/_dash-component-suites/dash/%2e%2e/%2e%2e/etc/passwd")),
        ("suite: no extension", http("GET", "/_dash-component-suites/dash/deps")),
        ("assets: traversal", http("GET", "/assets/../../etc/passwd")),
        ("garbage", b"\x00\x01\x02\xff garbage\r\n\r\n"),
        ("HTTP/0.9", b"GET /\r\n\r\n"),
        ("unknown method", http("FOO", "/")),
        ("method with NUL", b"G\x00T / HTTP/1.1\r\nHost: x\r\n\r\n"),
        ("huge header", http("GET", "/", headers={"X-Big": "a" * 100_000})),
        ("many headers", b"GET / HTTP/1.1\r\n" + b"".join(b"X-%d: y\r\n" % k for k in range(5000)) + b"\r\n"),
        (
            "negative Content-Length",
            b"POST " + UPDATE.encode() + b" HTTP/1.1\r\nHost: x\r\nContent-Length: -5\r\n\r\n{}",
        ),
        (
            "Content-Length not a number",
            b"POST " + UPDATE.encode() + b" HTTP/1.1\r\nHost: x\r\nContent-Length: abc\r\n\r\n{}",
        ),
        (
            "Content-Length too large",
            b"POST "
            + UPDATE.encode()
            + b" HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 99999999999\r\n\r\n{}",
        ),
        (
            "Content-Length longer than the body",
            b"POST "
            + UPDATE.encode()
            + b" HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 500\r\n\r\n{}",
        ),
        (
            "two Content-Lengths",
            b"POST " + UPDATE.encode() + b" HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\nContent-Length: 3\r\n\r\n{}",
        ),
        (
            "chunked junk",
            b"POST " + UPDATE.encode() + b" HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n",
        ),
        (
            "chunked and Content-Length",
            b"POST "
            + UPDATE.encode()
            + b" HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\nContent-Length: 4\r\n\r\n0\r\n\r\n",
        ),
        ("long URL", http("GET", "/" + "a" * 70_000)),
        ("percent junk", http("GET", "/%ff%00%2e%2e")),
        ("query junk", http("GET", "/?%ff=%00&a[]=1&" + "x=" * 1000)),
        ("absolute URI", http("GET", "http://evil.example/")),
        ("bad Host", http("GET", "/", headers={"Host": "\x00\xff"})),
        ("OPTIONS *", http("OPTIONS", "*")),
        ("HTTP/2 preface", b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"),
        ("TLS hello", bytes.fromhex("16030100a5010000a10303") + bytes(160)),
        ("empty", b""),
        ("only CRLF", b"\r\n" * 100),
    ]
    for cb in _callbacks(srv):  # every callback with hostile values in every input and state
        n_in, n_st = len(cb["inputs"]), len(cb["state"])
        for k in range(n_in + n_st):
            for v in HOSTILE_JSON:
                vals = [None] * (n_in + n_st)
                vals[k] = v
                cases.append(
                    (f"callback {cb['output'][:40]} value {k}", update(_valid_body(cb, vals[:n_in], vals[n_in:])))
                )
        body = _valid_body(cb, [1] * n_in, [None] * n_st)
        for key in list(body):
            broken = dict(body)
            del broken[key]
            cases.append((f"callback without {key}", update(broken)))
            for v in (None, 5, "x", [[]], {"a": {}}):
                cases.append((f"callback {key} = {v!r}", update({**body, key: v})))
    templates = [raw for _, raw in cases[:5]] + [
        update(_valid_body(cb, [1] * len(cb["inputs"]), [None] * len(cb["state"]))) for cb in _callbacks(srv)
    ]
    for k in range(n_random):  # byte mutations of valid requests
        data = bytearray(rng.choice(templates))
        for _ in range(rng.randint(1, 6)):
            op = rng.randrange(3)
            pos = rng.randrange(len(data))
            if op == 0:
                data[pos] ^= 1 << rng.randrange(8)
            elif op == 1:
                del data[pos : pos + rng.randint(1, 10)]
            else:
                data[pos:pos] = rng.choice([b"\r\n", b"\x00", b"%", b"{", b" ", b"\xff", b":"])
        cases.append((f"mutation {k}", bytes(data)))
    return cases


# statuses a valid request may get; everything else must be 4xx (or the connection closed)
VALID = {"page": "200", "layout": "200", "dependencies": "200", "OPTIONS *": None, "HTTP/0.9": None}


def _write(figures: dict) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "fuzz-http.json").write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")


def test_seeded_junk_gets_4xx_never_5xx_nor_a_traceback(server, log_text, capfd) -> None:
    cases = corpus(server)
    outcomes: collections.Counter[str] = collections.Counter()
    fives = []
    for name, raw in cases:
        status = request(server.port, raw)
        outcomes[status] += 1
        if status.startswith("5"):
            fives.append((name, status, raw[:160]))
        elif name in VALID and VALID[name] is not None:
            assert status == VALID[name], (name, status)
    out, err = capfd.readouterr()
    tracebacks = sum("Traceback" in x for x in log_text) + out.count("Traceback") + err.count("Traceback")
    _write(
        {
            "seed": SEED,
            "inputs": len(cases),
            "statuses": dict(sorted(outcomes.items())),
            "5xx": len(fives),
            "tracebacks": tracebacks,
            "refused_by_the_app": server.refused,
        }
    )
    assert not fives, fives[:5]
    assert tracebacks == 0, [x for x in log_text if "Traceback" in x][:2] or err[-2000:]
    assert request(server.port, http("GET", "/")) == "200"  # still serving
    assert sum(v for k, v in outcomes.items() if k.startswith("4")) > len(cases) // 2
    assert any("dashboard: answered 400 to POST" in x for x in log_text)
    print(f"HTTP corpus: {len(cases)} requests, statuses {dict(sorted(outcomes.items()))}")


@st.composite
def raw_requests(draw: st.DrawFn) -> bytes:
    method = draw(
        st.sampled_from(["GET", "POST", "HEAD", "PUT", "DELETE", "OPTIONS", "PATCH"])
        | st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ", min_size=1, max_size=10)
    )
    path = draw(
        st.sampled_from(
            [
                "/",
                "/_dash-layout",
                "/_dash-dependencies",
                UPDATE,
                "/_dash-component-suites/dash/",
                "/assets/",
                "/_reload-hash",
                "/_favicon.ico",
            ]
        )
    )
    path += draw(st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=30))
    headers = draw(
        st.dictionaries(
            st.sampled_from(
                [
                    "Content-Type",
                    "Accept",
                    "Cookie",
                    "X-Dash",
                    "Content-Encoding",
                    "Range",
                    "If-None-Match",
                    "Accept-Encoding",
                ]
            ),
            st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40),
            max_size=4,
        )
    )
    body = draw(
        st.one_of(
            st.binary(max_size=300),
            st.builds(
                lambda v: json.dumps(v).encode(),
                st.recursive(
                    st.none() | st.integers() | st.text(max_size=8),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
                    max_leaves=10,
                ),
            ),
        )
    )
    return http(method, path, body, headers)


@settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(raw=raw_requests())
def test_random_requests_never_get_a_5xx(server, raw: bytes) -> None:
    status = request(server.port, raw)
    assert not status.startswith("5"), (status, raw[:300])


@settings(
    max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_random_callback_payloads_never_get_a_5xx(server, data) -> None:
    cb = data.draw(st.sampled_from(_callbacks(server)))
    value = st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=10),
        lambda c: (
            st.lists(c, max_size=3)
            | st.dictionaries(st.sampled_from(["module", "leaf", "node", "id", "x"]), c, max_size=3)
        ),
        max_leaves=8,
    )
    vals = data.draw(st.lists(value, min_size=len(cb["inputs"]), max_size=len(cb["inputs"])))
    states = data.draw(st.lists(value, min_size=len(cb["state"]), max_size=len(cb["state"])))
    status = request(server.port, update(_valid_body(cb, vals, states)))
    assert not status.startswith("5"), (status, cb["output"], vals, states)


def test_300_idle_connections_do_not_make_300_threads(log_text) -> None:
    from vmcbraid.views.serving import CLIENT_CONNECTIONS

    station = RecordedStation(run_sample().entries)
    before = threading.active_count()
    srv = start_server(station, host="127.0.0.1", port=0, connections=100, idle_timeout=2)
    socks: list[socket.socket] = []
    try:
        serving = threading.active_count() - before  # the event loop and the fixed workers
        assert serving == SERVER_THREADS + 1
        for _ in range(300):
            socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=10))
        assert threading.active_count() - before == serving  # 300 idle connections: not one thread more
        # one address keeps at most CLIENT_CONNECTIONS: the longest idle ones are closed for newer
        # ones at once, so a request of that address is answered now, not after the idle timeout
        assert request(srv.port, http("GET", "/"), timeout=30) == "200"
        closed = 0
        for s in socks:
            s.settimeout(10)
            try:
                closed += s.recv(1) == b""
            except (TimeoutError, ConnectionResetError):
                closed += 1
        assert closed == 300  # shed at once, or closed after the idle timeout (2 s here)
        assert srv._server.shed >= 300 - CLIENT_CONNECTIONS
    finally:
        for s in socks:
            s.close()
        srv.stop()


def test_a_port_that_cannot_be_listened_on_is_one_clear_error() -> None:
    from vmcbraid.model import ConfigError

    station = RecordedStation(run_sample().entries)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(ConfigError, match=r"cannot listen on 127\.0\.0\.1:.*Address already in use"):
            start_server(station, port=taken.getsockname()[1])
    for port in (-1, 70000):
        with pytest.raises(ConfigError, match=r"expected a TCP port 0\.\.65535"):
            start_server(station, port=port)
