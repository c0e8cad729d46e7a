"""The paper's experiments (``hamrl experiment``): the sweeps over groups, tasks, eta and wave
series, the ablations and the bandwidth curve; each returns its table, runs, CSV and PNG paths for
the CLI to print (Fig. 2 is ``agents.experiments.curves``)."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import Any

from agents.experiments import ablation, plots
from agents.experiments import core as ex
from agents.experiments.points import PointResult, run_sweep
from configs.errors import ConfigError
from configs.run import RunConfig, replace
from learner.cluster import Task, config_hash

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
    outcome, plan = ex.run_points(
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
        args.ray,
        args.resume,
        getattr(args, "type_first", None),
    )
    rows = outcome.rows
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / f"{args.what}.png"
    trained = plan["env_steps_per_run"]
    title = f"{args.seeds} seeds; steps/run {trained}" if trained else "not retrained"
    shipped = ", ".join(f"actor:{a.name}" for a in args.actor or ())
    if table:
        plots.plot_sweep(table, xlabel, x_of, png, f"{title}; {shipped}" if shipped else title)
    return {
        "table": table,
        "runs": rows,
        **plan,
        **outcome.summary(),
        "png": [str(png)],
        "csv": [str(args.out / f"{args.what}.csv")],
    }


def ablations(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """HAMRL and its three ablations at one setting, as a bar-style sweep over methods."""
    outcome, plan = ex.run_points(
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
        ray=args.ray,
        resume=args.resume,
    )
    rows = outcome.rows
    table = ex.add_ratios(ex.aggregate(rows))
    png = args.out / "ablations.png"
    if table:
        steps = plan["env_steps_per_run"]
        plots.plot_bars(table, png, f"ablations, {args.seeds} seeds; steps/run {steps}")
    return {
        "table": table,
        "runs": rows,
        **plan,
        **outcome.summary(),
        "png": [str(png)],
        "csv": [str(args.out / "ablations.csv")],
    }


def bandwidth_point(
    cfg: RunConfig, point: dict[str, Any], seed: int, how: str, actor: Any, steps: int,
    test_seed: int, run_dir: Path,
) -> PointResult:  # fmt: skip
    """One bandwidth point's row at one seed: a shipped actor through the swarm (``how`` = swarm,
    ``actor`` its folder) or in-process (actor, the loaded actor), or HAMRL trained for ``steps``
    (train)."""
    if how == "swarm":
        res = ablation.run_swarm_point(cfg, actor, run_dir)
    elif how == "actor":
        res = ex.actor_figures(cfg, actor, cfg.train.eval_episodes, test_seed)
    else:
        trained, files = ex.train_point(cfg, point["label"], "hamrl", seed, steps, test_seed)
        res = trained[0]
    row = {"label": point["label"], "bytes_per_step": point["bytes_per_step"], "seed": seed,
           "reward": res["reward"], "completion_rate": res["completion_rate"]}  # fmt: skip
    return [row], files if how == "train" else {}


def bandwidth(args: argparse.Namespace, cfg: RunConfig) -> dict[str, Any]:
    """HAMRL against the inter-group budget and the message bits, down to no messages.

    With ``--actor`` the shipped actor runs under each budget as it is (no retraining): in-process
    (``--mode inproc``) or through the real process swarm, its leaders' own token buckets applying
    the budget (``--mode swarm``: ``swarm.episodes`` = ``--episodes``, ``swarm.seed`` =
    ``--test-seed``; not on Ray: the swarm's processes want the machine); otherwise HAMRL is
    trained under each budget (the trainer charges ``bus.budget``'s arithmetic, so it learns under
    the very constraint the swarm runs under). All on the test seeds; each (budget, seed) one task.
    """
    if args.run_in == "swarm" and args.actor is None:
        raise ConfigError("--mode swarm runs a shipped actor through the swarm: give --actor")
    if args.run_in == "swarm" and args.ray is not None:
        raise ConfigError("--mode swarm runs its own processes: run it without --ray")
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
    how = "train" if args.actor is None else "swarm" if args.run_in == "swarm" else "actor"
    folder = None if args.actor is None else args.actor[0].resolve()
    shipped = None if folder is None else hashlib.sha256((folder / "actor.npz").read_bytes())
    actor = folder  # swarm: a path
    if how == "actor" and folder:
        actor = ex.load_actors([folder], args.type_first)[0][1]
    decoding = ex.decoding_part(getattr(args, "type_first", None))
    seeds = 1 if args.actor is not None else args.seeds
    tasks = []
    for point in pts:
        at = replace(c, budget=point["budget"])
        if how == "swarm":
            at = replace(at, swarm={"episodes": args.episodes, "seed": args.test_seed})
        key = config_hash(
            at, how, shipped and shipped.hexdigest(), steps["hamrl"], args.test_seed, *decoding
        )
        for s in range(seeds):
            fn_args = (at, point, s, how, actor, steps["hamrl"], args.test_seed,
                       args.out / point["label"])  # fmt: skip
            tasks.append(Task(config_hash=key, seed=s, label=f"{point['label']} seed {s}",
                              fn=bandwidth_point, args=fn_args,
                              num_cpus=max(1, at.train.threads)))  # fmt: skip
    outcome = run_sweep(tasks, args.out, args.resume, args.ray)
    rows = outcome.rows
    png = args.out / "bandwidth.png"
    if rows:
        ablation.plot(rows, png)
    ran = {r["label"] for r in rows}
    table = ex.bandwidth_table(rows, [p for p in pts if p["label"] in ran])
    return {
        "table": table,
        "runs": rows,
        "env_steps_per_run": steps,
        "measured_env_steps_per_s": speeds,
        **outcome.summary(),
        "png": [str(png)],
        "csv": [str(args.out / "bandwidth.csv")],
    }
