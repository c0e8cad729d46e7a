"""Loopback fixtures for the replay tests: a router process and a publisher process, and what
each chunk of a recording holds as the ``mcap`` library reads it.

Real processes on real Zenoh sessions (tcp/127.0.0.1, multicast scouting off); every process is
started in its own session group so a test can kill it and everything it started. The processes
are this file run as a script (``fixture("router", ...)``, ``fixture("publish", ...)``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import numpy as np

from bus import codec, keys, messages
from bus.session import free_port, open_session, wait_port
from configs.bus import BusConfig

REPO = Path(__file__).resolve().parent.parent


def python(*args: str) -> list[str]:
    """argv of this interpreter running ``args``."""
    return [sys.executable, *args]


def fixture(*args: str) -> list[str]:
    """argv of a fixture process: this file with ``router ...`` or ``publish ...``."""
    return python(str(Path(__file__).resolve()), *args)


def start(argv: Sequence[str], **popen: object) -> subprocess.Popen[bytes]:
    """Start a process in its own session, in the repository root."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen(  # type: ignore[call-overload, no-any-return]
        list(argv), cwd=REPO, env=env, start_new_session=True, **popen
    )


def kill(proc: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` to the process group of ``proc`` (ignoring one that is gone)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)


class Router:
    """A Zenoh router process on a free loopback port; ``endpoint`` is what clients connect to."""

    def __init__(self, timeout_s: float = 20.0) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.timeout_s = timeout_s
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Router:
        self.proc = start(fixture("router", "--port", str(self.port)))
        if not wait_port("127.0.0.1", self.port, self.timeout_s):
            raise TimeoutError(f"nothing listens on 127.0.0.1:{self.port} after {self.timeout_s} s")
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.proc is not None:
            kill(self.proc, signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                kill(self.proc)
                self.proc.wait(5)

    def bus(self, mode: str = "client") -> BusConfig:
        """A bus config connecting to this router."""
        return BusConfig(mode=mode, connect=(self.endpoint,))


@dataclasses.dataclass(frozen=True)
class ChunkContents:
    """One chunk of a complete recording as the official ``mcap`` library reads it."""

    start: int
    end: int
    """Byte range of the chunk record."""
    records: int
    """Offset where its compressed records begin (after its fixed fields and length)."""
    messages: list[tuple[int, str, bytes]]
    """(channel id, topic, payload) of its messages, in order."""
    declares: set[int]
    """Channel ids declared in it."""
    uses: set[int]
    """Channel ids of its messages."""


def chunks_of(path: Path) -> list[ChunkContents]:
    """Every chunk of a complete recording, in file order (read with the ``mcap`` library)."""
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    raw = path.read_bytes()
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None, f"{path} has no summary"
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(index.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            assert isinstance(chunk, Chunk)
            records = breakup_chunk(chunk, validate_crc=True)
            start = index.chunk_start_offset
            name_len = int.from_bytes(raw[start + 37 : start + 41], "little")
            found = [r for r in records if isinstance(r, Message)]
            out.append(
                ChunkContents(
                    start=start,
                    end=start + index.chunk_length,
                    records=start + 41 + name_len + 8,
                    messages=[
                        (m.channel_id, summary.channels[m.channel_id].topic, m.data) for m in found
                    ],
                    declares={r.id for r in records if isinstance(r, Channel)},
                    uses={m.channel_id for m in found},
                )
            )
    return out


def declared_outside_chunks(path: Path) -> dict[int, int]:
    """Channel id -> offset of its first Channel record outside any chunk (a complete file)."""
    raw = path.read_bytes()
    out: dict[int, int] = {}
    offset = 8
    while offset + 9 <= len(raw):
        opcode, length = struct.unpack_from("<BQ", raw, offset)
        if opcode == 0x02:  # footer
            break
        if opcode == 0x04:
            out.setdefault(struct.unpack_from("<H", raw, offset + 9)[0], offset)
        offset += 9 + length
    return out


def act_payload(seq: int, uav: int = 0) -> bytes:
    """A small, valid ``act`` message with sequence ``seq``."""
    msg = messages.Act(uav=uav, episode=0, t=seq, action=seq % 5)
    return codec.encode(msg, seq=seq, sender=f"uav-{uav}", ts=time.time_ns())


def step_payload(seq: int, run: str, n: int = 12, d: int = 24, m: int = 3, seed: int = 0) -> bytes:
    """A ``step`` message of swarm shape (N UAVs, D observation values, M groups)."""
    rng = np.random.default_rng(seq)
    msg = messages.Step(
        run=run,
        episode=seq // 40,
        seed=seed,
        t=seq % 40,
        obs=rng.random((n, d), dtype=np.float32),
        mask=np.ones((n, n + 1), bool),
        action=rng.integers(0, n + 1, n),
        reward=float(rng.random()),
        done=seq % 40 == 39,
        msg=rng.random((m, 8), dtype=np.float32),
        msg_age=np.zeros(m, np.int64),
        metrics={"reward": 1.0} if seq % 40 == 39 else {},
    )
    return codec.encode(msg, seq=seq, sender="world", ts=time.time_ns())


def _router(port: int) -> None:
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    bus = BusConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",))
    with open_session(bus):
        while not stop["flag"]:
            time.sleep(0.1)


def _write_atomic(path: Path, sent: list[tuple[int, int]]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(sent))
    tmp.replace(path)


def _publish(args: argparse.Namespace) -> None:
    import zenoh

    bus = BusConfig(mode="client", connect=(args.connect,))
    key = keys.step(args.run) if args.kind == "step" else keys.act(args.run, 0)
    sent: list[tuple[int, int]] = []
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    with open_session(bus) as session:
        pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        if args.wait_for:
            deadline = time.monotonic() + 20
            while not Path(args.wait_for).exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # the recorder's subscription travels to the router
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        encode = act_payload if args.kind == "act" else (lambda s: step_payload(s, args.run))
        ready = [encode(seq) for seq in range(args.count)] if args.pre_encode else None
        t0 = time.monotonic()
        for seq in range(args.count):
            if stop["flag"]:
                break
            if period:
                delay = t0 + seq * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if ready is not None:
                payload = ready[seq]
            elif args.kind == "act":
                payload = act_payload(seq)
            else:
                payload = step_payload(seq, args.run)
            pub.put(payload)
            if args.log:
                sent.append((seq, time.time_ns()))
            if args.log and seq % 50 == 0:
                _write_atomic(Path(args.log), sent)
        time.sleep(args.linger)
        pub.undeclare()
    if args.log:
        _write_atomic(Path(args.log), sent)


def main(argv: Sequence[str] | None = None) -> int:
    """``python tests/replay_fixtures.py router|publish ...`` (fixture processes)."""
    p = argparse.ArgumentParser(prog="replay_fixtures")
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("router")
    r.add_argument("--port", type=int, required=True)
    q = sub.add_parser("publish")
    q.add_argument("--connect", required=True)
    q.add_argument("--run", default="test")
    q.add_argument("--count", type=int, default=1000)
    q.add_argument("--rate", type=float, default=0.0, help="messages per second (0 = flat out)")
    q.add_argument("--kind", choices=["act", "step"], default="act")
    q.add_argument("--log", default=None, help="write [(seq, sent ns)] here")
    q.add_argument("--wait-for", default=None, help="start once this file exists")
    q.add_argument("--linger", type=float, default=0.5)
    q.add_argument("--pre-encode", action="store_true", help="encode every message before sending")
    args = p.parse_args(argv)
    if args.what == "router":
        _router(args.port)
    else:
        _publish(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
