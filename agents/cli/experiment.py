"""``hamrl experiment fig2|groups|tasks|bandwidth|ablations|eta|risk``: the paper's experiments,
budgeted."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.cli import add_config_args, config_from_args
from agents.experiments import core as ex
from agents.experiments import curves, paper
from agents.experiments.points import write_csv
from configs.errors import ConfigError
from configs.run import RunConfig
from learner.cluster import add_ray_argument

FIG2 = "eval reward vs env steps of the four learners at equal CPU time (+ references, bound)"
DEFAULT_CONFIG = "configs/paper.toml"  # or, with --actor, the shipped actor's own config.toml
DESCRIPTION = """\
Every sub-command writes CSV and PNG into ``--out`` (default results/experiments/<name>; every
finished run also at once into runs_so_far.csv, so a cut-off sweep keeps its runs) and prints
one JSON line last. ``fig2`` gives every (learner, seed) run the same CPU time, its share of
``--budget-minutes`` (``hamrl experiment fig2 --help``). In the others, without ``--full`` the
training length per run is scaled from ``--budget-minutes``: one measured iteration gives each
algorithm's env steps/s, and every learner gets the same env steps, sized so all runs take about
half the budget (far less than the paper's 200k steps; the JSON says how many). ``--env-steps N``
fixes the length instead (reproducible).
Every point (a setting's references; each algorithm x setting x seed) is one task: ``--ray``
runs each as one Ray task (a local Ray on this machine's cores; ``--ray auto`` joins the cluster
``ray start --head`` started; ``pip install -e '.[cluster]'``), and its rows are appended to
runs_so_far.csv as it finishes; ``--resume`` runs only the points that file does not hold (by
config hash and seed: the same --env-steps, episodes and test seeds). A failed point is reported
with its error, the others go on, and the exit status is then 1.
Sweeps (groups, tasks, eta) keep the paper's environment sizes but, without ``--full``, train
hidden 64 (as the shipped paper actors). Curves are taken on the validation seeds
``train.eval_seed ..``; every reported figure is on the test seeds ``--test-seed ..`` (2,000,000
by default), where the learners' final weights, the reference policies (NNTM, nntm_pays,
exec_if_pays, the reward-maximising planner) and the LP bound run on the same episodes (paired).
``--actor models/NAME`` adds a shipped actor, evaluated at every point without retraining (its
config.toml is then the default --config); with ``--algos none`` nothing is trained. ``bandwidth
--mode swarm --actor models/NAME`` runs the actor through the real process swarm at each budget.
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hamrl experiment",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("fig2", help=FIG2, add_help=False)  # its own options: agents.experiments.curves
    helps = {
        "groups": "completion and cost for 8..16 groups of 5 UAVs, 400 tasks (Figs. 3-4)",
        "tasks": "completion and cost for 200..500 tasks, 10 groups of 5 (Figs. 5-6)",
        "bandwidth": "HAMRL reward/completion vs inter-group bytes per step (in-process or"
        " through the process swarm)",
        "ablations": "HAMRL vs no messages, no temporal attention, no leader",
        "eta": "the operator's eta (0.5 / 1.0 / 2.0): reward and completion of every policy",
        "risk": "generalisation: every policy on each wave series (mooloolaba, ndbc, synthetic)",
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
            help="the config's own scale (configs/paper.toml unless --config or --actor): every"
            " run trains its train.env_steps, tests on its train.eval_episodes; groups, tasks,"
            " eta and risk keep its network (without --full they train at hidden 64)",
        )
        p.add_argument(
            "--episodes",
            type=int,
            default=None,
            help="test episodes per policy (default: 8, or train.eval_episodes with --full)",
        )
        p.add_argument(
            "--test-seed",
            type=int,
            default=ex.TEST_SEED,
            help="first test seed: every reported figure is on seeds test-seed.. (paired)",
        )
        p.add_argument("--out", type=Path, default=Path("results/experiments") / name)
        add_ray_argument(p)
        p.add_argument(
            "--resume",
            action="store_true",
            help="keep the points OUT/runs_so_far.csv holds (same config hash and seed) and run"
            " only the rest",
        )
        if name in ("groups", "tasks", "eta", "risk"):
            p.add_argument(
                "--algos",
                default="hamrl"
                if name == "eta"
                else "none"
                if name == "risk"
                else ",".join(ex.LEARNERS),
                help="comma-separated learners to train at every point, or 'none'",
            )
        if name in ("groups", "tasks", "eta", "risk", "bandwidth"):
            p.add_argument(
                "--actor",
                type=Path,
                action="append",
                default=None,
                help="a shipped actor folder (models/NAME; repeatable) evaluated at every point "
                "as it is; "
                "bandwidth: evaluated under each budget instead of training",
            )
            p.add_argument(
                "--type-first",
                type=float,
                default=None,
                metavar="T",
                help="decode every --actor at type-first temperature T instead of its shipped "
                "decoding (0: the argmax; hamrl eval --type-first alike); not with --mode swarm",
            )
        if name == "bandwidth":
            p.add_argument(
                "--budgets",
                type=float,
                nargs="+",
                default=[0.0, 400.0, 200.0, 100.0],
                help="bytes/s per leader; 0 = unlimited (plus 'none' always)",
            )
            p.add_argument(
                "--bits",
                type=int,
                nargs="+",
                default=None,
                help="message bits (default: budget.bits)",
            )
            p.add_argument(
                "--mode",
                dest="run_in",  # not args.mode: that is the bus's (agents.cli.config_from_args)
                choices=("inproc", "swarm"),
                default="inproc",
                help="inproc: the simulator in this process; swarm: the --actor through the"
                " process swarm (swarm.episodes = --episodes from swarm.seed = --test-seed)",
            )
    return parser


def _config(args: argparse.Namespace) -> RunConfig:
    actors = getattr(args, "actor", None) or []
    for actor in actors:
        if not (actor / "actor.npz").is_file():
            raise ConfigError(f"--actor {actor}: not a model folder (no actor.npz); see models/")
    if args.what == "bandwidth" and len(actors) > 1:
        raise ConfigError(f"bandwidth takes one --actor, got {len(actors)}")
    type_first = getattr(args, "type_first", None)
    if type_first is not None:
        if not actors or not type_first >= 0:
            raise ConfigError(
                f"--type-first {type_first} is not allowed: expected a temperature >= 0 for the"
                " --actor folders"
            )
        if getattr(args, "run_in", "inproc") == "swarm":
            raise ConfigError("--type-first is not allowed with --mode swarm: the UAVs decode as"
                              " the actor folder says")  # fmt: skip
    if args.config is None:
        args.config = str(actors[0] / "config.toml") if actors else DEFAULT_CONFIG
    cfg = config_from_args(args)
    if args.seeds < 1 or args.budget_minutes <= 0 or (args.env_steps or 1) < 1:
        raise ConfigError("--seeds and --env-steps must be >= 1 and --budget-minutes > 0")
    if args.episodes is None:
        args.episodes = cfg.train.eval_episodes if args.full else 8
    return cfg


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
    if argv and argv[0] == "fig2":
        return curves.main(argv[1:])
    args = _parser().parse_args(argv)
    cfg = _config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    run = {
        "groups": paper.sweep,
        "tasks": paper.sweep,
        "eta": paper.sweep,
        "risk": paper.sweep,
        "ablations": paper.ablations,
        "bandwidth": paper.bandwidth,
    }[args.what]
    result = run(args, cfg)
    for failed in result["failed"]:
        print(f"failed: {failed['label']}: {failed['error']}", file=sys.stderr)
    if not result["table"]:
        print(f"{args.what}: no point finished", file=sys.stderr)
        return 1
    write_csv(Path(result["csv"][0]), result["table"])
    write_csv(args.out / f"{args.what}_runs.csv", result["runs"])
    result["csv"].append(str(args.out / f"{args.what}_runs.csv"))
    _print_table(result["table"])
    trained = getattr(args, "algos", "") != "none" and not (args.what == "bandwidth" and args.actor)
    scale = (
        "no training (shipped actors only)"
        if not trained
        else "full (paper scale)"
        if args.full and args.env_steps is None
        else (
            f"fixed --env-steps {args.env_steps}"
            if args.env_steps
            else f"reduced: training scaled to --budget-minutes {args.budget_minutes:g}"
        )
    )
    print(
        f"{args.what}: {scale}; config {args.config}; seeds {args.seeds}; test episodes "
        f"{args.episodes} from seed {args.test_seed} (curves, selection: {cfg.train.eval_seed}..)"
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
        "test_seed": args.test_seed,
        "actors": [str(a) for a in getattr(args, "actor", None) or []],
        "wall_s": round(time.monotonic() - start, 1),
        **{k: v for k, v in result.items() if k != "runs"},
    }
    print(json.dumps(summary, default=float))
    return 1 if result["failed"] else 0
