"""The viewer: a Foxglove WebSocket server showing a live run from the bus, or a recording.

Bus messages (``replay.views.KINDS``) reach the viewer through a ``Node``, whose Zenoh callbacks
only hand samples to one bounded inbox (a full inbox drops and counts, never blocks), so a slow
viewer never slows the swarm; ``replay.views.RunView`` turns them into JSON topics, and the
Foxglove SDK serves those with their JSON schemas, buffering at most ``backlog`` messages per
WebSocket client (the oldest dropped first), so a stuck client never slows the viewer either.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from bus import keys
from bus.node import Node
from configs.errors import ConfigError
from configs.run import RunConfig
from replay.views import KINDS, REFERENCES, SCHEMAS, RunView, ViewMessage

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
STATS_PERIOD_S = 1.0
READY_FILE = ".view-ready"
SUBPROTOCOL = "foxglove.sdk.v1"
"""The WebSocket subprotocol the Foxglove SDK's server speaks (foxglove.websocket.v1 renamed)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ViewConfig:
    """How ``hamrl view`` serves a run."""

    host: str = "127.0.0.1"
    """Address the WebSocket server binds to (0.0.0.0 to be reached from other hosts)."""
    port: int = DEFAULT_PORT
    """TCP port of the WebSocket server (0 = a free port, printed at start)."""
    queue: int = 4096
    """Bus messages waiting for the viewer at most; more are dropped and counted."""
    backlog: int = 1024
    """Messages buffered per WebSocket client; a slow client loses the oldest first."""
    references: tuple[str, ...] = REFERENCES
    """Reference policies run on each finished episode's seed (empty: none)."""
    speed: float = 1.0
    """Playback speed of a recording relative to its recorded pace (0 = as fast as possible)."""
    loop: bool = False
    """Play a recording again from the start when it ends."""
    until_stop: bool = False
    """Exit when the run's ``ctl/stop`` arrives (how ``hamrl launch --view`` starts it)."""

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"view port={self.port} is not allowed: expected 0..65535")
        if self.queue < 1:
            raise ConfigError(f"view queue={self.queue} is not allowed: expected >= 1")
        if self.backlog < 1:
            raise ConfigError(f"view backlog={self.backlog} is not allowed: expected >= 1")
        if self.speed < 0:
            raise ConfigError(f"view speed={self.speed} is not allowed: expected >= 0")
        bad = [r for r in self.references if r not in REFERENCES]
        if bad:
            raise ConfigError(
                f"view references {bad} are not allowed: expected some of {', '.join(REFERENCES)}"
            )


def _first_subscription(first: threading.Event) -> Any:
    """A server listener that sets ``first`` when any client first subscribes (so a recording
    waits for its viewer); the SDK's own listener gives the other callbacks."""
    from foxglove.websocket import ServerListener

    class FirstSubscription(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            first.set()

    return FirstSubscription()


class FoxgloveSink:
    """The WebSocket server with one JSON channel per view topic, in a context of its own."""

    def __init__(self, cfg: ViewConfig, name: str) -> None:
        import foxglove

        self.subscribed = threading.Event()
        """Set once a client has subscribed to a channel."""
        self.context = foxglove.Context()
        self.channels = {
            topic: foxglove.Channel(topic, schema=schema, context=self.context)
            for topic, schema in SCHEMAS.items()
        }
        self.server = foxglove.start_server(
            name=name,
            host=cfg.host,
            port=cfg.port,
            context=self.context,
            message_backlog_size=cfg.backlog,
            server_listener=_first_subscription(self.subscribed),
        )
        self.port = int(self.server.port)
        host = "127.0.0.1" if cfg.host in ("", "0.0.0.0") else cfg.host
        self.url = f"ws://{host}:{self.port}"
        """``ws://host:port`` to open in Foxglove."""
        self.published = 0

    def publish(self, message: ViewMessage) -> None:
        """Log one view message on its channel (never blocks: the SDK queues per client)."""
        self.channels[message.topic].log(message.message, log_time=message.log_time)
        self.published += 1

    def close(self) -> None:
        """Stop the server and close the channels (clients see the topics go)."""
        self.server.stop()
        for channel in self.channels.values():
            channel.close()


def _stop_on_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT/SIGTERM set ``stop`` (main thread only); returns the restorer."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore


def _write_ready(path: Path | None, sink: FoxgloveSink, source: str) -> None:
    if path is not None:
        body = {"pid": os.getpid(), "port": sink.port, "url": sink.url, "source": source}
        path.write_text(json.dumps(body))


def subscriptions(cfg: RunConfig) -> list[str]:
    """The key expressions a live view subscribes to (no weights, no per-UAV observations)."""
    run = cfg.bus.run
    reports = [keys.group_reports(run, g) for g in range(cfg.env.n_groups)]
    return [
        keys.step(run),
        *reports,
        keys.all_group_msgs(run),
        keys.all_ctl(run),
        keys.all_stats(run),
    ]


def serve_live(
    run_cfg: RunConfig,
    cfg: ViewConfig,
    *,
    ready_file: Path | None = None,
    stop: threading.Event | None = None,
    on_start: Callable[[FoxgloveSink], None] | None = None,
) -> dict[str, int]:
    """Serve the run ``run_cfg.bus.run`` from the bus until stopped; return the counters."""
    stop = stop or threading.Event()
    restore = _stop_on_signals(stop)
    view = RunView(run_cfg, cfg.references)
    stop_key = keys.ctl(run_cfg.bus.run, "stop")
    try:
        with Node(run_cfg.bus, "view", inbox_size=cfg.queue) as node:
            sink = FoxgloveSink(cfg, f"hamrl view {run_cfg.bus.run}")
            try:
                for key in subscriptions(run_cfg):
                    node.subscribe(key, "bus")
                node.token(keys.alive(run_cfg.bus.run, "view", str(os.getpid())))
                _write_ready(ready_file, sink, f"bus run {run_cfg.bus.run}")
                if on_start:
                    on_start(sink)
                next_stats = time.monotonic()
                while not stop.is_set():
                    if time.monotonic() >= next_stats:
                        next_stats = time.monotonic() + STATS_PERIOD_S
                        dropped = node.stats.totals()["dropped"]
                        sink.publish(view.stats_message({"dropped": dropped}, time.time_ns()))
                    item = node.next(0.2)
                    if item is None:
                        continue
                    _, key, payload = item
                    for message in view.feed(key, payload, time.time_ns()):
                        sink.publish(message)
                    if cfg.until_stop and key == stop_key:
                        break
            finally:
                sink.close()
            counts = {**view.counters, "dropped": node.stats.totals()["dropped"]}
    finally:
        restore()
    log.info("view stopped: %s", json.dumps(counts))
    return counts


def _paced(messages: Iterator[Any], speed: float, stop: threading.Event) -> Iterator[Any]:
    """Recorded messages at their recorded pace divided by ``speed`` (0: no waiting)."""
    first = start = None
    for m in messages:
        if stop.is_set():
            return
        if speed > 0:
            if first is None:
                first, start = m.log_time, time.monotonic()
            assert start is not None
            wait = start + (m.log_time - first) / 1e9 / speed - time.monotonic()
            if wait > 0 and stop.wait(wait):
                return
        yield m


def serve_recording(
    path: str | Path,
    run_cfg: RunConfig | None,
    cfg: ViewConfig,
    *,
    ready_file: Path | None = None,
    stop: threading.Event | None = None,
    on_start: Callable[[FoxgloveSink], None] | None = None,
) -> dict[str, int]:
    """Serve an MCAP recording (its ``hamrl.config`` unless ``run_cfg`` is given) until stopped;
    return the counters. Playing starts when a client first subscribes, and goes again from the
    start with ``loop``; after the end the server stays up (what a client received stays)."""
    from replay.reader import McapLog
    from replay.verify import recorded_config

    stop = stop or threading.Event()
    run_cfg = run_cfg or recorded_config(path)
    restore = _stop_on_signals(stop)
    wanted = _kind_filter()
    RunView(run_cfg, cfg.references)  # a config the view cannot use fails before serving
    totals: dict[str, int] = {}
    try:
        sink = FoxgloveSink(cfg, f"hamrl view {Path(path).name}")
        try:
            _write_ready(ready_file, sink, f"recording {path}")
            if on_start:
                on_start(sink)
            while not (stop.is_set() or sink.subscribed.wait(0.2)):
                pass
            plays = 0
            while not stop.is_set() and (plays == 0 or cfg.loop):
                view = RunView(run_cfg, cfg.references)
                for m in _paced(McapLog(path).messages(wanted), cfg.speed, stop):
                    for message in view.feed(m.topic, m.data, m.log_time):
                        sink.publish(message)
                sink.publish(view.stats_message({}, time.time_ns()))
                plays += 1
                for name, value in view.counters.items():
                    totals[name] = totals.get(name, 0) + value
            stop.wait()
        finally:
            sink.close()
    finally:
        restore()
    log.info("view of %s done: %s", path, json.dumps(totals))
    return totals


def _kind_filter() -> Callable[[str], bool]:
    def wanted(topic: str) -> bool:
        try:
            return keys.kind_of(topic) in KINDS
        except Exception:  # the recorder's own channels and foreign topics
            return False

    return wanted


# ---------------------------------------------------------------------------- beside a launch
def view_command(config: Path, port: int, ready_file: Path) -> list[str]:
    """The argv of the ``hamrl view`` process that ``hamrl launch --view`` starts (a stale
    ready file of an earlier run in the same folder is removed, so ``wait_ready`` sees this one's).
    """
    ready_file.unlink(missing_ok=True)
    return [
        sys.executable,
        "-m",
        "agents.cli",
        "view",
        "--config",
        str(config),
        "--port",
        str(port),
        "--until-stop",
        "--ready-file",
        str(ready_file),
    ]


def wait_ready(ready_file: Path, alive: Callable[[], bool], timeout_s: float = 30.0) -> str | None:
    """The viewer's URL once its ready file appears; None (logged) if it died or took too long:
    the swarm goes on without a viewer rather than waiting on one."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError, KeyError):
            url = str(json.loads(ready_file.read_text())["url"])
            log.info(
                "view: Foxglove WebSocket at %s (Foxglove: Open connection, "
                "Foxglove WebSocket, this URL)",
                url,
            )
            return url
        if not alive():
            break
        time.sleep(0.05)
    log.warning("view did not start; the swarm runs without it (see logs/view.log)")
    return None
