"""The paper's experiments (``hamrl experiment``): the sweeps over groups, tasks, eta and wave
series, the ablations and the bandwidth curve; each returns its table, runs, CSV and PNG paths for
the CLI to print (Fig. 2 is ``agents.experiments.curves``)."""

from __future__ import annotations

import argparse
from typing import Any

from agents.experiments import ablation, plots
from agents.experiments import core as ex
from configs.errors import ConfigError
from configs.run import RunConfig, replace

FAST_TRAIN = {"hidden": 64}  # the shipped paper actors' width (models/paper-hamrl and the rest)
GROUPS = (8, 10, 12, 14, 16)
TASKS = (200, 300, 400, 500)
ETAS = (0.5, 1.0, 2.0)
RISK_SERIES = ("mooloolaba", "ndbc", "synthetic")  # trained on the first (configs/paper.toml)


def _algos(args: argparse.Namespace) -> list[str]:
    from learner.train import ALGORITHMS

    algos = [a for a in args.algos.split(",") if a and a != "none"]
    bad = [a for a in algos if a not in ALGORITHMS]
    if bad or (not algos and args.algos != "none"):
        raise ConfigError(f"--algos {args.algos!r}: allowed {', '.join(ALGORITHMS)}")
    return algos


def sweep(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """Groups (8..16 of 5 UAVs, 400 tasks), tasks (200..500, 10 groups of 5) or eta."""
    if not args.full:
        cfg = replace(cfg, train=FAST_TRAIN)
    if args.what == "eta":
        points = [(f"eta{e:g}", replace(cfg, env={"eta": e})) for e in ETAS]
        xlabel, x_of = "the operator's eta", lambda p: float(p[3:])
    elif args.what == "risk":
        points = [(src, replace(cfg, risk={"source": src})) for src in RISK_SERIES]
        xlabel, x_of = "wave series (0 mooloolaba, 1 ndbc, 2 synthetic)", RISK_SERIES.index
    elif args.what == "groups":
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
        args.actor or (),
        args.test_seed,
    )
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / f"{args.what}.png"
    trained = plan["env_steps_per_run"]
    title = f"{args.seeds} seeds; steps/run {trained}" if trained else "not retrained"
    shipped = ", ".join(f"actor:{a.name}" for a in args.actor or ())
    plots.plot_sweep(table, xlabel, x_of, png, f"{title}; {shipped}" if shipped else title)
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
        test_seed=args.test_seed,
    )
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / "ablations.png"
    plots.plot_bars(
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
    """HAMRL against the inter-group budget and the message bits, down to no messages.

    With ``--actor`` the shipped actor runs under each budget as it is (no retraining): in-process
    (``--mode inproc``) or through the real process swarm, its leaders' own token buckets applying
    the budget (``--mode swarm``: ``swarm.episodes`` = ``--episodes``, ``swarm.seed`` =
    ``--test-seed``); otherwise HAMRL is trained under each budget (the trainer charges
    ``bus.budget``'s arithmetic, so it learns under the very constraint the swarm runs under).
    All on the test seeds.
    """
    from tqdm import tqdm

    if args.run_in == "swarm" and args.actor is None:
        raise ConfigError("--mode swarm runs a shipped actor through the swarm: give --actor")
    pts = ablation.points(cfg, args.budgets, args.bits or [cfg.budget.bits], [cfg.budget.d_msg])
    steps: dict[str, int] = {"hamrl": 0}
    speeds: dict[str, float] = {}
    if args.actor is None:
        steps, speeds = ex.plan_steps(
            cfg,
            ["hamrl"],
            len(pts) * args.seeds,
            args.budget_minutes * 60,
            args.full,
            min_iters=1,
            fixed=args.env_steps,
        )
    c = replace(cfg, train={"eval_episodes": args.episodes})
    rows: list[dict[str, Any]] = []
    seeds = 1 if args.actor is not None else args.seeds
    bar = tqdm(total=len(pts) * seeds, desc="bandwidth", unit="run")
    for point in pts:
        at = replace(c, budget=point["budget"])
        for s in range(seeds):
            if args.run_in == "swarm":
                swarm = {"episodes": args.episodes, "seed": args.test_seed}
                res = ablation.run_swarm_point(
                    replace(at, swarm=swarm), args.actor[0], args.out / point["label"]
                )
            elif args.actor is not None:
                res = ex.actor_figures(at, args.actor[0], args.episodes, args.test_seed)
            else:
                res, _ = ex.train_run(
                    at, "hamrl", c.train.seed + s, steps["hamrl"], args.out / point["label"],
                    args.test_seed,
                )  # fmt: skip
                res = {m: res[f"eval_{m}"] for m in ("reward", "completion_rate")}
            rows.append(
                {
                    "label": point["label"],
                    "bytes_per_step": point["bytes_per_step"],
                    "seed": s,
                    "reward": res["reward"],
                    "completion_rate": res["completion_rate"],
                }
            )
            ex.write_csv(args.out / ex.PARTIAL_CSV, rows)  # as it goes
            bar.update(1)
    bar.close()
    png = args.out / "bandwidth.png"
    ablation.plot(rows, png)
    table = ex.bandwidth_table(rows, pts)
    return {
        "table": table,
        "runs": rows,
        "env_steps_per_run": steps,
        "measured_env_steps_per_s": speeds,
        "png": [str(png)],
        "csv": [str(args.out / "bandwidth.csv")],
    }
