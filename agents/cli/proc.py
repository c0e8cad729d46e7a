"""``hamrl proc world|uav|learner``: one swarm process, as the launcher starts it."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from agents.cli import add_bus_args, add_config_args, config_from_args


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="hamrl proc",
        description="Run one swarm process (the launcher starts these; by hand across hosts).",
    )
    sub = parser.add_subparsers(dest="role", required=True)
    world = sub.add_parser("world", help="the world process hosting the simulator")
    world.add_argument("--out", default=None, help="folder for metrics.csv")
    uav = sub.add_parser("uav", help="one UAV process (leader role included)")
    uav.add_argument("--uav", type=int, required=True, help="UAV index 0..N-1")
    uav.add_argument("--policy", default="nntm", help="nntm (heuristic) or actor")
    uav.add_argument("--weights", default=None, help="exported actor .npz (policy actor)")
    learner = sub.add_parser("learner", help="the online learner process")
    learner.add_argument("--out", required=True, help="folder for checkpoints")
    learner.add_argument(
        "--init", default=None, help="start from this training run's checkpoint.pt (hamrl train)"
    )
    learner.add_argument(
        "--replay",
        nargs="+",
        default=[],
        metavar="FILE",
        help="recordings (MCAP) a first traffic round trains on before the swarm's traffic",
    )
    for p in (uav, learner):
        p.add_argument(
            "--no-join-check",
            action="store_true",
            help="do not compare this config with the live run's behind --connect (the launcher"
            " passes it: it wrote the config); by hand, a mismatch is refused in one line",
        )
    for p in (world, uav, learner):
        add_config_args(p)
        add_bus_args(p)
    args = parser.parse_args(argv)
    cfg = config_from_args(args)
    if args.role in ("uav", "learner") and not args.no_join_check:
        from agents.preflight import check_join

        check_join(cfg, args.role)  # a hand-started process must speak the live run's format
    match args.role:
        case "world":
            from agents import world as world_mod

            return world_mod.main(cfg, args.out)
        case "uav":
            from agents import uav as uav_mod

            return uav_mod.main(cfg, args.uav, args.policy, args.weights)
        case "learner":
            from agents import learner_loop

            return learner_loop.main(cfg, args.out, args.init, args.replay)
        case _:
            raise ValueError(f"unknown {args.role=}")
