"""Bus throughput and round trip: the bus layer (codec + budget + QoS) vs raw zenoh-python.

Two processes: this one publishes; a child (started with ``spawn``) hosts the router in its
Python session and receives (throughput) or echoes (round trip). Both layers use the very same
two processes, sessions, router, key, QoS and payload sizes; the raw receiver takes the payload
bytes of every sample, the bus receiver decodes and validates it. Each measurement is repeated
``--repeats`` times with raw and bus interleaved, and the best of each is kept (the machine is
shared: one burst lasts tens of milliseconds, so a single preemption would decide a single run;
see docs/perf.md). Prints a table, writes ``results/bench/bus_throughput.csv``, and prints one
JSON object as the last line.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bus import codec, keys, messages  # noqa: E402
from bus.budget import Budget  # noqa: E402
from bus.pubsub import Publisher, Subscriber  # noqa: E402
from bus.qos import preset  # noqa: E402
from bus.session import Router, open_session  # noqa: E402
from configs.bus import BudgetConfig, BusConfig  # noqa: E402

RUN = "bench"
SIZES = (100, 1000, 10000)
# raw: payload bytes only; codec: raw zenoh-python plus the codec (encode per put, validated
# decode on Zenoh's callback thread): the floor any Python layer with this wire format pays;
# bus: bus.pubsub's Publisher and Subscriber (budget, stats, the hand-off to the owner's thread)
LAYERS = ("raw", "codec", "bus")
# reports: the budgeted link class; BLOCK so neither path drops under load (fair comparison)
QOS = dataclasses.replace(preset("report"), congestion_control=preset("step").congestion_control)
KEY = keys.report(RUN, 0, 1)
PONG = keys.report(RUN, 0, 2)
BUDGET = BudgetConfig(intra_bytes_per_s=1e12, clock="wall")  # large: charged, never binding


def message_of(size: int) -> messages.Report:
    """A report whose encoded payload is about ``size`` bytes."""
    empty = len(
        codec.encode(
            messages.Report(uav=1, group=0, episode=0, t=0, state=np.zeros(0, np.float32)),
            seq=10**6,
            ts=10**18,
        )
    )
    n = max(0, (size - empty) // 4)
    return messages.Report(uav=1, group=0, episode=0, t=0, state=np.ones(n, np.float32))


def child(conn: Any, port: int) -> None:
    """Host the router, then serve the parent's commands: receive N or echo pings."""
    with Router(BusConfig(), port=port) as router:
        session = router.session
        conn.send(("ready", router.endpoint))
        while True:
            cmd = conn.recv()
            if cmd[0] == "quit":
                break
            what, layer, n = cmd
            if what == "recv":
                conn.send(_receive(session, layer, n))
            else:
                _echo(session, layer, n, conn)


def _receive(session: Any, layer: str, n: int) -> dict[str, float]:
    import threading

    count = 0
    first = last = 0.0
    done = threading.Event()
    if layer in ("raw", "codec"):
        decode = layer == "codec"

        def on_sample(sample: Any) -> None:
            nonlocal count, first, last
            payload = sample.payload.to_bytes()
            if decode:  # the floor: validated decode on Zenoh's thread, no hand-off
                codec.decode(payload, key=str(sample.key_expr), kind="report")
            count += 1
            now = time.perf_counter()
            if count == 1:
                first = now
            last = now
            if count >= n:
                done.set()

        sub = session.declare_subscriber(KEY, on_sample)
        _conn_ready()
        done.wait(timeout=30)
        sub.undeclare()
    else:
        bsub = Subscriber(session, KEY, kind="report", queue_kind="fifo", capacity=10**7)
        _conn_ready()
        deadline = time.monotonic() + 30
        while count < n and time.monotonic() < deadline:
            got = bsub.recv(timeout=0.5)
            if got is None:
                continue
            count += 1
            now = time.perf_counter()
            if count == 1:
                first = now
            last = now
        bsub.close()
    return {"count": count, "elapsed": last - first}


_READY: Any = None


def _conn_ready() -> None:
    if _READY is not None:
        _READY.send(("subscribed",))


def _echo(session: Any, layer: str, n: int, conn: Any) -> None:
    import zenoh

    if layer in ("raw", "codec"):
        sub = session.declare_subscriber(KEY, zenoh.handlers.FifoChannel(1024))
        pub = session.declare_publisher(PONG, **QOS.publisher_kwargs())
        conn.send(("subscribed",))
        for i in range(n):
            sample = sub.recv()
            payload = sample.payload.to_bytes()
            if layer == "codec":
                got = codec.decode(payload, key=str(sample.key_expr), kind="report")
                payload = codec.encode(
                    dataclasses.replace(got, uav=2), seq=i + 1, sender="echo", ts=time.time_ns()
                )
            pub.put(payload)
    else:
        bsub = Subscriber(session, KEY, kind="report", queue_kind="fifo", capacity=1024)
        bpub = Publisher(session, PONG, sender="echo", qos=QOS, budget=Budget(BUDGET))
        conn.send(("subscribed",))
        for _ in range(n):
            got = bsub.recv(timeout=10)
            if got is None:
                break
            bpub.put(dataclasses.replace(got.message, uav=2))  # type: ignore[arg-type]
        bpub.close()
        bsub.close()
    sub_closer = locals().get("sub")
    if sub_closer is not None:
        sub_closer.undeclare()


def _child_entry(conn: Any, port: int, express: bool) -> None:
    global _READY, QOS
    _READY = conn
    QOS = dataclasses.replace(QOS, express=express)
    child(conn, port)


def throughput(session: Any, conn: Any, layer: str, size: int, n: int) -> dict[str, float]:
    """Messages/s the child receives when this process publishes ``n`` as fast as it can."""
    msg = message_of(size)
    payload_len = len(codec.encode(msg))
    conn.send(("recv", layer, n))
    assert conn.recv() == ("subscribed",)
    time.sleep(0.3)  # let the subscription's route reach this session
    t0 = time.perf_counter()
    if layer == "raw":
        pub = session.declare_publisher(KEY, **QOS.publisher_kwargs())
        data = bytes(payload_len)
        for _ in range(n):
            pub.put(data)
    elif layer == "codec":  # the floor: encode each message, no budget, stats or checks
        pub = session.declare_publisher(KEY, **QOS.publisher_kwargs())
        for i in range(n):
            pub.put(codec.encode(msg, seq=i + 1, sender="bench", ts=time.time_ns()))
    else:
        bpub = Publisher(session, KEY, sender="bench", qos=QOS, budget=Budget(BUDGET))
        for _ in range(n):
            bpub.put(msg)
    send_s = time.perf_counter() - t0
    result = conn.recv()
    if layer == "bus":
        bpub.close()
    else:
        pub.undeclare()
    rate = result["count"] / result["elapsed"] if result["elapsed"] > 0 else 0.0
    return {
        "msgs_per_s": rate,
        "received": result["count"],
        "sent": n,
        "send_s": send_s,
        "payload_bytes": payload_len,
    }


def round_trip(session: Any, conn: Any, layer: str, size: int, n: int) -> dict[str, float]:
    """Round-trip times (ms) of ``n`` sequential pings echoed by the child."""
    import zenoh

    msg = message_of(size)
    conn.send(("echo", layer, n + 20))
    assert conn.recv() == ("subscribed",)
    time.sleep(0.3)
    rtts: list[float] = []
    if layer in ("raw", "codec"):
        sub = session.declare_subscriber(PONG, zenoh.handlers.FifoChannel(1024))
        pub = session.declare_publisher(KEY, **QOS.publisher_kwargs())
        time.sleep(0.2)
        data = bytes(len(codec.encode(msg)))
        for i in range(n + 20):
            t0 = time.perf_counter_ns()
            if layer == "codec":
                pub.put(codec.encode(msg, seq=i + 1, sender="bench", ts=time.time_ns()))
                got = sub.recv()
                codec.decode(got.payload.to_bytes(), key=str(got.key_expr), kind="report")
            else:
                pub.put(data)
                sub.recv()
            if i >= 20:  # warm-up
                rtts.append((time.perf_counter_ns() - t0) / 1e6)
        pub.undeclare()
        sub.undeclare()
    else:
        bsub = Subscriber(session, PONG, kind="report", queue_kind="fifo", capacity=1024)
        bpub = Publisher(session, KEY, sender="bench", qos=QOS, budget=Budget(BUDGET))
        time.sleep(0.2)
        for i in range(n + 20):
            t0 = time.perf_counter_ns()
            bpub.put(msg)
            if bsub.recv(timeout=10) is None:
                break
            if i >= 20:
                rtts.append((time.perf_counter_ns() - t0) / 1e6)
        bpub.close()
        bsub.close()
    q = statistics.quantiles(rtts, n=100) if len(rtts) > 2 else [float("nan")] * 99
    return {"rtt_p50_ms": statistics.median(rtts), "rtt_p99_ms": q[98], "pings": len(rtts)}


def _best(size: int, layer: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row: the best throughput run and the best round-trip run (same rule for both layers)."""
    fast = max(runs, key=lambda r: r["msgs_per_s"] if r["received"] == r["sent"] else -1.0)
    quick = min(runs, key=lambda r: r["rtt_p50_ms"])
    row: dict[str, Any] = {"size": size, "layer": layer}
    row.update({k: fast[k] for k in ("msgs_per_s", "received", "sent", "send_s", "payload_bytes")})
    row.update({k: quick[k] for k in ("rtt_p50_ms", "rtt_p99_ms", "pings")})
    row["all_msgs_per_s"] = " ".join(str(round(r["msgs_per_s"])) for r in runs)
    row["median_msgs_per_s"] = statistics.median(r["msgs_per_s"] for r in runs)
    row["lost"] = max(r["sent"] - r["received"] for r in runs)
    return row


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; the last printed line is one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--messages", type=int, default=20000, help="messages per size")
    parser.add_argument("--pings", type=int, default=500, help="round trips per size")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved runs; best kept")
    parser.add_argument("--out", default=str(ROOT / "results" / "bench"), help="CSV folder")
    parser.add_argument(
        "--express",
        choices=("preset", "on", "off"),
        default="preset",
        help="Zenoh express flag of both layers (preset: the report preset's; off: batched)",
    )
    args = parser.parse_args(argv)
    global QOS
    if args.express != "preset":
        QOS = dataclasses.replace(QOS, express=args.express == "on")
    from bus.session import free_port

    ctx = mp.get_context("spawn")
    parent_conn, child_conn = ctx.Pipe()
    proc = ctx.Process(
        target=_child_entry, args=(child_conn, free_port(), QOS.express), daemon=True
    )
    proc.start()
    rows: list[dict[str, Any]] = []
    try:
        tag, endpoint = parent_conn.recv()
        cfg = BusConfig(connect=(endpoint,), run=RUN)
        with open_session(cfg) as session:
            for size in SIZES:
                n = args.messages if size < 10000 else max(1, args.messages // 4)
                runs: dict[str, list[dict[str, Any]]] = {layer: [] for layer in LAYERS}
                for _ in range(max(1, args.repeats)):
                    for layer in LAYERS:
                        one = throughput(session, parent_conn, layer, size, n)
                        one.update(round_trip(session, parent_conn, layer, size, args.pings))
                        runs[layer].append(one)
                for layer in LAYERS:
                    row = _best(size, layer, runs[layer])
                    rows.append(row)
                    print(
                        f"{layer:>5} {size:>6} B: {row['msgs_per_s']:>10.0f} msg/s "
                        f"(recv {row['received']}/{row['sent']}; runs {row['all_msgs_per_s']}), "
                        f"rtt p50 {row['rtt_p50_ms']:.3f} ms p99 {row['rtt_p99_ms']:.3f} ms",
                        flush=True,
                    )
        parent_conn.send(("quit",))
    finally:
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "bus_throughput.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary: dict[str, Any] = {"bench": "bus_throughput"}
    for size in SIZES:
        raw = next(r for r in rows if r["size"] == size and r["layer"] == "raw")
        bus = next(r for r in rows if r["size"] == size and r["layer"] == "bus")
        floor = next(r for r in rows if r["size"] == size and r["layer"] == "codec")
        summary[f"{size}B"] = {
            "raw_msgs_per_s": round(raw["msgs_per_s"]),
            "codec_msgs_per_s": round(floor["msgs_per_s"]),
            "bus_msgs_per_s": round(bus["msgs_per_s"]),
            "codec_ratio": round(floor["msgs_per_s"] / raw["msgs_per_s"], 3)
            if raw["msgs_per_s"]
            else None,
            "bus_of_codec": round(bus["msgs_per_s"] / floor["msgs_per_s"], 3)
            if floor["msgs_per_s"]
            else None,
            "ratio": round(bus["msgs_per_s"] / raw["msgs_per_s"], 3) if raw["msgs_per_s"] else None,
            "ratio_of_medians": round(bus["median_msgs_per_s"] / raw["median_msgs_per_s"], 3)
            if raw["median_msgs_per_s"]
            else None,
            "bus_lost": bus["lost"],
            "raw_rtt_p50_ms": round(raw["rtt_p50_ms"], 4),
            "codec_rtt_p50_ms": round(floor["rtt_p50_ms"], 4),
            "bus_rtt_p50_ms": round(bus["rtt_p50_ms"], 4),
            "raw_rtt_p99_ms": round(raw["rtt_p99_ms"], 4),
            "bus_rtt_p99_ms": round(bus["rtt_p99_ms"], 4),
        }
    one_k = summary["1000B"]
    summary["target_ratio_1kB_ge_0.5"] = bool(one_k["ratio"] and one_k["ratio"] >= 0.5)
    summary["target_rtt_p50_lt_1ms"] = bool(one_k["bus_rtt_p50_ms"] < 1.0)
    summary["repeats"] = args.repeats
    summary["express"] = QOS.express
    summary["load_avg_1m"] = round(os.getloadavg()[0], 2)
    summary["cpus"] = os.cpu_count()
    summary["csv"] = str(out / "bus_throughput.csv")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
