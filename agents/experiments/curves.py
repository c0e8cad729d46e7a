"""The paper's Fig. 2 (``hamrl experiment fig2``): evaluation reward against environment steps
for HAMRL, MAAC, HAMA and MAPPO, every run on the same CPU budget.

Every (algorithm, seed) run gets the same CPU budget, ``--budget-minutes`` in total split evenly
over the runs, on ``train.threads`` threads, ``--jobs`` runs at a time in separate processes; the
budget is the run's own process CPU time spent training (``time.process_time``, evaluations not
counted), so runs sharing a loaded machine stay comparable. Each run iterates until its share
is spent and is evaluated (deterministic actions) every ``--eval-every`` environment steps and at
the end on the validation seeds (``train.eval_seed ..``, the curves); its final weights are then
evaluated once on the test seeds (``--test-seed ..``, 2,000,000 by default: neither trained nor
selected on), where the reference policies (``core.POLICIES``) and the LP bound run on the very
same episodes (paired). The curves' horizontal lines are the references on the validation seeds.
Writes ``OUT/STEM.csv`` (curves), ``STEM_final.csv`` (test seeds) and ``STEM.png``, prints the
final table on the test seeds (mean and spread over seeds, ratios to NNTM and the planner, the env
steps at which a run first reached 90% of its last validation reward) and one JSON line. Every
finished run's rows are appended at once to ``STEM_runs.csv`` (with the run's budget and config
hash), so a sweep cut off keeps what it finished; ``--resume`` reads that file and runs only the
(algorithm, seed) runs it does not hold at the same config hash (config, algorithm, per-run
budget, evaluation settings). A failed run is reported with its error and the others go on (exit
status 1). ``--ray`` runs every (algorithm, seed) as one Ray task on ``train.threads`` CPUs (a
local Ray, or ``--ray auto``: the cluster ``ray start --head`` started; ``learner.cluster``).
TensorBoard events go to ``OUT/tensorboard`` on the machine that ran the run.

    hamrl experiment fig2 --config configs/paper.toml --budget-minutes 120 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agents.experiments.core import POLICIES as REFERENCE_POLICIES  # the lines beside the curves
from agents.experiments.core import TEST_SEED
from configs.run import load_config, replace
from configs.train import ALGOS, LEARNERS
from learner.cluster import Task, add_ray_argument, config_hash
from learner.cluster import run as run_tasks
from learner.tensorboard import TB_DIR, ScalarBoard
from learner.train import evaluate, make_algorithm
from sim.evaluate import run_episodes
from sim.policies import make_policy
from sim.policies.bound import bound_episodes

OUT = Path("results") / "experiments" / "fig2"


def run_one(
    cfg,
    algo: str,
    seed: int,
    budget_s: float,
    eval_every: int,  # type: ignore[no-untyped-def]
    episodes: int,
    test_seed: int = TEST_SEED,
    out: Path = OUT,
) -> list[dict[str, Any]]:
    """The curve and test-seed rows of one (algorithm, seed) run on ``budget_s`` CPU seconds."""
    run_cfg = replace(cfg, train={"algo": algo, "seed": seed})
    algorithm = make_algorithm(run_cfg)
    rows, env_steps, next_eval = [], 0, eval_every
    spent = 0.0
    board = ScalarBoard(out / TB_DIR / f"{algo}-seed{seed}")  # beside the curves' CSV
    while spent < budget_s:
        start = time.process_time()
        stats = algorithm.iterate()
        env_steps += int(stats["env_steps"])
        spent += time.process_time() - start
        board.iteration(stats)
        if env_steps >= next_eval or spent >= budget_s:
            figures = evaluate(run_cfg, algorithm, episodes)
            board.evaluation(env_steps, figures, algorithm, extra={"perf/cpu_s": spent})
            rows.append(
                {
                    "algo": algo,
                    "seed": seed,
                    "env_steps": env_steps,
                    "cpu_s": spent,
                    "reward": figures["reward"],
                    "completion_rate": figures["completion_rate"],
                }
            )
            next_eval = (env_steps // eval_every + 1) * eval_every
    board.close()
    test = evaluate(run_cfg, algorithm, episodes, seed=test_seed)
    rows.append(
        {
            "algo": algo,
            "seed": seed,
            "env_steps": env_steps,
            "cpu_s": spent,
            "reward": test["reward"],
            "completion_rate": test["completion_rate"],
            "split": "test",
        }
    )
    return rows


def plot(df: pd.DataFrame, lines: dict[str, float], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    for algo, part in df.groupby("algo"):
        start = float(part.groupby("seed")["env_steps"].min().max())  # every seed has begun
        grid = np.linspace(start, part["env_steps"].max(), 50)
        curves = [np.interp(grid, g["env_steps"], g["reward"]) for _, g in part.groupby("seed")]
        mean, std = np.mean(curves, 0), np.std(curves, 0)
        ax.plot(grid, mean, label=algo, linewidth=2)
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    for value in lines.values():  # every reference, named at the right edge
        ax.axhline(value, color="gray", linestyle="--", linewidth=1)
    low, high = ax.get_ylim()
    gap, last = 0.04 * (high - low), -np.inf  # labels at the right edge, kept apart
    for name, value in sorted(lines.items(), key=lambda kv: kv[1]):
        at = max(value, last + gap)
        last = at
        ax.annotate(
            name,
            xy=(1.0, value),
            xycoords=("axes fraction", "data"),
            xytext=(1.01, at),
            textcoords=("axes fraction", "data"),
            va="center",
            fontsize=8,
            color="dimgray",
            arrowprops={"arrowstyle": "-", "color": "lightgray", "linewidth": 0.5},
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation reward per episode (validation seeds)")
    ax.set_title(title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def finished_runs(log: Path, keys: set[tuple[str, int]], resume: bool) -> list[dict[str, float]]:
    """The rows of the runs ``log`` holds whose (config hash, seed) is in ``keys`` (``resume``),
    else a fresh log."""
    if not resume or not log.is_file():
        log.unlink(missing_ok=True)
        return []
    try:
        earlier = pd.read_csv(log, dtype={"config_hash": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise SystemExit(
            f"{log}: unreadable run log ({e}); delete it or run without --resume"
        ) from None
    need = {"algo", "seed", "env_steps", "cpu_s", "reward", "completion_rate", "split"}
    need |= {"budget_s", "config_hash"}
    if not need <= set(earlier.columns):
        raise SystemExit(f"{log}: lacks columns {sorted(need - set(earlier.columns))}")
    pairs = zip(earlier["config_hash"], earlier["seed"], strict=True)
    same = earlier[[(h, int(s)) in keys for h, s in pairs]]
    if len(same) < len(earlier):
        print(f"resume: {len(earlier) - len(same)} rows of another config or budget ignored")
    # a run counts as finished only with its test row (the last it writes)
    tested = same[same["split"] == "test"][["algo", "seed"]].drop_duplicates()
    same = same.merge(tested, on=["algo", "seed"])
    same.to_csv(log, index=False)  # the log keeps only what is reused
    return same.to_dict("records")


def build_parser(prog: str, out: Path, budget_minutes: float) -> argparse.ArgumentParser:
    """The options of Fig. 2 (``hamrl experiment fig2``; ``bench/learning_curves.py``)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default="configs/paper.toml", help="TOML config")
    parser.add_argument(
        "--algos", default=",".join(LEARNERS), help=f"comma-separated, of {', '.join(ALGOS)}"
    )
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per algorithm")
    parser.add_argument(
        "--budget-minutes",
        type=float,
        default=budget_minutes,
        help="total CPU budget, split evenly over algorithms x seeds",
    )
    parser.add_argument("--eval-every", type=int, default=8000, help="env steps between evals")
    parser.add_argument(
        "--eval-episodes", "--episodes", dest="eval_episodes", type=int, default=16,
        help="episodes per evaluation (validation and test seeds)",
    )  # fmt: skip
    parser.add_argument(
        "--test-seed", type=int, default=TEST_SEED, help="first test seed of the final table"
    )
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (processes)")
    add_ray_argument(parser)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one config field (repeatable)",
    )
    parser.add_argument("--out", type=Path, default=out, help="folder of the CSV, PNG, runs")
    parser.add_argument(
        "--keep",
        default=None,
        help="CSV of an earlier run at the same config and budget: its rows of the algorithms"
        " that did not run now are kept (rerun one algorithm, then merge)",
    )
    parser.add_argument("--show", default=None, help="algorithms of the table (default --algos)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the finished runs of OUT/STEM_runs.csv at the same config hash (config,"
        " algorithm, per-run budget, evaluations) and run only the rest (a sweep cut off goes on"
        " where it stopped)",
    )
    return parser


def main(
    argv: Sequence[str] | None = None,
    prog: str = "hamrl experiment fig2",
    out: Path = OUT,
    stem: str = "fig2",
    budget_minutes: float = 3.0,
) -> int:
    """Fig. 2 with the options of ``build_parser``; files ``OUT/STEM*`` (module docstring)."""
    parser = build_parser(prog, out, budget_minutes)
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.jobs < 1 or args.budget_minutes < 0:
        parser.error(
            f"--seeds {args.seeds}, --jobs {args.jobs}, --budget-minutes {args.budget_minutes}:"
            " seeds and jobs must be >= 1, the budget >= 0"
        )
    algos = args.algos.split(",")
    if unknown := [a for a in algos if a not in ALGOS]:
        parser.error(f"--algos {args.algos!r}: {unknown[0]!r} is not one of {', '.join(ALGOS)}")
    cfg = load_config(args.config, args.overrides)
    out = args.out
    per_run = args.budget_minutes * 60 / (len(algos) * args.seeds)
    out.mkdir(parents=True, exist_ok=True)
    evals = (per_run, args.eval_every, args.eval_episodes, args.test_seed)
    hashes = {algo: config_hash(cfg, algo, *evals) for algo in algos}
    tasks = [
        Task(
            config_hash=hashes[algo],
            seed=seed,
            label=f"{algo} seed {seed}",
            fn=run_one,
            args=(
                cfg,
                algo,
                seed,
                per_run,
                args.eval_every,
                args.eval_episodes,
                args.test_seed,
                out.resolve(),
            ),
            num_cpus=max(1, cfg.train.threads),
        )  # fmt: skip
        for algo in algos
        for seed in range(args.seeds)
    ]
    log = out / f"{stem}_runs.csv"
    rows = finished_runs(log, {t.key for t in tasks}, args.resume)
    done = {(r["config_hash"], int(r["seed"])) for r in rows}
    todo = [t for t in tasks if t.key not in done]
    if done:
        print(f"resumed: {len(done)} finished runs kept, {len(todo)} to run", flush=True)

    def keep(task: Task, run_rows: list[dict[str, Any]]) -> None:  # as each run finishes
        for r in run_rows:
            r["budget_s"], r["config_hash"] = per_run, task.config_hash
        pd.DataFrame(run_rows).to_csv(log, mode="a", header=not log.is_file(), index=False)
        rows.extend(run_rows)

    def test_reward(run_rows: list[dict[str, Any]]) -> tuple[str, float]:
        last = run_rows[-1]  # the test row
        return f"{last['algo']} seed {last['seed']}", float(last["reward"])

    failures = run_tasks(todo, keep, args.ray, stem, test_reward, jobs=args.jobs)
    for failure in failures:
        print(f"failed: {failure.task.label}: {failure.error}", file=sys.stderr)
    if failures and not rows:
        print(f"{stem}: no run finished", file=sys.stderr)
        return 1
    df = pd.DataFrame(rows).drop(columns=["budget_s", "config_hash"], errors="ignore")
    if len(df):
        df = df[df["algo"].isin(algos)].sort_values(["algo", "seed"], kind="stable")
    if "split" not in df:
        df["split"] = "validation"
    df["split"] = df["split"].fillna("validation")
    if args.keep:  # earlier rows of every algorithm not run now (--budget-minutes 0: none run)
        earlier = pd.read_csv(args.keep)
        finals = Path(args.keep).with_name(Path(args.keep).stem + "_final.csv")
        if finals.is_file():  # the test-seed rows are written beside the curves
            earlier = pd.concat([earlier, pd.read_csv(finals)], ignore_index=True)
        earlier["split"] = earlier.get("split", "validation")
        earlier["split"] = earlier["split"].fillna("validation")
        ran = set(df["algo"]) if len(df) else set()
        df = pd.concat([earlier[~earlier["algo"].isin(ran)], df], ignore_index=True)
    algos = args.show.split(",") if args.show else algos
    curves = df[df["split"] == "validation"]
    final = df[df["split"] == "test"].groupby(["algo", "seed"]).tail(1)
    per_run = float(final["cpu_s"].mean())  # what the runs spent (the last iteration overshoots)
    first, n = cfg.train.eval_seed, args.eval_episodes

    def references(seed: int) -> dict[str, dict[str, float]]:
        out = {}
        for name in REFERENCE_POLICIES:
            ep = run_episodes(cfg.env, cfg.risk, make_policy(name, 0), n, seed)
            out[name] = {"reward": float(ep["reward"].mean()),
                         "completion": float(ep["completion_rate"].mean())}  # fmt: skip
        out["bound"] = {
            "reward": float(bound_episodes(cfg.env, cfg.risk, n, seed)["reward"].mean())
        }
        return out

    lines = {k: v["reward"] for k, v in references(first).items() if k != "exec_if_pays"}
    test_refs = references(args.test_seed)
    csv = out / f"{stem}.csv"
    curves.to_csv(csv, index=False)
    final.to_csv(out / f"{stem}_final.csv", index=False)
    png = out / f"{stem}.png"
    plot(
        curves,
        lines,
        png,
        f"{cfg.env.n_uavs} UAVs, {cfg.env.n_tasks} tasks, {per_run:.0f} s "
        f"CPU per run, {args.seeds} seeds",
    )
    table = {}
    print(f"test seeds {args.test_seed}..{args.test_seed + n - 1} (paired), final weights")
    print(
        f"{'algo':<8} {'env steps':>10} {'reward':>16} {'completion':>11} {'x NNTM':>7} "
        f"{'x planner':>9} {'steps to 90%':>12}"
    )
    nntm, planner = test_refs["nntm"]["reward"], test_refs["planner"]["reward"]
    for algo in algos:
        f = final[final["algo"] == algo]
        r = f["reward"]
        reach = []
        for _, g in curves[curves["algo"] == algo].groupby("seed"):
            g = g.sort_values("env_steps")
            goal = 0.9 * float(g["reward"].iloc[-1])
            reach.append(float(g[g["reward"] >= goal]["env_steps"].iloc[0]))
        table[algo] = {
            "reward_mean": float(r.mean()),
            "reward_std": float(r.std(ddof=0)),
            "completion_mean": float(f["completion_rate"].mean()),
            "env_steps_mean": float(f["env_steps"].mean()),
            "ratio_to_nntm": float(r.mean() / nntm),
            "ratio_to_planner": float(r.mean() / planner),
            "steps_to_90pct": float(np.mean(reach)) if reach else float("nan"),
        }
        t = table[algo]
        spread = f"{t['reward_mean']:.1f} ±{t['reward_std']:.1f}"
        print(
            f"{algo:<8} {t['env_steps_mean']:>10.0f} {spread:>16} {t['completion_mean']:>11.3f} "
            f"{t['ratio_to_nntm']:>7.3f} {t['ratio_to_planner']:>9.3f} "
            f"{t['steps_to_90pct']:>12.0f}"
        )
    for name, ref in test_refs.items():
        cell = f"{ref['completion']:>11.3f}" if "completion" in ref else f"{'':>11}"
        print(f"{name:<8} {'':>10} {ref['reward']:>16.1f} {cell}")
    print(
        json.dumps(
            {
                "config": args.config,
                "budget_minutes": args.budget_minutes,
                "cpu_s_per_run": per_run,
                "seeds_per_algo": {
                    a: int(final[final["algo"] == a]["seed"].nunique()) for a in algos
                },
                "seeds": args.seeds,
                "jobs": args.jobs,
                "final": table,
                "test_seed": args.test_seed,
                "reference": test_refs,
                "reference_validation": lines,
                "csv": str(csv),
                "png": str(png),
                "failed": [f.row() for f in failures],
            }
        )
    )
    return 1 if failures else 0
