"""Typed bus messages and their field schemas: what a valid message of each kind holds.

Every message is a frozen dataclass with the header fields ``seq``, ``sender`` and ``ts`` (the
sender's ``time.time_ns()``) and its kind's fields. ``SCHEMA`` lists, per kind, each field with its
checks on the way out and in (plain msgpack values; numpy arrays as maps
``{"dtype": "<f4", "shape": [..], "data": bytes}``); ``bus.codec`` puts them on the wire.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from bus import quant

MAX_NDIM = 8
_EMPTY_F4 = np.zeros(0, np.float32)
_EMPTY_B1 = np.zeros(0, np.bool_)
_EMPTY_I8 = np.zeros(0, np.int64)
for _a in (_EMPTY_F4, _EMPTY_B1, _EMPTY_I8):
    _a.setflags(write=False)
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


NOT_RECORDED = -1
"""``version`` of an action no behaviour chose with a known probability: a log of schema 1
(which carries no probabilities), or the world's standby for an act missing at the deadline."""


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Act(Message):
    """UAV -> world: its action ``0..N`` for step ``t``, with what off-policy learning needs:
    the behaviour's log-probability of it, whether it was an exploration draw, and the version
    of the weights that chose it (0 for a rule or the starting weights; ``NOT_RECORDED``: unknown,
    and then ``logp`` means nothing)."""

    kind: ClassVar[str] = "act"
    uav: int
    episode: int
    t: int
    action: int
    logp: float = 0.0
    explore: bool = False
    version: int = NOT_RECORDED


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
    # schema 2; a schema-1 record reads these as empty arrays [0] ("not recorded")
    rewards: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], own part
    handoff: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], credit
    logp: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], behaviour's
    explore: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_B1)  # bool [N]
    version: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_I8)  # int [N]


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


# ---------------------------------------------------------------------------------------------
# field checks: each takes (value, where) and returns the value to store / to pack


class FieldError(Exception):
    """A field is invalid; ``bus.codec`` raises it as EncodeError or DecodeError with the key."""


def check_int(v: Any, where: str) -> int:
    """``v`` as a 64-bit integer (signed or unsigned range), or raise ``FieldError``."""
    if type(v) is int and -(2**63) <= v < 2**64:
        return v
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise FieldError(f"{where} must be an integer, got {type(v).__name__}")
    v = int(v)
    if not -(2**63) <= v < 2**64:
        raise FieldError(f"{where}={v} is out of the 64-bit range")
    return v


def _float(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise FieldError(f"{where} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise FieldError(f"{where}={f} is not finite")
    return f


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise FieldError(f"{where} must be true or false, got {type(v).__name__}")
    return bool(v)


def check_str(v: Any, where: str) -> str:
    """``v`` if it is a string of at most ``MAX_STR`` characters, or raise ``FieldError``."""
    if not isinstance(v, str):
        raise FieldError(f"{where} must be a string, got {type(v).__name__}")
    if len(v) > MAX_STR:
        raise FieldError(f"{where} is {len(v)} characters long, at most {MAX_STR} allowed")
    return v


def _bytes(v: Any, where: str) -> bytes:
    if not isinstance(v, (bytes, bytearray, memoryview)):
        raise FieldError(f"{where} must be bytes, got {type(v).__name__}")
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
        raise FieldError(f"{where} must have {ndim} dimension(s), got shape {list(a.shape)}")
    if a.ndim > MAX_NDIM:
        raise FieldError(f"{where} has {a.ndim} dimensions, at most {MAX_NDIM} allowed")
    dt = a.dtype
    kind = dt.kind
    kinds, expected = _DTYPE_RULES[dtype]
    if kind not in kinds or (dtype == "f4" and dt is not _F4 and dt != _F4):
        raise FieldError(f"{where} has dtype {dt}, expected {expected}")
    if kind == "f" and a.size and not np.isfinite(a).all():
        raise FieldError(f"{where} has non-finite values")


# dtype char -> its wire name, for arrays in this (little-endian) machine's byte order
_WIRE_DTYPE = (
    {np.dtype(c).char: np.dtype(c).str for c in "?bBhHiIlLqQefd"}
    if sys.byteorder == "little"
    else {}
)


def _pack_array(v: Any, where: str, dtype: str, ndim: int | None) -> dict[str, Any]:
    if not isinstance(v, np.ndarray):
        raise FieldError(f"{where} must be a numpy array, got {type(v).__name__}")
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
        raise FieldError(f"{where} must be an array map {{dtype, shape, data}}")
    dt, shape, data = v.get("dtype"), v.get("shape"), v.get("data")
    np_dtype = _NP_DTYPES.get(dt) if type(dt) is str else None
    if np_dtype is None:
        raise FieldError(
            f"{where} dtype {dt!r} is not allowed: expected one of {sorted(ALLOWED_DTYPES)}"
        )
    if type(shape) is not list or len(shape) > MAX_NDIM:
        raise FieldError(f"{where} shape must be a list of at most {MAX_NDIM} sizes")
    for s in shape:
        if type(s) is not int or not 0 <= s < 2**31:
            raise FieldError(f"{where} shape {shape!r} must hold non-negative integers")
    if type(data) is not bytes:
        raise FieldError(f"{where} data must be bytes")
    count = shape[0] if len(shape) == 1 else math.prod(shape)
    if count * np_dtype.itemsize != len(data):
        raise FieldError(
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
        raise FieldError(f"{where} is nested deeper than 4 levels")
    if isinstance(v, float) and not math.isfinite(v):
        raise FieldError(f"{where}={v} is not finite")
    if isinstance(v, str):
        return check_str(v, where)
    if isinstance(v, _SCALAR):
        return check_int(v, where) if isinstance(v, int) and not isinstance(v, bool) else v
    if isinstance(v, (list, tuple)):
        if len(v) > MAX_DICT:
            raise FieldError(f"{where} has {len(v)} items, at most {MAX_DICT} allowed")
        return [_plain(x, f"{where}[{i}]", depth + 1) for i, x in enumerate(v)]
    if isinstance(v, dict):
        return _dict(v, where, lambda x, w: _plain(x, w, depth + 1))
    raise FieldError(
        f"{where} has type {type(v).__name__}; only plain numbers, strings, lists, maps"
    )


def _dict(v: Any, where: str, value: Callable[[Any, str], Any]) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise FieldError(f"{where} must be a map, got {type(v).__name__}")
    if len(v) > MAX_DICT:
        raise FieldError(f"{where} has {len(v)} entries, at most {MAX_DICT} allowed")
    out = {}
    for k, x in v.items():
        name = check_str(k, f"{where} key")
        out[name] = value(x, f"{where}[{name!r}]")
    return out


Check = Callable[[Any, str], Any]


def _finite(a: np.ndarray) -> bool:
    """Whether a 1-D float array holds only finite values, in one numpy call where it can: the
    sum of squares ``a . a`` is finite unless a value is inf or nan (squares cannot cancel) or it
    overflowed (values beyond about 1.8e19; numpy may warn of it), and then the values are
    checked one by one."""
    return math.isfinite(a.dot(a)) or bool(np.isfinite(a).all())


def _arr(dtype: str, ndim: int | None) -> tuple[Check, Check]:
    """The pack and unpack checks of an array field; 1-D fields get a fast path for the common
    case (native byte order, contiguous, an accepted dtype) that falls back to the full checks
    on anything else, so both accept and reject the very same arrays with the same errors."""

    def pack(v: Any, w: str) -> dict[str, Any]:
        return _pack_array(v, w, dtype, ndim)

    def unpack(v: Any, w: str) -> np.ndarray:
        return _unpack_array(v, w, dtype, ndim)

    if ndim != 1:
        return pack, unpack
    kinds = _DTYPE_RULES[dtype][0]
    accepted = {
        s: _NP_DTYPES[s]
        for s in ALLOWED_DTYPES
        if _NP_DTYPES[s].kind in kinds and (dtype != "f4" or _NP_DTYPES[s] == _F4)
    }
    wire_of = {np_dtype: s for s, np_dtype in accepted.items() if np_dtype.byteorder != ">"}
    floats = "f" in kinds
    ndarray, frombuffer = np.ndarray, np.frombuffer

    def pack_1d(v: Any, w: str) -> dict[str, Any]:
        if type(v) is ndarray and v.ndim == 1 and v.flags.c_contiguous:
            wire = wire_of.get(v.dtype)
            if wire is not None and (not floats or not v.size or _finite(v)):
                return {"dtype": wire, "shape": [v.shape[0]], "data": v.data}
        return _pack_array(v, w, dtype, ndim)

    def unpack_1d(v: Any, w: str) -> np.ndarray:
        if type(v) is dict and len(v) == 3:
            dt, shape, data = v.get("dtype"), v.get("shape"), v.get("data")
            np_dtype = accepted.get(dt) if type(dt) is str else None
            if np_dtype is not None and type(shape) is list and len(shape) == 1:
                n = shape[0]
                if (
                    type(n) is int
                    and 0 <= n < 2**31
                    and type(data) is bytes
                    and n * np_dtype.itemsize == len(data)
                ):
                    a = frombuffer(data, np_dtype)
                    if not floats or not n or _finite(a):
                        return a
        return _unpack_array(v, w, dtype, ndim)

    return pack_1d, unpack_1d


def _same(check: Check) -> tuple[Check, Check]:
    return check, check


_INT, _FLOAT, _BOOL, _STR, _BYTES = map(_same, (check_int, _float, _bool, check_str, _bytes))
_METRICS = _same(lambda v, w: _dict(v, w, _float))
_PLAIN = _same(lambda v, w: _dict(v, w, _plain))
_COUNTS = _same(lambda v, w: _dict(v, w, lambda x, w2: _dict(x, w2, check_int)))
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
    "act": [
        ("uav", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("action", _INT),
        ("logp", _FLOAT),
        ("explore", _BOOL),
        ("version", _INT),
    ],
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
        ("rewards", _arr("f4", 1)),
        ("handoff", _arr("f4", 1)),
        ("logp", _arr("f4", 1)),
        ("explore", _arr("b1", 1)),
        ("version", _arr("int", 1)),
    ],
    "weights": [("version", _INT), ("arrays", _ARRAYS), ("hmac", _BYTES)],
    "ctl": [("command", _STR), ("args", _PLAIN)],
    "stats": [("process", _STR), ("per_key", _COUNTS)],
}


ADDED_IN_2: dict[str, dict[str, Any]] = {
    "act": {"logp": 0.0, "explore": False, "version": NOT_RECORDED},
    "step": {
        "rewards": _EMPTY_F4,
        "handoff": _EMPTY_F4,
        "logp": _EMPTY_F4,
        "explore": _EMPTY_B1,
        "version": _EMPTY_I8,
    },
}
"""The fields schema 2 added, per kind, with the values a schema-1 message reads as."""


def validate(kind: str, m: Mapping[str, Any]) -> None:
    """Cross-field checks of a ``msg`` or ``step`` message after the per-field ones."""
    if kind == "msg":
        if not 1 <= m["bits"] <= 32:
            raise FieldError(f"bits={m['bits']} is not allowed: expected 1..32")
        if not 0 <= m["n"] <= 65536:
            raise FieldError(f"n={m['n']} is not allowed: expected 0..65536")
        if len(m["codes"]) != quant.payload_bytes(m["n"], m["bits"]):
            raise FieldError(
                f"codes has {len(m['codes'])} bytes, {m['n']} values of {m['bits']} bits "
                f"need {quant.payload_bytes(m['n'], m['bits'])}"
            )
    elif kind == "step":
        n = m["obs"].shape[0]
        if m["mask"].shape[0] != n or m["action"].shape[0] != n:
            raise FieldError(
                f"obs, mask and action must share N: shapes {list(m['obs'].shape)}, "
                f"{list(m['mask'].shape)}, {list(m['action'].shape)}"
            )
        for name in ADDED_IN_2["step"]:
            if m[name].shape[0] not in (0, n):
                raise FieldError(f"{name} has {m[name].shape[0]} values: expected N={n} (or 0)")
        if m["msg"].shape[0] != m["msg_age"].shape[0] and m["msg"].size:
            raise FieldError(
                f"msg {list(m['msg'].shape)} and msg_age {list(m['msg_age'].shape)} must share M"
            )
