"""One swarm process's endpoint on the bus: a session, typed publish, and one bounded inbox.

Zenoh callbacks only hand the raw sample to a bounded inbox (drops counted); the process's own
loop decodes (bad payloads dropped and counted) and acts. Liveliness changes arrive through the
same inbox, so a process has one place to wait on.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from typing import Any

import zenoh

from bus import codec
from bus.config import BusConfig
from bus.errors import DecodeError

log = logging.getLogger(__name__)

ALIVE = "__alive__"


def open_session(cfg: BusConfig) -> zenoh.Session:
    """A Zenoh session from the bus config (multicast scouting off unless asked)."""
    try:
        from bus.session import open_session as bus_open  # the bus layer's factory, when present

        return bus_open(cfg)  # type: ignore[no-any-return]
    except ImportError:
        pass
    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{cfg.mode}"')
    if cfg.connect:
        conf.insert_json5("connect/endpoints", str(list(cfg.connect)).replace("'", '"'))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", str(list(cfg.listen)).replace("'", '"'))
    conf.insert_json5("scouting/multicast/enabled", "true" if cfg.multicast_scouting else "false")
    if cfg.mode != "router":
        conf.insert_json5("timestamping/enabled", "true" if cfg.timestamping else "false")
    return zenoh.open(conf)


RELIABLE_KINDS = {"ctl", "step", "act", "weights", "obs", "report", "msg"}


class Node:
    """A process's bus endpoint; use as a context manager so the session is closed."""

    def __init__(self, cfg: BusConfig, name: str, inbox_size: int = 10_000) -> None:
        self.cfg = cfg
        self.name = name
        self.session = open_session(cfg)
        self.inbox: queue.Queue[tuple[str, str, Any]] = queue.Queue(maxsize=inbox_size)
        self.dropped = 0
        self.decode_errors = 0
        self.sent_bytes: dict[str, int] = {}
        self._seq: dict[str, int] = {}  # per key, so each topic's sequence is gap-free
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._keep: list[Any] = []

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for item in self._keep:
            try:
                item.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway; the session close follows
                pass
        self._keep.clear()
        self._pubs.clear()
        if not self.session.is_closed():
            self.session.close()

    # ------------------------------------------------------------------ receive
    def _hand_off(self, tag: str, key: str, payload: Any) -> None:
        try:
            self.inbox.put_nowait((tag, key, payload))
        except queue.Full:
            self.dropped += 1

    def subscribe(self, key: str, tag: str) -> None:
        """Deliver samples on ``key`` to the inbox as ``(tag, key, payload bytes)``."""

        def callback(sample: zenoh.Sample) -> None:
            self._hand_off(tag, str(sample.key_expr), sample.payload.to_bytes())

        self._keep.append(self.session.declare_subscriber(key, callback))

    def watch_alive(self, key: str) -> None:
        """Deliver liveliness joins/losses on ``key`` as ``(ALIVE, key, True|False)``."""

        def callback(sample: zenoh.Sample) -> None:
            self._hand_off(ALIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(key, callback, history=True))

    def token(self, key: str) -> None:
        """Declare this process's liveliness token."""
        self._keep.append(self.session.liveliness().declare_token(key))

    def decode(self, key: str, payload: bytes) -> codec.Message | None:
        """Decode or count the error and return None (a bad payload never stops the loop)."""
        try:
            return codec.decode(payload, key=key)
        except DecodeError as exc:
            self.decode_errors += 1
            log.warning("%s: dropped a bad message: %s", self.name, exc)
            return None

    def next(self, timeout_s: float) -> tuple[str, str, Any] | None:
        """The next inbox item, or None after ``timeout_s``."""
        try:
            return self.inbox.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None

    # ------------------------------------------------------------------ send
    def _publisher(self, key: str, kind: str) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            try:
                from bus.qos import publisher_options  # the bus layer's presets, when present

                options = publisher_options(kind)
            except ImportError:
                options = {
                    "congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE,
                    "express": kind in ("act", "msg", "obs", "report"),
                }
            pub = self._pubs[key] = self.session.declare_publisher(key, **options)
            self._keep.append(pub)
        return pub

    def publish(self, key: str, message: codec.Message) -> int:
        """Encode with this node's sender and the key's sequence number, put, return wire bytes."""
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        payload = codec.encode(message, seq=seq, sender=self.name, ts=time.time_ns())
        self._publisher(key, message.kind).put(payload)
        nbytes = len(payload) + len(key)
        self.sent_bytes[message.kind] = self.sent_bytes.get(message.kind, 0) + nbytes
        return nbytes


def wait_until(
    node: Node, handle: Callable[[str, str, Any], None], done: Callable[[], bool], deadline: float
) -> bool:
    """Feed inbox items to ``handle`` until ``done()`` or the monotonic ``deadline``; True if done."""
    while not done():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        item = node.next(left)
        if item is not None:
            handle(*item)
    return True
