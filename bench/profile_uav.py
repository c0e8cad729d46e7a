"""Where a UAV process spends its CPU in a running swarm: py-spy samples, grouped by what they do.

Starts a lock-step swarm of ``--uavs`` UAV processes (configs/ci.toml scaled as in
``bench/swarm_rate.py``, no learner, no recorder), waits for the first episode to end (warm-up),
then samples ``--sample`` UAV processes with ``py-spy record --format raw`` for ``--seconds`` each,
all threads (Zenoh's callback threads included, their Python frames), idle waits included
(``--idle``) so that waiting shows beside working. Every sample's stack is put in one category by
the first rule that matches it (innermost frames first):

    wait       the process loop blocked on its inbox or a deadline (queue/threading waits)
    zenoh_cb   a Zenoh callback thread handing a sample to the inbox (bus.node._hand_off)
    decode     bus.codec decode (validation into typed messages)
    encode     bus.codec encode
    put        the Zenoh put of a publisher (bus.pubsub.Publisher.put minus encode)
    budget     the bandwidth budget (bus.budget)
    policy     the policy: local rule or numpy actor (agents.local_policy, learner.runtime.actor)
    assemble   building the observation row from the mates' reports (agents.swarm_core)
    stats      stats snapshots and publishing
    logging    the logging module
    protocol   the rest of the UAV's step and loop (agents.uav)
    other      anything else (imports, interpreter)

Prints a table (share of samples and of non-wait samples per category, and the top functions of
``other``), writes CSV and one JSON line. Needs ``py-spy`` (``pip install py-spy``; not a
dependency of the package) and the permission to trace the UAV processes (root, or
``kernel.yama.ptrace_scope = 0``).

    .venv/bin/python bench/profile_uav.py --uavs 50 --sample 3 --seconds 10
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import collections  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import pandas as pd  # noqa: E402
from swarm_common import scaled_config, warm_swarm  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

# (category, substrings of a frame "function (file:line)"): the first rule with a matching frame
# anywhere in the stack decides, so a put inside a hand-off is the hand-off's, not a wait
RULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("logging", ("logging/__init__.py",)),
    ("zenoh_cb", ("_hand_off ",)),
    ("stats", ("stats.py", "publish_stats ", "stats_message ")),
    ("decode", ("decode (bus/codec.py", "decode_header (bus/codec.py")),
    ("encode", ("encode (bus/codec.py",)),
    ("budget", ("budget.py",)),
    ("policy", ("local_policy.py", "np_actor.py", "np_policy.py", "actor_adapter.py")),
    ("assemble", ("swarm_core.py",)),
    ("put", ("pubsub.py",)),
    ("wait", ("queue.py", "threading.py")),
    ("protocol", ("uav.py", "node.py")),
)
CATEGORIES = (*(name for name, _ in RULES), "other")


def categorise(stack: list[str]) -> str:
    """The category of one sampled stack (outermost frame first)."""
    for name, needles in RULES:
        if any(n in frame for frame in stack for n in needles):
            return name
    return "other"


TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name of ``pid`` (from /proc/<pid>/task/*/stat and comm)."""
    out: dict[str, float] = collections.defaultdict(float)
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            name = (task / "comm").read_text().strip()
            stat = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        name = name.rstrip("0123456789-") or name  # tokio-runtime-w, rx-3 -> rx
        out[name] += (int(stat[11]) + int(stat[12])) / TICK
    return dict(out)


def parse_raw(path: Path) -> list[tuple[list[str], int]]:
    """py-spy's raw (collapsed) format: ``frame;frame;... count`` per line."""
    out: list[tuple[list[str], int]] = []
    for line in path.read_text(errors="replace").splitlines():
        stack, _, count = line.rpartition(" ")
        if stack and count.isdigit():
            out.append((stack.split(";"), int(count)))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--uavs", type=int, default=50, help="UAV processes in the swarm")
    p.add_argument("--sample", type=int, default=3, help="UAV processes to sample")
    p.add_argument("--seconds", type=float, default=10.0, help="sampling time per process")
    p.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    p.add_argument(
        "--episodes", type=int, default=12, help="episodes the swarm runs (longer than sampling)"
    )
    p.add_argument(
        "--running-only",
        action="store_true",
        help="sample only threads that are on a CPU (no --idle): 'wait' is then the CPU spent"
        " waking up and taking the inbox's lock, not time asleep",
    )
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "profile_uav.csv"))
    args = p.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        raise SystemExit("py-spy is not installed: pip install py-spy (not a package dependency)")
    n = args.uavs
    cfg = scaled_config(n, [f"swarm.episodes={args.episodes}", f'bus.run="prof{n}"'])
    with warm_swarm(cfg, args.sample) as (runner, pids, tmp):
        cpu_before = {pid: thread_cpu(pid) for pid in pids}
        t_before = time.monotonic()
        spies = []
        for pid in pids:
            raw = tmp / f"uav-{pid}.txt"
            cmd = [spy, "record", "--pid", str(pid), "--duration", str(int(args.seconds)),
                   "--rate", str(args.rate), "--format", "raw", "--threads",
                   "--nonblocking", "--output", str(raw)]  # fmt: skip
            if not args.running_only:
                cmd.append("--idle")
            spies.append((raw, subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                                stderr=subprocess.PIPE)))  # fmt: skip
        counts: collections.Counter[str] = collections.Counter()
        other: collections.Counter[str] = collections.Counter()
        waited = False
        cpu_after: dict[int, dict[str, float]] = {}
        for raw, proc in spies:
            _, err = proc.communicate(timeout=args.seconds + 60)
            if not waited:
                cpu_after = {pid: thread_cpu(pid) for pid in pids}
                t_after, waited = time.monotonic(), True
            if proc.returncode != 0 or not raw.exists():
                raise SystemExit(f"py-spy failed: {err.decode(errors='replace').strip()[-300:]}")
            for stack, c in parse_raw(raw):
                cat = categorise(stack)
                counts[cat] += c
                if cat == "other":
                    other[stack[-1]] += c
        runner.join(timeout=600)  # the swarm ends after its episodes
    per_thread: collections.Counter[str] = collections.Counter()
    for pid in pids:
        for name, sec in cpu_after.get(pid, {}).items():
            per_thread[name] += sec - cpu_before[pid].get(name, 0.0)
    span = max(t_after - t_before, 1e-9) * max(len(pids), 1)
    thread_pct = {name: 100.0 * sec / span for name, sec in per_thread.most_common()}
    total = sum(counts.values()) or 1
    busy = total - counts["wait"] or 1
    rows = [
        {"category": cat, "samples": counts[cat], "share": counts[cat] / total,
         "share_of_busy": (counts[cat] / busy) if cat != "wait" else float("nan")}
        for cat in CATEGORIES
    ]  # fmt: skip
    print(f"{n} UAVs, {len(pids)} sampled x {args.seconds:g} s at {args.rate}/s, idle included")
    print(f"{'category':<10} {'samples':>8} {'share':>7} {'of busy':>8}")
    for r in rows:
        busy_s = "" if r["category"] == "wait" else f"{100 * r['share_of_busy']:7.1f}%"
        print(f"{r['category']:<10} {r['samples']:>8} {100 * r['share']:6.1f}% {busy_s:>8}")
    print("CPU per thread name (% of one core per UAV process, /proc; Python and native):")
    for name, pct in thread_pct.items():
        print(f"  {name:<18} {pct:6.2f}%")
    print("top frames of 'other':")
    for frame, c in other.most_common(8):
        print(f"  {100 * c / total:5.1f}%  {frame}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(out, index=False)
    load = os.getloadavg()[0]
    summary: dict[str, Any] = {
        "bench": "profile_uav", "n_uavs": n, "sampled": len(pids), "seconds": args.seconds,
        "samples": total, "load_avg_1m": round(load, 2), "csv": str(out),
        "thread_cpu_pct": {k: round(v, 3) for k, v in thread_pct.items()},
        "share": {r["category"]: round(r["share"], 4) for r in rows},
        "share_of_busy": {r["category"]: round(r["share_of_busy"], 4) for r in rows
                          if r["category"] != "wait"},
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }  # fmt: skip
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
