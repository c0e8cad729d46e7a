"""The wire: bus messages (``bus.messages``) as plain msgpack maps, and their bounded decoder.

Every message is a map with the header ``v`` (schema version), ``kind``, ``seq``, ``sender`` and
``ts`` (the sender's ``time.time_ns()``) followed by its fields; numpy arrays are maps
``{"dtype": "<f4", "shape": [..], "data": bytes}``; no ext types. Any msgpack library decodes the
traffic.
"""

from __future__ import annotations

import dataclasses
import operator
import struct
import threading
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import msgpack
import numpy as np

from bus import keys
from bus.errors import DecodeError, EncodeError, KeyExprError
from bus.messages import (
    ADDED_IN_2,
    KINDS,
    MAX_STR,
    MESSAGE_TYPES,
    SCHEMA,
    Check,
    FieldError,
    Message,
    check_int,
    check_str,
    validate,
)

VERSION = 2
READS = (1, 2)  # schema versions decoded: 1 reads the fields 2 added as messages.ADDED_IN_2

# Size limit of a payload per kind, in bytes (defensive: what a receiver accepts at most).
MAX_BYTES: dict[str, int] = {
    "obs": 256 * 1024,
    "report": 64 * 1024,
    "msg": 64 * 1024,
    "act": 4 * 1024,
    "step": 32 * 1024 * 1024,
    "weights": 128 * 1024 * 1024,
    "ctl": 64 * 1024,
    "stats": 4 * 1024 * 1024,
}


class Header(NamedTuple):
    """The header of a message: what the recorder needs without decoding the body."""

    v: int
    kind: str
    seq: int
    sender: str
    ts: int


_HEADER = ("v", "kind", "seq", "sender", "ts")

# Per kind, precompiled: the field names (one attrgetter reads them all) and their checks, with
# the plain-int fields marked so the common case skips a function call.
_FieldPlan = tuple[str, Check, Check, bool]


def _getter(names: tuple[str, ...]) -> Callable[[Any], tuple[Any, ...]]:
    """A function returning the fields ``names`` of a message as a tuple (one C call)."""
    get = operator.attrgetter(*names)
    return get if len(names) > 1 else (lambda m: (get(m),))


_PLANS: dict[str, tuple[Callable[[Any], tuple[Any, ...]], tuple[_FieldPlan, ...]]] = {
    kind: (
        _getter(tuple(name for name, _ in spec)),
        tuple((name, pack, unpack, pack is check_int) for name, (pack, unpack) in spec),
    )
    for kind, spec in SCHEMA.items()
}
_N_FIELDS = {kind: len(spec) + len(_HEADER) for kind, spec in SCHEMA.items()}
_INT_MIN, _INT_END = -(2**63), 2**64
_local = threading.local()


def _packer() -> msgpack.Packer:
    """This thread's reusable packer (a Packer is not safe to share between threads)."""
    try:
        return _local.packer  # type: ignore[no-any-return]
    except AttributeError:
        _local.packer = msgpack.Packer(use_bin_type=True)
        return _local.packer  # type: ignore[no-any-return]


def encode(
    message: Message, *, seq: int | None = None, sender: str | None = None, ts: int | None = None
) -> bytes:
    """The msgpack payload of ``message``; ``seq``/``sender``/``ts`` override its header."""
    kind = message.kind
    plan = _PLANS.get(kind)
    if plan is None or not isinstance(message, Message):
        raise EncodeError(f"cannot encode {type(message).__name__}: not a bus message type")
    getter, fields = plan
    try:
        seq = message.seq if seq is None else seq
        ts = message.ts if ts is None else ts
        sender = message.sender if sender is None else sender
        out: dict[str, Any] = {
            "v": VERSION,
            "kind": kind,
            "seq": seq
            if type(seq) is int and _INT_MIN <= seq < _INT_END
            else check_int(seq, "seq"),
            "sender": sender
            if type(sender) is str and len(sender) <= MAX_STR
            else check_str(sender, "sender"),
            "ts": ts if type(ts) is int and _INT_MIN <= ts < _INT_END else check_int(ts, "ts"),
        }
        values = getter(message)
        for (name, pack, _, is_int), value in zip(fields, values):  # noqa: B905 - same length
            if is_int and type(value) is int and _INT_MIN <= value < _INT_END:
                out[name] = value
            else:
                out[name] = pack(value, name)
        if kind == "msg" or kind == "step":
            validate(kind, {f[0]: v for f, v in zip(fields, values)})  # noqa: B905
        return _packer().pack(out)  # type: ignore[no-any-return]
    except FieldError as exc:
        raise EncodeError(f"cannot encode {kind} message: {exc}") from None


def _no_ext(code: int, data: bytes) -> Any:
    raise FieldError(f"msgpack ext type {code} is not allowed")


def _unpack(payload: bytes, key: str | None) -> Any:
    try:
        return msgpack.unpackb(
            payload, raw=False, strict_map_key=True, use_list=True, ext_hook=_no_ext, timestamp=0
        )
    except FieldError as exc:
        raise DecodeError(key, str(exc)) from None
    except Exception as exc:  # msgpack raises several types for malformed input
        raise DecodeError(key, f"not msgpack ({type(exc).__name__}: {exc})") from None


class _KeyPlan(NamedTuple):
    """What decoding needs of a key: its kind, and the fields its path fixes (uav, group)."""

    kind: str | None  # the key's message kind, None when not a message kind
    fixed: tuple[tuple[str, int], ...]  # (field, value) the message must agree with


# Parsed keys by key string (a subscriber sees the same few keys again and again); bounded.
_KEY_CACHE: dict[str, _KeyPlan | KeyExprError] = {}
_KEY_CACHE_MAX = 4096


def _key_plan(key: str) -> _KeyPlan:
    got = _KEY_CACHE.get(key)
    if got is None:
        try:
            parsed = keys.parse(key)
            got = _KeyPlan(
                parsed.kind if parsed.kind in SCHEMA else None,
                tuple(
                    (name, value)
                    for name in ("uav", "group")
                    if (value := getattr(parsed, name)) is not None
                ),
            )
        except KeyExprError as exc:
            got = exc
        if len(_KEY_CACHE) >= _KEY_CACHE_MAX:
            _KEY_CACHE.clear()
        _KEY_CACHE[key] = got
    if isinstance(got, KeyExprError):
        raise got
    return got


def _expected_kind(key: str | None, kind: str | None) -> tuple[str | None, _KeyPlan | None]:
    plan = None
    if key is not None:
        try:
            plan = _key_plan(key)
        except KeyExprError as exc:
            raise DecodeError(key, str(exc)) from None
        if kind is None:
            kind = plan.kind
    return kind, plan


_ANY_LIMIT = max(MAX_BYTES.values())


def decode(
    payload: bytes | bytearray | memoryview,
    key: str | None = None,
    kind: str | None = None,
    max_bytes: int | None = None,
) -> Message:
    """Decode and validate a payload into its typed message, or raise ``DecodeError``.

    ``kind`` (or the kind of ``key``) is the kind expected; the size limit is ``MAX_BYTES`` of
    that kind (or of the payload's own kind) unless ``max_bytes`` is given.
    """
    kind, parsed = _expected_kind(key, kind)
    if kind is not None and kind not in SCHEMA:
        raise DecodeError(key, f"kind {kind!r} is not allowed: expected one of {', '.join(KINDS)}")
    size = len(payload)
    limit = max_bytes or MAX_BYTES.get(kind or "", _ANY_LIMIT)
    if size > limit:
        raise DecodeError(key, f"payload of {size} bytes exceeds the {kind or 'any'} limit {limit}")
    data = _unpack(payload if type(payload) is bytes else bytes(payload), key)
    if type(data) is not dict:
        raise DecodeError(key, f"payload is a {type(data).__name__}, expected a map")
    v = data.get("v")
    if type(v) is not int or v not in READS:
        raise DecodeError(key, f"schema version {v!r} is not allowed: expected 1 or 2")
    got = data.get("kind")
    if type(got) is not str or (plan := _PLANS.get(got)) is None:
        raise DecodeError(key, f"kind {got!r} is not allowed: expected one of {', '.join(KINDS)}")
    if kind is not None and got != kind:
        raise DecodeError(key, f"message kind {got!r} on a {kind!r} key")
    if size > (max_bytes or MAX_BYTES[got]):
        raise DecodeError(key, f"payload of {size} bytes exceeds the {got} limit {MAX_BYTES[got]}")
    fields_plan = plan[1]
    defaults = ADDED_IN_2.get(got, {}) if v == 1 else {}
    if defaults:
        if any(name in data for name in defaults):
            raise DecodeError(key, f"{got} fields of schema 2 in a schema 1 message")
        data.update(dict.fromkeys(defaults))  # placeholders: the defaults go in below
    if len(data) != _N_FIELDS[got]:
        spec = SCHEMA[got]
        names = set(data) - set(_HEADER) - {n for n, _ in spec}
        missing = {n for n, _ in spec} - set(data)
        raise DecodeError(
            key, f"{got} fields: unexpected {sorted(names)}, missing {sorted(missing)}"
        )
    try:
        seq, sender, ts = data["seq"], data["sender"], data["ts"]
        fields = {
            "seq": seq if type(seq) is int else check_int(seq, "seq"),
            "sender": sender
            if type(sender) is str and len(sender) <= MAX_STR
            else check_str(sender, "sender"),
            "ts": ts if type(ts) is int else check_int(ts, "ts"),
        }
        for name, _, unpack, is_int in fields_plan:
            if name in defaults:
                fields[name] = defaults[name]
                continue
            value = data[name]
            # msgpack ints are always in the 64-bit range
            fields[name] = value if is_int and type(value) is int else unpack(value, name)
        if got == "msg" or got == "step":
            validate(got, fields)
    except FieldError as exc:
        raise DecodeError(key, str(exc)) from None
    except KeyError as exc:
        raise DecodeError(key, f"field {exc} is missing") from None
    if parsed is not None and parsed.fixed:
        _check_key_fields(parsed.fixed, fields, key)
    # Every field was checked above: build the frozen dataclass without its generated __init__.
    message = object.__new__(MESSAGE_TYPES[got])
    message.__dict__.update(fields)
    return message  # type: ignore[no-any-return]


def _check_key_fields(
    fixed: tuple[tuple[str, int], ...], fields: Mapping[str, Any], key: str | None
) -> None:
    """A message must agree with its key (a UAV cannot speak for another through the payload)."""
    for name, want in fixed:
        if name in fields and fields[name] != want:
            raise DecodeError(key, f"{name}={fields[name]} in the message, {want} in the key")


# decode_header's fast path: the canonical prefix every encoder here writes (a map whose first
# entries are "v": 1, "kind", "seq", "sender", "ts" in that order). Anything else goes through a
# bounded msgpack Unpacker, so both paths accept and reject exactly the same payloads.
_V, _KIND = b"\xa1v", b"\xa4kind"
_K_SEQ, _K_SENDER, _K_TS = b"\xa3seq", b"\xa6sender", b"\xa2ts"
_INT_FORMATS = {
    0xCC: (1, ">B"),
    0xCD: (2, ">H"),
    0xCE: (4, ">I"),
    0xCF: (8, ">Q"),
    0xD0: (1, ">b"),
    0xD1: (2, ">h"),
    0xD2: (4, ">i"),
    0xD3: (8, ">q"),
}


def _fast_int(p: bytes, i: int) -> tuple[int, int]:
    b = p[i]
    if b < 0x80:
        return b, i + 1
    if b >= 0xE0:
        return b - 0x100, i + 1
    n, fmt = _INT_FORMATS[b]  # KeyError: not an int
    return struct.unpack_from(fmt, p, i + 1)[0], i + 1 + n


def _fast_str(p: bytes, i: int) -> tuple[str, int]:
    b = p[i]
    if 0xA0 <= b <= 0xBF:
        n, i = b & 0x1F, i + 1
    elif b == 0xD9:
        n, i = p[i + 1], i + 2
    elif b == 0xDA:
        n, i = struct.unpack_from(">H", p, i + 1)[0], i + 3
    else:
        raise ValueError("not a str")
    if i + n > len(p):
        raise ValueError("truncated str")
    return p[i : i + n].decode("utf-8"), i + n


def _fast_header(p: bytes) -> Header | None:
    """The header of a canonical payload, or None (then the general path decides)."""
    try:
        b = p[0]
        if 0x85 <= b <= 0x8F:
            i = 1
        elif b == 0xDE and struct.unpack_from(">H", p, 1)[0] >= 5:
            i = 3
        else:
            return None
        version = p[i + 2]
        if p[i : i + 2] != _V or version not in READS or p[i + 3 : i + 8] != _KIND:
            return None
        kind, i = _fast_str(p, i + 8)
        if kind not in SCHEMA or p[i : i + 4] != _K_SEQ:
            return None
        seq, i = _fast_int(p, i + 4)
        if p[i : i + 7] != _K_SENDER:
            return None
        sender, i = _fast_str(p, i + 7)
        if len(sender) > MAX_STR or p[i : i + 3] != _K_TS:
            return None
        ts, i = _fast_int(p, i + 3)
        return Header(version, kind, seq, sender, ts)
    except (IndexError, KeyError, ValueError, struct.error):  # UnicodeDecodeError: a ValueError
        return None


def decode_header(payload: bytes | bytearray | memoryview, key: str | None = None) -> Header:
    """The header only (v, kind, seq, sender, ts), without decoding or checking the body."""
    if type(payload) is bytes:
        head = _fast_header(payload)
        if head is not None:
            return head
    return _slow_header(payload, key)


def _slow_header(payload: bytes | bytearray | memoryview, key: str | None) -> Header:
    unpacker = msgpack.Unpacker(
        raw=False,
        strict_map_key=True,
        ext_hook=_no_ext,
        timestamp=0,
        max_buffer_size=max(len(payload), 1),
    )
    try:
        unpacker.feed(payload)
        n = unpacker.read_map_header()
        head: dict[str, Any] = {}
        for _ in range(min(n, len(_HEADER))):
            name = unpacker.unpack()
            head[name] = unpacker.unpack()
    except FieldError as exc:
        raise DecodeError(key, str(exc)) from None
    except Exception as exc:  # malformed input raises several msgpack types
        raise DecodeError(key, f"not a msgpack map ({type(exc).__name__}: {exc})") from None
    try:
        if type(head.get("v")) is not int or head["v"] not in READS:
            raise FieldError(f"schema version {head.get('v')!r} is not allowed: expected 1 or 2")
        if not isinstance(head.get("kind"), str) or head["kind"] not in SCHEMA:
            raise FieldError(f"kind {head.get('kind')!r} is not allowed")
        return Header(
            head["v"],
            head["kind"],
            check_int(head.get("seq"), "seq"),
            check_str(head.get("sender"), "sender"),
            check_int(head.get("ts"), "ts"),
        )
    except FieldError as exc:
        raise DecodeError(key, str(exc)) from None


def equal(a: Message, b: Message) -> bool:
    """Field-by-field equality of two messages (arrays compared by dtype, shape and values)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not _equal_value(x, y):
            return False
    return True


def _equal_value(x: Any, y: Any) -> bool:
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return (
            isinstance(x, np.ndarray)
            and isinstance(y, np.ndarray)
            and x.dtype == y.dtype
            and x.shape == y.shape
            and bool(np.array_equal(x, y))
        )
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_equal_value(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(_equal_value(p, q) for p, q in zip(x, y, strict=True))
    return bool(x == y)
