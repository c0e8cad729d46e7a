"""Typed bus messages as plain msgpack maps (no ext types), and their bounded, validating decoder.

Every message is a map with the header ``v`` (schema version), ``kind``, ``seq``, ``sender`` and
``ts`` (the sender's ``time.time_ns()``) followed by its fields; numpy arrays are maps
``{"dtype": "<f4", "shape": [..], "data": bytes}``. Any msgpack library decodes the traffic.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
import sys
import threading
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, NamedTuple

import msgpack
import numpy as np

from bus import keys, quant
from bus.errors import DecodeError, EncodeError, KeyExprError

VERSION = 1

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
MAX_NDIM = 8
MAX_STR = 256
MAX_DICT = 4096
# Only numeric dtypes travel (little-endian, or byte-order free); never object or string arrays.
ALLOWED_DTYPES = frozenset(
    ["|b1", "|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8", "<f2", "<f4", "<f8"]
)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Header fields every message carries; ``kind`` is the class's."""

    kind: ClassVar[str] = ""
    seq: int = 0
    sender: str = ""
    ts: int = 0


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Obs(Message):
    """World -> UAV: the UAV's flat observation (own state and risk) and its action mask."""

    kind: ClassVar[str] = "obs"
    uav: int
    episode: int
    t: int
    obs: np.ndarray  # float32 [D]
    mask: np.ndarray  # bool [N + 1]


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Report(Message):
    """UAV -> its group mates: its own state."""

    kind: ClassVar[str] = "report"
    uav: int
    group: int
    episode: int
    t: int
    state: np.ndarray  # float32 [S]


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class GroupMsg(Message):
    """Leader -> all groups: ``n`` values quantised to ``bits`` (see ``bus.quant``)."""

    kind: ClassVar[str] = "msg"
    group: int
    leader: int
    episode: int
    t: int
    bits: int
    n: int
    lo: float
    hi: float
    codes: bytes  # packed codes, quant.payload_bytes(n, bits) long

    @classmethod
    def build(
        cls, *, group: int, leader: int, episode: int, t: int, values: np.ndarray, bits: int
    ) -> GroupMsg:
        """Quantise ``values [d]`` to ``bits`` and pack them into a message."""
        q = quant.quantise(np.asarray(values, np.float32).reshape(-1), quant.check_bits(bits))
        return cls(
            group=group,
            leader=leader,
            episode=episode,
            t=t,
            bits=bits,
            n=int(q.codes.shape[-1]),
            lo=float(q.lo),
            hi=float(q.hi),
            codes=quant.pack_codes(q.codes, bits),
        )

    def values(self) -> np.ndarray:
        """The dequantised values ``[n]`` float32, as every receiver sees them."""
        codes = quant.unpack_codes(self.codes, self.n, self.bits)
        return quant.dequantise(codes, self.lo, self.hi, self.bits)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Act(Message):
    """UAV -> world: its action ``0..N`` for step ``t``."""

    kind: ClassVar[str] = "act"
    uav: int
    episode: int
    t: int
    action: int


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Step(Message):
    """World -> learner and recorder: the joint transition of one step."""

    kind: ClassVar[str] = "step"
    run: str
    episode: int
    seed: int
    t: int
    obs: np.ndarray  # float32 [N, D]
    mask: np.ndarray  # bool [N, N + 1]
    action: np.ndarray  # int [N]
    reward: float
    done: bool
    msg: np.ndarray  # float32 [M, d_msg] as delivered ([0, 0] when none)
    msg_age: np.ndarray  # int [M]
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Weights(Message):
    """Learner -> UAVs: actor weights by name, versioned and signed (``bus.security``)."""

    kind: ClassVar[str] = "weights"
    version: int
    arrays: dict[str, np.ndarray]
    hmac: bytes = b""


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Ctl(Message):
    """Control: a command (start, stop, episode, ...) with plain arguments."""

    kind: ClassVar[str] = "ctl"
    command: str
    args: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Stats(Message):
    """A process's bus statistics: per key, counters name -> count."""

    kind: ClassVar[str] = "stats"
    process: str
    per_key: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)


MESSAGE_TYPES: dict[str, type[Message]] = {
    c.kind: c for c in (Obs, Report, GroupMsg, Act, Step, Weights, Ctl, Stats)
}
KINDS = tuple(MESSAGE_TYPES)


class Header(NamedTuple):
    """The header of a message: what the recorder needs without decoding the body."""

    v: int
    kind: str
    seq: int
    sender: str
    ts: int


# ---------------------------------------------------------------------------------------------
# field checks: each takes (value, where) and returns the value to store / to pack


class _Bad(Exception):
    """Internal: a field is invalid; converted to EncodeError or DecodeError with the key."""


def _int(v: Any, where: str) -> int:
    if type(v) is int and -(2**63) <= v < 2**64:
        return v
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise _Bad(f"{where} must be an integer, got {type(v).__name__}")
    v = int(v)
    if not -(2**63) <= v < 2**64:
        raise _Bad(f"{where}={v} is out of the 64-bit range")
    return v


def _float(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise _Bad(f"{where} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise _Bad(f"{where}={f} is not finite")
    return f


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise _Bad(f"{where} must be true or false, got {type(v).__name__}")
    return bool(v)


def _str(v: Any, where: str) -> str:
    if not isinstance(v, str):
        raise _Bad(f"{where} must be a string, got {type(v).__name__}")
    if len(v) > MAX_STR:
        raise _Bad(f"{where} is {len(v)} characters long, at most {MAX_STR} allowed")
    return v


def _bytes(v: Any, where: str) -> bytes:
    if not isinstance(v, (bytes, bytearray, memoryview)):
        raise _Bad(f"{where} must be bytes, got {type(v).__name__}")
    return bytes(v)


# dtype rule of a field -> the array dtype kinds it accepts, and its name in error messages
_DTYPE_RULES: dict[str, tuple[str, str]] = {
    "f4": ("f", "float32"),
    "b1": ("b", "bool"),
    "int": ("iu", "an integer dtype"),
    "num": ("biuf", "a numeric dtype"),
}
_F4 = np.dtype(np.float32)
_NP_DTYPES = {s: np.dtype(s) for s in ALLOWED_DTYPES}


def _array_check(a: np.ndarray, where: str, dtype: str, ndim: int | None) -> None:
    if ndim is not None and a.ndim != ndim:
        raise _Bad(f"{where} must have {ndim} dimension(s), got shape {list(a.shape)}")
    if a.ndim > MAX_NDIM:
        raise _Bad(f"{where} has {a.ndim} dimensions, at most {MAX_NDIM} allowed")
    dt = a.dtype
    kind = dt.kind
    kinds, expected = _DTYPE_RULES[dtype]
    if kind not in kinds or (dtype == "f4" and dt is not _F4 and dt != _F4):
        raise _Bad(f"{where} has dtype {dt}, expected {expected}")
    if kind == "f" and a.size and not np.isfinite(a).all():
        raise _Bad(f"{where} has non-finite values")


# dtype char -> its wire name, for arrays in this (little-endian) machine's byte order
_WIRE_DTYPE = (
    {np.dtype(c).char: np.dtype(c).str for c in "?bBhHiIlLqQefd"}
    if sys.byteorder == "little"
    else {}
)


def _pack_array(v: Any, where: str, dtype: str, ndim: int | None) -> dict[str, Any]:
    if not isinstance(v, np.ndarray):
        raise _Bad(f"{where} must be a numpy array, got {type(v).__name__}")
    a = v
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    _array_check(a, where, dtype, ndim)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    dt = a.dtype
    wire = _WIRE_DTYPE.get(dt.char) if dt.byteorder != ">" else None
    return {"dtype": wire or dt.str, "shape": list(a.shape), "data": a.data}


def _unpack_array(v: Any, where: str, dtype: str, ndim: int | None) -> np.ndarray:
    if type(v) is not dict or len(v) != 3:
        raise _Bad(f"{where} must be an array map {{dtype, shape, data}}")
    dt, shape, data = v.get("dtype"), v.get("shape"), v.get("data")
    np_dtype = _NP_DTYPES.get(dt) if type(dt) is str else None
    if np_dtype is None:
        raise _Bad(f"{where} dtype {dt!r} is not allowed: expected one of {sorted(ALLOWED_DTYPES)}")
    if type(shape) is not list or len(shape) > MAX_NDIM:
        raise _Bad(f"{where} shape must be a list of at most {MAX_NDIM} sizes")
    for s in shape:
        if type(s) is not int or not 0 <= s < 2**31:
            raise _Bad(f"{where} shape {shape!r} must hold non-negative integers")
    if type(data) is not bytes:
        raise _Bad(f"{where} data must be bytes")
    count = shape[0] if len(shape) == 1 else math.prod(shape)
    if count * np_dtype.itemsize != len(data):
        raise _Bad(
            f"{where} has {len(data)} data bytes, shape {shape} of {dt} needs "
            f"{count * np_dtype.itemsize}"
        )
    a = np.frombuffer(data, dtype=np_dtype)
    if len(shape) != 1:
        a = a.reshape(shape)
    _array_check(a, where, dtype, ndim)
    return a


_SCALAR = (int, float, str, bool, type(None))


def _plain(v: Any, where: str, depth: int = 0) -> Any:
    """Plain msgpack data (ctl arguments): scalars, lists and str-keyed maps, finite floats."""
    if depth > 4:
        raise _Bad(f"{where} is nested deeper than 4 levels")
    if isinstance(v, float) and not math.isfinite(v):
        raise _Bad(f"{where}={v} is not finite")
    if isinstance(v, str):
        return _str(v, where)
    if isinstance(v, _SCALAR):
        return _int(v, where) if isinstance(v, int) and not isinstance(v, bool) else v
    if isinstance(v, (list, tuple)):
        if len(v) > MAX_DICT:
            raise _Bad(f"{where} has {len(v)} items, at most {MAX_DICT} allowed")
        return [_plain(x, f"{where}[{i}]", depth + 1) for i, x in enumerate(v)]
    if isinstance(v, dict):
        return _dict(v, where, lambda x, w: _plain(x, w, depth + 1))
    raise _Bad(f"{where} has type {type(v).__name__}; only plain numbers, strings, lists, maps")


def _dict(v: Any, where: str, value: Callable[[Any, str], Any]) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _Bad(f"{where} must be a map, got {type(v).__name__}")
    if len(v) > MAX_DICT:
        raise _Bad(f"{where} has {len(v)} entries, at most {MAX_DICT} allowed")
    out = {}
    for k, x in v.items():
        name = _str(k, f"{where} key")
        out[name] = value(x, f"{where}[{name!r}]")
    return out


Check = Callable[[Any, str], Any]


def _arr(dtype: str, ndim: int | None) -> tuple[Check, Check]:
    return (
        lambda v, w: _pack_array(v, w, dtype, ndim),
        lambda v, w: _unpack_array(v, w, dtype, ndim),
    )


def _same(check: Check) -> tuple[Check, Check]:
    return check, check


_INT, _FLOAT, _BOOL, _STR, _BYTES = map(_same, (_int, _float, _bool, _str, _bytes))
_METRICS = _same(lambda v, w: _dict(v, w, _float))
_PLAIN = _same(lambda v, w: _dict(v, w, _plain))
_COUNTS = _same(lambda v, w: _dict(v, w, lambda x, w2: _dict(x, w2, _int)))
_ARRAYS = (
    lambda v, w: _dict(v, w, lambda x, w2: _pack_array(x, w2, "num", None)),
    lambda v, w: _dict(v, w, lambda x, w2: _unpack_array(x, w2, "num", None)),
)

# kind -> [(field, (pack check, unpack check))]
SCHEMA: dict[str, list[tuple[str, tuple[Check, Check]]]] = {
    "obs": [
        ("uav", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("obs", _arr("f4", 1)),
        ("mask", _arr("b1", 1)),
    ],
    "report": [
        ("uav", _INT),
        ("group", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("state", _arr("f4", 1)),
    ],
    "msg": [
        ("group", _INT),
        ("leader", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("bits", _INT),
        ("n", _INT),
        ("lo", _FLOAT),
        ("hi", _FLOAT),
        ("codes", _BYTES),
    ],
    "act": [("uav", _INT), ("episode", _INT), ("t", _INT), ("action", _INT)],
    "step": [
        ("run", _STR),
        ("episode", _INT),
        ("seed", _INT),
        ("t", _INT),
        ("obs", _arr("f4", 2)),
        ("mask", _arr("b1", 2)),
        ("action", _arr("int", 1)),
        ("reward", _FLOAT),
        ("done", _BOOL),
        ("msg", _arr("f4", 2)),
        ("msg_age", _arr("int", 1)),
        ("metrics", _METRICS),
    ],
    "weights": [("version", _INT), ("arrays", _ARRAYS), ("hmac", _BYTES)],
    "ctl": [("command", _STR), ("args", _PLAIN)],
    "stats": [("process", _STR), ("per_key", _COUNTS)],
}
_HEADER = ("v", "kind", "seq", "sender", "ts")


def _validate(kind: str, m: Mapping[str, Any]) -> None:
    """Cross-field checks after the per-field ones."""
    if kind == "msg":
        if not 1 <= m["bits"] <= 32:
            raise _Bad(f"bits={m['bits']} is not allowed: expected 1..32")
        if not 0 <= m["n"] <= 65536:
            raise _Bad(f"n={m['n']} is not allowed: expected 0..65536")
        if len(m["codes"]) != quant.payload_bytes(m["n"], m["bits"]):
            raise _Bad(
                f"codes has {len(m['codes'])} bytes, {m['n']} values of {m['bits']} bits "
                f"need {quant.payload_bytes(m['n'], m['bits'])}"
            )
    elif kind == "step":
        n = m["obs"].shape[0]
        if m["mask"].shape[0] != n or m["action"].shape[0] != n:
            raise _Bad(
                f"obs, mask and action must share N: shapes {list(m['obs'].shape)}, "
                f"{list(m['mask'].shape)}, {list(m['action'].shape)}"
            )
        if m["msg"].shape[0] != m["msg_age"].shape[0] and m["msg"].size:
            raise _Bad(
                f"msg {list(m['msg'].shape)} and msg_age {list(m['msg_age'].shape)} must share M"
            )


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
        tuple((name, pack, unpack, pack is _int) for name, (pack, unpack) in spec),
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
            "seq": seq if type(seq) is int and _INT_MIN <= seq < _INT_END else _int(seq, "seq"),
            "sender": sender
            if type(sender) is str and len(sender) <= MAX_STR
            else _str(sender, "sender"),
            "ts": ts if type(ts) is int and _INT_MIN <= ts < _INT_END else _int(ts, "ts"),
        }
        values = getter(message)
        for (name, pack, _, is_int), value in zip(fields, values):  # noqa: B905 - same length
            if is_int and type(value) is int and _INT_MIN <= value < _INT_END:
                out[name] = value
            else:
                out[name] = pack(value, name)
        if kind == "msg" or kind == "step":
            _validate(kind, {f[0]: v for f, v in zip(fields, values)})  # noqa: B905
        return _packer().pack(out)  # type: ignore[no-any-return]
    except _Bad as exc:
        raise EncodeError(f"cannot encode {kind} message: {exc}") from None


def _no_ext(code: int, data: bytes) -> Any:
    raise _Bad(f"msgpack ext type {code} is not allowed")


def _unpack(payload: bytes, key: str | None) -> Any:
    try:
        return msgpack.unpackb(
            payload, raw=False, strict_map_key=True, use_list=True, ext_hook=_no_ext, timestamp=0
        )
    except _Bad as exc:
        raise DecodeError(key, str(exc)) from None
    except Exception as exc:  # msgpack raises several types for malformed input
        raise DecodeError(key, f"not msgpack ({type(exc).__name__}: {exc})") from None


# Parsed keys by key string (a subscriber sees the same few keys again and again); bounded.
_KEY_CACHE: dict[str, keys.Key | KeyExprError] = {}
_KEY_CACHE_MAX = 4096


def _parse_key(key: str) -> keys.Key:
    got = _KEY_CACHE.get(key)
    if got is None:
        try:
            got = keys.parse(key)
        except KeyExprError as exc:
            got = exc
        if len(_KEY_CACHE) >= _KEY_CACHE_MAX:
            _KEY_CACHE.clear()
        _KEY_CACHE[key] = got
    if isinstance(got, KeyExprError):
        raise got
    return got


def _expected_kind(key: str | None, kind: str | None) -> tuple[str | None, keys.Key | None]:
    parsed = None
    if key is not None:
        try:
            parsed = _parse_key(key)
        except KeyExprError as exc:
            raise DecodeError(key, str(exc)) from None
        if kind is None and parsed.kind in SCHEMA:
            kind = parsed.kind
    return kind, parsed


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
    if data.get("v") != VERSION:
        raise DecodeError(key, f"schema version {data.get('v')!r} is not allowed: expected 1")
    got = data.get("kind")
    if type(got) is not str or (plan := _PLANS.get(got)) is None:
        raise DecodeError(key, f"kind {got!r} is not allowed: expected one of {', '.join(KINDS)}")
    if kind is not None and got != kind:
        raise DecodeError(key, f"message kind {got!r} on a {kind!r} key")
    if size > (max_bytes or MAX_BYTES[got]):
        raise DecodeError(key, f"payload of {size} bytes exceeds the {got} limit {MAX_BYTES[got]}")
    fields_plan = plan[1]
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
            "seq": seq if type(seq) is int else _int(seq, "seq"),
            "sender": sender
            if type(sender) is str and len(sender) <= MAX_STR
            else _str(sender, "sender"),
            "ts": ts if type(ts) is int else _int(ts, "ts"),
        }
        for name, _, unpack, is_int in fields_plan:
            value = data[name]
            # msgpack ints are always in the 64-bit range
            fields[name] = value if is_int and type(value) is int else unpack(value, name)
        if got == "msg" or got == "step":
            _validate(got, fields)
    except _Bad as exc:
        raise DecodeError(key, str(exc)) from None
    except KeyError as exc:
        raise DecodeError(key, f"field {exc} is missing") from None
    if parsed is not None and (parsed.uav is not None or parsed.group is not None):
        _check_key_fields(parsed, fields, key)
    # Every field was checked above: build the frozen dataclass without its generated __init__.
    message = object.__new__(MESSAGE_TYPES[got])
    message.__dict__.update(fields)
    return message  # type: ignore[no-any-return]


def _check_key_fields(parsed: keys.Key, fields: Mapping[str, Any], key: str | None) -> None:
    """A message must agree with its key (a UAV cannot speak for another through the payload)."""
    for name in ("uav", "group"):
        want = getattr(parsed, name)
        if want is not None and name in fields and fields[name] != want:
            raise DecodeError(key, f"{name}={fields[name]} in the message, {want} in the key")


# decode_header's fast path: the canonical prefix every encoder here writes (a map whose first
# entries are "v": 1, "kind", "seq", "sender", "ts" in that order). Anything else goes through a
# bounded msgpack Unpacker, so both paths accept and reject exactly the same payloads.
_V1 = b"\xa1v\x01\xa4kind"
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
        if p[i : i + 8] != _V1:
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
        return Header(VERSION, kind, seq, sender, ts)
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
    except _Bad as exc:
        raise DecodeError(key, str(exc)) from None
    except Exception as exc:  # malformed input raises several msgpack types
        raise DecodeError(key, f"not a msgpack map ({type(exc).__name__}: {exc})") from None
    try:
        if head.get("v") != VERSION:
            raise _Bad(f"schema version {head.get('v')!r} is not allowed: expected 1")
        if not isinstance(head.get("kind"), str) or head["kind"] not in SCHEMA:
            raise _Bad(f"kind {head.get('kind')!r} is not allowed")
        return Header(
            VERSION,
            head["kind"],
            _int(head.get("seq"), "seq"),
            _str(head.get("sender"), "sender"),
            _int(head.get("ts"), "ts"),
        )
    except _Bad as exc:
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
