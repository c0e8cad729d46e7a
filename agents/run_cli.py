"""``hamrl run``: the main job; for now the reference-policy comparison on the demo config."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from agents.cli import add_config_args, config_from_args
from agents.config import DEFAULT_CONFIG


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hamrl run", description=__doc__)
    add_config_args(parser, default=str(DEFAULT_CONFIG))
    parser.add_argument("--episodes", type=int, default=16, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    args = parser.parse_args(argv)
    cfg = config_from_args(args)
    from agents.sim_cli import compare
    from sim.evaluate import format_table

    summaries, csv, png = compare(cfg, args.episodes, args.seed, args.out)
    print(format_table(summaries))
    print(f"comparison of every reference policy and the bound ({args.episodes} episodes each)")
    print(f"CSV written to {csv}")
    print(f"PNG written to {png}")
    return 0
