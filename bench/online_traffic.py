"""The swarm's online learner in-process: each mode on the same episodes, without the bus.

Episode e (seed ``swarm.seed + e``) is played by the weights the UAVs would run: sampled from the
actor's softmax in the ``traffic`` mode (its step records then feed the learner exactly as the
learner process takes them: ``OnlineLearner.add``, a round, the gate), decoded greedily in the
``simulator`` mode (whose learner then runs its PPO iterations on that seed). Prints and writes
one CSV row per mode: the ratio to NNTM of the first and last third of the episodes, the final
weights' ratio to NNTM on held-out seeds (``--heldout`` episodes from 2000000, greedy as
``hamrl eval`` runs them), promotions, and the samples each learnt from::

    python bench/online_traffic.py --start runs/W43 --episodes 200

The process swarm's figures (docs/swarm.md) come from ``hamrl launch``; this is for quick
comparisons of the learner's settings (``--set swarm.round_episodes=8``) on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from swarm_common import appending_csv

from agents.learner_proc import OnlineLearner
from agents.run_swarm import resolve_checkpoint
from configs.run import load_config, replace
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import NumpyPolicy
from learner.traffic_sim import sampled_steps
from sim.evaluate import run_episodes
from sim.policies import make_policy

HELDOUT_SEED = 2_000_000
FIELDS = (
    "mode", "start", "episodes", "first", "last", "heldout", "promoted", "rejected", "samples",
    "received", "used", "dropped", "lag_p50", "lag_p99", "wall_s", "settings",
)  # fmt: skip


def greedy_episode(cfg, arrays, seed):  # type: ignore[no-untyped-def]
    policy = NumpyPolicy(NumpyActor(arrays), cfg.budget)
    return float(run_episodes(cfg.env, cfg.risk, policy, 1, seed)["reward"].iloc[0])


def run_mode(mode: str, start: str, episodes: int, overrides: list[str], heldout: int) -> dict:
    cfg = load_config("configs/demo.toml", [*overrides, f'swarm.online="{mode}"'])
    cfg = replace(cfg, swarm={"episodes": episodes})
    _, init = resolve_checkpoint(start)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        learner = OnlineLearner(cfg, Path(tmp), Path(init) if init else None)
        rng = np.random.default_rng([cfg.swarm.seed, 0x5EED])
        rewards, last_pub = [], learner.updates
        for e in range(episodes):
            seed = cfg.swarm.seed + e
            if mode == "traffic":
                steps = sampled_steps(cfg, learner.current, seed, rng, version=learner.version,
                                      episode=e)  # fmt: skip
                rewards.append(sum(s.reward for s in steps))
                for s in steps:
                    learner.add(s)
                learner.train_traffic()
            else:
                rewards.append(greedy_episode(cfg, learner.current, seed))
                learner.train_episode(seed)
            if learner.updates - last_pub >= cfg.swarm.weights_every:
                last_pub = learner.updates
                if learner.gate():
                    learner.version += 1
        stats = learner.stats()
        final = learner.current
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", 0), episodes, cfg.swarm.seed)
    ref = nntm["reward"].to_numpy()
    r, third = np.asarray(rewards), episodes // 3
    held = run_episodes(cfg.env, cfg.risk, NumpyPolicy(NumpyActor(final), cfg.budget), heldout,
                        HELDOUT_SEED)["reward"].mean()  # fmt: skip
    held_nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", 0), heldout, HELDOUT_SEED)
    return {
        "mode": mode,
        "start": start,
        "episodes": episodes,
        "first": round(r[:third].sum() / ref[:third].sum(), 3),
        "last": round(r[-third:].sum() / ref[-third:].sum(), 3),
        "heldout": round(float(held / held_nntm["reward"].mean()), 3),
        "promoted": stats["promotions"],
        "rejected": stats["rejections"],
        "samples": stats["samples"],
        "received": stats["received"],
        "used": stats["used"],
        "dropped": sum(stats["dropped"].values()),
        "lag_p50": stats["lag_p50"],
        "lag_p99": stats["lag_p99"],
        "wall_s": round(time.monotonic() - t0, 1),
        "settings": " ".join(overrides),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--start", required=True, help="what the learner and the UAVs start from")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--modes", nargs="+", default=["traffic", "simulator"])
    p.add_argument("--heldout", type=int, default=64, help="held-out episodes for the final")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", default="results/online_inprocess.csv")
    args = p.parse_args()
    with appending_csv(Path(args.out), FIELDS) as write:
        for mode in args.modes:
            row = run_mode(mode, args.start, args.episodes, args.overrides, args.heldout)
            print(json.dumps(row), flush=True)
            write(row)


if __name__ == "__main__":
    main()
