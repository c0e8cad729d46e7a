"""Soak: the full swarm (paper setting: 50 UAV processes, learner, recorder) for ``--minutes``.

Not part of ``make test``. The launcher runs in this process (it hosts the router); a sampler
thread reads ``VmRSS`` of every child from ``/proc`` every ``--sample-s``; after ``--minutes``
this process sends itself SIGINT, which stops the swarm the way Ctrl-C does (recorder last, so
its file is complete). Prints the RSS of every role over time, the growth per UAV process (last
sample minus the first one after ``--warmup-s``), missed deadlines, skipped messages, recorder
drops, unwritten messages and its queue high-water mark; writes ``rss.csv``, ``episodes.csv``,
``soak.json`` and ``rss.png`` into ``--out``. The last printed line is one JSON object.

    python bench/soak.py                       # 30 min, configs/paper.toml
    python bench/soak.py --minutes 2 --uavs 20 # a short try
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"  # one core per process, set before numpy loads

import argparse  # noqa: E402  # after the thread limits above
import csv  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from agents.launch import Launcher  # noqa: E402
from agents.preflight import check_launch  # noqa: E402
from agents.run_swarm import initial_actor  # noqa: E402
from configs.run import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TARGET_UAV_GROWTH_MB = 5.0  # the most a UAV process may grow over 30 minutes


def rss_mb(pid: int) -> float | None:
    """Resident set of ``pid`` in MB, or None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    kb = next((int(x.split()[1]) for x in status.splitlines() if x.startswith("VmRSS:")), None)
    return None if kb is None else kb / 1024.0


class Sampler(threading.Thread):
    """Samples the RSS of the launcher (router) and every live child every ``period_s``."""

    def __init__(self, launcher: Launcher, period_s: float) -> None:
        super().__init__(daemon=True, name="soak-sampler")
        self.launcher, self.period_s = launcher, period_s
        self.rows: list[tuple[float, str, float]] = []
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def sample(self) -> None:
        t = round(time.monotonic() - self.t0, 1)
        pids = {"launcher": os.getpid()}
        for name, child in list(self.launcher.children.items()):
            if child.proc is not None and child.alive():
                pids[name] = child.proc.pid
        for name, pid in pids.items():
            mb = rss_mb(pid)
            if mb is not None:
                self.rows.append((t, name, round(mb, 2)))

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            self.sample()


def growth(rows: list[tuple[float, str, float]], warmup_s: float) -> dict[str, dict[str, float]]:
    """Per process: RSS at the first sample after ``warmup_s``, at the last one, and the change."""
    first: dict[str, float] = {}
    last: dict[str, float] = {}
    for t, name, mb in rows:
        if t >= warmup_s:
            first.setdefault(name, mb)
            last[name] = mb
    return {n: {"from": first[n], "to": last[n], "growth": last[n] - first[n]} for n in last}


def plot(rows: list[tuple[float, str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    roles: dict[str, dict[float, list[float]]] = {}
    for t, name, mb in rows:
        role = "uav (mean)" if name.startswith("uav-") else name
        roles.setdefault(role, {}).setdefault(t, []).append(mb)
    for role, series in sorted(roles.items()):
        ts = sorted(series)
        ax.plot([t / 60 for t in ts], [sum(series[t]) / len(series[t]) for t in ts], label=role)
    ax.set(xlabel="minutes", ylabel="RSS (MB)", title="soak: resident memory per process")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    ap.add_argument("--minutes", type=float, default=30.0, help="how long the swarm runs")
    ap.add_argument("--uavs", type=int, default=None, help="override env.n_uavs")
    ap.add_argument("--groups", type=int, default=None, help="override env.n_groups")
    ap.add_argument("--no-learn", action="store_true", help="no learner (nntm policy)")
    ap.add_argument("--sample-s", type=float, default=10.0, help="seconds between RSS samples")
    ap.add_argument("--warmup-s", type=float, default=None, help="default: 10%% of the run")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "soak"))
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    if not args.minutes > 0:
        ap.error(f"--minutes {args.minutes} is not allowed: expected > 0")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    over = ["swarm.episodes=1000000", 'bus.run="soak"', *args.overrides]
    over += [f"env.n_uavs={args.uavs}"] if args.uavs else []
    over += [f"env.n_groups={args.groups}"] if args.groups else []
    over += ["swarm.learn=false"] if args.no_learn else []
    cfg = load_config(args.config, over)
    check_launch(cfg)
    out = Path(args.out)
    run_dir = out / "run"
    run_dir.mkdir(parents=True, exist_ok=True)
    policy = "nntm" if args.no_learn else "actor"
    weights = None if args.no_learn else str(initial_actor(cfg, run_dir / "initial_actor.npz"))
    launcher = Launcher(cfg, run_dir, policy=policy, weights=weights, record=True)
    sampler = Sampler(launcher, args.sample_s)
    timer = threading.Timer(args.minutes * 60, lambda: os.kill(os.getpid(), signal.SIGINT))
    print(
        f"soak: {cfg.env.n_uavs} UAV processes, learner {'off' if args.no_learn else 'on'}, "
        f"recorder on, {args.minutes:g} min, RSS every {args.sample_s:g} s -> {out}",
        flush=True,
    )
    sampler.start()
    timer.start()
    wall0 = time.monotonic()
    try:
        result = launcher.run()
    finally:
        timer.cancel()
        sampler.stop.set()
        sampler.join()
    sampler.sample()  # after the stop: what is left (the recorder exits last)
    wall_s = time.monotonic() - wall0
    rows = sampler.rows
    warmup = args.warmup_s if args.warmup_s is not None else 0.1 * args.minutes * 60
    per_proc = growth(rows, warmup)
    uav = {n: g for n, g in per_proc.items() if n.startswith("uav-")}
    uav_growth = [g["growth"] for g in uav.values()]
    episodes = result.episodes
    from replay.reader import McapLog

    rec = McapLog(result.recording).metadata_dict("hamrl.recorder") or {}
    summary: dict[str, Any] = {
        "n_uavs": cfg.env.n_uavs,
        "learner": not args.no_learn,
        "minutes": round(wall_s / 60, 2),
        "episodes": len(episodes),
        "steps": sum(int(e.get("steps", 0)) for e in episodes),
        "steps_per_s_mean": round(
            sum(float(e.get("steps_per_s", 0)) for e in episodes) / max(len(episodes), 1), 2
        ),
        "missed_deadlines": sum(int(e.get("missed_actions", 0)) for e in episodes),
        "skipped_msgs": max((float(e.get("skipped_msgs", 0)) for e in episodes), default=0.0),
        "restarts": result.restarts,
        "uav_rss_mb_first_mean": round(sum(g["from"] for g in uav.values()) / max(len(uav), 1), 2),
        "uav_rss_mb_last_mean": round(sum(g["to"] for g in uav.values()) / max(len(uav), 1), 2),
        "uav_growth_mb_mean": round(sum(uav_growth) / max(len(uav_growth), 1), 3),
        "uav_growth_mb_max": round(max(uav_growth, default=0.0), 3),
        "growth_mb": {n: round(g["growth"], 2) for n, g in per_proc.items() if n in _ROLES},
        "recorder": {k: rec.get(k) for k in _RECORDER_KEYS},
        "target_uav_growth_mb": TARGET_UAV_GROWTH_MB,
        "warmup_s": warmup,
    }
    with (out / "rss.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "process", "rss_mb"])
        w.writerows(rows)
    if episodes:
        with (out / "episodes.csv").open("w", newline="") as f:
            names = sorted({k for e in episodes for k in e})
            w2 = csv.DictWriter(f, fieldnames=names)
            w2.writeheader()
            w2.writerows(episodes)
    plot(rows, out / "rss.png")
    (out / "soak.json").write_text(json.dumps(summary, indent=2))
    _print_table(rows, per_proc)
    print(json.dumps(summary))
    return 0


_ROLES = ("launcher", "world", "learner", "recorder")
_RECORDER_KEYS = ("received", "written", "dropped", "unwritten", "queue_high_water")


def _print_table(rows: list[tuple[float, str, float]], per_proc: dict[str, Any]) -> None:
    times = sorted({t for t, _, _ in rows})
    shown = times[:: max(1, len(times) // 10)] + times[-1:]
    by: dict[tuple[float, str], list[float]] = {}
    for t, name, mb in rows:
        by.setdefault((t, "uav (mean)" if name.startswith("uav-") else name), []).append(mb)
    roles = ["launcher", "world", "learner", "recorder", "uav (mean)"]
    print(f"{'t (min)':>8} " + " ".join(f"{r:>11}" for r in roles))
    for t in dict.fromkeys(shown):
        cells = [by.get((t, r)) for r in roles]
        line = " ".join(f"{sum(c) / len(c):>11.1f}" if c else f"{'-':>11}" for c in cells)
        print(f"{t / 60:>8.2f} {line}")
    worst = sorted(
        ((g["growth"], n) for n, g in per_proc.items() if n.startswith("uav-")), reverse=True
    )[:3]
    print("largest UAV growth (MB): " + ", ".join(f"{n} {g:+.2f}" for g, n in worst))


if __name__ == "__main__":
    raise SystemExit(main())
