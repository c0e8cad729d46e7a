"""Typed publishers and subscribers: codec + budget + QoS + stats around Zenoh put/subscribe.

A subscriber's Zenoh callback only hands the sample to a bounded queue (ring: a full queue drops
its oldest; fifo: a full queue drops the newest; both counted); decoding happens in ``recv`` on
the caller's own loop, where a malformed payload is dropped, counted and logged, never raised.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import zenoh

from bus import codec, keys, messages
from bus.budget import Budget
from bus.errors import DecodeError, EncodeError
from bus.qos import FIFO, RING, QoS, preset
from bus.stats import StatsRegistry

log = logging.getLogger(__name__)
_time_ns = time.time_ns


class Publisher:
    """Publishes typed messages on one key with its kind's QoS, under the bandwidth budget.

    The one send path of the bus. ``put`` stamps ``seq`` (per key: 1, 2, ... over the messages
    that went out), ``sender`` and ``ts`` (``time.time_ns()``), encodes once, charges the budget
    for report/msg keys (bytes on the wire = payload + key) and returns those bytes, 0 when the
    budget skipped the message (counted). Only a group message the budget degrades is encoded
    again, at the bits that fit.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        sender: str,
        kind: str | None = None,
        budget: Budget | None = None,
        stats: StatsRegistry | None = None,
        qos: QoS | None = None,
    ) -> None:
        self.key = key
        self.kind = kind or keys.kind_of(key)
        self.sender = sender
        self.qos = qos or preset(self.kind)
        self.link = keys.link_class(key)
        self.budget = budget if self.link != keys.OTHER else None
        self._registry = stats or StatsRegistry()
        self.stats = self._registry.get(key)
        self.seq = 0  # of the last message put
        self._key_bytes = len(key.encode())
        self._pub = session.declare_publisher(key, **self.qos.publisher_kwargs())  # type: ignore[arg-type]

    def _encode(self, message: messages.Message) -> bytes:
        return codec.encode(message, seq=self.seq + 1, sender=self.sender, ts=_time_ns())

    def put(
        self, message: messages.Message, *, values: np.ndarray | None = None, notice: bool = False
    ) -> int:
        """Encode and publish ``message``; the bytes on the wire, 0 when the budget skipped it.

        ``values``: a group message's unquantised values (a degraded copy is quantised from them,
        else from the message's own codes). ``notice``: an announcement with no payload (a budget
        skip's notice), never charged, counted under ``<key>/notice``.
        """
        if message.kind != self.kind:
            raise EncodeError(f"a {message.kind} message cannot go on {self.kind} key {self.key}")
        payload: bytes | None = self._encode(message)
        stats = self._registry.get(f"{self.key}/notice") if notice else self.stats
        if self.budget is not None and not notice:
            assert payload is not None
            if type(message) is messages.GroupMsg and self.budget.cfg.policy != "skip":
                payload = self._budgeted(message, payload, values)
            elif not self.budget.admit(self.sender, self.link, len(payload) + self._key_bytes):
                payload = None
            if payload is None:
                stats.skipped += 1
                return 0
        assert payload is not None
        self._pub.put(payload)
        self.seq += 1
        nbytes = len(payload) + self._key_bytes
        stats.sent += 1
        stats.sent_bytes += nbytes
        return nbytes

    def put_bytes(self, payload: bytes) -> None:
        """Publish an already encoded payload (no budget, no header stamping): tools and tests."""
        self._pub.put(payload)
        self.stats.sent += 1
        self.stats.sent_bytes += len(payload) + self._key_bytes

    def _budgeted(
        self, message: messages.GroupMsg, payload: bytes, values: np.ndarray | None
    ) -> bytes | None:
        """The payload to send under the degrade policy, possibly at fewer bits, or None."""
        assert self.budget is not None
        full = len(payload) + self._key_bytes
        overhead = full - len(message.codes)
        bits = min(message.bits, self.budget.plan_bits(self.sender, self.link, message.n, overhead))
        while bits >= self.budget.cfg.min_bits:
            if bits < message.bits:
                if values is None:
                    values = message.values()
                smaller = messages.GroupMsg.build(
                    group=message.group,
                    leader=message.leader,
                    episode=message.episode,
                    t=message.t,
                    values=values,
                    bits=bits,
                )
                payload = self._encode(smaller)
            nbytes = len(payload) + self._key_bytes
            if self.budget.tokens(self.sender, self.link) >= nbytes:
                self.budget.charge(self.sender, self.link, nbytes, full)
                if bits < message.bits:
                    self.stats.degraded += 1
                return payload
            bits -= 1  # msgpack framing grew by a byte or two: one bit fewer
        self.budget.skip(self.link, full)
        return None

    def matched(self) -> bool:
        """Whether a subscriber matches this publisher (zenoh-python's stubs type
        ``matching_status`` as ``bool``; at runtime its ``matching`` says it)."""
        status: Any = self._pub.matching_status
        return bool(status.matching)

    def close(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Received(NamedTuple):
    """A raw sample as it arrived: what the recorder writes."""

    key: str
    payload: bytes
    attachment: bytes | None
    recv_ns: int  # receiver's time.time_ns() when the callback handed it over
    timestamp: zenoh.Timestamp | None


class Delivery(NamedTuple):
    """A decoded message with its key and receive time."""

    key: str
    message: messages.Message
    recv_ns: int
    size: int  # bytes on the wire (payload + key + attachment)


class Subscriber:
    """A subscription whose samples wait in a bounded queue until the owner's loop takes them."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        *,
        kind: str | None = None,
        queue_kind: str | None = None,
        capacity: int | None = None,
        stats: StatsRegistry | None = None,
        max_bytes: int | None = None,
    ) -> None:
        qos = preset(kind)
        self.key_expr = key_expr
        self.kind = kind
        self.queue_kind = queue_kind or qos.queue
        if self.queue_kind not in (RING, FIFO):
            raise ValueError(f"queue_kind={self.queue_kind!r} is not allowed: expected ring | fifo")
        self.capacity = int(capacity or qos.capacity)
        if self.capacity < 1:
            raise ValueError(f"capacity={self.capacity} is not allowed: expected >= 1")
        self.max_bytes = max_bytes
        self.registry = stats or StatsRegistry()
        self.stats = self.registry.get(key_expr)
        self.dropped = 0
        self.decode_errors = 0
        self._q: queue.SimpleQueue[tuple[zenoh.Sample, int]] = queue.SimpleQueue()
        self._ring = self.queue_kind == RING
        # bound once: the callback runs per sample on Zenoh's thread, holding the GIL
        self._qsize, self._put, self._get_nowait = self._q.qsize, self._q.put, self._q.get_nowait
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh callback: hand-off only (no Zenoh calls, no blocking, no decoding).
        if self._qsize() >= self.capacity:
            self.dropped += 1
            self.stats.dropped += 1
            if not self._ring:
                return
            with contextlib.suppress(queue.Empty):
                self._get_nowait()
        self._put((sample, _time_ns()))

    def _get(self, timeout: float | None) -> tuple[zenoh.Sample, int] | None:
        try:
            return self._get_nowait()
        except queue.Empty:
            if timeout is not None and timeout <= 0:
                return None
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def recv_sample(self, timeout: float | None = None) -> Received | None:
        """The next raw sample (not decoded), or None after ``timeout`` seconds."""
        item = self._get(timeout)
        if item is None:
            return None
        sample, recv_ns = item
        payload = sample.payload.to_bytes()
        att = sample.attachment
        attachment = att.to_bytes() if att is not None else None
        key = str(sample.key_expr)
        stats = self.stats
        stats.received += 1
        stats.received_bytes += len(payload) + len(key) + (len(attachment) if attachment else 0)
        return Received(key, payload, attachment, recv_ns, sample.timestamp)

    def recv(self, timeout: float | None = None) -> Delivery | None:
        """The next valid message or None after ``timeout`` s; bad payloads are dropped, counted."""
        deadline = None if timeout is None else time.monotonic() + timeout
        left = timeout
        while True:
            raw = self.recv_sample(left)
            if raw is None:
                return None
            try:
                message = codec.decode(
                    raw.payload, key=raw.key, kind=self.kind, max_bytes=self.max_bytes
                )
            except DecodeError as exc:
                self.decode_errors += 1
                self.stats.decode_errors += 1
                self.registry.get(raw.key).decode_errors += 1
                log.warning("%s", exc)
                if deadline is not None:  # the wait left after a bad payload
                    left = max(0.0, deadline - time.monotonic())
                continue
            att = raw.attachment
            size = len(raw.payload) + len(raw.key) + (len(att) if att else 0)
            return Delivery(raw.key, message, raw.recv_ns, size)

    def try_recv(self) -> Delivery | None:
        """The next valid message if one is waiting, else None (never blocks)."""
        return self.recv(timeout=0.0)

    def drain(self, limit: int | None = None) -> list[Delivery]:
        """Every valid message waiting now (at most ``limit``), oldest first."""
        out: list[Delivery] = []
        while limit is None or len(out) < limit:
            got = self.try_recv()
            if got is None:
                break
            out.append(got)
        return out

    def latest(self) -> dict[str, Delivery]:
        """The newest waiting message per key (latest-wins view of a ring subscription)."""
        return {d.key: d for d in self.drain()}

    def __iter__(self) -> Iterator[Delivery]:
        while True:
            got = self.recv()
            if got is not None:
                yield got

    def pending(self) -> int:
        """Samples waiting in the queue."""
        return self._q.qsize()

    def close(self) -> None:
        """Undeclare the subscription."""
        self._sub.undeclare()

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
