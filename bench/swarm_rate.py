"""Lock-step rate of the process swarm at 10, 20 and 50 UAV processes, with CPU and memory per UAV.

Each size runs the real swarm in-process through ``agents.launch.Launcher`` (router in this
process, world and one OS process per UAV, nntm policy, no learner, no recorder, 100 ms phase
deadline). A sampler thread reads ``/proc/<pid>/status`` (VmRSS) and ``/proc/<pid>/stat``
(utime + stime) of every UAV child; CPU is measured between the end of the first episode (after
start-up and imports) and the end of the last. The world reports steps/s and missed deadlines.
Prints a table, writes ``results/bench/swarm_rate.csv``; the last line is one JSON object.

With ``--checkpoint models/NAME`` every UAV runs that shipped actor instead (``--policy actor
--weights``), in the actor's own config (its swarm size, horizon, phase deadline and message
width), as ``hamrl launch CONFIG --checkpoint models/NAME --no-learn`` does:

    .venv/bin/python bench/swarm_rate.py --sizes 50 --checkpoint models/paper-hamrl-values
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"  # one core per process, set before numpy loads

import argparse  # noqa: E402  # after the thread limits above
import csv  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from decision_rows import actor_file, checkpoint_config  # noqa: E402
from swarm_common import scaled_config  # noqa: E402

from agents.launch import Launcher  # noqa: E402
from configs.run import RunConfig  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TARGET_STEPS_PER_S = 20.0  # at 50 UAVs, with no missed deadline
TARGET_CPU_MS = 1.0  # the most UAV CPU per lock step at 50 UAV processes
TARGET_RSS_MB = 60.0
DEADLINE_MS = 100.0  # the rule's phase deadline; an actor runs under its config's
TICK = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(resident MB, CPU seconds) of ``pid``, or None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    rss_kb = next(
        (int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), 0
    )
    return rss_kb / 1024.0, (int(stat[11]) + int(stat[12])) / TICK  # fields 14, 15 of stat


class Sampler(threading.Thread):
    """Samples every UAV child of a launcher; marks CPU at episode ends."""

    def __init__(self, launcher: Launcher, period_s: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.launcher, self.period_s = launcher, period_s
        self.rss: dict[str, float] = {}
        self.marks: list[tuple[float, dict[str, float]]] = []
        self.stop = threading.Event()

    def uav_pids(self) -> dict[str, int]:
        return {
            name: c.proc.pid
            for name, c in list(self.launcher.children.items())
            if name.startswith("uav-") and c.proc is not None and c.alive()
        }

    def cpu_now(self) -> dict[str, float]:
        out = {}
        pids = self.uav_pids()
        world = self.launcher.children.get("world")
        if world is not None and world.proc is not None:
            pids["world"] = world.proc.pid
        pids["router"] = os.getpid()  # the launcher hosts the router (and this sampler)
        for name, pid in pids.items():
            got = proc_sample(pid)
            if got is not None:
                out[name] = got[1]
        return out

    def mark(self) -> None:
        self.marks.append((time.monotonic(), self.cpu_now()))

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            for name, pid in self.uav_pids().items():
                got = proc_sample(pid)
                if got is not None:
                    self.rss[name] = max(self.rss.get(name, 0.0), got[0])


def size_config(n_uavs: int, episodes: int, horizon: int | None, deadline_ms: float | None,
                checkpoint: str | None) -> RunConfig:  # fmt: skip
    """The run of one size: configs/ci.toml scaled (the rule), or the actor's own config."""
    over = [f"swarm.episodes={episodes}", f'bus.run="bench{n_uavs}"', "swarm.learn=false"]
    if horizon is not None:
        over.append(f"env.horizon={horizon}")
    if checkpoint is None:
        deadline = DEADLINE_MS if deadline_ms is None else deadline_ms
        over.append(f"swarm.phase_deadline_ms={deadline}")
        return scaled_config(n_uavs, over if horizon is not None else [*over, "env.horizon=40"])
    if deadline_ms is not None:
        over.append(f"swarm.phase_deadline_ms={deadline_ms}")
    cfg = checkpoint_config(checkpoint, over)
    if cfg.env.n_uavs != n_uavs:
        raise SystemExit(f"--checkpoint {checkpoint} runs {cfg.env.n_uavs} UAVs, not {n_uavs}")
    return cfg


def run_size(cfg: RunConfig, checkpoint: str | None) -> dict[str, Any]:
    n_uavs, groups, episodes = cfg.env.n_uavs, cfg.env.n_groups, cfg.swarm.episodes
    policy = "nntm" if checkpoint is None else "actor"
    weights = None if checkpoint is None else actor_file(checkpoint)
    with tempfile.TemporaryDirectory(prefix=f"swarm-rate-{n_uavs}-") as tmp:
        sampler: Sampler | None = None

        def on_episode(row: dict[str, Any]) -> None:
            assert sampler is not None
            sampler.mark()

        t0 = time.monotonic()
        launcher = Launcher(cfg, Path(tmp), policy=policy, weights=weights, record=False,
                            on_episode=on_episode)  # fmt: skip
        sampler = Sampler(launcher)
        sampler.start()
        result = launcher.run()
        total_s = time.monotonic() - t0
        sampler.stop.set()
        sampler.join()
    rows = result.episodes
    if len(rows) < episodes:
        raise RuntimeError(f"{n_uavs} UAVs: only {len(rows)} of {episodes} episodes ended")
    measured = rows[1:]  # the first episode includes warm-up
    (t_a, cpu_a), (t_b, cpu_b) = sampler.marks[0], sampler.marks[-1]
    common = set(cpu_a) & set(cpu_b)
    pct = {n: 100.0 * (cpu_b[n] - cpu_a[n]) / max(t_b - t_a, 1e-9) for n in common}
    cpu_pct = [v for n, v in pct.items() if n.startswith("uav-")]
    steps = sum(int(r["steps"]) for r in measured)
    secs = sum(int(r["steps"]) / float(r["steps_per_s"]) for r in measured)
    rss = list(sampler.rss.values())
    return {
        "n_uavs": n_uavs,
        "n_groups": groups,
        "steps": steps,
        "steps_per_s": round(steps / secs, 2),
        "missed_deadlines": sum(int(r["missed_actions"]) for r in rows),
        "uav_cpu_pct_mean": round(sum(cpu_pct) / max(len(cpu_pct), 1), 2),
        "uav_cpu_pct_max": round(max(cpu_pct, default=0.0), 2),
        "uav_rss_mb_mean": round(sum(rss) / max(len(rss), 1), 2),
        "uav_rss_mb_max": round(max(rss, default=0.0), 2),
        "uav_processes_sampled": len(rss),
        "uav_cpu_ms_per_step": round(
            sum(cpu_pct) / max(len(cpu_pct), 1) * 10.0 / (steps / secs), 3
        ),
        "world_cpu_pct": round(pct.get("world", float("nan")), 1),
        "router_cpu_pct": round(pct.get("router", float("nan")), 1),
        "total_s": round(total_s, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help="UAV processes per run (default 10 20 50; with --checkpoint its own)",
    )
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="env.horizon (default 40; with --checkpoint its config's)",
    )
    p.add_argument(
        "--deadline-ms",
        type=float,
        default=None,
        help=f"swarm.phase_deadline_ms (default {DEADLINE_MS:g}; with --checkpoint its config's)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help="a shipped actor (models/NAME) every UAV runs, in its own config",
    )
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "swarm_rate.csv"))
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    sizes = args.sizes
    if sizes is None and args.checkpoint is not None:
        sizes = [checkpoint_config(args.checkpoint).env.n_uavs]
    elif sizes is None:
        sizes = [10, 20, 50]
    results = []
    configs = [size_config(n, args.episodes, args.horizon, args.deadline_ms, args.checkpoint)
               for n in sizes]  # fmt: skip
    for cfg in configs:
        res = run_size(cfg, args.checkpoint)
        results.append(res)
        print(
            f"{res['n_uavs']:3d} UAVs: {res['steps_per_s']:7.1f} steps/s, "
            f"missed {res['missed_deadlines']}, "
            f"UAV CPU {res['uav_cpu_pct_mean']:.1f}% (max {res['uav_cpu_pct_max']:.1f}%), "
            f"RSS {res['uav_rss_mb_mean']:.1f} MB (max {res['uav_rss_mb_max']:.1f} MB), "
            f"world CPU {res['world_cpu_pct']}%, router CPU {res['router_cpu_pct']}%",
            flush=True,
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(results[0]))
        w.writeheader()
        w.writerows(results)
    big = next((r for r in results if r["n_uavs"] == 50), None)
    summary: dict[str, Any] = {
        "bench": "swarm_rate",
        "policy": args.checkpoint or "nntm",
        "deadline_ms": configs[0].swarm.phase_deadline_ms,
        "cores": os.cpu_count(),
        "sizes": results,
        "csv": str(out),
    }
    if big is not None:
        summary["targets"] = {
            f"steps_per_s_ge_{TARGET_STEPS_PER_S:g}": big["steps_per_s"] >= TARGET_STEPS_PER_S,
            "missed_deadlines_0": big["missed_deadlines"] == 0,
            f"uav_rss_mb_lt_{TARGET_RSS_MB:g}": all(
                r["uav_rss_mb_max"] < TARGET_RSS_MB for r in results
            ),
        }
        if args.checkpoint is None:  # the rule's CPU budget; an actor's is reported only
            key = f"uav_cpu_ms_per_step_le_{TARGET_CPU_MS:g}"
            summary["targets"][key] = big["uav_cpu_ms_per_step"] <= TARGET_CPU_MS
        summary["target_met"] = all(summary["targets"].values())
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
