"""``hamrl launch CONFIG``: run a process swarm over Zenoh with a recorder; write a run folder."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from agents.cli import add_bus_args, config_from_args


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hamrl launch",
        description="Start the router, recorder, world, learner and one process per UAV; show "
        "progress; write config.toml, traffic.mcap, metrics.csv, summary.json, a PNG and logs "
        "into the run folder. Ctrl-C stops every process within 10 s. The launcher's router also "
        "connects to every --connect and listens on every --listen endpoint, so `hamrl bus "
        "watch`, a recorder or a router elsewhere can attach.",
    )
    p.add_argument("config", help="TOML config, e.g. configs/demo.toml")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a config field (repeatable)",
    )
    p.add_argument("--uavs", type=int, default=None, help="number of UAV processes (env.n_uavs)")
    p.add_argument("--groups", type=int, default=None, help="number of groups (env.n_groups)")
    p.add_argument("--episodes", type=int, default=None, help="episodes to run (swarm.episodes)")
    p.add_argument("--algo", default=None, help="algorithm the learner trains (train.algo)")
    p.add_argument(
        "--budget",
        type=float,
        default=None,
        metavar="BYTES_PER_S",
        help="inter-group message budget per leader (budget.inter_bytes_per_s)",
    )
    p.add_argument(
        "--policy",
        default=None,
        help="UAV policy: actor (default; the learnt HAMRL actor, initial weights from "
        "--checkpoint or a freshly initialised learner) or nntm (heuristic, no learner)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help="an exported actor .npz, or a `hamrl train` run folder (its actor.npz for the UAVs, "
        "its checkpoint.pt for the learner to continue from)",
    )
    p.add_argument(
        "--replay",
        nargs="+",
        default=[],
        metavar="FILE",
        help="recordings (MCAP, e.g. a run's traffic.mcap) the online learner trains a first round"
        " on before the swarm's traffic (swarm.online = traffic)",
    )
    p.add_argument("--no-learn", action="store_true", help="do not start the learner process")
    p.add_argument("--no-record", action="store_true", help="do not record traffic.mcap")
    p.add_argument("--out", default=None, help="run folder (default runs/<run>-<time>)")
    p.add_argument(
        "--view",
        nargs="?",
        type=int,
        const=8765,
        default=None,
        metavar="PORT",
        help="also serve the run to Foxglove (`hamrl view`) on PORT (default 8765; 0 = a free "
        "port); the URL is printed",
    )
    add_bus_args(p)
    return p


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(argv)
    over = list(args.overrides)
    if args.uavs is not None:
        over.append(f"env.n_uavs={args.uavs}")
    if args.groups is not None:
        over.append(f"env.n_groups={args.groups}")
    if args.episodes is not None:
        over.append(f"swarm.episodes={args.episodes}")
    if args.algo is not None:
        over.append(f'train.algo="{args.algo}"')
    if args.budget is not None:
        over.append(f"budget.inter_bytes_per_s={args.budget}")
    if args.no_learn:
        over.append("swarm.learn=false")
    args.overrides = over
    cfg = config_from_args(args)
    policy = args.policy or "actor"
    from agents.run_swarm import resolve_checkpoint, run_swarm, summary_line
    from learner.actor_settings import adopt_actor_settings

    weights, init = resolve_checkpoint(args.checkpoint)
    if policy == "actor":
        explicit = [o.split("=", 1)[0].strip() for o in over]
        cfg, adopted = adopt_actor_settings(cfg, args.checkpoint, explicit)
        if adopted:
            said = ", ".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}"
                             for k, v in adopted.items())  # fmt: skip
            print(f"hamrl launch: from the actor's config.toml: {said}", file=sys.stderr)
    out = Path(args.out or f"runs/{cfg.bus.run}-{time.strftime('%Y%m%d-%H%M%S')}")
    summary = run_swarm(
        cfg,
        out,
        policy=policy,
        weights=weights,
        record=not args.no_record,
        learner_init=init,
        learner_replay=[str(Path(f).resolve()) for f in args.replay],
        view_port=args.view,
    )
    print(summary_line(summary), file=sys.stderr)
    print(json.dumps(summary))
    return 0 if not summary.get("interrupted") else 130
