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
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
opt_unit = st.one_of(st.none(), unit)
ident = st.from_regex(r"[A-Za-z][A-Za-z0-9_.]{0,20}", fullmatch=True)
text_id = st.text(max_size=64)


@st.composite
def records(draw: st.DrawFn) -> IterationRecord:
    return IterationRecord(
        module=draw(ident),
        boot_id=draw(text_id),
        iteration=draw(st.integers(0, 2**62)),
        time=draw(finite),
        genome_checksum=draw(st.text(max_size=128)),
        R_in=draw(st.lists(opt_unit, min_size=3, max_size=3)),
        R=draw(unit),
        generated=draw(st.booleans()),
        S=draw(st.lists(unit, min_size=2, max_size=2)),
        V=draw(st.lists(unit, min_size=2, max_size=2)),
        R_out=draw(st.lists(unit, min_size=2, max_size=2)),
        S_m=draw(unit),
        S_out=draw(st.lists(opt_unit, min_size=3, max_size=3)),
        parent_connected=draw(st.lists(st.booleans(), min_size=3, max_size=3)),
        child_connected=draw(st.lists(st.booleans(), min_size=2, max_size=2)),
        light_raw=draw(st.lists(st.lists(unit, min_size=4, max_size=4), min_size=2, max_size=2)),
        light=draw(st.lists(unit, min_size=2, max_size=2)),
        accel=draw(st.lists(st.lists(finite, min_size=3, max_size=3), min_size=2, max_size=2)),
        tilt=draw(st.lists(unit, min_size=2, max_size=2)),
        events=draw(st.lists(st.text(max_size=40), max_size=5)),
        dropped=draw(st.integers(0, 2**40)),
    )


@settings(max_examples=300, deadline=None)
@given(records(), st.integers(0, 2**62), finite)
def test_iteration_round_trip(record: IterationRecord, seq: int, sent: float) -> None:
    env = iteration_envelope(record, seq, sent)
    back = decode(encode(env))
    assert back == env
    assert back.record == record
    assert back.kind == "iteration" and back.seq == seq


@settings(max_examples=100, deadline=None)
@given(ident, text_id, st.integers(0, 2**62), finite, st.integers(0, 2**62), finite)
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
        assert exc.reason in {"malformed", "foreign", "version", "invalid", "oversized"}
    else:  # pragma: no cover - a random byte string is never a valid message
        pytest.fail(f"accepted random bytes {data!r}")


@settings(max_examples=300, deadline=None)
@given(st.recursive(st.none() | st.booleans() | finite | st.text(max_size=10), lambda c: st.lists(c) | st.dictionaries(st.text(max_size=8), c), max_leaves=30))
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
        ["R_in", "R", "generated", "S", "V", "R_out", "S_m", "S_out", "parent_connected", "child_connected",
         "light_raw", "light", "accel", "tilt", "events", "dropped", "module", "boot_id", "iteration", "time"]
    ),
    # small integers: a JSON integer in a number field is taken as that float (exact below 2**53)
    st.one_of(
        st.none(),
        st.text(max_size=5),
        st.lists(st.integers(-1000, 1000), max_size=4),
        st.lists(st.none() | st.integers(0, 1) | st.floats(0, 1), min_size=3, max_size=3),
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


def _valid_record_value(field: str, value: object) -> bool:
    def number(x: object) -> bool:
        return type(x) in (int, float)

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
        return type(value) is int and value >= 0
    if field == "events":
        return isinstance(value, list) and all(isinstance(e, str) for e in value)
    n, kind = _LISTS[field]
    return isinstance(value, list) and len(value) == n and all(element(kind, x) for x in value)


@pytest.mark.parametrize(
    ("obj", "reason"),
    [
        (_message(version=2), "version"),
        (_message(version="1"), "version"),
        (_message(format="something.else"), "foreign"),
        (_message(kind="iteration2"), "invalid"),
        (_message(seq=-1), "invalid"),
        (_message(module="1bad id"), "invalid"),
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
