"""The telemetry message codec: a versioned JSON envelope around an iteration record.

Pure: no sockets, no clock. A message is one ZeroMQ frame holding one UTF-8 JSON object::

    {"format": "vmcbraid.telemetry", "version": 1, "kind": "iteration",
     "module": "RPN2", "boot_id": "4f0c...", "seq": 17, "sent": 1765540000.25,
     "genome_checksum": "9b1d...", "iteration": 412, "time": 1765540000.24,
     "record": {...IterationRecord fields...}}

``kind`` is ``"iteration"`` (``record`` holds the full :class:`IterationRecord`) or
``"heartbeat"`` (``record`` is null; ``iteration`` and ``time`` say where the node is).
``seq`` counts every message of one boot of the node from 0, so the station finds gaps.

:func:`encode` uses the stdlib :mod:`json` (refusing NaN and infinity). :func:`decode`
parses and type-checks in one pass with msgspec against a typed mirror of the record
(:class:`_RecordV1`, kept field for field equal to :class:`IterationRecord` by a test), and
raises :class:`DecodeError` for anything that is not a valid message of a known version:
malformed bytes, foreign JSON, an oversized frame, a wrong type or length anywhere, a
number outside its documented range (:data:`RANGES`, non-finite ones included), a module id
that is not one (:mod:`vmcbraid.model.ids`), control characters in a string. It never
raises anything else; its ``reason`` and ``field`` say why, for counting. Keys a version-1 reader does not know
are ignored, so optional fields can be added to the record without a new version.
"""

from __future__ import annotations

import json
import re
from dataclasses import fields
from typing import Annotated, Any, Literal, NamedTuple

import msgspec

from ..model.ids import MODULE_ID_MAX_CHARS, MODULE_ID_REGEX, MODULE_ID_RULE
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

_RECORD_FIELDS = [f.name for f in fields(IterationRecord)]


REASONS = ("malformed", "oversized", "foreign", "version", "invalid", "range", "id")
"""Every :attr:`DecodeError.reason`, in the order the station reports them."""


class DecodeError(ValueError):
    """A message is malformed, foreign, oversized, of an unknown version, or out of range.

    Attributes:
        reason: a short category for counting (:data:`REASONS`): ``malformed`` (not UTF-8
            JSON), ``oversized``, ``foreign`` (not our format), ``version``, ``invalid`` (a
            wrong type, length or shape), ``range`` (a number outside its documented range,
            :data:`RANGES`) or ``id`` (a module id that does not match the pattern of
            :mod:`vmcbraid.model.ids`).
        field: where in the message, e.g. ``record.R`` or ``module`` (empty when unknown).
    """

    def __init__(self, message: str, reason: str = "invalid", field: str = "") -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field


class EncodeError(ValueError):
    """A record cannot be encoded (e.g. a NaN value or an oversized event list)."""


class Envelope(NamedTuple):
    """One decoded telemetry message (immutable; a named tuple, as the station makes one for
    every message it receives: a frozen dataclass took 1.6 µs to build, this 0.4 µs).

    Attributes:
        kind: ``"iteration"`` or ``"heartbeat"``.
        module: module id.
        boot_id: id of this start of the node process.
        seq: message number within this boot (0, 1, 2, ...).
        sent: node wall-clock time of sending (seconds since the Unix epoch).
        genome_checksum: checksum of the node's genome.
        iteration: the node's iteration count.
        time: time of the iteration (the record's ``time``; for a heartbeat, when it was made).
        record: the iteration's record (None for a heartbeat, and when :func:`decode` was told
            not to build it).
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


def decode(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES, *, build_record: bool = True) -> Envelope:
    """Decode and validate one message frame.

    Parsing and type checking is done by msgspec against :class:`_EnvelopeV1`; only when
    that fails is the message looked at again to say why (malformed, foreign, version).

    Args:
        data: the frame's bytes.
        max_bytes: larger frames are rejected without parsing.
        build_record: False checks the record exactly as fully (the same errors) but leaves
            the envelope's ``record`` None, its ``kind`` still saying whether there is one: the
            station checks every message as it arrives and builds a module's record from the
            kept bytes only when it is read (a third of the cost of a message, and no decoded
            records for Python's garbage collector to go through).

    Returns:
        The envelope, with a validated :class:`IterationRecord` for kind ``iteration``
        (unless ``build_record`` is False).

    Raises:
        DecodeError: for any message that is not a valid envelope of a supported version.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"expected bytes, got {type(data).__name__}", "malformed")
    if len(data) > max_bytes:
        raise DecodeError(f"message of {len(data)} bytes is larger than {max_bytes}", "oversized")
    try:
        env = _DECODER_V1.decode(data)
    except Exception as exc:  # msgspec.DecodeError / ValidationError, or anything unexpected
        raise _why(data, exc) from None
    try:
        return _envelope_v1(env, build_record)
    except DecodeError:
        raise
    except Exception as exc:  # defensive: never crash the caller
        raise DecodeError(f"invalid message ({exc.__class__.__name__}: {exc})") from None


def _why(data: bytes, exc: BaseException) -> DecodeError:
    """Classify a message that did not decode as a version-1 envelope."""
    text = str(exc)
    obj: Any = None
    try:
        obj = msgspec.json.decode(data)
    except Exception as exc2:
        # JSON with a number beyond a double (1e999) is well-formed: a range error, if the
        # typed pass got that far
        if not (str(exc2).startswith("Number out of range") and text.startswith("Number out of range")):
            return DecodeError(f"not a JSON message ({str(exc2)[:80]})", "malformed")
    else:
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            return DecodeError(f"not a {FORMAT} message", "foreign")
        version = obj.get("version")
        if type(version) is not int or version not in SUPPORTED_VERSIONS:
            return DecodeError(
                f"unsupported message version {_short(version)}; this station reads {SUPPORTED_VERSIONS}", "version"
            )
    at = _AT.search(text)
    field = _INDEX.sub("", at.group(1)) if at else ""
    if field in ("module", "record.module") and ("matching regex" in text or "of length" in text):
        return DecodeError(f"{field}: not a module id ({MODULE_ID_RULE}): {text[:160]}", "id", field)
    if text.startswith(_RANGE_ERRORS) and field:
        low, high = RANGES.get(field.rsplit(".", 1)[-1], (0, MAX_COUNT))
        return DecodeError(f"{field}: outside its range {low:g}..{high:g} ({text[:120]})", "range", field)
    if obj is None and not field:
        return DecodeError(f"not a JSON message ({text[:80]})", "malformed")
    return DecodeError(f"invalid message: {text[:200]}", "invalid", field)


_AT = re.compile(r" - at `\$\.?([^`]*)`$")
_INDEX = re.compile(r"\[\d+\]")
_RANGE_ERRORS = (
    "Expected `float` >=",
    "Expected `float` <=",
    "Expected `int` >=",
    "Expected `int` <=",
    "Number out of range",
)


# --- validation (version 1) --------------------------------------------------------------------

MAX_COUNT = 2**53
"""Largest ``seq``, ``iteration`` and ``dropped`` (integers exact as a double, as pandas reads them)."""

MAX_TIME = 1e10
"""Largest ``time`` and ``sent`` (seconds since the Unix epoch: the year 2286)."""

RANGES: dict[str, tuple[float, float]] = {
    "sent": (0.0, MAX_TIME),
    "time": (0.0, MAX_TIME),
    "R_in": (0.0, 1.0),
    "R": (0.0, float(N_PARENT_PORTS)),
    "S": (0.0, 1.0),
    "V": (0.0, 1000.0),
    "R_out": (0.0, float(N_PARENT_PORTS)),
    "S_m": (0.0, float(N_LEAF_PORTS)),
    "S_out": (0.0, float(N_LEAF_PORTS)),
    "light_raw": (0.0, 1.0),
    "light": (0.0, 1.0),
    "accel": (-16.0, 16.0),
    "tilt": (0.0, 1.0),
}
"""The accepted range (inclusive) of every numeric field of a version-1 message.

Why these (docs/telemetry.md): a value on a link (``R_in``, and ``S`` as read from a child)
is clamped into 0..1 by every link; a module's ``R`` is the sum of up to 3 parent ports (or
the generated R0 <= 1), and ``R_out`` shares it out; ``S_m`` is a factor in 0..1 times the
sum of the 2 leaves' S, and ``S_out`` shares it out; ``V`` moves from the run constant V0
toward S**beta <= 1 (1000 leaves room for any V0 in use); light, raw light and tilt are
0..1 by construction; an accelerometer reads at most its full scale, 16 g.
"""


def _in(name: str) -> msgspec.Meta:
    """The msgspec constraint of a numeric field: its :data:`RANGES` entry."""
    low, high = RANGES[name]
    return msgspec.Meta(ge=low, le=high)


Count = Annotated[int, msgspec.Meta(ge=0, le=MAX_COUNT)]
ModuleId = Annotated[str, msgspec.Meta(pattern=MODULE_ID_REGEX, max_length=MODULE_ID_MAX_CHARS)]
Ident = Annotated[str, msgspec.Meta(max_length=MAX_ID_CHARS)]
Checksum = Annotated[str, msgspec.Meta(max_length=128)]
EventText = Annotated[str, msgspec.Meta(max_length=MAX_EVENT_CHARS)]

Time = Annotated[float, _in("time")]
RIn = Annotated[float, _in("R_in")]
R_ = Annotated[float, _in("R")]
S_ = Annotated[float, _in("S")]
V_ = Annotated[float, _in("V")]
ROut = Annotated[float, _in("R_out")]
Sm = Annotated[float, _in("S_m")]
SOut = Annotated[float, _in("S_out")]
LightRaw = Annotated[float, _in("light_raw")]
Light = Annotated[float, _in("light")]
Accel = Annotated[float, _in("accel")]
Tilt = Annotated[float, _in("tilt")]


def _n(n: int) -> msgspec.Meta:
    return msgspec.Meta(min_length=n, max_length=n)


P, L, K = N_PARENT_PORTS, N_LEAF_PORTS, N_LIGHT_SENSORS


class _RecordV1(msgspec.Struct):
    """Wire form of :class:`IterationRecord` (version 1). Unknown keys are ignored."""

    module: ModuleId
    boot_id: Ident
    iteration: Count
    time: Time
    genome_checksum: Checksum
    R_in: Annotated[list[RIn | None], _n(P)]
    R: R_
    generated: bool
    S: Annotated[list[S_], _n(L)]
    V: Annotated[list[V_], _n(L)]
    R_out: Annotated[list[ROut], _n(L)]
    S_m: Sm
    S_out: Annotated[list[SOut | None], _n(P)]
    parent_connected: Annotated[list[bool], _n(P)]
    child_connected: Annotated[list[bool], _n(L)]
    light_raw: Annotated[list[Annotated[list[LightRaw], _n(K)]], _n(L)] = msgspec.field(
        default_factory=lambda: [[0.0] * K for _ in range(L)]
    )
    light: Annotated[list[Light], _n(L)] = msgspec.field(default_factory=lambda: [0.0] * L)
    accel: Annotated[list[Annotated[list[Accel], _n(3)]], _n(L)] = msgspec.field(
        default_factory=lambda: [[0.0, 0.0, 1.0] for _ in range(L)]
    )
    tilt: Annotated[list[Tilt], _n(L)] = msgspec.field(default_factory=lambda: [1.0] * L)
    events: Annotated[list[EventText], msgspec.Meta(max_length=MAX_EVENTS)] = msgspec.field(default_factory=list)
    dropped: Count = 0


class _EnvelopeV1(msgspec.Struct):
    format: Literal["vmcbraid.telemetry"]
    version: Literal[1]
    kind: Literal["iteration", "heartbeat"]
    module: ModuleId
    boot_id: Ident
    seq: Count
    sent: Time
    genome_checksum: Checksum
    iteration: Count
    time: Time
    record: _RecordV1 | None = None


_DECODER_V1 = msgspec.json.Decoder(_EnvelopeV1)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _envelope_v1(e: _EnvelopeV1, build_record: bool = True) -> Envelope:
    # control characters (a newline would forge a line of the station's log) and other
    # unprintable characters are refused in every string; module ids are checked by pattern
    if not (e.boot_id.isprintable() and e.genome_checksum.isprintable()):
        raise DecodeError("boot_id, genome_checksum: control or unprintable characters", "invalid", "boot_id")
    record: IterationRecord | None = None
    if e.kind == "heartbeat":
        if e.record is not None:
            raise DecodeError("record: a heartbeat carries no record")
    else:
        r = e.record
        if r is None:
            raise DecodeError("record: an iteration message needs a record object")
        if (r.module, r.boot_id, r.iteration, r.genome_checksum, r.time) != (
            e.module,
            e.boot_id,
            e.iteration,
            e.genome_checksum,
            e.time,
        ):
            raise DecodeError("record: module, boot_id, iteration, time or genome_checksum differ from the envelope")
        if r.events and not all(ev.isprintable() for ev in r.events):
            raise DecodeError("record.events: control or unprintable characters", "invalid", "record.events")
        if not build_record:
            return Envelope(e.kind, e.module, e.boot_id, e.seq, e.sent, e.genome_checksum, e.iteration, e.time, None, 1)
        record = IterationRecord(
            r.module,
            r.boot_id,
            r.iteration,
            r.time,
            r.genome_checksum,
            r.R_in,
            r.R,
            r.generated,
            r.S,
            r.V,
            r.R_out,
            r.S_m,
            r.S_out,
            r.parent_connected,
            r.child_connected,
            r.light_raw,
            r.light,
            r.accel,
            r.tilt,
            r.events,
            r.dropped,
        )
    return Envelope(e.kind, e.module, e.boot_id, e.seq, e.sent, e.genome_checksum, e.iteration, e.time, record, 1)
