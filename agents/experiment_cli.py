"""``hamrl experiment fig2|groups|tasks|bandwidth|ablations``: the paper's experiments, budgeted."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import experiments as ex
from agents.cli import add_config_args, config_from_args
from agents.config import RunConfig, replace
from sim.config import ConfigError

DEFAULT_CONFIG = {
    "fig2": "configs/demo.toml",
    "ablations": "configs/demo.toml",
    "bandwidth": "configs/demo.toml",
    "groups": "configs/paper.toml",
    "tasks": "configs/paper.toml",
}
FAST_TRAIN = {"n_envs": 8, "hidden": 64, "batch_size": 256, "warmup_steps": 320}
DESCRIPTION = """\
Every sub-command writes CSV and PNG into ``--out`` (default results/experiments/<name>) and prints
one JSON line last. Without ``--full`` the training length per run is scaled from
``--budget-minutes``: one measured iteration gives each algorithm's env steps/s, and every learner
gets the same env steps, sized so all runs take about half the budget (far less than the paper's
200k steps; the JSON says how many). ``--env-steps N`` fixes the length instead (reproducible).
Sweeps (groups, tasks) keep the paper's environment sizes but, without ``--full``, train with a
reduced trainer (8 parallel envs, hidden 64, batch 256). Learners and reference policies (NNTM,
the centralised planner, the upper bound) are evaluated on the same held-out seeds
``train.eval_seed ..``.
"""
GROUPS = (8, 10, 12, 14, 16)
TASKS = (200, 300, 400, 500)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hamrl experiment",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="what", required=True)
    helps = {
        "fig2": "eval reward vs env steps of the four learners (+ NNTM, planner, bound)",
        "groups": "completion and cost for 8..16 groups of 5 UAVs, 400 tasks (Figs. 3-4)",
        "tasks": "completion and cost for 200..500 tasks, 10 groups of 5 (Figs. 5-6)",
        "bandwidth": "HAMRL reward/completion vs inter-group bytes per step",
        "ablations": "HAMRL vs no messages, no temporal attention, no leader",
    }
    for name, text in helps.items():
        p = sub.add_parser(name, help=text, description=text)
        add_config_args(p, default=None)
        p.add_argument(
            "--budget-minutes",
            type=float,
            default=3.0,
            help="wall-clock budget for all training runs (ignored with --full)",
        )
        p.add_argument(
            "--env-steps",
            type=int,
            default=None,
            help="train every run exactly this many env steps (no speed measurement; "
            "makes a rerun reproducible)",
        )
        p.add_argument("--seeds", type=int, default=3, help="training seeds per point")
        p.add_argument(
            "--full",
            action="store_true",
            help="the paper's scale: configs/paper.toml and its train.env_steps",
        )
        p.add_argument(
            "--episodes",
            type=int,
            default=None,
            help="held-out evaluation episodes (default: 8, or train.eval_episodes with --full)",
        )
        p.add_argument("--out", type=Path, default=Path("results/experiments") / name)
        if name in ("fig2", "groups", "tasks"):
            p.add_argument(
                "--algos", default=",".join(ex.LEARNERS), help="comma-separated learners"
            )
        if name == "bandwidth":
            p.add_argument(
                "--budgets",
                type=float,
                nargs="+",
                default=[0.0, 400.0, 200.0, 100.0],
                help="bytes/s per leader; 0 = unlimited (plus 'none' always)",
            )
    return parser


def _config(args: argparse.Namespace) -> RunConfig:
    if args.config is None:
        args.config = "configs/paper.toml" if args.full else DEFAULT_CONFIG[args.what]
    cfg = config_from_args(args)
    if args.seeds < 1 or args.budget_minutes <= 0 or (args.env_steps or 1) < 1:
        raise ConfigError("--seeds and --env-steps must be >= 1 and --budget-minutes > 0")
    if args.episodes is None:
        args.episodes = cfg.train.eval_episodes if args.full else 8
    return cfg


def _algos(args: argparse.Namespace) -> list[str]:
    from learner.train import ALGORITHMS

    algos = [a for a in args.algos.split(",") if a]
    bad = [a for a in algos if a not in ALGORITHMS]
    if bad or not algos:
        raise ConfigError(f"--algos {args.algos!r}: allowed {', '.join(ALGORITHMS)}")
    return algos


def fig2(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """Learning curves, final figures, convergence steps and ratios to planner and bound."""
    from tqdm import tqdm

    algos = _algos(args)
    cfg = replace(cfg, train={"eval_episodes": args.episodes})
    steps, speeds = ex.plan_steps(
        cfg, algos, args.seeds, args.budget_minutes * 60, args.full, fixed=args.env_steps
    )
    refs = ex.references(cfg, args.episodes)
    rows: list[dict[str, Any]] = [
        {
            "point": "fig2",
            "method": n,
            "seed": -1,
            "env_steps": 0,
            "convergence_steps": float("nan"),
            **f,
        }
        for n, f in refs.items()
    ]
    curve_rows: list[dict[str, Any]] = []
    curves: dict[str, list[tuple[list[float], list[float]]]] = {}
    bar = tqdm(total=len(algos) * args.seeds, desc="fig2", unit="run")
    for algo in algos:
        for s in range(args.seeds):
            result, curve = ex.train_run(cfg, algo, cfg.train.seed + s, steps[algo], args.out)
            x = [r["env_steps"] for r in curve]
            y = [r["eval_reward"] for r in curve]
            curves.setdefault(algo, []).append((x, y))
            curve_rows += [
                {
                    "method": algo,
                    "seed": s,
                    "env_steps": r["env_steps"],
                    "wall_s": r["wall_s"],
                    "reward": r["eval_reward"],
                    "completion_rate": r["eval_completion_rate"],
                    "total_cost": r["eval_total_cost"],
                }
                for r in curve
            ]
            rows.append(
                {
                    "point": "fig2",
                    "method": algo,
                    "seed": s,
                    "env_steps": result["env_steps"],
                    "convergence_steps": ex.convergence_steps(x, y),
                    **{m: result[f"eval_{m}"] for m in ex.METRICS},
                }
            )
            bar.update(1)
    bar.close()
    table = ex.add_ratios(ex.aggregate(rows))
    for t in table:
        conv = [
            r["convergence_steps"] for r in rows if r["method"] == t["method"] and r["seed"] >= 0
        ]
        t["convergence_steps_mean"] = sum(conv) / len(conv) if conv else float("nan")
    ex.write_csv(args.out / "fig2_curves.csv", curve_rows)
    title = (
        f"{cfg.env.n_uavs} UAVs, {cfg.env.n_groups} groups, {cfg.env.n_tasks} tasks; "
        f"{args.seeds} seeds; steps/run {steps}"
    )
    ex.plot_curves(curves, refs, args.out / "fig2.png", title)
    return {
        "table": table,
        "runs": rows,
        "env_steps_per_run": steps,
        "measured_env_steps_per_s": speeds,
        "png": [str(args.out / "fig2.png")],
        "csv": [str(args.out / "fig2.csv"), str(args.out / "fig2_curves.csv")],
    }


def sweep(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """Groups (8..16 of 5 UAVs, 400 tasks) or tasks (200..500, 10 groups of 5)."""
    if not args.full:
        cfg = replace(cfg, train=FAST_TRAIN)
    if args.what == "groups":
        points = [
            (
                f"g{g}",
                replace(
                    cfg, env={"n_uavs": 5 * g, "n_groups": g, "n_tasks": 400, "group_sizes": ()}
                ),
            )
            for g in GROUPS
        ]
        xlabel, x_of = "groups of 5 UAVs (400 tasks)", lambda p: float(p[1:])
    else:
        points = [
            (
                f"t{t}",
                replace(cfg, env={"n_uavs": 50, "n_groups": 10, "n_tasks": t, "group_sizes": ()}),
            )
            for t in TASKS
        ]
        xlabel, x_of = "tasks (10 groups of 5 UAVs)", lambda p: float(p[1:])
    rows, plan = ex.run_points(
        cfg,
        points,
        _algos(args),
        args.seeds,
        args.budget_minutes * 60,
        args.full,
        args.out,
        args.episodes,
        args.env_steps,
    )
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / f"{args.what}.png"
    ex.plot_sweep(
        table, xlabel, x_of, png, f"{args.seeds} seeds; steps/run {plan['env_steps_per_run']}"
    )
    return {
        "table": table,
        "runs": rows,
        **plan,
        "png": [str(png)],
        "csv": [str(args.out / f"{args.what}.csv")],
    }


def ablations(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """HAMRL and its three ablations at one setting, as a bar-style sweep over methods."""
    rows, plan = ex.run_points(
        cfg,
        [("ablations", cfg)],
        list(ex.ABLATIONS),
        args.seeds,
        args.budget_minutes * 60,
        args.full,
        args.out,
        args.episodes,
        args.env_steps,
    )
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / "ablations.png"
    ex.plot_bars(
        table, png, f"ablations, {args.seeds} seeds; steps/run {plan['env_steps_per_run']}"
    )
    return {
        "table": table,
        "runs": rows,
        **plan,
        "png": [str(png)],
        "csv": [str(args.out / "ablations.csv")],
    }


def bandwidth(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """``hamrl ablate bandwidth --mode inproc`` with budgeted training steps and tqdm."""
    from tqdm import tqdm

    from agents import ablate_cli

    pts = ablate_cli.points(cfg, args.budgets, [cfg.budget.bits], [cfg.budget.d_msg])
    steps, speeds = ex.plan_steps(
        cfg,
        ["hamrl"],
        len(pts) * args.seeds,
        args.budget_minutes * 60,
        args.full,
        min_iters=1,
        fixed=args.env_steps,
    )
    c = replace(
        cfg,
        train={
            "env_steps": steps["hamrl"],
            "eval_every": steps["hamrl"],
            "checkpoint_every": steps["hamrl"],
            "eval_episodes": args.episodes,
            "warmup_steps": min(cfg.train.warmup_steps, steps["hamrl"] // 2),
        },
    )
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(pts) * args.seeds, desc="bandwidth", unit="run")
    for point in pts:
        for s in range(args.seeds):
            res = ablate_cli.run_inproc(c, point, c.train.seed + s, args.out / "runs")
            rows.append(
                {
                    "label": point["label"],
                    "bytes_per_step": point["bytes_per_step"],
                    "seed": s,
                    **res,
                }
            )
            bar.update(1)
    bar.close()
    png = args.out / "bandwidth.png"
    ablate_cli.plot(rows, png)
    table = ex.bandwidth_table(rows, pts)
    return {
        "table": table,
        "runs": rows,
        "env_steps_per_run": steps,
        "measured_env_steps_per_s": speeds,
        "png": [str(png)],
        "csv": [str(args.out / "bandwidth.csv")],
    }


def _print_table(table: Sequence[dict[str, Any]]) -> None:
    cols = [k for k in table[0] if k not in ("n",)]
    print("  ".join(f"{c:>14}" for c in cols))
    for t in table:
        print(
            "  ".join(
                f"{t[c]:>14.4g}" if isinstance(t[c], float) else f"{t[c]!s:>14}" for c in cols
            )
        )


def main(argv: Sequence[str]) -> int:
    args = _parser().parse_args(argv)
    cfg = _config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    run = {
        "fig2": fig2,
        "groups": sweep,
        "tasks": sweep,
        "ablations": ablations,
        "bandwidth": bandwidth,
    }[args.what]
    result = run(args, cfg)
    ex.write_csv(Path(result["csv"][0]), result["table"])
    if args.what != "fig2":
        ex.write_csv(args.out / f"{args.what}_runs.csv", result["runs"])
        result["csv"].append(str(args.out / f"{args.what}_runs.csv"))
    else:
        ex.write_csv(args.out / "fig2_runs.csv", result["runs"])
        result["csv"].append(str(args.out / "fig2_runs.csv"))
    _print_table(result["table"])
    scale = (
        "full (paper scale)"
        if args.full and args.env_steps is None
        else (
            f"fixed --env-steps {args.env_steps}"
            if args.env_steps
            else f"reduced: training scaled to --budget-minutes {args.budget_minutes:g}"
        )
    )
    print(
        f"{args.what}: {scale}; config {args.config}; seeds {args.seeds}; held-out episodes "
        f"{args.episodes} from seed {cfg.train.eval_seed}"
    )
    summary = {
        "experiment": args.what,
        "config": args.config,
        "full": args.full,
        "budget_minutes": args.budget_minutes,
        "fixed_env_steps": args.env_steps,
        "seeds": args.seeds,
        "episodes": args.episodes,
        "eval_seed": cfg.train.eval_seed,
        "wall_s": round(time.monotonic() - start, 1),
        **{k: v for k, v in result.items() if k != "runs"},
    }
    print(json.dumps(summary, default=float))
    return 0
