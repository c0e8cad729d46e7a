"""Budget arithmetic on hand-computed cases, quantisation bounds, HMAC-signed weights."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from bus import budget, codec, messages, quant, security
from bus.errors import AuthError
from configs.bus import BudgetConfig


def test_budget_module_imports_without_zenoh() -> None:
    code = "import sys, bus.budget; assert 'zenoh' not in sys.modules, 'bus.budget imported zenoh'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_bucket_refill_and_cap() -> None:
    b = budget.TokenBuckets(rate=100.0, depth=150.0)
    assert float(b.tokens) == 150.0  # starts full
    assert bool(b.take(120)) and float(b.tokens) == 30.0
    assert not bool(b.take(40)) and float(b.tokens) == 30.0  # does not fit: nothing taken
    b.refill(0.25)  # +25
    assert float(b.tokens) == 55.0
    b.refill(10.0)
    assert float(b.tokens) == 150.0  # capped at the depth


@settings(max_examples=200, deadline=None)
@given(
    rate=st.floats(0, 1e6),
    depth=st.floats(0, 1e6),
    ops=st.lists(st.tuples(st.booleans(), st.floats(0, 1e3), st.integers(0, 10**6)), max_size=40),
)
def test_scalar_bucket_is_the_numpy_bucket(
    rate: float, depth: float, ops: list[tuple[bool, float, int]]
) -> None:
    """The publishers' plain-float Bucket and the trainer's TokenBuckets agree bit for bit."""
    scalar, array = budget.Bucket(rate, depth), budget.TokenBuckets(rate, depth)
    for refill, dt, nbytes in ops:
        if refill:
            scalar.refill(dt)
            array.refill(dt)
        else:
            assert scalar.take(nbytes) == bool(array.take(nbytes))
        assert scalar.tokens == float(array.tokens)


def test_step_budget_skip_policy() -> None:
    cfg = BudgetConfig(inter_bytes_per_s=1000.0, burst_s=0.1, step_s=0.05)  # depth 100, +50/step
    b = budget.Budget(cfg)
    assert b.admit("uav-0", "inter", 80)
    assert not b.admit("uav-0", "inter", 30)  # 20 left
    assert b.admit("uav-1", "inter", 30)  # buckets are per sender
    b.step()  # +50 -> 70
    assert b.tokens("uav-0", "inter") == 70.0
    assert b.admit("uav-0", "inter", 70)
    c = b.counters["inter"]
    assert (c.sent_msgs, c.sent_bytes, c.skipped_msgs, c.skipped_bytes) == (3, 180, 1, 30)
    assert b.admit("uav-0", "other", 10**9)  # other links are not budgeted


def test_choose_bits_skip_vs_degrade() -> None:
    # 8 values, overhead 40 bytes: 8 bits cost 48, 4 bits 44, 1 bit 41
    assert budget.choose_bits(48, 8, 40, 8, 1, "skip") == 8
    assert budget.choose_bits(47, 8, 40, 8, 1, "skip") == 0
    assert budget.choose_bits(47, 8, 40, 8, 1, "degrade") == 7
    assert budget.choose_bits(44.9, 8, 40, 8, 1, "degrade") == 4
    assert budget.choose_bits(41, 8, 40, 8, 2, "degrade") == 0  # below min_bits: skipped
    assert budget.choose_bits(41, 8, 40, 8, 1, "degrade") == 1
    got = budget.choose_bits(np.array([48, 46, 40]), 8, 40, 8, 1, "degrade")
    np.testing.assert_array_equal(got, [8, 6, 0])


def test_batch_budget_counts_degraded_bytes() -> None:
    cfg = BudgetConfig(
        inter_bytes_per_s=440.0, burst_s=0.1, step_s=0.1, policy="degrade", bits=8, min_bits=2
    )  # 44 bytes per step and depth
    bb = budget.BatchBudget(cfg, (2,))
    bits = bb.send(n_values=8, overhead=40, want=np.array([True, False]))
    np.testing.assert_array_equal(bits, [4, 0])  # 40 + 4 = 44 fits; the second did not send
    c = bb.counters["inter"]
    assert (c.sent_msgs, c.sent_bytes, c.degraded_msgs, c.degraded_bytes) == (1, 44, 1, 4)
    assert c.skipped_msgs == 0
    bits = bb.send(n_values=8, overhead=40)  # empty bucket vs full one
    np.testing.assert_array_equal(bits, [0, 4])
    assert c.skipped_msgs == 1 and c.skipped_bytes == 48
    bb.step()
    np.testing.assert_array_equal(bb.buckets["inter"].tokens, [44.0, 44.0])


def test_no_messages_skips_everything() -> None:
    cfg = BudgetConfig(no_messages=True)
    assert not budget.Budget(cfg).admit("uav-0", "inter", 1)
    assert budget.Budget(cfg).plan_bits("uav-0", "inter", 8, 40) == 0
    np.testing.assert_array_equal(budget.BatchBudget(cfg, (3,)).send(8, 40), [0, 0, 0])


def test_quantisation_hand_case() -> None:
    x = np.array([[0.0, 1.0, 2.0, 3.0]], np.float32)
    q = quant.quantise(x, 2)  # L = 3, scale = 1: exact
    np.testing.assert_array_equal(q.codes, [[0, 1, 2, 3]])
    assert quant.pack_codes(q.codes[0], 2) == bytes([0b00011011])
    np.testing.assert_array_equal(quant.roundtrip(x, 2), x)
    q1 = quant.quantise(np.array([0.0, 0.4, 0.6, 1.0], np.float32), 1)
    np.testing.assert_array_equal(q1.codes, [0, 0, 1, 1])
    const = quant.roundtrip(np.full((2, 3), 7.5, np.float32), 3)
    np.testing.assert_array_equal(const, np.full((2, 3), 7.5))  # hi == lo: exact


@settings(max_examples=200, deadline=None)
@given(
    x=hnp.arrays(
        np.float32,
        hnp.array_shapes(min_dims=1, max_dims=3, max_side=9),
        elements=st.floats(-1e6, 1e6, width=32),
    ),
    bits=st.integers(1, 32),
)
def test_quantisation_error_bound_and_packing(x: np.ndarray, bits: int) -> None:
    q = quant.quantise(x, bits)
    xh = quant.dequantise(q.codes, q.lo, q.hi, bits)
    assert xh.shape == x.shape and xh.dtype == np.float32
    if bits == 32:
        np.testing.assert_array_equal(xh, x)
    else:
        scale = (q.hi.astype(np.float64) - q.lo) / (2**bits - 1)
        err = np.abs(xh.astype(np.float64) - x)
        bound = scale[..., None] / 2 + np.abs(x).astype(np.float64) * 2e-7 + 1e-30
        assert np.all(err <= bound), (err.max(), bound.min())
    flat = q.codes.reshape(-1, x.shape[-1])
    for row in flat:
        packed = quant.pack_codes(row, bits)
        assert len(packed) == quant.payload_bytes(len(row), bits)
        np.testing.assert_array_equal(quant.unpack_codes(packed, len(row), bits), row)


_BIG = float(np.float32(1e30))  # spans that overflow nothing in float64


def _bit_packing(codes: np.ndarray, bits: int) -> bytes:
    """The packing rule itself: each code's bits MSB first, code after code."""
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    return np.packbits(((codes[:, None] >> shifts) & np.uint64(1)).astype(np.uint8)).tobytes()


@settings(max_examples=200, deadline=None)
@given(
    x=hnp.arrays(np.float32, st.integers(1, 40), elements=st.floats(-_BIG, _BIG, width=32)),
    bits=st.integers(1, 32),
)
def test_one_message_quantisation_is_quantise(x: np.ndarray, bits: int) -> None:
    """A leader's one message (``quantise_one``, ``GroupMsg.build``) is ``quantise``'s codes,
    lo and hi, and its whole-byte packing the bit packing."""
    q = quant.quantise(x, bits)
    codes, lo, hi = quant.quantise_one(x, bits)
    assert codes.tobytes() == q.codes.tobytes() and (lo, hi) == (float(q.lo), float(q.hi))
    if bits < 32:
        assert quant.pack_codes(codes, bits) == _bit_packing(codes, bits)
    m = messages.GroupMsg.build(group=0, leader=0, episode=0, t=0, values=x, bits=bits)
    assert m.values().tobytes() == quant.dequantise(q.codes, q.lo, q.hi, bits).tobytes()


def test_quantise_per_row_bits_matches_scalar() -> None:
    x = np.random.default_rng(1).normal(size=(3, 6)).astype(np.float32)
    bits = np.array([2, 8, 32])
    mixed = quant.roundtrip(x, bits)
    for i, b in enumerate(bits):
        np.testing.assert_array_equal(mixed[i], quant.roundtrip(x[i], int(b)))


def test_bad_bits_rejected() -> None:
    with pytest.raises(ValueError, match="bits="):
        quant.quantise(np.zeros(3, np.float32), 0)
    with pytest.raises(ValueError, match="bits="):
        quant.pack_codes(np.zeros(3, np.uint64), 33)


def _weights(version: int) -> messages.Weights:
    return messages.Weights(
        version=version, arrays={"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    )


def test_hmac_accepts_signed_and_rejects_bad_or_older() -> None:
    key = b"secret-key"
    guard = security.WeightsGuard(key)
    signed = security.sign_weights(_weights(3), key)
    back = codec.decode(codec.encode(signed))  # the HMAC survives the wire
    assert isinstance(back, messages.Weights)
    assert guard.check(back).version == 3
    with pytest.raises(AuthError, match="bad HMAC"):
        guard.check(security.sign_weights(_weights(4), b"other-key"))
    tampered = messages.Weights(
        version=4,
        arrays={"w": np.ones((2, 3), np.float32)},
        hmac=security.sign_weights(_weights(4), key).hmac,
    )
    with pytest.raises(AuthError, match="bad HMAC"):
        guard.check(tampered)
    with pytest.raises(AuthError, match="not newer"):
        guard.check(security.sign_weights(_weights(2), key))
    with pytest.raises(AuthError, match="not newer"):
        guard.check(signed)  # a replay of the loaded version
    assert guard.check(security.sign_weights(_weights(5), key)).version == 5
    assert guard.rejected == 4 and guard.last_version == 5
