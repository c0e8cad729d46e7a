"""The bandwidth budget: token buckets per sender and link class, skip/degrade, byte counters.

Pure numpy (no Zenoh): the bus publishers and the in-process trainer use the very same code, so a
policy trained in-process meets the constraint the swarm runs under. A bucket holds at most
``rate * burst_s`` bytes and starts full; it refills by ``rate * dt`` (``clock = "wall"``) or by
``rate * step_s`` per ``step()`` call (``clock = "step"``, the per-step view of lock-step runs).
A message costs its bytes on the wire (payload + key + attachment). Over budget, ``skip`` drops
it (receivers keep the last one and know its age); ``degrade`` sends it with the most bits in
``min_bits..bits`` that fit, else skips it. A rate of 0 is unlimited.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from bus.keys import INTER, INTRA
from bus.quant import (  # noqa: F401  (re-exported: the budget owns the message compression)
    Quantised,
    dequantise,
    pack_codes,
    payload_bytes,
    quantise,
    roundtrip,
    unpack_codes,
)
from configs.bus import BudgetConfig

LINKS = (INTRA, INTER)


class TokenBuckets:
    """Token buckets in bytes, vectorised over ``shape``; ``rate == 0`` means unlimited."""

    def __init__(self, rate: float, depth: float, shape: tuple[int, ...] = ()) -> None:
        if rate < 0 or depth < 0:
            raise ValueError(f"rate={rate} and depth={depth} must be >= 0 bytes")
        self.rate = float(rate)
        self.depth = float(depth)
        self.tokens = np.full(shape, self.depth, dtype=np.float64)

    @property
    def unlimited(self) -> bool:
        """True when the rate is 0 (no budget)."""
        return self.rate == 0.0

    def refill(self, dt_s: float) -> None:
        """Add ``rate * dt_s`` bytes to every bucket, capped at the depth."""
        if dt_s > 0:
            np.minimum(self.tokens + self.rate * dt_s, self.depth, out=self.tokens)

    def fits(self, nbytes: np.ndarray | int) -> np.ndarray:
        """Which buckets hold at least ``nbytes``."""
        if self.unlimited:
            return np.ones(np.broadcast_shapes(self.tokens.shape, np.shape(nbytes)), bool)
        return self.tokens >= np.asarray(nbytes, dtype=np.float64)

    def take(self, nbytes: np.ndarray | int, where: np.ndarray | bool = True) -> np.ndarray:
        """Take ``nbytes`` where they fit (and ``where``); return the mask of buckets charged."""
        ok = self.fits(nbytes) & np.asarray(where, bool)
        if not self.unlimited:
            self.tokens -= np.where(ok, np.asarray(nbytes, dtype=np.float64), 0.0)
        return ok


class Bucket:
    """One token bucket in plain floats: ``TokenBuckets`` of shape ``()`` without numpy.

    The same arithmetic in the same IEEE doubles (refill ``min(tokens + rate * dt, depth)``, take
    where ``tokens >= nbytes``), at a fraction of the cost per message: a publisher charges one
    bucket per put, where numpy's per-call overhead dominated (15 us of a 1 kB report's put).
    """

    __slots__ = ("rate", "depth", "tokens", "unlimited")

    def __init__(self, rate: float, depth: float) -> None:
        if rate < 0 or depth < 0:
            raise ValueError(f"rate={rate} and depth={depth} must be >= 0 bytes")
        self.rate = float(rate)
        self.depth = float(depth)
        self.tokens = self.depth
        self.unlimited = self.rate == 0.0

    def refill(self, dt_s: float) -> None:
        """Add ``rate * dt_s`` bytes, capped at the depth."""
        if dt_s > 0:
            self.tokens = min(self.tokens + self.rate * dt_s, self.depth)

    def take(self, nbytes: int) -> bool:
        """Take ``nbytes`` if they fit; whether they did (always, when unlimited)."""
        if self.unlimited:
            return True
        if self.tokens >= nbytes:
            self.tokens -= float(nbytes)
            return True
        return False


def choose_bits(
    tokens: np.ndarray | float,
    n_values: np.ndarray | int,
    overhead: np.ndarray | int,
    bits: int,
    min_bits: int,
    policy: str,
) -> np.ndarray:
    """Bits to send a message of ``n_values`` at (0 = skip), given the tokens in the bucket.

    A message of ``b`` bits costs ``overhead + ceil(n * b / 8)`` bytes. ``skip``: ``bits`` if that
    fits, else 0. ``degrade``: the largest ``b <= bits`` that fits, 0 if below ``min_bits``.
    """
    tok = np.asarray(tokens, dtype=np.float64)
    n = np.maximum(np.asarray(n_values, dtype=np.int64), 1)
    room = np.floor(tok - np.asarray(overhead, dtype=np.float64))
    full = np.asarray(overhead) + payload_bytes(n, bits)
    if policy == "skip":
        return np.where(tok >= full, bits, 0).astype(np.int64)
    if policy != "degrade":
        raise ValueError(f"policy={policy!r} is not allowed: expected skip | degrade")
    # ceil(n * b / 8) <= room  <=>  n * b <= 8 * room (room an integer)
    best = np.minimum(np.floor(np.maximum(room, 0) * 8 / n), bits).astype(np.int64)
    return np.where(best >= min_bits, best, 0)


@dataclasses.dataclass
class LinkCounters:
    """What one link class sent, skipped and degraded (bytes on the wire)."""

    sent_msgs: int = 0
    sent_bytes: int = 0
    skipped_msgs: int = 0
    skipped_bytes: int = 0  # bytes the skipped messages would have cost at full bits
    degraded_msgs: int = 0
    degraded_bytes: int = 0  # bytes cut by degrading (full size minus the size sent)

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dataclasses.asdict(self)


class Budget:
    """The budget of one process: a bucket per (sender, link class), counters per link class.

    Each bucket is a ``Bucket`` (``TokenBuckets``' arithmetic in plain floats; the trainer's
    ``BatchBudget`` runs the numpy one), refilled from ``clock`` (``clock = "wall"``) or by
    ``step()``.
    """

    def __init__(self, cfg: BudgetConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self._clock = clock
        self._wall = cfg.clock == "wall"
        self._buckets: dict[tuple[str, str], Bucket] = {}
        self._last: dict[tuple[str, str], float] = {}
        self.counters = {link: LinkCounters() for link in LINKS}

    def rate(self, link: str) -> float:
        """Bytes/s of a link class (0 = unlimited)."""
        return self.cfg.intra_bytes_per_s if link == INTRA else self.cfg.inter_bytes_per_s

    def _bucket(self, sender: str, link: str) -> Bucket:
        at = (sender, link)
        bucket = self._buckets.get(at)
        if bucket is None:
            rate = self.rate(link)
            bucket = self._buckets[at] = Bucket(rate, rate * self.cfg.burst_s)
            self._last[at] = self._clock()
        elif self._wall and not bucket.unlimited:
            now = self._clock()
            bucket.refill(now - self._last[at])
            self._last[at] = now
        return bucket

    def step(self, n_steps: int = 1) -> None:
        """Advance the per-step view by ``n_steps`` lock steps (``clock = "step"``)."""
        for bucket in self._buckets.values():
            bucket.refill(n_steps * self.cfg.step_s)

    def tokens(self, sender: str, link: str) -> float:
        """Bytes left in a sender's bucket (inf when unlimited)."""
        bucket = self._bucket(sender, link)
        return float("inf") if bucket.unlimited else bucket.tokens

    def admit(self, sender: str, link: str, nbytes: int) -> bool:
        """Charge a message of ``nbytes`` if it fits (counted as sent), else count it skipped."""
        if link not in LINKS:
            return True
        if link == INTER and self.cfg.no_messages:
            self.skip(link, nbytes)
            return False
        if self._bucket(sender, link).take(nbytes):
            c = self.counters[link]
            c.sent_msgs += 1
            c.sent_bytes += nbytes
            return True
        self.skip(link, nbytes)
        return False

    def plan_bits(self, sender: str, link: str, n_values: int, overhead: int) -> int:
        """Bits a message of ``n_values`` can go at now under the policy (0 = skip); no charge."""
        if link == INTER and self.cfg.no_messages:
            return 0
        bucket = self._bucket(sender, link)
        if bucket.unlimited:
            return self.cfg.bits
        return int(
            choose_bits(
                bucket.tokens, n_values, overhead, self.cfg.bits, self.cfg.min_bits, self.cfg.policy
            )
        )

    def charge(self, sender: str, link: str, nbytes: int, full_bytes: int) -> bool:
        """Charge a message sent at ``nbytes`` (``full_bytes`` at full bits) if it fits."""
        if not self._bucket(sender, link).take(nbytes):
            self.skip(link, full_bytes)
            return False
        c = self.counters[link]
        c.sent_msgs += 1
        c.sent_bytes += nbytes
        if nbytes < full_bytes:
            c.degraded_msgs += 1
            c.degraded_bytes += full_bytes - nbytes
        return True

    def skip(self, link: str, full_bytes: int) -> None:
        """Count a skipped message of ``full_bytes``."""
        self.counters[link].skipped_msgs += 1
        self.counters[link].skipped_bytes += full_bytes

    def snapshot(self) -> dict[str, dict[str, int]]:
        """Counters per link class."""
        return {link: c.as_dict() for link, c in self.counters.items()}


class BatchBudget:
    """The same budget vectorised for the in-process trainer: buckets ``shape`` per link class.

    ``shape`` is e.g. ``[n_envs, n_senders]``; call ``step()`` once per environment step (the
    per-step view) and ``send``/``admit`` with arrays of that shape.
    """

    def __init__(self, cfg: BudgetConfig, shape: tuple[int, ...]) -> None:
        self.cfg = cfg
        self.buckets = {
            INTRA: TokenBuckets(cfg.intra_bytes_per_s, cfg.intra_bytes_per_s * cfg.burst_s, shape),
            INTER: TokenBuckets(cfg.inter_bytes_per_s, cfg.inter_bytes_per_s * cfg.burst_s, shape),
        }
        self.counters = {link: LinkCounters() for link in LINKS}

    def step(self, n_steps: int = 1) -> None:
        """Refill every bucket by ``n_steps * step_s`` seconds of budget."""
        for bucket in self.buckets.values():
            bucket.refill(n_steps * self.cfg.step_s)

    def reset(self, where: np.ndarray | bool = True) -> None:
        """Refill buckets to full (e.g. at the start of an episode), where ``where``."""
        for bucket in self.buckets.values():
            bucket.tokens[...] = np.where(where, bucket.depth, bucket.tokens)

    def send(
        self,
        n_values: int,
        overhead: int | np.ndarray,
        want: np.ndarray | bool = True,
        link: str = INTER,
    ) -> np.ndarray:
        """Bits each sender's message goes at (0 = skipped), charging and counting the bytes."""
        bucket = self.buckets[link]
        shape = bucket.tokens.shape
        want_mask = np.broadcast_to(np.asarray(want, bool), shape)
        full = np.broadcast_to(np.asarray(overhead) + payload_bytes(n_values, self.cfg.bits), shape)
        if link == INTER and self.cfg.no_messages:
            bits = np.zeros(shape, np.int64)
        elif bucket.unlimited:
            bits = np.full(shape, self.cfg.bits, np.int64)
        else:
            bits = choose_bits(
                bucket.tokens, n_values, overhead, self.cfg.bits, self.cfg.min_bits, self.cfg.policy
            )
        bits = np.where(want_mask, bits, 0)
        cost = np.asarray(overhead) + payload_bytes(n_values, bits)
        sent = bucket.take(cost, bits > 0)
        c = self.counters[link]
        c.sent_msgs += int(sent.sum())
        c.sent_bytes += int(np.where(sent, cost, 0).sum())
        skipped = want_mask & ~sent
        c.skipped_msgs += int(skipped.sum())
        c.skipped_bytes += int(np.where(skipped, full, 0).sum())
        degraded = sent & (bits < self.cfg.bits)
        c.degraded_msgs += int(degraded.sum())
        c.degraded_bytes += int(np.where(degraded, full - cost, 0).sum())
        return np.where(sent, bits, 0)

    def admit(
        self, nbytes: int | np.ndarray, want: np.ndarray | bool = True, link: str = INTRA
    ) -> np.ndarray:
        """Which senders' messages of ``nbytes`` go (skip policy: reports are not degraded)."""
        bucket = self.buckets[link]
        want_mask = np.broadcast_to(np.asarray(want, bool), bucket.tokens.shape)
        nb = np.broadcast_to(np.asarray(nbytes), bucket.tokens.shape)
        sent = bucket.take(nb, want_mask)
        c = self.counters[link]
        c.sent_msgs += int(sent.sum())
        c.sent_bytes += int(np.where(sent, nb, 0).sum())
        c.skipped_msgs += int((want_mask & ~sent).sum())
        c.skipped_bytes += int(np.where(want_mask & ~sent, nb, 0).sum())
        return sent

    def snapshot(self) -> dict[str, dict[str, int]]:
        """Counters per link class."""
        return {link: c.as_dict() for link, c in self.counters.items()}


def group_msg_overhead(run: str, group: int, sender: str = "uav-0") -> int:
    """Wire bytes of a group message beyond its codes (key + header + fields), for the trainer.

    Computed by encoding a representative message (seq and t of 3-byte msgpack ints); the real
    overhead differs by at most a few bytes as the integers grow.
    """
    from bus import codec, keys, messages  # local: keeps this module's import light

    msg = messages.GroupMsg(
        group=group,
        leader=0,
        episode=1000,
        t=1000,
        bits=8,
        n=0,
        lo=0.0,
        hi=0.0,
        codes=b"",
        seq=1000,
        sender=sender,
        ts=time.time_ns(),
    )
    return len(codec.encode(msg)) + len(keys.group_msg(run, group))
