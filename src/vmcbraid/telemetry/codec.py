"""The telemetry message codec: a versioned JSON envelope around an iteration record.

Pure: no sockets, no clock. A message is one ZeroMQ frame holding one UTF-8 JSON object::

    {"format": "vmcbraid.telemetry", "version": 1, "kind": "iteration",
     "module": "RPN2", "boot_id": "4f0c...", "seq": 17, "sent": 1765540000.25,
     "genome_checksum": "9b1d...", "iteration": 412, "time": 1765540000.24,
     "record": {...IterationRecord fields...}}

``kind`` is ``"iteration"`` (``record`` holds the full :class:`IterationRecord`) or
``"heartbeat"`` (``record`` is null; ``iteration`` and ``time`` say where the node is).
``seq`` counts every message of one boot of the node from 0, so the station finds gaps.

:func:`decode` raises :class:`DecodeError` for anything that is not a valid message of a
known version: malformed bytes, foreign JSON, an oversized frame, a wrong type or length
anywhere, non-finite numbers. It never raises anything else.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, fields
from typing import Any

from .schema import N_LEAF_PORTS, N_LIGHT_SENSORS, N_PARENT_PORTS, IterationRecord

FORMAT = "vmcbraid.telemetry"
VERSION = 1
SUPPORTED_VERSIONS = (1,)
KINDS = ("iteration", "heartbeat")
MAX_MESSAGE_BYTES = 64 * 1024
"""Largest message accepted (bytes); a full record is about 1.5 kB."""
MAX_ID_CHARS = 64
MAX_EVENTS = 64
MAX_EVENT_CHARS = 256

_MODULE_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_.]*$")
_RECORD_FIELDS = [f.name for f in fields(IterationRecord)]


class DecodeError(ValueError):
    """A message is malformed, foreign, oversized or of an unknown version.

    Attributes:
        reason: a short category for counting: ``malformed``, ``oversized``, ``foreign``,
            ``version`` or ``invalid``.
    """

    def __init__(self, message: str, reason: str = "invalid") -> None:
        super().__init__(message)
        self.reason = reason


class EncodeError(ValueError):
    """A record cannot be encoded (e.g. a NaN value or an oversized event list)."""


@dataclass(frozen=True, slots=True)
class Envelope:
    """One decoded telemetry message.

    Attributes:
        kind: ``"iteration"`` or ``"heartbeat"``.
        module: module id.
        boot_id: id of this start of the node process.
        seq: message number within this boot (0, 1, 2, ...).
        sent: node wall-clock time of sending (seconds since the Unix epoch).
        genome_checksum: checksum of the node's genome.
        iteration: the node's iteration count.
        time: time of the iteration (the record's ``time``; for a heartbeat, when it was made).
        record: the iteration's record (None for a heartbeat).
        version: envelope version the message was written in.
    """

    kind: str
    module: str
    boot_id: str
    seq: int
    sent: float
    genome_checksum: str
    iteration: int
    time: float
    record: IterationRecord | None = None
    version: int = VERSION


def iteration_envelope(record: IterationRecord, seq: int, sent: float) -> Envelope:
    """The envelope of one iteration's record."""
    return Envelope(
        kind="iteration",
        module=record.module,
        boot_id=record.boot_id,
        seq=seq,
        sent=sent,
        genome_checksum=record.genome_checksum,
        iteration=record.iteration,
        time=record.time,
        record=record,
    )


def heartbeat_envelope(
    module: str, boot_id: str, iteration: int, time: float, seq: int, sent: float, genome_checksum: str = ""
) -> Envelope:
    """The envelope of a heartbeat (no record)."""
    return Envelope("heartbeat", module, boot_id, seq, sent, genome_checksum, iteration, time, None)


def encode(env: Envelope) -> bytes:
    """Encode an envelope as one compact UTF-8 JSON frame.

    Raises:
        EncodeError: a value cannot be represented (NaN, infinity, not JSON) or the message
            would be larger than :data:`MAX_MESSAGE_BYTES`.
    """
    obj: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "kind": env.kind,
        "module": env.module,
        "boot_id": env.boot_id,
        "seq": env.seq,
        "sent": env.sent,
        "genome_checksum": env.genome_checksum,
        "iteration": env.iteration,
        "time": env.time,
        "record": None if env.record is None else {k: getattr(env.record, k) for k in _RECORD_FIELDS},
    }
    try:
        data = json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise EncodeError(f"cannot encode message of {env.module!r}: {exc}") from None
    if len(data) > MAX_MESSAGE_BYTES:
        raise EncodeError(f"message of {env.module!r} is {len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
    return data


def _reject_constant(name: str) -> Any:
    raise DecodeError(f"non-finite number {name} in message", "malformed")


def decode(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Envelope:
    """Decode and validate one message frame.

    Args:
        data: the frame's bytes.
        max_bytes: larger frames are rejected without parsing.

    Returns:
        The envelope, with a validated :class:`IterationRecord` for kind ``iteration``.

    Raises:
        DecodeError: for any message that is not a valid envelope of a supported version.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"expected bytes, got {type(data).__name__}", "malformed")
    if len(data) > max_bytes:
        raise DecodeError(f"message of {len(data)} bytes is larger than {max_bytes}", "oversized")
    try:
        text = bytes(data).decode("utf-8")
        obj = json.loads(text, parse_constant=_reject_constant)
    except DecodeError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise DecodeError(f"not a JSON message ({exc.__class__.__name__}: {str(exc)[:80]})", "malformed") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise DecodeError(f"not a {FORMAT} message", "foreign")
    version = obj.get("version")
    if type(version) is not int or version not in SUPPORTED_VERSIONS:
        raise DecodeError(f"unsupported message version {version!r}; this station reads {SUPPORTED_VERSIONS}", "version")
    try:
        return _envelope_v1(obj)
    except DecodeError:
        raise
    except Exception as exc:  # defensive: validation below should catch all, but never crash the caller
        raise DecodeError(f"invalid message ({exc.__class__.__name__}: {exc})") from None


# --- validation -----------------------------------------------------------------------------


def _str(obj: dict[str, Any], key: str, max_chars: int = MAX_ID_CHARS, pattern: re.Pattern[str] | None = None) -> str:
    v = obj.get(key)
    if not isinstance(v, str) or len(v) > max_chars or (pattern is not None and not pattern.match(v)):
        raise DecodeError(f"{key}: expected a string of at most {max_chars} characters, found {_short(v)}")
    return v


def _int(obj: dict[str, Any], key: str) -> int:
    v = obj.get(key)
    if type(v) is not int or v < 0 or v >= 2**63:
        raise DecodeError(f"{key}: expected an integer >= 0, found {_short(v)}")
    return v


def _num(v: Any, key: str) -> float:
    if type(v) is float:
        if not math.isfinite(v):  # cannot come from json.loads with our parse_constant; kept for safety
            raise DecodeError(f"{key}: expected a finite number")
        return v
    if type(v) is int:
        return float(v)
    raise DecodeError(f"{key}: expected a number, found {_short(v)}")


def _nums(v: Any, key: str, n: int) -> list[float]:
    if type(v) is not list or len(v) != n:
        raise DecodeError(f"{key}: expected a list of {n} numbers, found {_short(v)}")
    return [_num(x, key) for x in v]


def _opt_nums(v: Any, key: str, n: int) -> list[float | None]:
    if type(v) is not list or len(v) != n:
        raise DecodeError(f"{key}: expected a list of {n} numbers or nulls, found {_short(v)}")
    return [None if x is None else _num(x, key) for x in v]


def _flags(v: Any, key: str, n: int) -> list[bool]:
    if type(v) is not list or len(v) != n or not all(type(x) is bool for x in v):
        raise DecodeError(f"{key}: expected a list of {n} booleans, found {_short(v)}")
    return list(v)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _envelope_v1(obj: dict[str, Any]) -> Envelope:
    kind = obj.get("kind")
    if kind not in KINDS:
        raise DecodeError(f"kind: expected one of {', '.join(KINDS)}, found {_short(kind)}")
    module = _str(obj, "module", pattern=_MODULE_ID)
    boot_id = _str(obj, "boot_id")
    genome_checksum = _str(obj, "genome_checksum", 128)
    seq = _int(obj, "seq")
    iteration = _int(obj, "iteration")
    sent = _num(obj.get("sent"), "sent")
    time = _num(obj.get("time"), "time")
    raw = obj.get("record")
    record: IterationRecord | None = None
    if kind == "heartbeat":
        if raw is not None:
            raise DecodeError("record: a heartbeat carries no record")
    else:
        if not isinstance(raw, dict):
            raise DecodeError("record: an iteration message needs a record object")
        record = _record_v1(raw)
        if (record.module, record.boot_id, record.iteration, record.genome_checksum) != (
            module,
            boot_id,
            iteration,
            genome_checksum,
        ):
            raise DecodeError("record: module, boot_id, iteration or genome_checksum differ from the envelope")
        if record.time != time:
            raise DecodeError("record: time differs from the envelope")
    return Envelope(kind, module, boot_id, seq, sent, genome_checksum, iteration, time, record, 1)


def _record_v1(r: dict[str, Any]) -> IterationRecord:
    """Validate a version-1 record. Unknown keys are ignored (later optional fields)."""
    P, L, K = N_PARENT_PORTS, N_LEAF_PORTS, N_LIGHT_SENSORS
    generated = r.get("generated")
    if type(generated) is not bool:
        raise DecodeError(f"record.generated: expected a boolean, found {_short(generated)}")
    light_raw = r.get("light_raw", [[0.0] * K for _ in range(L)])
    if type(light_raw) is not list or len(light_raw) != L:
        raise DecodeError(f"record.light_raw: expected {L} lists of {K} numbers")
    accel = r.get("accel", [[0.0, 0.0, 1.0] for _ in range(L)])
    if type(accel) is not list or len(accel) != L:
        raise DecodeError(f"record.accel: expected {L} lists of 3 numbers")
    events = r.get("events", [])
    if (
        type(events) is not list
        or len(events) > MAX_EVENTS
        or not all(isinstance(e, str) and len(e) <= MAX_EVENT_CHARS for e in events)
    ):
        raise DecodeError(f"record.events: expected at most {MAX_EVENTS} strings of at most {MAX_EVENT_CHARS} characters")
    dropped = r.get("dropped", 0)
    if type(dropped) is not int or dropped < 0:
        raise DecodeError(f"record.dropped: expected an integer >= 0, found {_short(dropped)}")
    return IterationRecord(
        module=_str(r, "module", pattern=_MODULE_ID),
        boot_id=_str(r, "boot_id"),
        iteration=_int(r, "iteration"),
        time=_num(r.get("time"), "record.time"),
        genome_checksum=_str(r, "genome_checksum", 128),
        R_in=_opt_nums(r.get("R_in"), "record.R_in", P),
        R=_num(r.get("R"), "record.R"),
        generated=generated,
        S=_nums(r.get("S"), "record.S", L),
        V=_nums(r.get("V"), "record.V", L),
        R_out=_nums(r.get("R_out"), "record.R_out", L),
        S_m=_num(r.get("S_m"), "record.S_m"),
        S_out=_opt_nums(r.get("S_out"), "record.S_out", P),
        parent_connected=_flags(r.get("parent_connected"), "record.parent_connected", P),
        child_connected=_flags(r.get("child_connected"), "record.child_connected", L),
        light_raw=[_nums(x, "record.light_raw", K) for x in light_raw],
        light=_nums(r.get("light", [0.0] * L), "record.light", L),
        accel=[_nums(x, "record.accel", 3) for x in accel],
        tilt=_nums(r.get("tilt", [1.0] * L), "record.tilt", L),
        events=list(events),
        dropped=dropped,
    )
