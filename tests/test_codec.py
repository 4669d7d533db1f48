"""The telemetry codec: round trips, and every bad input rejected with DecodeError only."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from telemetry_records import make_record
from vmcbraid.telemetry.codec import (
    MAX_MESSAGE_BYTES,
    DecodeError,
    EncodeError,
    decode,
    encode,
    heartbeat_envelope,
    iteration_envelope,
)
from vmcbraid.telemetry.schema import IterationRecord

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
opt_unit = st.one_of(st.none(), unit)
ident = st.from_regex(r"[A-Za-z][A-Za-z0-9_.]{0,20}", fullmatch=True)
text_id = st.text(max_size=64).filter(str.isprintable)
# the documented ranges (docs/telemetry.md), written here independently of the codec's table
times = st.floats(0.0, 1e10)
counts = st.integers(0, 2**53)


def within(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(low, high)


@st.composite
def records(draw: st.DrawFn) -> IterationRecord:
    return IterationRecord(
        module=draw(ident),
        boot_id=draw(text_id),
        iteration=draw(counts),
        time=draw(times),
        genome_checksum=draw(st.text(max_size=128).filter(str.isprintable)),
        R_in=draw(st.lists(opt_unit, min_size=3, max_size=3)),
        R=draw(within(0, 3)),
        generated=draw(st.booleans()),
        S=draw(st.lists(unit, min_size=2, max_size=2)),
        V=draw(st.lists(within(0, 1000), min_size=2, max_size=2)),
        R_out=draw(st.lists(within(0, 3), min_size=2, max_size=2)),
        S_m=draw(within(0, 2)),
        S_out=draw(st.lists(st.none() | within(0, 2), min_size=3, max_size=3)),
        parent_connected=draw(st.lists(st.booleans(), min_size=3, max_size=3)),
        child_connected=draw(st.lists(st.booleans(), min_size=2, max_size=2)),
        light_raw=draw(st.lists(st.lists(unit, min_size=4, max_size=4), min_size=2, max_size=2)),
        light=draw(st.lists(unit, min_size=2, max_size=2)),
        accel=draw(st.lists(st.lists(within(-16, 16), min_size=3, max_size=3), min_size=2, max_size=2)),
        tilt=draw(st.lists(unit, min_size=2, max_size=2)),
        events=draw(st.lists(st.text(max_size=40).filter(str.isprintable), max_size=5)),
        dropped=draw(counts),
    )


@settings(max_examples=300, deadline=None)
@given(records(), counts, times)
def test_iteration_round_trip(record: IterationRecord, seq: int, sent: float) -> None:
    env = iteration_envelope(record, seq, sent)
    back = decode(encode(env))
    assert back == env
    assert back.record == record
    assert back.kind == "iteration" and back.seq == seq


@settings(max_examples=100, deadline=None)
@given(ident, text_id, counts, times, counts, times)
def test_heartbeat_round_trip(module: str, boot: str, it: int, t: float, seq: int, sent: float) -> None:
    env = heartbeat_envelope(module, boot, it, t, seq, sent, "abc")
    back = decode(encode(env))
    assert back == env and back.record is None


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_rejected_cleanly(data: bytes) -> None:
    try:
        decode(data)
    except DecodeError as exc:
        assert exc.reason in {"malformed", "foreign", "version", "invalid", "oversized", "range", "id"}
    else:  # pragma: no cover - a random byte string is never a valid message
        pytest.fail(f"accepted random bytes {data!r}")


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=10),
        lambda c: st.lists(c) | st.dictionaries(st.text(max_size=8), c),
        max_leaves=30,
    )
)
def test_random_json_rejected_cleanly(obj: object) -> None:
    with pytest.raises(DecodeError):
        decode(json.dumps(obj).encode())


def _message(**changes: object) -> dict:
    obj = json.loads(encode(iteration_envelope(make_record("RPN2", "b1", 7), 3, 1.5)))
    for path, value in changes.items():
        target = obj
        keys = path.split("__")
        for k in keys[:-1]:
            target = target[k]
        if value is KeyError:
            del target[keys[-1]]
        else:
            target[keys[-1]] = value
    return obj


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(
        [
            "R_in",
            "R",
            "generated",
            "S",
            "V",
            "R_out",
            "S_m",
            "S_out",
            "parent_connected",
            "child_connected",
            "light_raw",
            "light",
            "accel",
            "tilt",
            "events",
            "dropped",
            "module",
            "boot_id",
            "iteration",
            "time",
        ]
    ),
    # small integers: a JSON integer in a number field is taken as that float (exact below 2**53)
    st.one_of(
        st.none(),
        st.text(max_size=5),
        st.lists(st.integers(-1000, 1000), max_size=4),
        st.lists(st.none() | st.integers(0, 1) | st.floats(0, 1), min_size=3, max_size=3),
        st.lists(
            st.floats(-50, 2000) | st.sampled_from([-0.0, 1e-300, 1e300, -1e300, 3.0000001]), min_size=2, max_size=3
        ),
        st.floats(-10, 2000) | st.integers(-5, 5) | st.sampled_from([1e300, -1e300, 2**53, 2**53 + 1, -1]),
        st.lists(st.booleans(), min_size=2, max_size=3),
        st.lists(st.lists(st.integers(-5, 5), min_size=3, max_size=4), min_size=2, max_size=2),
        st.lists(st.text(max_size=4), max_size=2),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    ),
)
def test_every_record_field_is_checked(field: str, value: object) -> None:
    obj = _message(**{f"record__{field}": value})
    try:
        env = decode(json.dumps(obj).encode())
        accepted = True
    except DecodeError:
        accepted = False
    # an oracle written from the record's documented shape, independent of the codec
    assert accepted == _valid_record_value(field, value), (field, value)
    if accepted:
        assert getattr(env.record, field) == value


_ORIGINAL_RECORD = _message()["record"]
_LISTS = {  # field: (length, kind of each element)
    "R_in": (3, "number or null"),
    "S_out": (3, "number or null"),
    "S": (2, "number"),
    "V": (2, "number"),
    "R_out": (2, "number"),
    "light": (2, "number"),
    "tilt": (2, "number"),
    "parent_connected": (3, "bool"),
    "child_connected": (2, "bool"),
    "light_raw": (2, "4 numbers"),
    "accel": (2, "3 numbers"),
}


_RANGE = {  # field: documented range, inclusive (docs/telemetry.md, "Ranges")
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


def _valid_record_value(field: str, value: object) -> bool:
    low, high = _RANGE.get(field, (None, None))

    def number(x: object) -> bool:
        return type(x) in (int, float) and low <= x <= high  # type: ignore[operator]  # type() has just said x is a number

    def element(kind: str, x: object) -> bool:
        if kind == "number":
            return number(x)
        if kind == "number or null":
            return x is None or number(x)
        if kind == "bool":
            return type(x) is bool
        n = int(kind.split()[0])
        return isinstance(x, list) and len(x) == n and all(number(y) for y in x)

    if field in ("module", "boot_id", "iteration", "time", "genome_checksum"):
        return value == _ORIGINAL_RECORD[field]  # must agree with the envelope
    if field in ("R", "S_m"):
        return number(value)
    if field == "generated":
        return type(value) is bool
    if field == "dropped":
        return type(value) is int and 0 <= value <= 2**53
    if field == "events":
        return isinstance(value, list) and all(isinstance(e, str) and e.isprintable() for e in value)
    n, kind = _LISTS[field]
    return isinstance(value, list) and len(value) == n and all(element(kind, x) for x in value)


@pytest.mark.parametrize(
    ("obj", "reason"),
    [
        (_message(version=2), "version"),
        (_message(version="1"), "version"),
        (_message(format="something.else"), "foreign"),
        (_message(kind="iteration2"), "invalid"),
        (_message(seq=-1), "range"),
        (_message(module="1bad id"), "id"),
        (_message(record__module="RPN9"), "invalid"),
        (_message(record__S=[0.1, 0.2, 0.3]), "invalid"),
        (_message(record__R_in=[0.1, 0.2]), "invalid"),
        (_message(record__generated=1), "invalid"),
        (_message(record__events=["x"] * 1000), "invalid"),
        (_message(record=None), "invalid"),
        (_message(kind="heartbeat"), "invalid"),
        (_message(record__R_out=KeyError), "invalid"),
        ([1, 2, 3], "foreign"),
    ],
)
def test_specific_bad_messages(obj: object, reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(obj).encode())
    assert info.value.reason == reason


def test_non_finite_and_oversized_and_non_utf8() -> None:
    good = encode(iteration_envelope(make_record(), 0, 1.0))
    with pytest.raises(DecodeError) as info:
        decode(good.replace(b'"R":1.0', b'"R":NaN'))
    assert info.value.reason == "malformed"
    with pytest.raises(DecodeError) as info:
        decode(good + b" " * MAX_MESSAGE_BYTES)
    assert info.value.reason == "oversized"
    with pytest.raises(DecodeError) as info:
        decode(b"\xff\xfe" + good)
    assert info.value.reason == "malformed"
    with pytest.raises(DecodeError):
        decode(b"[" * 100_000)  # deep nesting: RecursionError inside json, still a DecodeError
    assert decode(good).record == make_record()


def test_unknown_record_keys_are_ignored_for_forward_compatibility() -> None:
    obj = _message(record__future_field=[1, 2])
    assert decode(json.dumps(obj).encode()).record == make_record("RPN2", "b1", 7)


def test_encode_refuses_nan_and_huge_records() -> None:
    rec = make_record()
    rec.R = float("nan")
    with pytest.raises(EncodeError):
        encode(iteration_envelope(rec, 0, 1.0))
    rec = make_record()
    rec.events = ["x" * 1000] * 100
    with pytest.raises(EncodeError):
        encode(iteration_envelope(rec, 0, 1.0))


def test_wire_record_has_every_field_of_the_record() -> None:
    from dataclasses import fields

    from vmcbraid.telemetry.codec import _RecordV1

    assert [f.name for f in fields(IterationRecord)] == list(_RecordV1.__struct_fields__)


# --- ranges (issue 14, item 8) and module ids (item 5) --------------------------------------


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"record__R": -5}, "record.R"),
        ({"record__R": 1e300}, "record.R"),
        ({"record__light": [5, 0.3]}, "record.light"),
        ({"record__tilt": [0.5, 7]}, "record.tilt"),
        ({"record__V": [-1, 0.1]}, "record.V"),
        ({"record__S": [0.1, 1.5]}, "record.S"),
        ({"record__R_in": [None, -0.1, None]}, "record.R_in"),
        ({"record__S_out": [2.5, None, None]}, "record.S_out"),
        ({"record__accel": [[0, 0, 17], [0, 0, 1]]}, "record.accel"),
        ({"record__light_raw": [[0, 0, 0, 1.01], [0, 0, 0, 0]]}, "record.light_raw"),
        ({"record__S_m": 2.01}, "record.S_m"),
        ({"record__R_out": [3.5, 0]}, "record.R_out"),
        ({"time": -1e9, "record__time": -1e9}, "time"),
        ({"time": 1e15, "record__time": 1e15}, "time"),
        ({"sent": 1e15}, "sent"),
        ({"seq": 2**53 + 1}, "seq"),
        ({"record__dropped": -1}, "record.dropped"),
    ],
)
def test_out_of_range_values_are_refused_with_reason_and_field(changes: dict, field: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(_message(**changes)).encode())
    assert info.value.reason == "range", info.value
    assert info.value.field == field
    assert "outside its range" in str(info.value)


def test_edges_of_the_ranges_are_accepted() -> None:
    obj = _message(
        record__R=3,
        record__S_m=2,
        record__V=[0, 1000],
        record__accel=[[-16, 16, 0], [0, 0, 1]],
        record__light=[0, 1],
        record__R_in=[1, 0, None],
        time=0,
        record__time=0,
        sent=1e10,
    )
    env = decode(json.dumps(obj).encode())
    assert env.record is not None and env.record.R == 3 and env.record.V == [0, 1000]


def test_a_number_too_large_for_a_double_is_out_of_range() -> None:
    text = json.dumps(_message()).replace('"R": 1.0', '"R": 1e999')
    with pytest.raises(DecodeError) as info:
        decode(text.encode())
    assert (info.value.reason, info.value.field) == ("range", "record.R")


@pytest.mark.parametrize("module", ["RPN1\n", "RPN1\r\n", "../pwned", "RPN-1", "1RPN", "", "R" * 33, "RPN 1"])
def test_bad_module_ids_are_refused_as_id(module: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(_message(module=module, record__module=module)).encode())
    assert info.value.reason == "id" and info.value.field == "module"


@pytest.mark.parametrize(
    "changes",
    [
        {"boot_id": "b1\nforged log line", "record__boot_id": "b1\nforged log line"},
        {"record__events": ["ok", "bad\x1b[31m"]},
        {"genome_checksum": "g\r", "record__genome_checksum": "g\r"},
    ],
)
def test_control_characters_in_strings_are_refused(changes: dict) -> None:
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(_message(**changes)).encode())
    assert info.value.reason == "invalid"
