"""``hamrl sim eval | compare``: evaluate reference policies on the batch simulator."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from agents.cli import add_config_args, config_from_args
from agents.comparison import bound_figures, compare, evaluate, ratio_table, ratios
from configs.run import POLICY_NAMES, RESEARCH_POLICY_NAMES, RunConfig

DEFAULT_OUT = Path("results") / "sim"


def _common(p: argparse.ArgumentParser, episodes: int) -> None:
    add_config_args(p)
    p.add_argument("--episodes", type=int, default=episodes, help="episodes per policy")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--batch", type=int, default=None, help="episodes stepped at once (default 32)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the CSV (and PNG)")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    limit = "seconds per episode plan of the planner (default 30; hits are reported)"
    p.add_argument("--time-limit", type=float, default=None, help=limit)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hamrl sim", description=__doc__)
    sub = parser.add_subparsers(dest="action", required=True)
    ev = sub.add_parser("eval", help="evaluate one policy: table of means and 95%% intervals")
    ev.add_argument(
        "--policy",
        required=True,
        help=f"one of: {', '.join(POLICY_NAMES)}; or a research rule:"
        f" {', '.join(RESEARCH_POLICY_NAMES)}",
    )
    _common(ev, episodes=16)
    cmp = sub.add_parser(
        "compare", help=f"every reference policy ({', '.join(POLICY_NAMES)}) and the bound"
    )
    _common(cmp, episodes=16)
    return parser


def main_eval(cfg: RunConfig, args: argparse.Namespace) -> int:
    from sim.evaluate import flat_summary, format_table, summarise
    from sim.policies import make_policy
    from sim.policies.bound import bound_episodes

    make_policy(args.policy)  # unknown names fail before any work
    df = evaluate(cfg, args.policy, args.episodes, args.seed, args.batch, not args.no_progress,
                  args.time_limit)  # fmt: skip
    seconds = df.attrs["seconds"]
    bound = bound_episodes(cfg.env, cfg.risk, args.episodes, args.seed)
    bounds = bound_figures(df["reward"], bound)
    summary = summarise(df)
    args.out.mkdir(parents=True, exist_ok=True)
    csv = args.out / f"eval_{args.policy}.csv"
    df.assign(policy=args.policy).to_csv(csv, index=False)
    print(format_table({args.policy: summary}))
    print(f"{args.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}) in "
          f"{seconds:.1f} s; per-episode CSV: {csv}")  # fmt: skip
    print(f"bound {bounds['bound_reward']:.1f} (fluid {bounds['bound_fluid_reward']:.1f}); "
          f"reward / bound {bounds['reward_over_bound']:.3f}")  # fmt: skip
    planner = df.attrs.get("planner")
    if planner and planner["time_limit_hits"]:
        print(f"planner hit its time limit in {planner['time_limit_hits']} of "
              f"{planner['plans']} plans (the plans found so far were used)")  # fmt: skip
    if args.json:
        figures = {"policy": args.policy, "episodes": args.episodes, "seed": args.seed}
        figures |= flat_summary(summary)
        figures |= bounds
        figures["seconds_per_episode"] = seconds / args.episodes
        if planner:
            figures |= {f"planner_{k}": v for k, v in planner.items()}
        figures["csv"] = str(csv)
        print(json.dumps(figures))
    return 0


def main_compare(cfg: RunConfig, args: argparse.Namespace) -> int:
    from sim.evaluate import flat_summary, format_table

    summaries, csv, png = compare(cfg, args.episodes, args.seed, args.out, args.batch,
                                  progress=not args.no_progress,
                                  time_limit=args.time_limit)  # fmt: skip
    print(format_table(summaries))
    print()
    print(ratio_table(summaries))
    print(f"CSV: {csv}")
    print(f"PNG: {png}")
    if args.json:
        figures = {name: flat_summary(s) | ratios(summaries, name) for name, s in summaries.items()}
        print(json.dumps({"episodes": args.episodes, "seed": args.seed, "policies": figures,
                          "csv": str(csv), "png": str(png)}))  # fmt: skip
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = config_from_args(args)
    if args.action == "eval":
        return main_eval(cfg, args)
    return main_compare(cfg, args)
