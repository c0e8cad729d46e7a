"""The field checks of bus messages: each takes ``(value, where)`` and returns the value to store
or to pack, or raises ``FieldError`` naming the field, the value and what is allowed."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

MAX_NDIM = 8
MAX_STR = 256
MAX_DICT = 4096
# Only numeric dtypes travel (little-endian, or byte-order free); never object or string arrays.
ALLOWED_DTYPES = frozenset(
    ["|b1", "|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8", "<f2", "<f4", "<f8"]
)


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
