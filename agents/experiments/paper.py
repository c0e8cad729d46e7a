"""The paper's experiments (``hamrl experiment``): Fig. 2, the sweeps over groups, tasks, eta and
wave series, the ablations and the bandwidth curve; each returns its table, runs, CSV and PNG
paths for the CLI to print."""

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


def fig2(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """Learning curves, final figures, convergence steps and ratios to planner and bound."""
    from tqdm import tqdm

    algos = _algos(args)
    cfg = replace(cfg, train={"eval_episodes": args.episodes})
    steps, speeds = ex.plan_steps(
        cfg, algos, args.seeds, args.budget_minutes * 60, args.full, fixed=args.env_steps
    )
    refs = ex.references(cfg, args.episodes, args.test_seed)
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
            result, curve = ex.train_run(
                cfg, algo, cfg.train.seed + s, steps[algo], args.out, args.test_seed
            )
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
            ex.write_csv(args.out / ex.PARTIAL_CSV, rows)  # as it goes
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
    plots.plot_curves(curves, refs, args.out / "fig2.png", title)
    return {
        "table": table,
        "runs": rows,
        "env_steps_per_run": steps,
        "measured_env_steps_per_s": speeds,
        "png": [str(args.out / "fig2.png")],
        "csv": [str(args.out / "fig2.csv"), str(args.out / "fig2_curves.csv")],
    }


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

    With ``--actor`` the shipped actor runs under each budget as it is (no retraining); otherwise
    HAMRL is trained under each budget (the trainer charges ``bus.budget``'s arithmetic, so it
    learns under the very constraint the swarm runs under). All on the test seeds.
    """
    from tqdm import tqdm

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
            if args.actor is not None:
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
