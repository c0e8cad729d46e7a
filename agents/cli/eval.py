"""``hamrl eval``: evaluate a trained checkpoint with the table and JSON of ``hamrl sim eval``."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hamrl eval", description=__doc__)
    parser.add_argument(
        "--checkpoint",
        type=Path,
        required=True,
        metavar="PATH",
        help="checkpoint.pt of a run folder (its last weights, with torch), a shipped model "
        "folder (models/NAME) or a run folder (its validation-selected best_actor.npz), or an "
        "actor .npz: evaluated with numpy alone, under its folder's config.toml",
    )
    parser.add_argument("--episodes", type=int, default=16, help="episodes to evaluate")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override env/risk/budget fields of the stored config (repeatable)",
    )
    parser.add_argument("--batch", type=int, default=None, help="episodes stepped at once")
    parser.add_argument(
        "--out", type=Path, default=Path("results") / "eval", help="folder for the per-episode CSV"
    )
    parser.add_argument(
        "--against",
        default="",
        metavar="POLICY[,POLICY]",
        help="reference policies (hamrl sim eval names, e.g. nntm,nntm_pays,planner) run on the"
        " same episodes: each one's mean and the checkpoint's paired difference with its 95%% "
        "interval, ratio and episodes won",
    )
    parser.add_argument(
        "--type-first",
        type=float,
        default=None,
        metavar="T",
        help="a shipped actor's decoding, overriding its file's: the action type (standby /"
        " execute / intra / inter) with the most probability at temperature T, then that type's"
        " best action; 0 = the argmax",
    )
    parser.add_argument(
        "--skip-full",
        choices=("on", "off"),
        default=None,
        help="a shipped HAMRL/HAMA actor's decoding, overriding its file's: on = no send to a"
        " UAV whose queue, as the agent knows it, holds Q_max tasks (such a send fails)",
    )
    parser.add_argument(
        "--gap-to",
        default="",
        metavar="POLICY",
        help="where the checkpoint's gap to a teacher (a hamrl sim eval name, e.g. dp_sends_all)"
        " lies: one more run per kind of disagreement (under: the teacher migrates, the"
        " checkpoint keeps its task; over; receiver; timing: execute against standby), the"
        " teacher's action taken there; prints the reward each swap recovers (paired)",
    )
    parser.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _shipped_policy(args: argparse.Namespace) -> tuple[Any, Any, str, int]:
    """(config, policy, name, env steps) of a model folder or ``actor.npz``: numpy only."""
    from configs.errors import ConfigError
    from configs.run import load_config
    from learner.runtime.policy import CONFIG_FILE, NumpyPolicy, load_shipped

    shipped = load_shipped(args.checkpoint)
    if args.type_first is not None:
        shipped.actor.type_first = args.type_first
    if args.skip_full is not None:
        if not hasattr(shipped.actor, "skip_full"):
            raise ConfigError(
                f"--skip-full: {args.checkpoint} is a {shipped.actor.algo} actor; only HAMRL and"
                " HAMA actors (which read their mates' and the leaders' reports) take it"
            )
        shipped.actor.skip_full = args.skip_full == "on"
    cfg = load_config(shipped.path / CONFIG_FILE, args.overrides)
    policy = NumpyPolicy(shipped.actor, cfg.budget)
    policy.check(cfg.env.n_uavs, cfg.env.n_groups, tuple(cfg.env.sizes))
    return cfg, policy, shipped.actor.algo, int(shipped.train.get("env_steps", 0))


def _torch_policy(args: argparse.Namespace) -> tuple[Any, Any, str, int]:
    """(config, policy, name, env steps) of a training checkpoint (``checkpoint.pt``)."""
    from configs.errors import ConfigError
    from configs.run import config_from_data
    from configs.schema import to_dict
    from learner.checkpoint import config_of, load_checkpoint
    from learner.train import make_algorithm

    payload = load_checkpoint(args.checkpoint)
    trained = config_of(payload)
    cfg = trained
    if args.overrides:
        cfg = config_from_data(to_dict(cfg), args.overrides)
    shape = (trained.env.n_uavs, trained.env.n_groups, tuple(trained.env.sizes))
    if shape != (cfg.env.n_uavs, cfg.env.n_groups, tuple(cfg.env.sizes)):
        raise ConfigError(
            f"checkpoint was trained for {shape[0]} UAVs in {shape[1]} groups of sizes "
            f"{list(shape[2])}; this config has {cfg.env.n_uavs} UAVs in {cfg.env.n_groups} "
            f"groups of sizes {list(cfg.env.sizes)}"
        )
    algorithm = make_algorithm(cfg)
    algorithm.load_state_dict(payload["state"])
    policy = lambda env, obs: algorithm.act(env, obs, True)  # noqa: E731
    return cfg, policy, cfg.train.algo, int(payload["extra"].get("env_steps", 0))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from sim.evaluate import flat_summary, format_table, run_episodes, summarise

    against = [p.strip() for p in args.against.split(",") if p.strip()]
    if against:
        from sim.policies import make_policy

        for ref in against:
            make_policy(ref)  # unknown names fail before any work
    if args.gap_to:
        from sim.policies import make_policy

        make_policy(args.gap_to)
    ckpt = args.checkpoint
    shipped = ckpt.is_dir() or ckpt.suffix == ".npz"
    if args.type_first is not None and (not args.type_first >= 0 or not shipped):  # nan too
        parser.error(
            f"--type-first {args.type_first} is not allowed: expected a temperature >= 0"
            " (0 = the argmax), for a shipped actor (models/NAME or its actor.npz)"
        )
    if args.skip_full is not None and not shipped:
        parser.error(
            f"--skip-full {args.skip_full} is not allowed: it is for a shipped actor (models/NAME"
            " or its actor.npz)"
        )
    cfg, policy, name, env_steps = (_shipped_policy if shipped else _torch_policy)(args)
    start = time.monotonic_ns()
    df = run_episodes(
        cfg.env,
        cfg.risk,
        policy,
        args.episodes,
        args.seed,
        batch=args.batch,
        progress=not args.no_progress,
    )
    seconds = (time.monotonic_ns() - start) / 1e9
    summary = summarise(df)
    args.out.mkdir(parents=True, exist_ok=True)
    csv = args.out / f"eval_{name}.csv"
    df.assign(policy=name).to_csv(csv, index=False)
    print(format_table({name: summary}))
    print(
        f"{args.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}) in "
        f"{seconds:.1f} s; per-episode CSV: {csv}"
    )
    versus = _against(cfg, args, df, against, name)
    gap = _gap(cfg, args, df, policy, name) if args.gap_to else {}
    if args.json:
        figures = {
            "policy": name,
            "checkpoint": str(args.checkpoint),
            "env_steps": env_steps,
            "episodes": args.episodes,
            "seed": args.seed,
        }
        figures |= flat_summary(summary)
        figures["csv"] = str(csv)
        if versus:
            figures["against"] = versus
        if gap:
            figures["gap_to"] = {"teacher": args.gap_to, **gap}
        print(json.dumps(figures))
    return 0


def _against(cfg: Any, args: argparse.Namespace, df: Any, against: list[str], name: str
             ) -> dict[str, dict[str, float]]:  # fmt: skip
    """``--against``: each reference on the checkpoint's episodes, paired figures printed."""
    from agents.comparison import evaluate, paired

    out = {}
    for ref in against:
        theirs = evaluate(cfg, ref, args.episodes, args.seed, args.batch, not args.no_progress)
        fig = out[ref] = paired(df, theirs)
        print(f"{name} - {ref}: {fig['diff']:+.1f} reward (95% interval "
              f"{fig['diff'] - fig['diff_ci95']:+.1f} .. {fig['diff'] + fig['diff_ci95']:+.1f}), "
              f"{ref} {fig['reward']:.1f}, ratio {fig['ratio']:.3f}, won "
              f"{fig['wins']:g} of {args.episodes} episodes (paired)")  # fmt: skip
    return out


def _gap(cfg: Any, args: argparse.Namespace, df: Any, policy: Any, name: str
         ) -> dict[str, dict[str, float]]:  # fmt: skip
    """``--gap-to``: the checkpoint with each kind of its disagreements swapped for the
    teacher's actions (``sim.policies.decision_swap``), paired against its own run."""
    from agents.comparison import paired
    from sim.evaluate import run_episodes
    from sim.policies import make_policy
    from sim.policies.decision_swap import KINDS, SwapPolicy

    out = {}
    for kind in KINDS:
        swap = SwapPolicy(policy, make_policy(args.gap_to, args.seed), [kind])
        theirs = run_episodes(cfg.env, cfg.risk, swap, args.episodes, args.seed,
                              batch=args.batch, progress=not args.no_progress)  # fmt: skip
        fig = paired(theirs, df)
        out[kind] = {"reward": float(theirs["reward"].mean()), "recovered": fig["diff"],
                     "recovered_ci95": fig["diff_ci95"],
                     "swapped_per_episode": swap.swapped / args.episodes}  # fmt: skip
        print(f"{name} with its {kind} decisions from {args.gap_to}: "
              f"{out[kind]['reward']:.1f} reward, {fig['diff']:+.1f} (95% interval "
              f"{fig['diff'] - fig['diff_ci95']:+.1f} .. {fig['diff'] + fig['diff_ci95']:+.1f}); "
              f"{out[kind]['swapped_per_episode']:.1f} decisions swapped per episode")  # fmt: skip
    return out
