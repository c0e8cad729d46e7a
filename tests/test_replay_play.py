"""Record then play on a real Zenoh router: same payloads, same order, recorded timing, controls."""

from __future__ import annotations

import queue
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from replay_fixtures import Router, act_payload, fixture, kill, python, start

from bus import keys
from bus.session import open_session
from configs.record import RecordConfig
from replay.errors import ReplayError
from replay.player import Player, PlayOptions
from replay.reader import McapLog
from replay.sink import STATS_TOPIC, McapSink
from replay.topics import TopicFilter

SRC, DST = "playsrc", "playdst"


@pytest.fixture(scope="module")
def router() -> Iterator[Router]:
    with Router() as r:
        yield r


class Collector:
    """A subscriber in the test process: (key, payload, monotonic ns) of every sample."""

    def __init__(self, router: Router, key_expr: str) -> None:
        self.got: list[tuple[str, bytes, int]] = []
        self.lock = threading.Lock()
        self.session = open_session(router.bus())
        self.sub = self.session.declare_subscriber(key_expr, self._on)
        time.sleep(0.3)

    def _on(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self.lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns()))

    def wait_for(self, n: int, timeout_s: float) -> list[tuple[str, bytes, int]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.got) >= n:
                    break
            time.sleep(0.02)
        with self.lock:
            return list(self.got)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _record_source(router: Router, tmp_path: Path) -> Path:
    """A real recorder records 300 act messages sent at 200 Hz."""
    out, ready = tmp_path / "src.mcap", tmp_path / "ready"
    rec = start(python("-m", "agents.cli", "record", "--run", SRC, "-o", str(out),
                       "--connect", router.endpoint, "--ready-file", str(ready)))  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        while not ready.exists():
            assert time.monotonic() < deadline and rec.poll() is None, "recorder did not start"
            time.sleep(0.05)
        argv = ["publish", "--connect", router.endpoint, "--run", SRC, "--count", "300"]
        pub = start(fixture(*argv, "--rate", "200", "--linger", "0.5"))
        assert pub.wait(30) == 0
        kill(rec, signal.SIGINT)
        assert rec.wait(10) == 0
    finally:
        kill(rec)
    return out


@pytest.mark.timeout(90)
def test_record_then_play_gives_same_payloads_in_order_at_recorded_rate(
    router: Router, tmp_path: Path
) -> None:
    source = _record_source(router, tmp_path)
    recorded = [m for m in McapLog(source).messages() if m.topic != STATS_TOPIC]
    assert len(recorded) == 300
    span_s = (recorded[-1].log_time - recorded[0].log_time) / 1e9
    collector = Collector(router, f"{keys.base(DST)}/**")
    try:
        player = start(python("-m", "agents.cli", "replay", "play", str(source), "--run", DST,
                              "--connect", router.endpoint), stdout=subprocess.PIPE)  # fmt: skip
        try:
            assert player.wait(60) == 0, "player failed"
        finally:
            kill(player)
        got = collector.wait_for(300, 10)
    finally:
        collector.close()
    assert [p for _, p, _ in got] == [m.data for m in recorded], "payloads differ or reordered"
    assert {k for k, _, _ in got} == {keys.act(DST, 0)}, "played under the wrong run id"
    played_s = (got[-1][2] - got[0][2]) / 1e9
    # timing: a player may run late on a loaded machine, but never ahead of the recording
    assert played_s >= 0.8 * span_s, f"played {span_s:.2f} s of traffic in {played_s:.2f} s"


def _synthetic(path: Path) -> list[tuple[str, int, bytes]]:
    """2 s of traffic at 100 Hz on act/0, act/1 and obs/0 with exact log times."""
    sink = McapSink(path, RecordConfig(), {})
    rows = []
    for i in range(200):
        t = 10**12 + i * 10**7
        for key in (keys.act(SRC, 0), keys.act(SRC, 1), keys.obs(SRC, 0)):
            data = act_payload(i)
            sink.write(key, t, t, i, data)
            rows.append((key, t, data))
    sink.close({})
    return rows


@pytest.mark.timeout(60)
def test_topics_start_offset_until_and_rate(router: Router, tmp_path: Path) -> None:
    rows = _synthetic(tmp_path / "syn.mcap")
    t0 = rows[0][1]
    want = [d for k, t, d in rows
            if k == keys.act(SRC, 0) and 0.5e9 <= t - t0 <= 1.5e9]  # fmt: skip
    collector = Collector(router, f"{keys.base(DST)}/**")
    try:
        with open_session(router.bus()) as session:
            options = PlayOptions(rate=10.0, topics=TopicFilter(topics=("uav/0/act",)),
                                  start_offset_s=0.5, until_s=1.5, run=DST)  # fmt: skip
            counts = Player(session, tmp_path / "syn.mcap", options).play()
        got = collector.wait_for(len(want), 10)
    finally:
        collector.close()
    assert counts.published == len(want) == 101
    assert [p for _, p, _ in got] == want


def _line_starting(proc: subprocess.Popen[bytes], prefix: bytes, timeout_s: float) -> bytes:
    """The first stderr line of ``proc`` that starts with ``prefix`` (b"" at EOF or timeout);
    the rest of its stderr is drained by a thread so the pipe never fills."""
    found: queue.Queue[bytes] = queue.Queue()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith(prefix):
                found.put(line)
        found.put(b"")

    threading.Thread(target=read, daemon=True).start()
    try:
        return found.get(timeout=timeout_s)
    except queue.Empty:
        return b""


@pytest.mark.timeout(60)
def test_paused_play_waits_for_sigusr1_and_loop_repeats(router: Router, tmp_path: Path) -> None:
    path = tmp_path / "syn.mcap"
    _synthetic(path)
    collector = Collector(router, f"{keys.base(DST)}/**")
    try:
        player = start(python("-m", "agents.cli", "replay", "play", str(path), "--run", DST,
                              "--connect", router.endpoint, "--paused", "--rate", "20",
                              "--topics", "uav/1/act"), stderr=subprocess.PIPE)  # fmt: skip
        try:
            # SIGUSR1 before the handler is in would kill it (exit -10): wait for its line
            said = _line_starting(player, b"paused:", 30)
            assert said, "the paused player never said it was paused"
            time.sleep(1.5)
            assert collector.wait_for(1, 0) == [], "a paused player published"
            kill(player, signal.SIGUSR1)
            assert player.wait(30) == 0
        finally:
            kill(player)
        assert len(collector.wait_for(200, 10)) == 200
        with open_session(router.bus()) as session:
            looping = Player(session, path, PlayOptions(rate=50.0, loop=True, run=DST,
                             topics=TopicFilter(topics=("uav/0/act",))))  # fmt: skip
            thread = threading.Thread(target=looping.play)
            thread.start()
            collector.wait_for(200 + 450, 30)
            looping.stop()
            thread.join(10)
        assert looping.counts.loops >= 2, looping.counts
    finally:
        collector.close()


def test_bad_play_options_are_one_line_replay_errors() -> None:
    with pytest.raises(ReplayError, match="--rate"):
        PlayOptions(rate=-1)
    with pytest.raises(ReplayError, match="--until"):
        PlayOptions(start_offset_s=2, until_s=1)
    with pytest.raises(ReplayError, match="regular expression"):
        TopicFilter(regex="(")
