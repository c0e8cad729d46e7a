"""``hamrl run``: the main job, the demo swarm (world, UAVs, learner, recorder) on demo.toml.

First HAMRL trains in-process on the batch simulator for ``train.env_steps`` (seconds on the demo
config); then every UAV runs as its own process over Zenoh with that actor while the learner
process continues training online from the world's step records and hot-swaps new weights into
the UAVs. It writes a run folder (config.toml, pretrain/, traffic.mcap, metrics.csv,
episodes.png, summary.json, logs/) and ends by printing the summary and the
``hamrl replay info`` of the recording. ``--pretrain-steps 0`` starts the swarm from scratch.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

from agents.cli import add_config_args, config_from_args
from agents.config import DEFAULT_CONFIG


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hamrl run", description=__doc__)
    add_config_args(parser, default=str(DEFAULT_CONFIG))
    parser.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/demo-<time>)"
    )
    parser.add_argument(
        "--policy",
        default="actor",
        choices=["actor", "nntm"],
        help="UAV policy: the learnt HAMRL actor (default) or the NNTM heuristic",
    )
    parser.add_argument(
        "--pretrain-steps",
        type=int,
        default=None,
        metavar="N",
        help="in-process training env steps before the swarm starts (default: train.env_steps "
        "of the config; 0 = start the swarm from a freshly initialised actor)",
    )
    args = parser.parse_args(argv)
    cfg = config_from_args(args)
    out = args.out or Path(f"runs/{cfg.bus.run}-{time.strftime('%Y%m%d-%H%M%S')}")
    from agents.run_swarm import run_swarm
    from replay.info import render, summarise

    print(
        f"launching {cfg.env.n_uavs} UAV processes in {cfg.env.n_groups} groups for "
        f"{cfg.swarm.episodes} episodes (policy {args.policy}, learner "
        f"{'on' if cfg.swarm.learn and args.policy == 'actor' else 'off'}) -> {out}"
    )
    weights = init = None
    steps = cfg.train.env_steps if args.pretrain_steps is None else args.pretrain_steps
    if args.policy == "actor" and steps > 0:
        from agents.config import replace
        from learner.train import train

        print(f"training {cfg.train.algo} in-process for {steps} env steps -> {out / 'pretrain'}")
        result = train(replace(cfg, train={"env_steps": steps}), out / "pretrain")
        print(
            f"in-process evaluation: reward {result['eval_reward']:.2f}, completion "
            f"{result['eval_completion_rate']:.3f} on {cfg.train.eval_episodes} held-out seeds"
        )
        weights, init = result["actor"], str(out / "pretrain" / "checkpoint.pt")
    summary = run_swarm(cfg, out, policy=args.policy, weights=weights, learner_init=init)
    print()
    print("summary:")
    print(json.dumps(summary, indent=2))
    recording = Path(summary["recording"])
    if recording.exists():
        print()
        print(f"hamrl replay info {recording}")
        print(render(summarise(recording)))
    print()
    print(f"results are in {out}/ (summary.json, metrics.csv, episodes.png, traffic.mcap, logs/)")
    return 0 if not summary.get("interrupted") else 130
