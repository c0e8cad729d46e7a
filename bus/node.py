"""``Node``: one process's endpoint on the bus, the only one (every process, tool and test).

A node owns its Zenoh session (``bus.session``), one typed ``Publisher`` per key (``bus.pubsub``:
the kind's QoS preset, the key's sequence number, the bandwidth budget with one encode per message)
and its counters (``bus.stats``, published on ``stats/<name>`` every ``bus.stats_period_s`` from
``next``). Two ways to receive:
- ``subscribe(key, tag)`` / ``watch_alive(key)``: the process's one bounded inbox. Zenoh callbacks
  only hand the raw sample over (a full inbox is a counted drop); the process's own loop takes
  ``next``, decodes (bad payloads dropped and counted) and acts. Liveliness changes arrive through
  the same inbox, so a process has one place to wait on. ``next(timeout, tag=T, count=k)`` on an
  empty inbox sleeps until k items tagged T (or one item of another tag) have arrived: a process
  that waits for a known number of messages (a UAV for its mates' reports, the world for the
  actions) is woken once for them, not once per message.
- ``subscription(key_expr, ...)``: a ``Subscriber`` with its own ring/fifo queue (tools, tests,
  benches that read one stream).
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import logging
import threading
import time
from typing import Any

import zenoh

from bus import codec, keys, messages
from bus.budget import Budget
from bus.errors import DecodeError
from bus.liveliness import LivelinessWatcher
from bus.pubsub import Publisher, Subscriber
from bus.session import open_session
from bus.stats import StatsRegistry
from configs.bus import BudgetConfig, BusConfig

log = logging.getLogger(__name__)

ALIVE = "__alive__"
LINGER_S = 0.3  # seconds a closing node lets Zenoh's queue drain after its last put


class Node:
    """A process's bus endpoint (sender id ``name``); a context manager that closes the session.

    ``budget`` (a config or a shared ``Budget``) charges the report and msg keys this node
    publishes; without one nothing is charged.
    """

    def __init__(
        self,
        cfg: BusConfig,
        name: str,
        *,
        inbox_size: int = 10_000,
        budget: BudgetConfig | Budget | None = None,
        **session_overrides: Any,
    ) -> None:
        self.cfg = cfg
        self.name = name
        self.budget = Budget(budget) if isinstance(budget, BudgetConfig) else budget
        self.session: zenoh.Session = open_session(cfg, **session_overrides)
        # The inbox: a deque (an append or a popleft is one C call, safe across threads) and a
        # gate, a C lock held while the owner may sleep and released by the Zenoh callback that
        # completes what the owner waits for (docs/perf.md: a wake-up per message dominated a
        # UAV's CPU). The bound is checked before each append (a full inbox is a counted drop).
        self.inbox: collections.deque[tuple[str, str, Any]] = collections.deque()
        self.inbox_size = inbox_size
        self._gate = threading.Lock()
        self._gate.acquire()  # closed: the owner's acquire sleeps until a callback opens it
        # what a sleeping ``next`` waits for: items tagged ``_want_tag`` until the arrival counter
        # reaches ``_want_until`` (``next`` on an itertools.count is one atomic C call, so no
        # arrival is lost between Zenoh's callback threads)
        self._want_tag: str | None = None
        self._want_until = 0
        self._arrivals = itertools.count()
        self.stats = StatsRegistry()
        self._pubs: dict[str, Publisher] = {}
        self._keep: list[Any] = []
        self._next_stats = time.monotonic() + cfg.stats_period_s
        self._last_put = float("-inf")

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (after letting recent puts drain)."""
        if time.monotonic() - self._last_put < LINGER_S:
            # Zenoh sends queued puts from its own threads; closing right after a put can drop
            # what is still queued (a process's last step record or stop message).
            time.sleep(LINGER_S)
        for item in reversed(self._keep):
            with contextlib.suppress(Exception):  # closing anyway; the session close follows
                _close(item)
        self._keep.clear()
        self._pubs.clear()
        if not self.session.is_closed():
            self.session.close()

    # ------------------------------------------------------------------ receive
    def _hand_off(self, tag: str, key: str, payload: Any) -> None:
        inbox = self.inbox
        if len(inbox) >= self.inbox_size:
            self.stats.get(key).dropped += 1  # a full inbox: counted, never blocking Zenoh
            return
        inbox.append((tag, key, payload))  # before the want is read: see ``next``
        if tag == self._want_tag and next(self._arrivals) < self._want_until:
            return  # the owner sleeps on until the rest of what it waits for arrives
        self._open_gate()

    def _open_gate(self) -> None:
        gate = self._gate
        if gate.locked():
            try:  # noqa: SIM105 - a hot path: try is cheaper than contextlib.suppress
                gate.release()
            except RuntimeError:  # opened meanwhile by another callback: one wake suffices
                pass

    def subscribe(self, key: str, tag: str, *, remote_only: bool = False) -> None:
        """Deliver samples on ``key`` to the inbox as ``(tag, key, payload bytes)``;
        ``remote_only``: not this node's own puts (Zenoh filters them before any Python runs)."""

        hand_off = self._hand_off
        if "*" in key or "$" in key:

            def callback(sample: zenoh.Sample) -> None:
                hand_off(tag, str(sample.key_expr), sample.payload.to_bytes())

        else:  # one key: every sample carries it

            def callback(sample: zenoh.Sample) -> None:
                hand_off(tag, key, sample.payload.to_bytes())

        origin = zenoh.Locality.REMOTE if remote_only else None
        self._keep.append(self.session.declare_subscriber(key, callback, allowed_origin=origin))

    def subscription(
        self,
        key_expr: str,
        *,
        kind: str | None = None,
        queue_kind: str | None = None,
        capacity: int | None = None,
        max_bytes: int | None = None,
    ) -> Subscriber:
        """A subscription with its own bounded queue (queue and capacity default to the kind's
        QoS preset), counted in this node's stats."""
        sub = Subscriber(
            self.session,
            key_expr,
            kind=kind,
            queue_kind=queue_kind,
            capacity=capacity,
            stats=self.stats,
            max_bytes=max_bytes,
        )
        self._keep.append(sub)
        return sub

    def watch_alive(self, key: str) -> None:
        """Deliver liveliness joins/losses on ``key`` as ``(ALIVE, key, True|False)``."""

        def callback(sample: zenoh.Sample) -> None:
            self._hand_off(ALIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(key, callback, history=True))

    def watch_liveliness(self, role: str | None = None) -> LivelinessWatcher:
        """A watcher of this run's joins and losses (of one role, or all) with its own queue."""
        watcher = LivelinessWatcher(self.session, self.cfg.run, role)
        self._keep.append(watcher)
        return watcher

    def token(self, key: str) -> None:
        """Declare this process's liveliness token."""
        self._keep.append(self.session.liveliness().declare_token(key))

    def decode(self, key: str, payload: bytes) -> messages.Message | None:
        """Decode or count the error and return None (a bad payload never stops the loop)."""
        stats = self.stats.get(key)
        stats.received += 1
        stats.received_bytes += len(payload)
        try:
            return codec.decode(payload, key=key)
        except DecodeError as exc:
            stats.decode_errors += 1
            log.warning("%s: dropped a bad message: %s", self.name, exc)
            return None

    def next(
        self, timeout_s: float, *, tag: str | None = None, count: int = 1
    ) -> tuple[str, str, Any] | None:
        """The next inbox item, or None after ``timeout_s``; publishes stats when they are due.

        On an empty inbox it sleeps until an item arrives, or, with ``tag`` and ``count`` > 1,
        until ``count`` items tagged ``tag`` or one item of another tag have (what the caller
        still waits for): one wake-up for a known number of messages. It may return earlier
        (an item, never a false timeout), so the caller re-checks what it waits for.
        """
        now = time.monotonic()
        if self.cfg.stats_period_s > 0 and now >= self._next_stats:
            self._next_stats = now + self.cfg.stats_period_s
            self.publish_stats()
        inbox = self.inbox
        if not inbox:
            deadline = now + max(timeout_s, 0.0)
            left = max(count, 1) if tag is not None else 1
            # close the gate first: an arrival while nobody waited left it open, and that item
            # is gone or in the inbox (looked at below), so its opening would only wake this
            # wait before what it waits for. An arrival from here on opens it again or counts
            # toward the want; after a wake the acquire below already holds it.
            self._gate.acquire(blocking=False)
            while not inbox:
                # publish the want, then look again: an item appended before the callback read
                # the want is seen here; one appended after it counts toward the want (the k-th
                # arrival from now draws base + k from the counter). A stale, smaller target
                # can only wake the owner early, never late.
                self._want_until = next(self._arrivals) + left
                self._want_tag = tag
                if inbox:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._gate.acquire(timeout=remaining)
            self._want_tag = None
        try:
            return inbox.popleft()
        except IndexError:
            return None

    # ------------------------------------------------------------------ send
    def publisher(self, key: str, kind: str | None = None) -> Publisher:
        """The publisher of ``key`` (one per key, made on first use, QoS by its kind)."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = Publisher(
                self.session, key, sender=self.name, kind=kind, budget=self.budget,
                stats=self.stats,
            )  # fmt: skip
            self._keep.append(pub)
        return pub

    def prepare(self, key: str, kind: str, wait_s: float) -> bool:
        """Declare the publisher of ``key`` now and wait up to ``wait_s`` until it matches a
        subscriber (a fresh publisher's first puts are dropped at the source, silently, until it
        has heard of the subscribers). Returns whether it matched."""
        pub = self.publisher(key, kind)
        deadline = time.monotonic() + wait_s
        while not pub.matched():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def publish(
        self,
        key: str,
        message: messages.Message,
        *,
        values: Any = None,
        notice: bool = False,
    ) -> int:
        """Encode once and put ``message`` on ``key`` under the budget; the bytes on the wire
        (payload + key), 0 when the budget skipped it (counted).

        ``values`` are a group message's unquantised values, from which a degraded copy is
        re-quantised; ``notice`` marks an announcement without payload (a budget skip's notice):
        never charged, its bytes counted under ``<key>/notice``.
        """
        nbytes = self.publisher(key, message.kind).put(message, values=values, notice=notice)
        if nbytes:
            self._last_put = time.monotonic()
        return nbytes

    def stats_message(self, extra: dict[str, dict[str, int]] | None = None) -> messages.Stats:
        """This process's per-key counters (plus the budget's under ``budget/<link>``)."""
        per_key = self.stats.snapshot()
        if self.budget is not None:
            for link, counters in self.budget.snapshot().items():
                per_key[f"budget/{link}"] = counters
        per_key.update(extra or {})
        return messages.Stats(process=self.name, per_key=per_key)

    def publish_stats(self, extra: dict[str, dict[str, int]] | None = None) -> None:
        """Publish this process's per-key counters (the launcher shows them)."""
        with contextlib.suppress(Exception):  # stats are best effort; never stop the process
            self.publish(keys.stats(self.cfg.run, self.name), self.stats_message(extra))


def _close(item: Any) -> None:
    """Close one of the node's own objects, or undeclare a Zenoh one."""
    if isinstance(item, (Publisher, Subscriber, LivelinessWatcher)):
        item.close()
    else:
        item.undeclare()
