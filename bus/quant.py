"""Deterministic quantisation of message values to b bits (1..32) and the packing of the codes.

Pure numpy, no Zenoh: the in-process trainer uses the very same arithmetic as the bus. For each
message (the last axis of ``x``) with ``lo = min(x)``, ``hi = max(x)`` and ``L = 2**b - 1``::

    scale = (hi - lo) / L                      (float64; a message with hi == lo has scale 0)
    code  = clip(floor((x - lo) / scale + 0.5), 0, L)     (0 where scale == 0)
    x_hat = float32(lo + code * scale)

all in float64 (``lo`` and ``hi`` are the float32 extremes, exactly representable). ``b = 32``
sends the raw float32 values. A torch straight-through estimator mirrors this as
``x + (x_hat - x).detach()`` with the same three lines in ``torch.float64``. The error is at most
``scale / 2`` per value (plus float32 rounding of ``x_hat``). Codes are packed MSB first, value
after value, into ``ceil(n * b / 8)`` bytes (``np.packbits`` order).
"""

from __future__ import annotations

import dataclasses

import numpy as np

MIN_BITS = 1
MAX_BITS = 32


def check_bits(bits: int) -> int:
    """Return ``bits`` if it is an integer 1..32, else raise ``ValueError`` naming it."""
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or not 1 <= bits <= 32:
        raise ValueError(f"bits={bits!r} is not allowed: expected an integer 1..32")
    return int(bits)


def payload_bytes(n_values: int | np.ndarray, bits: int | np.ndarray) -> np.ndarray | int:
    """Bytes of ``n_values`` codes of ``bits`` bits (``4 * n`` at 32 bits); vectorised."""
    n = np.asarray(n_values, dtype=np.int64)
    b = np.asarray(bits, dtype=np.int64)
    out = (n * b + 7) // 8
    return int(out) if out.ndim == 0 else out


@dataclasses.dataclass(frozen=True, eq=False)
class Quantised:
    """Codes ``[..., d]`` (uint64; float32 values when bits == 32) with ``lo``/``hi`` ``[...]``."""

    codes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    bits: np.ndarray


def _levels(bits: np.ndarray) -> np.ndarray:
    return (np.left_shift(np.uint64(1), bits.astype(np.uint64)) - np.uint64(1)).astype(np.float64)


def quantise(x: np.ndarray, bits: int | np.ndarray) -> Quantised:
    """Quantise ``x [..., d]`` per message (last axis) to ``bits`` (an int or an array [...])."""
    values = np.asarray(x, dtype=np.float32)
    if values.ndim == 0:
        raise ValueError("quantise: x must have at least one axis (the message values)")
    if not np.all(np.isfinite(values)):
        raise ValueError("quantise: x has non-finite values; only finite floats are allowed")
    b = np.broadcast_to(np.asarray(bits, dtype=np.int64), values.shape[:-1])
    if np.any((b < 1) | (b > 32)):
        raise ValueError(f"bits={np.unique(b).tolist()} is not allowed: expected 1..32")
    if values.shape[-1] == 0:
        lo = np.zeros(values.shape[:-1], np.float32)
        return Quantised(np.zeros(values.shape, np.uint64), lo, lo.copy(), b.copy())
    lo = values.min(axis=-1)
    hi = values.max(axis=-1)
    levels = _levels(np.minimum(b, 31))
    span = hi.astype(np.float64) - lo.astype(np.float64)
    scale = span / levels
    safe = np.where(scale > 0, scale, 1.0)
    t = (values.astype(np.float64) - lo[..., None].astype(np.float64)) / safe[..., None]
    codes = np.clip(np.floor(t + 0.5), 0.0, levels[..., None])
    codes = np.where(scale[..., None] > 0, codes, 0.0).astype(np.uint64)
    raw = b == 32
    if np.any(raw):
        as_bits = values.view(np.uint32).astype(np.uint64)
        codes = np.where(raw[..., None], as_bits, codes)
    return Quantised(codes, lo, hi, b.copy())


def quantise_one(x: np.ndarray, bits: int) -> tuple[np.ndarray, float, float]:
    """``quantise`` of one message ``x [d]`` (float32, d >= 1) at an int ``bits``: its codes
    [d] (uint64), ``lo`` and ``hi``, the same floats with scalars for the message's own
    arrays (what a leader sends once per step)."""
    if not np.isfinite(x).all():
        raise ValueError("quantise: x has non-finite values; only finite floats are allowed")
    lo, hi = x.min(), x.max()
    if bits == 32:
        return x.view(np.uint32).astype(np.uint64), float(lo), float(hi)
    levels = float((1 << min(bits, 31)) - 1)
    scale = (float(hi) - float(lo)) / levels
    if not scale > 0:
        return np.zeros(x.shape[0], np.uint64), float(lo), float(hi)
    t = (x.astype(np.float64) - float(lo)) / scale
    codes = np.clip(np.floor(t + 0.5), 0.0, levels).astype(np.uint64)
    return codes, float(lo), float(hi)


def dequantise(
    codes: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float, bits: int | np.ndarray
) -> np.ndarray:
    """Values ``x_hat [..., d]`` float32 from codes and the per-message ``lo``/``hi``."""
    c = np.asarray(codes, dtype=np.uint64)
    b = np.broadcast_to(np.asarray(bits, dtype=np.int64), c.shape[:-1])
    lo64 = np.asarray(lo, dtype=np.float32).astype(np.float64)
    hi64 = np.asarray(hi, dtype=np.float32).astype(np.float64)
    levels = _levels(np.minimum(b, 31))
    scale = (hi64 - lo64) / levels
    out = (lo64[..., None] + c.astype(np.float64) * scale[..., None]).astype(np.float32)
    raw = b == 32
    if np.any(raw):
        as_float = (c & np.uint64(0xFFFFFFFF)).astype(np.uint32).view(np.float32)
        out = np.where(raw[..., None], as_float, out)
    return out


def roundtrip(x: np.ndarray, bits: int | np.ndarray) -> np.ndarray:
    """What a receiver sees of ``x`` sent at ``bits``: ``dequantise(quantise(x, bits))``."""
    q = quantise(x, bits)
    return dequantise(q.codes, q.lo, q.hi, q.bits)


def pack_codes(codes: np.ndarray, bits: int) -> bytes:
    """Pack one message's codes ``[d]`` of ``bits`` bits into ``ceil(d * bits / 8)`` bytes."""
    b = check_bits(bits)
    c = np.asarray(codes, dtype=np.uint64).reshape(-1)
    if b == 32:
        return c.astype("<u4").tobytes()
    if b == 8 or b == 16:  # MSB first, whole bytes: big-endian words
        return c.astype(">u2" if b == 16 else np.uint8).tobytes()
    shifts = np.arange(b - 1, -1, -1, dtype=np.uint64)
    bitmat = ((c[:, None] >> shifts) & np.uint64(1)).astype(np.uint8)
    return np.packbits(bitmat.reshape(-1)).tobytes()


def unpack_codes(data: bytes, n_values: int, bits: int) -> np.ndarray:
    """Inverse of ``pack_codes``: ``n_values`` codes (uint64) from packed bytes."""
    b = check_bits(bits)
    need = payload_bytes(n_values, b)
    if len(data) != need:
        raise ValueError(f"packed codes have {len(data)} bytes, expected {need} ({n_values}x{b})")
    if b == 32:
        return np.frombuffer(data, dtype="<u4").astype(np.uint64)
    bitvec = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=n_values * b)
    weights = np.left_shift(np.uint64(1), np.arange(b - 1, -1, -1, dtype=np.uint64))
    return (bitvec.reshape(n_values, b).astype(np.uint64) * weights).sum(axis=1, dtype=np.uint64)
