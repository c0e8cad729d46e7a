"""Recorder throughput from a live bus vs the raw mcap writer, loss at swarm rate, offline loading.

Prints figures, writes results/bench/recorder_throughput.csv; the last line is JSON.

1. flood: a publisher process sends ``--count`` act messages flat out through a loopback router
   to a ``hamrl record`` process (zstd); the recorder's rate is written / (last write - first
   receive) inside the recorder, with its drop count.
2. raw: the same messages (read back from that file) through ``mcap.writer.Writer`` (zstd, same
   chunk size) in this process; ratio = recorder / raw (target >= 0.8).
3. swarm rate: step records at the demo swarm's step rate plus act traffic at its per-step
   volume; the recorder must drop nothing.
4. offline: transitions/s of ``replay.dataset.load`` on a recorded simulator log.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agents.config import load_config  # noqa: E402
from replay.config import RecordConfig  # noqa: E402
from replay.dataset import DatasetCounts, load  # noqa: E402
from replay.reader import McapLog  # noqa: E402
from replay.sink import STATS_TOPIC  # noqa: E402
from replay.testing import Router, kill, python, start, write_sim_log  # noqa: E402


def _record(router: Router, out: Path, run: str, publishers: list[list[str]]) -> dict[str, int]:
    ready = out.with_suffix(".ready")
    rec = start(
        python("-m", "agents.cli", "record", "--run", run, "-o", str(out), "--json",
               "--connect", router.endpoint, "--ready-file", str(ready)),
        stdout=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while not ready.exists():
            if rec.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("recorder did not start")
            time.sleep(0.05)
        time.sleep(0.3)
        procs = [
            start(python("-m", "replay.testing", "publish", "--connect", router.endpoint,
                         "--run", run, *args))
            for args in publishers
        ]  # fmt: skip
        for proc in procs:
            if proc.wait(600) != 0:
                raise RuntimeError("publisher failed")
        time.sleep(1.0)
        kill(rec, signal.SIGINT)
        out_text, _ = rec.communicate(timeout=120)
    finally:
        kill(rec)
    return json.loads(out_text.decode().strip().splitlines()[-1])  # type: ignore[no-any-return]


def _raw_writer_rate(path: Path, chunk_size: int) -> tuple[float, float, int]:
    msgs = [m for m in McapLog(path).messages() if m.topic != STATS_TOPIC]
    best = 0.0
    for _ in range(3):
        buf = io.BytesIO()
        t0 = time.perf_counter()
        writer = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start("hamrl", "bench")
        channels: dict[str, int] = {}
        for m in msgs:
            cid = channels.get(m.topic)
            if cid is None:
                cid = channels[m.topic] = writer.register_channel(m.topic, "msgpack", 0)
            writer.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
        best = max(best, len(msgs) / (time.perf_counter() - t0))
    mean_bytes = sum(len(m.data) for m in msgs) / max(len(msgs), 1)
    return best, best * mean_bytes / 1e6, len(msgs)


def main() -> int:
    """Run the four measurements; print a table and a JSON line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=100_000, help="act messages of the small flood")
    p.add_argument("--step-count", type=int, default=5_000, help="step records of the big flood")
    p.add_argument("--swarm-seconds", type=float, default=5.0)
    p.add_argument("--episodes", type=int, default=40, help="episodes of the offline log")
    args = p.parse_args()
    cfg = load_config(ROOT / "configs" / "demo.toml")
    chunk = RecordConfig().chunk_size
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp, Router() as router:
        tmpdir = Path(tmp)
        floods = {}
        for kind, count in (("act", args.count), ("step", args.step_count)):
            name = f"flood_{kind}"
            path = tmpdir / f"{name}.mcap"
            flood = _record(router, path, f"bench{kind}",
                            [["--kind", kind, "--count", str(count), "--rate", "0",
                              "--pre-encode"]])  # fmt: skip
            span_s = max((flood["last_write_ns"] - flood["first_receive_ns"]) / 1e9, 1e-9)
            rec_rate = flood["written"] / span_s
            rec_mb = flood["bytes_received"] / span_s / 1e6
            raw_rate, raw_mb, n = _raw_writer_rate(path, chunk)
            lost = flood["dropped"] + (count - flood["received"])
            floods[kind] = {"recorder_msgs_per_s": round(rec_rate), "recorder_mb_per_s":
                            round(rec_mb, 2), "raw_writer_msgs_per_s": round(raw_rate),
                            "raw_writer_mb_per_s": round(raw_mb, 2),
                            "ratio": round(rec_rate / raw_rate, 3), "lost": lost}  # fmt: skip
            rows.append({"case": name, "messages": flood["written"], "msgs_per_s": round(rec_rate),
                         "mb_per_s": round(rec_mb, 2), "dropped": lost})  # fmt: skip
            rows.append({"case": f"raw_writer_{kind}", "messages": n,
                         "msgs_per_s": round(raw_rate), "mb_per_s": round(raw_mb, 2),
                         "dropped": 0})  # fmt: skip

        # the demo swarm: N UAVs, per step ~ 3N + M + 1 messages (obs, report, act, msg, step);
        # run at 20 steps/s (phase deadlines of 100 ms allow at most ~10; 2x margin)
        steps_per_s = 20
        n_uavs, n_groups = cfg.env.n_uavs, cfg.env.n_groups
        small_rate = steps_per_s * (3 * n_uavs + n_groups)
        n_steps = int(steps_per_s * args.swarm_seconds)
        swarm = _record(router, tmpdir / "swarm.mcap", "benchswarm", [
            ["--kind", "step", "--count", str(n_steps), "--rate", str(steps_per_s)],
            ["--count", str(int(small_rate * args.swarm_seconds)), "--rate", str(small_rate)],
        ])  # fmt: skip
        swarm_sent = n_steps + int(small_rate * args.swarm_seconds)
        rows.append({"case": "swarm_rate", "messages": swarm["written"],
                     "msgs_per_s": steps_per_s + small_rate, "mb_per_s": "",
                     "dropped": swarm["dropped"] + (swarm_sent - swarm["received"])})  # fmt: skip

        sim_path = tmpdir / "sim.mcap"
        write_sim_log(sim_path, cfg, episodes=args.episodes)
        counts = DatasetCounts()
        t0 = time.perf_counter()
        data = load([sim_path], counts)
        tps = len(data) / (time.perf_counter() - t0)
        rows.append({"case": "offline_load", "messages": len(data), "msgs_per_s": round(tps),
                     "mb_per_s": "", "dropped": counts.broken + counts.undecodable})  # fmt: skip

    out_dir = ROOT / "results" / "bench"
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "recorder_throughput.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print(f"{row['case']:<12} {row['messages']:>8} msgs  {row['msgs_per_s']:>9} msg/s  "
              f"{row['mb_per_s']:>7} MB/s  dropped {row['dropped']}")  # fmt: skip
    swarm_loss = next(r["dropped"] for r in rows if r["case"] == "swarm_rate")
    result = {
        "small_act": floods["act"],
        "swarm_step": floods["step"],
        "ratio_target": 0.8,
        "swarm_rate_msgs_per_s": steps_per_s + small_rate,
        "swarm_rate_lost": swarm_loss,
        "offline_transitions_per_s": round(tps),
        "ok": bool(
            floods["step"]["ratio"] >= 0.8
            and swarm_loss == 0
            and all(f["lost"] == 0 for f in floods.values())
        ),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
