"""``hamrl run``: the main job, the demo swarm (world, UAVs, learner, recorder) on demo.toml.

It launches every UAV as its own process over Zenoh, learns HAMRL online from the recorded steps,
writes a run folder (config.toml, traffic.mcap, metrics.csv, episodes.csv/png, summary.json,
logs/) and ends by printing the summary and the ``hamrl replay info`` of the recording.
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
    summary = run_swarm(cfg, out, policy=args.policy)
    print()
    print("summary:")
    print(json.dumps(summary, indent=2))
    recording = Path(summary["recording"])
    if recording.exists():
        print()
        print(f"hamrl replay info {recording}")
        print(render(summarise(recording)))
    print()
    print(f"results are in {out}/ (summary.json, episodes.csv, episodes.png, traffic.mcap, logs/)")
    return 0 if not summary.get("interrupted") else 130
