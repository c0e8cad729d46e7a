"""Real Zenoh sessions on loopback: round trips, bad payloads, queues, budget, liveliness, ACL."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
from test_bus_codec import key_of, sample_messages

from bus import codec, keys, messages, security
from bus.errors import BusError
from bus.liveliness import JOIN, LOSS, Watchdog
from bus.node import Node
from bus.pubsub import Delivery
from bus.session import Router, open_session
from configs.bus import BudgetConfig, BusConfig

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(60)


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll ``cond`` until true; fail the test naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.01)
    pytest.fail(f"timed out after {timeout}s waiting for {what}")


@pytest.fixture(scope="module")
def router() -> Iterator[Router]:
    with Router(BusConfig(), port=0) as r:
        yield r


@pytest.fixture
def cfg(router: Router) -> BusConfig:
    run = "t" + uuid.uuid4().hex[:10]
    return BusConfig(connect=(router.endpoint,), run=run, stats_period_s=0, lease_ms=1000)


def connect(sub_bus: Node, pub_bus: Node, key: str, sub: object) -> None:
    """Wait until ``sub`` hears ``pub_bus`` on ``key`` (routes propagate asynchronously)."""
    ping = pub_bus.session.declare_publisher(key)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        ping.put(b"\x00")  # not a message: dropped and counted as a decode error
        time.sleep(0.02)
        if sub.pending() or sub.decode_errors:  # type: ignore[attr-defined]
            break
    else:
        pytest.fail(f"no route from publisher to subscriber on {key} within 10 s")
    time.sleep(0.05)
    sub.drain()  # type: ignore[attr-defined]
    sub.decode_errors = 0  # type: ignore[attr-defined]
    ping.undeclare()


def test_round_trip_every_kind_through_two_sessions(cfg: BusConfig) -> None:
    with (
        Node(cfg, "world-0") as a,
        Node(cfg, "recorder-0") as b,
        open_session(cfg) as external,
    ):
        sub = b.subscription(keys.run_prefix(cfg.run))
        plain: list[dict[str, object]] = []
        # an external session the project did not configure, decoding with plain msgpack
        ext_sub = external.declare_subscriber(
            "hamrl/**", lambda s: plain.append(msgpack.unpackb(s.payload.to_bytes()))
        )
        connect(b, a, keys.ctl(cfg.run, "ping"), sub)
        outgoing = [dataclasses.replace(m) for m in sample_messages()]
        for m in outgoing:
            key = key_of(m).replace("/r1/", f"/{cfg.run}/")
            if isinstance(m, messages.Step):
                m = dataclasses.replace(m, run=cfg.run)
            assert a.publish(key, m)
        got: list[messages.Message] = []
        wait_until(
            lambda: len(got.extend(d.message for d in sub.drain()) or got) >= 8,
            10,
            "8 messages of every kind",
        )
        # kinds travel at different priorities, so only the order within a kind is kept
        by_kind = {m.kind: m for m in got}
        assert sorted(by_kind) == sorted(m.kind for m in outgoing)
        for sent in outgoing:
            received = by_kind[sent.kind]
            for name, _ in messages.SCHEMA[sent.kind]:
                if name != "run":
                    assert codec._equal_value(getattr(received, name), getattr(sent, name)), name
            assert received.sender == "world-0" and received.ts > 0
        assert sub.decode_errors == 0
        wait_until(
            lambda: sum(isinstance(p, dict) for p in plain) >= 8,
            10,
            "the external session to hear every message",
        )
        kinds = {p["kind"] for p in plain if isinstance(p, dict)}
        assert set(messages.KINDS) <= kinds
        ext_sub.undeclare()


def test_malformed_and_oversized_dropped_counted_while_good_ones_arrive(cfg: BusConfig) -> None:
    key = keys.act(cfg.run, 1)
    with Node(cfg, "uav-1") as a, Node(cfg, "world-0") as b:
        sub = b.subscription(keys.all_acts(cfg.run), kind="act")
        connect(b, a, key, sub)
        errors0 = b.stats.get(key).decode_errors
        received0 = b.stats.get(keys.all_acts(cfg.run)).received
        pub = a.publisher(key)
        good = messages.Act(uav=1, episode=0, t=0, action=2)
        bad = [
            b"\xc1garbage",
            b"\x80" * (codec.MAX_BYTES["act"] + 1),  # oversized
            codec.encode(messages.Act(uav=2, episode=0, t=0, action=1)),  # speaks for uav 2
            codec.encode(messages.Ctl(command="x")),  # wrong kind for the key
            msgpack.packb(
                {
                    "v": 1,
                    "kind": "act",
                    "seq": 0,
                    "sender": "x",
                    "ts": 0,
                    "uav": 1,
                    "episode": 0,
                    "t": 0,
                    "action": float("nan"),
                }
            ),
        ]
        for i in range(3):
            for payload in bad:
                pub.put_bytes(payload)
            assert pub.put(dataclasses.replace(good, t=i))
        got: list[Delivery] = []
        wait_until(lambda: len(got.extend(sub.drain()) or got) >= 3, 10, "3 good actions")
        assert [d.message.t for d in got] == [0, 1, 2]  # type: ignore[attr-defined]
        wait_until(lambda: sub.decode_errors == 15, 5, "15 decode errors counted")
        assert b.stats.get(key).decode_errors - errors0 == 15
        assert b.stats.get(keys.all_acts(cfg.run)).received - received0 == 18


def test_bounded_queues_count_their_drops(cfg: BusConfig) -> None:
    key = keys.act(cfg.run, 1)
    with Node(cfg, "uav-1") as a, Node(cfg, "world-0") as b:
        ring = b.subscription(key, kind="act", queue_kind="ring", capacity=2)
        fifo = b.subscription(key, kind="act", queue_kind="fifo", capacity=3)
        connect(b, a, key, ring)
        fifo.drain()
        fifo.dropped = 0
        for t in range(10):
            a.publish(key, messages.Act(uav=1, episode=0, t=t, action=0))
        wait_until(lambda: ring.dropped + ring.pending() >= 10, 10, "ring to see 10")
        wait_until(lambda: fifo.dropped + fifo.pending() >= 10, 10, "fifo to see 10")
        assert [d.message.t for d in ring.drain()] == [8, 9]  # latest wins
        assert [d.message.t for d in fifo.drain()] == [0, 1, 2]  # bound: newest dropped
        assert (ring.dropped, fifo.dropped) == (8, 7)


def test_budget_bytes_equal_the_wire_and_degrade(cfg: BusConfig) -> None:
    key = keys.group_msg(cfg.run, 0)
    budget_cfg = BudgetConfig(
        inter_bytes_per_s=2000.0, burst_s=0.2, step_s=0.1, policy="degrade", bits=8, min_bits=2
    )  # 400-byte bucket
    with (
        Node(cfg, "uav-0", budget=budget_cfg) as a,
        Node(cfg, "uav-1") as b,
    ):
        sub = b.subscription(keys.all_group_msgs(cfg.run), kind="msg")
        connect(b, a, key, sub)
        values = np.linspace(-1, 1, 64, dtype=np.float32)
        sent = []
        for t in range(6):
            m = messages.GroupMsg.build(group=0, leader=0, episode=0, t=t, values=values, bits=8)
            sent.append(a.publish(key, m) > 0)
        assert a.budget is not None
        c = a.budget.counters["inter"]
        assert c.sent_msgs == sum(sent) and c.sent_msgs + c.skipped_msgs == 6
        assert c.degraded_msgs >= 1, "the bucket ran low: some messages went at fewer bits"
        got: list[Delivery] = []
        wait_until(
            lambda: len(got.extend(sub.drain()) or got) >= c.sent_msgs,
            10,
            "every sent group message",
        )
        assert sum(d.size for d in got) == c.sent_bytes, "budget bytes == bytes on the wire"
        assert a.stats.get(key).sent_bytes == c.sent_bytes
        bits = [d.message.bits for d in got]  # type: ignore[attr-defined]
        assert bits[0] == 8 and min(bits) < 8
        for d in got:
            err = np.abs(d.message.values() - values).max()  # type: ignore[attr-defined]
            assert err <= 2.0 / (2**d.message.bits - 1) / 2 + 1e-6  # type: ignore[attr-defined]


CHILD = textwrap.dedent(
    """
    import sys, time
    from configs.bus import BusConfig
    from bus import keys
    from bus.node import Node
    cfg = BusConfig(connect=(sys.argv[1],), run=sys.argv[2], stats_period_s=0, lease_ms=1000)
    with Node(cfg, "uav-7") as node:
        node.token(keys.alive(cfg.run, "uav", "7"))
        print("ready", flush=True)
        time.sleep(120)
    """
)


@pytest.mark.timeout(45)
def test_child_killed_with_sigkill_is_reported_lost(cfg: BusConfig, router: Router) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with Node(cfg, "launcher-0") as bus:
        watcher = bus.watch_liveliness(role="uav")
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, router.endpoint, cfg.run],
            stdout=subprocess.PIPE,
            env=env,
            start_new_session=True,
        )
        try:
            assert watcher.wait_for(JOIN, "uav", "7", timeout=20), "child never joined"
            assert ("uav", "7") in watcher.alive
            os.killpg(child.pid, signal.SIGKILL)
            assert watcher.wait_for(LOSS, "uav", "7", timeout=15), "SIGKILLed child not lost"
            assert ("uav", "7") not in watcher.alive
        finally:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=10)


def test_watchdog_reports_silent_processes() -> None:
    dog = Watchdog(deadline_s=0.5)
    dog.beat("uav-1", now_ns=0)
    dog.beat("uav-2", now_ns=400_000_000)
    assert dog.overdue(now_ns=450_000_000) == []
    assert dog.overdue(now_ns=600_000_000) == ["uav-1"]
    dog.forget("uav-1")
    assert dog.overdue(now_ns=2_000_000_000) == ["uav-2"]


@pytest.fixture(scope="module")
def secure_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Router, str]]:
    run = "sec" + uuid.uuid4().hex[:8]
    users = {"learner": "l-pw", "uav-1": "u1-pw", "uav-2": "u2-pw"}
    pw_file = security.write_password_file(tmp_path_factory.mktemp("auth") / "passwords", users)
    extra = security.router_security(pw_file, run=run, n_uavs=3)
    with Router(BusConfig(), port=0, extra=extra) as r:
        yield r, run


def test_wrong_password_cannot_connect(secure_router: tuple[Router, str]) -> None:
    router, run = secure_router
    cfg = BusConfig(connect=(router.endpoint,), run=run, user="uav-1", stats_period_s=0)
    with pytest.raises(BusError, match="cannot open"):
        open_session(cfg, password="wrong")
    with pytest.raises(BusError, match="HAMRL_TEST_NO_SUCH_VAR"):
        open_session(dataclasses.replace(cfg, password_env="HAMRL_TEST_NO_SUCH_VAR"))


def test_only_the_learner_publishes_weights(secure_router: tuple[Router, str]) -> None:
    router, run = secure_router
    cfg = BusConfig(connect=(router.endpoint,), run=run, stats_period_s=0)
    key = keys.weights(run)

    def open_as(user: str, pw: str, role: str, ident: str) -> Node:
        return Node(dataclasses.replace(cfg, user=user), f"{role}-{ident}", password=pw)

    with (
        open_as("learner", "l-pw", "learner", "learner") as learner,
        open_as("uav-1", "u1-pw", "uav", "1") as intruder,
        open_as("uav-2", "u2-pw", "uav", "2") as receiver,
    ):
        sub = receiver.subscription(key, kind="weights", queue_kind="fifo", capacity=100)
        w = messages.Weights(version=1, arrays={"w": np.ones(3, np.float32)})
        deadline = time.monotonic() + 10
        while not sub.pending():  # wait for the route from the learner
            learner.publish(key, w)
            time.sleep(0.05)
            assert time.monotonic() < deadline, "authorised learner's weights never arrived"
        sub.drain()
        for _ in range(5):
            forged = messages.Weights(version=99, arrays={"w": np.zeros(3, np.float32)})
            intruder.publish(key, forged)
        learner.publish(key, messages.Weights(version=2, arrays={"w": np.ones(3, np.float32)}))
        got: list[Delivery] = []
        wait_until(
            lambda: any(d.message.version == 2 for d in got.extend(sub.drain()) or got),  # type: ignore[attr-defined]
            10,
            "the learner's version 2",
        )
        time.sleep(0.3)
        got.extend(sub.drain())
        senders = {d.message.sender for d in got}
        assert senders == {"learner-learner"}, f"unauthorised weights were delivered: {senders}"
        # the same intruder may still publish its own act (ACL allows it)
        act_sub = learner.subscription(keys.act(run, 1), kind="act")
        deadline = time.monotonic() + 10
        while not act_sub.pending():
            intruder.publish(keys.act(run, 1), messages.Act(uav=1, episode=0, t=0, action=0))
            time.sleep(0.05)
            assert time.monotonic() < deadline, "uav-1 could not publish its own act"


SHM_PROBE = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from bus import keys, messages
    from bus.node import Node
    from configs.bus import BusConfig

    endpoint, run, shm = sys.argv[1], sys.argv[2], sys.argv[3] == "on"
    cfg = BusConfig(connect=(endpoint,), run=run, stats_period_s=0, shared_memory=shm)
    key = keys.weights(run)
    with Node(cfg, "learner-a") as a, Node(cfg, "uav-1") as b:
        sub = b.subscription(key, kind="weights", queue_kind="fifo", capacity=100)
        arrays = {"w": np.ones(64 * 1024, np.float32)}  # 256 kB: far above Zenoh's 3 kB threshold
        deadline = time.monotonic() + 10
        while not sub.pending() and time.monotonic() < deadline:
            a.publish(key, messages.Weights(version=1, arrays=arrays))
            time.sleep(0.05)
        assert sub.recv(timeout=5) is not None, "no weights arrived"
        maps = open("/proc/self/maps").read()
        print("shm" if ".zenoh" in maps else "no-shm")
    """
)


@pytest.mark.parametrize(("setting", "expect"), [("off", "no-shm"), ("on", "shm")])
def test_shared_memory_only_when_configured(cfg: BusConfig, setting: str, expect: str) -> None:
    # Zenoh's shared-memory transport maps a 16 MiB pool per publisher of large messages into
    # every receiver (the soak's UAV RSS step); bus.shared_memory = false keeps it out
    out = subprocess.run(
        [sys.executable, "-c", SHM_PROBE, cfg.connect[0], cfg.run, setting],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == expect


def _inbox_pair(cfg: BusConfig, key: str) -> tuple[Node, Node]:
    """A receiving node subscribed to ``key`` (tag "report") and a sending node, routed."""
    rx, tx = Node(cfg, "uav-1"), Node(cfg, "uav-2")
    rx.subscribe(key, "report")
    ping = tx.session.declare_publisher(key)
    deadline = time.monotonic() + 10
    while not rx.inbox:
        assert time.monotonic() < deadline, f"no route to {key} within 10 s"
        ping.put(b"\x00")
        time.sleep(0.02)
    time.sleep(0.05)
    rx.inbox.clear()
    ping.undeclare()
    return rx, tx


def test_next_sleeps_until_the_count_it_waits_for(cfg: BusConfig) -> None:
    """``next(tag=, count=k)`` on an empty inbox is woken by the k-th item, not the first: when
    it returns, the later ones are already in the inbox."""
    key = keys.report(cfg.run, 0, 2)
    rx, tx = _inbox_pair(cfg, key)
    with rx, tx:
        pub = tx.session.declare_publisher(key)

        def send() -> None:
            # send only once the waiter has published what it waits for and gone to sleep: an
            # item that came before the wait began would be returned at once (an inbox that is
            # not empty), which is not what this test is about
            deadline = time.monotonic() + 10
            while rx._want_tag != "report":
                assert time.monotonic() < deadline, "the waiter never began to wait"
                time.sleep(0.001)
            time.sleep(0.02)
            pub.put(b"a")
            pub.put(b"b")
            time.sleep(0.05)  # a waiter woken by the first items would return before "c"
            pub.put(b"c")

        sender = threading.Thread(target=send)
        sender.start()
        item = rx.next(10.0, tag="report", count=3)
        sender.join()
        assert item is not None and item[2] == b"a"
        assert [it[2] for it in rx.inbox] == [b"b", b"c"], "woken before the third item"
        pub.undeclare()


def test_next_wakes_for_another_tag_and_never_times_out_falsely(cfg: BusConfig) -> None:
    key = keys.report(cfg.run, 0, 2)
    rx, tx = _inbox_pair(cfg, key)
    with rx, tx:
        # an item of another tag wakes a waiter at once, whatever it still waits for
        threading.Timer(0.05, rx._hand_off, ("__alive__", "k", True)).start()
        item = rx.next(10.0, tag="report", count=4)
        assert item == ("__alive__", "k", True)
        # fewer items than the count before the deadline: the waiter returns them, not None
        tx.session.put(key, b"x")
        item = rx.next(0.5, tag="report", count=4)
        assert item is not None and item[2] == b"x"
        # nothing at all: None after the timeout, also with a stale open gate from above
        rx._open_gate()
        assert rx.next(0.1, tag="report", count=2) is None
        assert rx.next(0.05) is None
