"""Fuzz suite, telemetry part: hostile messages for the codec and for a real station.

A seeded corpus (mutations of real messages: flipped and cut bytes, every field replaced by
hostile values, fields removed and added, deep nesting, huge numbers, bad ids) and
hypothesis properties. For every input: ``decode`` raises nothing but ``DecodeError``, and
whatever it accepts holds values inside their documented ranges (checked by an oracle
written here from docs/telemetry.md, not by the codec). The corpus then goes through a real
ZeroMQ socket into a real station, which must count every message under the same reason.
The figures (inputs, accepted, rejected by reason, crashes, the slowest input) are written to
``test-artifacts/fuzz-telemetry.json`` and quoted in docs/security.md.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import random
import re
import time
from typing import Any

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ARTIFACTS, wait_for
from telemetry_records import make_record
from vmcbraid.station.aggregator import Station, StationConfig
from vmcbraid.telemetry.codec import (
    MAX_MESSAGE_BYTES,
    DecodeError,
    Envelope,
    decode,
    encode,
    heartbeat_envelope,
    iteration_envelope,
)

# seeded corpora and hypothesis runs of the codec: left out of make test-fast
pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

SEED = 20261214

# --- the oracle: what docs/telemetry.md promises about an accepted message ---------------------

ID = re.compile(r"[A-Za-z][A-Za-z0-9_.]{0,31}")
RANGES = {  # field: (low, high), inclusive
    "sent": (0, 1e10),
    "time": (0, 1e10),
    "R_in": (0, 1),
    "R": (0, 3),
    "S": (0, 1),
    "V": (0, 1000),
    "R_out": (0, 3),
    "S_m": (0, 2),
    "S_out": (0, 2),
    "light_raw": (0, 1),
    "light": (0, 1),
    "accel": (-16, 16),
    "tilt": (0, 1),
}
SHAPES = {
    "R_in": (3,),
    "S_out": (3,),
    "S": (2,),
    "V": (2,),
    "R_out": (2,),
    "light": (2,),
    "tilt": (2,),
    "light_raw": (2, 4),
    "accel": (2, 3),
    "parent_connected": (3,),
    "child_connected": (2,),
}


def _numbers(value: Any, shape: tuple[int, ...], none_ok: bool) -> list[float]:
    if not shape:
        if value is None and none_ok:
            return []
        assert type(value) is float, value
        return [value]
    assert isinstance(value, list) and len(value) == shape[0], value
    return [x for v in value for x in _numbers(v, shape[1:], none_ok)]


def check_accepted(env: Envelope) -> None:
    """Raise AssertionError when an accepted envelope breaks a documented promise."""
    assert ID.fullmatch(env.module), env.module
    assert env.kind in ("iteration", "heartbeat")
    for k in ("seq", "iteration"):
        v = getattr(env, k)
        assert type(v) is int and 0 <= v <= 2**53, (k, v)
    for k in ("sent", "time"):
        v = getattr(env, k)
        assert math.isfinite(v) and RANGES[k][0] <= v <= RANGES[k][1], (k, v)
    for s in (env.boot_id, env.genome_checksum):
        assert isinstance(s, str) and s.isprintable() and len(s) <= 128
    r = env.record
    if env.kind == "heartbeat":
        assert r is None
        return
    assert r is not None and (r.module, r.boot_id, r.iteration, r.time) == (
        env.module,
        env.boot_id,
        env.iteration,
        env.time,
    )
    for name, (low, high) in RANGES.items():
        if name in ("sent", "time"):
            continue
        value = getattr(r, name)
        shape = SHAPES.get(name, ())
        for x in _numbers(value, shape, none_ok=name in ("R_in", "S_out")):
            assert math.isfinite(x) and low <= x <= high, (name, x)
    for name in ("parent_connected", "child_connected"):
        v = getattr(r, name)
        assert len(v) == SHAPES[name][0] and all(type(b) is bool for b in v)
    assert type(r.generated) is bool
    assert type(r.dropped) is int and 0 <= r.dropped <= 2**53
    assert (
        isinstance(r.events, list)
        and len(r.events) <= 64
        and all(isinstance(e, str) and e.isprintable() and len(e) <= 256 for e in r.events)
    )


def classify(data: bytes) -> tuple[str, Envelope | None]:
    """``("accepted", env)`` or ``(reason, None)``; any other exception is a crash (re-raised)."""
    try:
        env = decode(data)
    except DecodeError as exc:
        # the station's check without building the record refuses it the same way
        with pytest.raises(DecodeError) as same:
            decode(data, build_record=False)
        assert (same.value.reason, same.value.field, str(same.value)) == (exc.reason, exc.field, str(exc))
        return exc.reason, None
    check_accepted(env)
    assert decode(data, build_record=False) == env._replace(record=None)
    return "accepted", env


# --- the seeded corpus -------------------------------------------------------------------------------

HOSTILE_VALUES: list[Any] = [
    None,
    True,
    False,
    0,
    -1,
    1,
    2,
    2**53,
    2**53 + 1,
    2**63,
    -(2**63),
    10**30,
    -0.0,
    1e-320,
    0.5,
    1.0000001,
    3.5,
    17,
    -5.0,
    1e15,
    -1e9,
    1e300,
    -1e300,
    1.7976931348623157e308,
    "",
    "x",
    "1",
    "NaN",
    "RPN1\n",
    "RPN1\r\n",
    "../pwned",
    "\u0000",
    "\x1b[31m",
    "a" * 300,
    "é" * 40,
    [],
    [None],
    [0.5],
    [0.5, 0.5],
    [0.5, 0.5, 0.5],
    [[0.5] * 4] * 2,
    [[0.0, 0.0, 1.0]] * 2,
    [1e308, -1e308],
    [True, False],
    {},
    {"a": 1},
    [[[[[]]]]],
]
RAW_NUMBERS = ["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e400", "0x10", "01", "1.", ".5", "+1", "1e", "--1"]


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append(prefix + (k,))
            out.extend(_paths(v, prefix + (k,)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append(prefix + (i,))
            out.extend(_paths(v, prefix + (i,)))
    return out


def _set(obj: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


def _delete(obj: Any, path: tuple) -> None:
    for k in path[:-1]:
        obj = obj[k]
    if isinstance(obj, dict):
        del obj[path[-1]]
    else:
        obj.pop(path[-1])


def _seeds(rng: random.Random) -> list[dict]:
    rec = make_record("RPN2", "9f2c4e0a6b1d4c3e", 412, 1_765_540_000.25, R=0.5, R_in=[0.5, None, None])
    it = json.loads(encode(iteration_envelope(rec, 431, 1_765_540_000.26)))
    hb = json.loads(
        encode(heartbeat_envelope("RPN2", "9f2c4e0a6b1d4c3e", 412, 1_765_540_000.9, 432, 1_765_540_000.9, "g0"))
    )
    return [it, hb]


def corpus(seed: int = SEED, n_mutations: int = 3000) -> list[bytes]:
    """The seeded corpus: the same bytes on every run and every machine."""
    rng = random.Random(seed)
    seeds = _seeds(rng)
    out: list[bytes] = [json.dumps(s).encode() for s in seeds]
    for base in seeds:
        for path in _paths(base):  # every field and element replaced by every hostile value, and removed
            for value in HOSTILE_VALUES:
                obj = json.loads(json.dumps(base))
                _set(obj, path, value)
                if (
                    path in (("module",), ("record", "module"))
                    and "record" in obj
                    and isinstance(obj.get("record"), dict)
                ):
                    obj["record"]["module"] = value if path == ("module",) else obj["record"]["module"]
                out.append(json.dumps(obj, ensure_ascii=rng.random() < 0.5).encode())
            obj = json.loads(json.dumps(base))
            _delete(obj, path)
            out.append(json.dumps(obj).encode())
    good = out[0]
    for _ in range(n_mutations):
        kind = rng.randrange(7)
        data = bytearray(rng.choice(out[:2]))
        if kind == 0:  # flip bytes
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif kind == 1:  # cut
            data = data[: rng.randrange(len(data))]
        elif kind == 2:  # insert junk bytes
            pos = rng.randrange(len(data))
            data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
        elif kind == 3:  # a number's text replaced by a hostile literal
            nums = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", bytes(data)))
            if nums:
                m = rng.choice(nums)
                data[m.start() : m.end()] = rng.choice(RAW_NUMBERS).encode()
        elif kind == 4:  # a number's text replaced by a random big or small one
            nums = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", bytes(data)))
            if nums:
                m = rng.choice(nums)
                text = f"{rng.choice('-+'[:1] + ' ').strip()}{rng.randint(1, 9)}.{rng.randint(0, 999)}e{rng.randint(-330, 330)}"
                data[m.start() : m.end()] = text.encode()
        elif kind == 5:  # deep nesting somewhere
            depth = rng.choice([10, 1000, 100_000])
            data = bytearray(good.replace(b'"events":[]', b'"events":' + b"[" * depth + b"]" * depth))
        else:  # duplicate keys, unknown keys, a second object
            data = bytearray(data[:-1] + rng.choice([b',"R":-1}', b',"future":[1,2,3]}', b',"module":"RPN9"}', b"}{}"]))
        out.append(bytes(data))
    out += [
        b"",
        b"\xff" * 10,
        b"[" * 200_000,
        b"{" * 200_000,
        good * 3,
        good + b" " * 70_000,
        "é".encode("latin-1") + good,
    ]
    return out


@pytest.fixture(scope="module")
def seeded() -> list[bytes]:
    return corpus()


def _write_figures(part: str, figures: dict) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "fuzz-telemetry.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        doc = {}
    doc[part] = figures
    path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")


def test_seeded_corpus_through_the_codec(seeded: list[bytes]) -> None:
    outcomes: collections.Counter[str] = collections.Counter()
    crashes: list[str] = []
    slowest = 0.0
    for data in seeded:
        t = time.perf_counter()
        try:
            outcome, _env = classify(data)
        except Exception as exc:  # anything but DecodeError, or an accepted value out of its range
            crashes.append(f"{type(exc).__name__}: {exc} for {data[:120]!r}")
            outcome = "crash"
        slowest = max(slowest, time.perf_counter() - t)
        outcomes[outcome] += 1
    _write_figures(
        "codec",
        {
            "seed": SEED,
            "inputs": len(seeded),
            "outcomes": dict(sorted(outcomes.items())),
            "crashes": len(crashes),
            "slowest_ms": round(1000 * slowest, 2),
        },
    )
    assert not crashes, crashes[:5]
    assert corpus()[:50] == seeded[:50]  # seeded: the same corpus every time
    assert outcomes["accepted"] > 50  # the corpus does reach the accepting paths too
    for reason in ("malformed", "invalid", "range", "id", "oversized", "foreign", "version"):
        assert outcomes[reason] > 0, (reason, outcomes)
    print(f"telemetry corpus: {len(seeded)} inputs, {dict(sorted(outcomes.items()))}")


def test_seeded_corpus_through_a_real_station(seeded: list[bytes], endpoint: str) -> None:
    # frames over twice the message limit never reach the station: libzmq cuts the connection
    # of the peer that sends one (MAXMSGSIZE), so they are left out here
    whole = seeded
    seeded = [d for d in whole if len(d) <= 2 * MAX_MESSAGE_BYTES]
    assert len(whole) - len(seeded) == 2  # the two 200 kB nestings
    expected: collections.Counter[str] = collections.Counter(classify(d)[0] for d in seeded)
    station = Station(StationConfig(endpoint=endpoint, interval=0.5, infer_every=0, max_rate=0, max_modules=100_000))
    ctx = zmq.Context()
    pub = ctx.socket(zmq.XPUB)
    pub.setsockopt(zmq.SNDHWM, 0)
    pub.setsockopt(zmq.XPUB_NODROP, 1)
    pub.connect(endpoint)

    def subscribed() -> bool:
        station.poll(0.02)
        try:
            return pub.recv(zmq.NOBLOCK)[:1] == b"\x01"
        except zmq.Again:
            return False

    try:
        wait_for(subscribed, what="the station's subscription")
        t0 = time.monotonic()
        sent = 0
        for k in range(0, len(seeded), 500):  # in slices, so the station's queue never overflows
            for data in seeded[k : k + 500]:
                pub.send(data)
                sent += 1
            wait_for(
                lambda sent=sent: (station.poll(0.02), station.counters["received"] >= sent)[1],
                timeout=60,
                what=f"the station taking {sent} messages",
            )
        elapsed = time.monotonic() - t0
        c = station.counters
        assert c["received"] == len(seeded)
        assert c["accepted"] == expected["accepted"]
        for reason, n in expected.items():
            if reason != "accepted":
                assert c[f"rejected_{reason}"] == n, (reason, n, c[f"rejected_{reason}"])
        assert c["accepted"] + c["rejected"] == c["received"]
        snap = station.snapshot()
        assert all(ID.fullmatch(m) for m in snap.status)
        for rec in snap.records.values():  # what the station keeps is what the oracle allows
            check_accepted(iteration_envelope(rec, 0, 1.0))
    finally:
        pub.close(linger=0)
        ctx.term()
        station.close()
    _write_figures(
        "station",
        {
            "inputs": len(seeded),
            "cut_by_libzmq": len(whole) - len(seeded),
            "received": c["received"],
            "accepted": c["accepted"],
            "rejected": {k[9:]: v for k, v in sorted(c.items()) if k.startswith("rejected_")},
            "seconds": round(elapsed, 1),
            "station_alive": True,
        },
    )


# --- hypothesis ------------------------------------------------------------------------------------

json_leaf = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12)
)
json_value = st.recursive(
    json_leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=12
)
wide_number = st.one_of(
    st.floats(-1e12, 1e12),
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(-(2**64), 2**64),
    st.sampled_from([0.0, -0.0, 1.0, 2.0, 3.0, 16.0, -16.0, 1000.0, 1e10, 2**53, 2**53 + 1]),
)


@st.composite
def envelopes(draw: st.DrawFn) -> bytes:
    """A real message with some fields (anywhere in it) replaced by random JSON or numbers."""
    base = draw(st.sampled_from(_seeds(random.Random(0))))
    obj = json.loads(json.dumps(base))
    paths = _paths(obj)
    for path in draw(st.lists(st.sampled_from(paths), min_size=1, max_size=4, unique=True)):
        with contextlib.suppress(KeyError, IndexError, TypeError):  # an earlier replacement changed the shape
            _set(obj, path, draw(st.one_of(json_value, wide_number)))
    if (
        draw(st.booleans())
        and isinstance(obj.get("record"), dict)
        and isinstance(obj["record"].get("time"), (int, float))
    ):
        obj["time"] = obj["record"]["time"]  # keep envelope and record in step, so range checks are reached
    return json.dumps(obj).encode()


@settings(max_examples=600, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(envelopes())
def test_decode_raises_only_decode_error_and_accepts_only_documented_values(data: bytes) -> None:
    classify(data)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.sampled_from(sorted(set(RANGES) - {"sent", "time"})), wide_number)
def test_a_number_is_accepted_exactly_when_it_is_in_its_range(field: str, x: float) -> None:
    obj = _seeds(random.Random(0))[0]
    shape = SHAPES.get(field, ())
    target: Any = obj["record"]
    key: Any = field
    for _ in shape:  # the first element of a list field
        target, key = (target[key], 0)
    target[key] = x
    outcome, _ = classify(json.dumps(obj).encode())
    low, high = RANGES[field]
    inside = low <= x <= high and abs(float(x)) <= 1.7976931348623157e308
    assert outcome == ("accepted" if inside else "range"), (field, x, outcome)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=4096))
def test_random_bytes_never_crash_the_codec(data: bytes) -> None:
    outcome, _ = classify(data)
    assert outcome != "accepted"
