"""Republish a recording onto a bus with its recorded timing (``replay play``)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh
from tqdm import tqdm

from bus import keys
from replay.errors import ReplayError
from replay.reader import McapLog, RecordedMessage
from replay.topics import TopicFilter

log = logging.getLogger(__name__)
MATCH_WAIT_S = 2.0  # seconds a play may wait, in all, for new keys to match subscribers
LINGER_S = 1.0  # seconds to let Zenoh's queue drain after the last put


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlayOptions:
    """How to play: speed, looping, selection, time window, start paused, target run."""

    rate: float = 1.0
    """Speed factor of the recorded timing (2 = twice as fast)."""
    loop: bool = False
    """Start over at the end until interrupted."""
    topics: TopicFilter = dataclasses.field(default_factory=TopicFilter)
    start_offset_s: float = 0.0
    """Skip this many seconds from the start of the recording."""
    until_s: float | None = None
    """Stop at this many seconds from the start of the recording (None = the end)."""
    paused: bool = False
    """Start paused (space on a terminal, or SIGUSR1, resumes)."""
    run: str | None = None
    """Publish under this run id instead of the recorded one (payloads are unchanged)."""

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ReplayError(f"--rate {self.rate!r} is not allowed: expected a factor > 0")
        if self.start_offset_s < 0:
            raise ReplayError(
                f"--start-offset {self.start_offset_s!r} is not allowed: expected >= 0"
            )
        if self.until_s is not None and self.until_s <= self.start_offset_s:
            raise ReplayError(
                f"--until {self.until_s!r} is not allowed: expected > --start-offset "
                f"({self.start_offset_s})"
            )
        if self.run is not None:
            keys.base(self.run)  # validates the run id (raises KeyExprError, a HamrlError)


@dataclasses.dataclass
class PlayCounts:
    """What a play did."""

    published: int = 0
    skipped: int = 0
    """Messages outside the selection or the time window, or not bus traffic."""
    loops: int = 0
    max_late_ms: float = 0.0
    """Largest delay of a publish behind its scheduled time."""


def retarget(topic: str, run: str | None) -> str:
    """``topic`` under run ``run`` (unchanged when ``run`` is None)."""
    return topic if run is None else keys.with_run(topic, run)


class Player:
    """Plays one file through an open session; ``pause()``, ``resume()``, ``stop()`` any time."""

    def __init__(self, session: zenoh.Session, path: str | Path, options: PlayOptions) -> None:
        self.session = session
        self._match_budget_s = MATCH_WAIT_S
        self.path = Path(path)
        self.options = options
        self._running = threading.Event()
        if not options.paused:
            self._running.set()
        self._stopped = threading.Event()
        self._publishers: dict[str, Any] = {}
        self.counts = PlayCounts()
        McapLog(self.path)  # fail early on a missing file

    @property
    def paused(self) -> bool:
        """True while paused."""
        return not self._running.is_set()

    def pause(self) -> None:
        """Hold publishing; the recorded timing resumes where it stopped."""
        self._running.clear()

    def resume(self) -> None:
        """Continue after ``pause``."""
        self._running.set()

    def toggle(self) -> None:
        """Pause if playing, resume if paused."""
        if self.paused:
            self.resume()
        else:
            self.pause()

    def stop(self) -> None:
        """End the play at the next message."""
        self._stopped.set()
        self._running.set()

    def _selected(self) -> Iterator[RecordedMessage]:
        opts = self.options
        log_file = McapLog(self.path)
        first: int | None = None
        for m in log_file.messages():
            if first is None and keys.is_bus_key(m.topic):
                first = m.log_time
            if first is None:
                self.counts.skipped += 1
                continue
            offset_s = (m.log_time - first) / 1e9
            if opts.until_s is not None and offset_s > opts.until_s:
                break
            if (
                offset_s < opts.start_offset_s
                or not keys.is_bus_key(m.topic)
                or not opts.topics(m.topic)
            ):
                self.counts.skipped += 1
                continue
            yield m
        if log_file.damage is not None:
            log.warning("%s: %s (played every intact record)", self.path, log_file.loss.short())

    def _publisher(self, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            self._await_subscribers(pub)
        return pub

    def _await_subscribers(self, pub: Any) -> None:
        """Give a new publisher time to learn of the subscribers already there.

        A fresh session's first puts can go out before the router has told it who listens, and
        Zenoh then drops them at the source (silently). Each new key waits until it matches a
        subscriber, from a budget of MATCH_WAIT_S per play, so playing to nobody costs at most
        that once.
        """
        deadline = time.monotonic() + self._match_budget_s
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.005)
        self._match_budget_s = max(0.0, deadline - time.monotonic())

    def _wait_until(self, due_ns: int) -> int:
        """Sleep until monotonic ``due_ns`` (shifted by pauses); returns the pause time added."""
        added = 0
        while True:
            if not self._running.is_set():
                t0 = time.monotonic_ns()
                self._running.wait()
                added += time.monotonic_ns() - t0
                due_ns += time.monotonic_ns() - t0
            delay = (due_ns - time.monotonic_ns()) / 1e9
            if delay <= 0 or self._stopped.is_set():
                return added
            if delay > 0.0002:  # below that, spin: sleep overshoots by more than it waits
                time.sleep(min(delay, 0.05))

    def play(self, progress: bool = False) -> PlayCounts:
        """Publish the selection with the recorded timing; loops if asked, until ``stop()``."""
        opts = self.options
        total = _message_total(self.path)
        bar = tqdm(total=total, unit="msg", disable=not progress, desc=self.path.name)
        try:
            while not self._stopped.is_set():
                start_ns: int | None = None
                origin = 0
                sent_this_loop = 0
                for m in self._selected():
                    if self._stopped.is_set():
                        break
                    if start_ns is None:
                        if not self._running.is_set():
                            self._running.wait()
                        start_ns, origin = time.monotonic_ns(), m.log_time
                    due = start_ns + int((m.log_time - origin) / opts.rate)
                    start_ns += self._wait_until(due)
                    due = start_ns + int((m.log_time - origin) / opts.rate)
                    late_ms = (time.monotonic_ns() - due) / 1e6
                    self.counts.max_late_ms = max(self.counts.max_late_ms, late_ms)
                    self._publisher(retarget(m.topic, opts.run)).put(m.data)
                    self.counts.published += 1
                    sent_this_loop += 1
                    bar.update(1)
                    if self.paused:
                        bar.set_postfix_str("paused")
                self.counts.loops += 1
                if not opts.loop or sent_this_loop == 0:
                    break
        finally:
            bar.close()
            if self._publishers:
                # Zenoh sends queued puts from its own threads: undeclaring (or closing the
                # session) right after the last put can drop what is still queued, which was seen
                # on a loaded machine. Give the queue time to drain.
                time.sleep(LINGER_S)
            for pub in self._publishers.values():
                with contextlib.suppress(Exception):  # a closed session has undeclared them
                    pub.undeclare()
            self._publishers.clear()
        return self.counts


def _message_total(path: Path) -> int | None:
    """The message count of a complete file's summary (for the progress bar), else None."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return (
            None
            if summary is None or summary.statistics is None
            else int(summary.statistics.message_count)
        )
    except Exception:  # a truncated file has no summary; the bar then counts without a total
        return None


@contextlib.contextmanager
def keyboard_controls(player: Player) -> Iterator[None]:
    """Space toggles pause on a terminal; SIGUSR1 toggles it anywhere (scripts, tests)."""
    previous = signal.signal(signal.SIGUSR1, lambda *_: player.toggle())
    if player.paused:  # said only once SIGUSR1 resumes: a script may wait for this line
        print(f"paused: kill -USR1 {os.getpid()} (or space) resumes", file=sys.stderr, flush=True)
    stop = threading.Event()
    thread = None
    restore = None
    if sys.stdin.isatty():
        import termios
        import tty

        fd = sys.stdin.fileno()
        old = termios.tcgetattr(fd)
        tty.setcbreak(fd)

        def restore_tty() -> None:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)

        restore = restore_tty

        def read_keys() -> None:
            while not stop.is_set():
                ready, _, _ = select.select([fd], [], [], 0.1)
                if ready and os.read(fd, 1) == b" ":
                    player.toggle()
                    state = "paused (space resumes)" if player.paused else "playing"
                    print(f"\r[{state}]", file=sys.stderr, flush=True)

        thread = threading.Thread(target=read_keys, name="play-keys", daemon=True)
        thread.start()
    try:
        yield
    finally:
        stop.set()
        if thread is not None:
            thread.join(1.0)
        if restore is not None:
            restore()
        signal.signal(signal.SIGUSR1, previous)
