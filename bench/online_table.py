"""The online learner's table of docs/swarm.md: one row per ``hamrl launch`` run folder.

Each row reads the run's ``summary.json`` (the swarm's reward over NNTM's on the same seeds, by
thirds, the middle one from ``metrics.csv`` beside NNTM run in-process on its seeds; the
learner's mode, promotions, steps received, used and dropped, the policy lag, the samples it
learnt from) and evaluates the weights the UAVs ran at the end (``<run>/learner_actor.npz``)
and at the start (``--start``) on held-out seeds against NNTM, as ``hamrl eval --checkpoint ...
--against nntm`` does::

    python bench/online_table.py --run traffic/W43=runs/R --start runs/W43/actor.npz \\
        --out results/online_swarm.csv
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from swarm_common import appending_csv

from configs.run import load_config
from learner.runtime.policy import NumpyPolicy, load_shipped
from sim.evaluate import run_episodes
from sim.policies import make_policy

FIELDS = (
    "row", "mode", "episodes", "first", "middle", "last", "gain", "heldout_start", "heldout_final",
    "promoted", "rejected", "published", "received", "used", "used_pct", "dropped", "lag_p50",
    "lag_p99", "samples", "steps_per_s", "missed_actions", "run",
)  # fmt: skip


def heldout(actor_path: str, cfg_path: Path, episodes: int, seed: int) -> float:
    """Reward ratio to NNTM of an actor on ``episodes`` held-out episodes (paired)."""
    cfg = load_config(cfg_path)
    shipped = load_shipped(actor_path)
    policy = NumpyPolicy(shipped.actor, cfg.budget)
    mine = run_episodes(cfg.env, cfg.risk, policy, episodes, seed)["reward"].mean()
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", seed), episodes, seed)
    return round(float(mine / nntm["reward"].mean()), 3)


def middle_third(run: Path) -> float:
    """The swarm's reward over NNTM's (in-process, same seeds) on the middle third."""
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    third = len(rows) // 3
    part = rows[third : len(rows) - third]
    cfg = load_config(run / "config.toml")
    seeds = [int(r["seed"]) for r in part]
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", seeds[0]), len(seeds), seeds[0])
    swarm = sum(float(r["reward"]) for r in part)
    return round(swarm / float(nntm["reward"].sum()), 3)


def row(name: str, run: Path, start: str | None, episodes: int, seed: int) -> dict:
    s = json.loads((run / "summary.json").read_text())
    lr = s.get("learner", {})
    thirds = s.get("ratio_to_nntm_by_third", {})
    published = lr.get("published", 0)
    final = run / "learner_actor.npz"
    return {
        "row": name,
        "mode": lr.get("mode"),
        "episodes": s["episodes"],
        "first": round(thirds.get("first", float("nan")), 3),
        "middle": middle_third(run),
        "last": round(thirds.get("last", float("nan")), 3),
        "gain": round(thirds.get("last", 0.0) - thirds.get("first", 0.0), 3),
        "heldout_start": heldout(start, run / "config.toml", episodes, seed) if start else "",
        "heldout_final": heldout(str(final), run / "config.toml", episodes, seed)
        if final.is_file()
        else "",
        "promoted": lr.get("promotions"),
        "rejected": lr.get("rejections"),
        "published": published,
        "received": lr.get("received"),
        "used": lr.get("used"),
        "used_pct": round(100.0 * lr.get("used", 0) / published, 2) if published else "",
        "dropped": json.dumps(lr.get("dropped", {}), sort_keys=True),
        "lag_p50": lr.get("lag_p50"),
        "lag_p99": lr.get("lag_p99"),
        "samples": lr.get("samples"),
        "steps_per_s": round(s.get("mean_steps_per_s") or 0.0, 1),
        "missed_actions": s.get("missed_actions"),
        "run": str(run),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, metavar="NAME=RUN_DIR")
    p.add_argument("--start", default=None, help="the actor the runs started from (held-out)")
    p.add_argument("--episodes", type=int, default=64, help="held-out episodes")
    p.add_argument("--seed", type=int, default=2_000_000, help="first held-out seed")
    p.add_argument("--out", default=None, help="CSV to append the rows to")
    args = p.parse_args()
    rows = []
    for spec in args.run:
        name, _, folder = spec.partition("=")
        rows.append(row(name, Path(folder), args.start, args.episodes, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    if args.out:
        with appending_csv(Path(args.out), FIELDS) as write:
            for r in rows:
                write(r)


if __name__ == "__main__":
    main()
