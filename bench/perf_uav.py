"""Native profile of UAV processes in a running swarm: CPU by library and symbol, wake-ups per step.

Complements ``bench/profile_uav.py`` (py-spy: Python frames only). Starts a lock-step swarm of
``--uavs`` UAV processes (configs/ci.toml scaled as in ``bench/swarm_rate.py``, NNTM policy, no
learner, no recorder), waits for the first episode to end, then for ``--seconds``:

- ``perf record -g`` at ``--freq`` Hz on ``--sample`` UAV processes (all their threads), reported
  by shared object (the Python interpreter, Zenoh's Rust library, the kernel, libc, msgpack,
  numpy) and by the top symbols;
- the steps the world took (from its per-episode rows), so that CPU and context switches are
  given per UAV step: CPU from ``/proc/<pid>/task/*/stat``, voluntary and involuntary context
  switches from ``/proc/<pid>/task/*/status``.

Needs ``perf`` (linux-perf) and the permission to profile the processes (root, or
``kernel.perf_event_paranoid`` <= 1). Prints tables and one JSON line; writes CSV.

    .venv/bin/python bench/perf_uav.py --uavs 50 --sample 5 --seconds 10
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

import pandas as pd  # noqa: E402
from swarm_common import scaled_config, warm_swarm  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TICK = os.sysconf("SC_CLK_TCK")
# shared objects by what they are (the first needle found in the object's path decides)
LIBS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("kernel", ("[kernel", "[vdso]")),
    ("zenoh", ("zenoh",)),
    ("python", ("python3", "libpython")),
    ("msgpack", ("msgpack",)),
    ("numpy", ("numpy", "openblas")),
    ("libc", ("libc.so", "libc-", "ld-linux", "libm.so", "libpthread")),
)


def lib_of(dso: str) -> str:
    """The group of a perf shared-object name."""
    for name, needles in LIBS:
        if any(n in dso for n in needles):
            return name
    return "other"


def task_counters(pid: int) -> dict[str, float]:
    """CPU seconds of ``pid`` (all its threads, exited ones too) and the context switches of its
    live threads (a thread that exits takes its counts with it)."""
    out = {"cpu_s": 0.0, "voluntary": 0.0, "involuntary": 0.0}
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        out["cpu_s"] = (int(stat[11]) + int(stat[12])) / TICK
    except (OSError, IndexError):
        pass
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            status = (task / "status").read_text()
        except OSError:
            continue
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                out["voluntary"] += int(line.split()[1])
            elif line.startswith("nonvoluntary_ctxt_switches:"):
                out["involuntary"] += int(line.split()[1])
    return out


def perf_report(data: Path, sort: str, limit: int) -> list[tuple[float, str]]:
    """(percent, key) rows of ``perf report --sort <sort>`` on ``data`` (self time)."""
    done = subprocess.run(
        ["perf", "report", "-i", str(data), "--stdio", "--no-children", "--sort", sort,
         "--percent-limit", "0.2", "-g", "none"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    rows: list[tuple[float, str]] = []
    for line in done.stdout.splitlines():
        line = line.strip()
        if not line or line.startswith("#") or "%" not in line.split()[0]:
            continue
        pct, _, rest = line.partition("%")
        try:
            rows.append((float(pct), rest.strip()))
        except ValueError:
            continue
    return rows[:limit]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--uavs", type=int, default=50, help="UAV processes in the swarm")
    p.add_argument("--sample", type=int, default=5, help="UAV processes to profile")
    p.add_argument("--seconds", type=float, default=10.0, help="profiling time")
    p.add_argument("--freq", type=int, default=999, help="perf samples per second per CPU")
    p.add_argument(
        "--episodes", type=int, default=30, help="episodes the swarm runs (longer than sampling)"
    )
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "perf_uav.csv"))
    args = p.parse_args()
    if shutil.which("perf") is None:
        raise SystemExit("perf is not installed: apt-get install linux-perf (not a dependency)")
    n = args.uavs
    cfg = scaled_config(n, [f"swarm.episodes={args.episodes}", f'bus.run="perf{n}"'])
    steps: list[float] = []  # the world's steps, counted as each episode ends
    horizon = cfg.env.horizon
    with warm_swarm(cfg, args.sample, lambda row: steps.append(time.monotonic())) as (
        runner,
        pids,
        tmp,
    ):
        data = tmp / "perf.data"
        episodes_before = len(steps)
        before = {pid: task_counters(pid) for pid in pids}
        t0 = time.monotonic()
        rec = subprocess.run(
            ["perf", "record", "-F", str(args.freq), "-g", "-o", str(data),
             "-p", ",".join(map(str, pids)), "--", "sleep", str(args.seconds)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        span = time.monotonic() - t0
        after = {pid: task_counters(pid) for pid in pids}
        episodes_in = len(steps) - episodes_before
        if not data.exists() or data.stat().st_size == 0:  # a non-zero exit with data is fine
            raise SystemExit(f"perf record failed: {rec.stderr.strip()[-300:]}")
        by_dso = perf_report(data, "dso", 40)
        by_sym = perf_report(data, "dso,sym", 25)
        by_thread = perf_report(data, "comm", 12)
        runner.join(timeout=600)
    # the steps in the window: whole episodes ended in it, at the horizon each (an estimate)
    rate = episodes_in * horizon / span if episodes_in else float("nan")
    alive = [p for p in pids if after[p]["cpu_s"] > 0] or pids  # ended swarms read as zeros
    if len(alive) < len(pids):
        print(f"{len(pids) - len(alive)} profiled UAV processes ended in the window: run longer")
    total = {k: sum(after[p][k] - before[p][k] for p in alive) / len(alive) for k in after[pids[0]]}
    per_step = {k: v / (rate * span) for k, v in total.items()} if rate == rate else {}
    libs: collections.Counter[str] = collections.Counter()
    for pct, dso in by_dso:
        libs[lib_of(dso)] += pct
    print(f"{n} UAVs, {len(pids)} profiled for {span:.1f} s; about {rate:.1f} steps/s")
    if per_step:
        print(
            f"per UAV step: CPU {1000 * per_step['cpu_s']:.3f} ms, context switches "
            f"{per_step['voluntary']:.1f} voluntary + {per_step['involuntary']:.1f} involuntary"
        )
    print("self CPU by library (% of the profiled samples):")
    for name, pct in libs.most_common():
        print(f"  {name:<8} {pct:6.1f}%")
    print("self CPU by thread name (% of the profiled samples):")
    for pct, comm in by_thread:
        print(f"  {comm:<18} {pct:6.1f}%")
    print("top symbols:")
    for pct, sym in by_sym:
        print(f"  {pct:6.2f}%  {sym[:110]}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([{"library": k, "share": v / 100} for k, v in libs.most_common()]).to_csv(
        out, index=False
    )
    print(json.dumps({
        "bench": "perf_uav", "n_uavs": n, "profiled": len(pids), "seconds": round(span, 2),
        "steps_per_s": round(rate, 2), "load_avg_1m": round(os.getloadavg()[0], 2),
        "per_step": {k: round(v, 6) for k, v in per_step.items()},
        "libraries_pct": {k: round(v, 2) for k, v in libs.most_common()},
        "threads_pct": {comm: pct for pct, comm in by_thread},
        "csv": str(out), "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
