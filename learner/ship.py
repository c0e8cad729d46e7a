"""``make models``: train the shipped actors, select on validation seeds, evaluate on test seeds.

Each recipe trains one algorithm on one config (``learner.train.train``), takes the actor of its
best evaluation on the validation seeds (``train.eval_seed`` = 1,000,000 ..), and writes a model
folder ``models/<name>/``: ``actor.npz`` (the exported numpy actor the swarm and ``hamrl eval``
run), ``config.toml`` (the run's resolved config) and ``train.json`` (the exact command, the
commit, env steps, wall time, where it was selected, and its evaluation on the test seeds
``TEST_SEED ..`` beside NNTM, ``nntm_pays``, ``exec_if_pays``, the planner and the bound, all on
the same episodes). Usage::

    python -m learner.ship                      # every recipe
    python -m learner.ship --only demo-hamrl    # one
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
TEST_SEED = 2_000_000  # reported seeds: neither training (learner.policy_ops) nor validation
TEST_EPISODES = 16
REFERENCES = (
    "nntm",
    "nntm_pays",
    "nntm_horizon",
    "nntm_groups",
    "horizon_dp",
    "dp_sends",
    "dp_sends_all",
    "dp_local",
    "dp_reports",
    "exec_if_pays",
    "planner",
)
MAX_BYTES = 2 * 1024 * 1024


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One shipped actor: config file, ``--set`` overrides, what it is."""

    config: str
    overrides: tuple[str, ...]
    note: str
    type_first: float = 0.0
    """The shipped actor's decoding (``NumpyActor.act``; 0: the argmax), chosen on validation."""
    skip_full: bool = False
    """No send to a UAV whose queue, as the agent knows it, is full (``NumpyActor.full_sends``):
    a decoding too, checked on validation."""


TYPE_FIRST_VALUES = 3.0  # paper-hamrl-values' decoding, chosen on validation (docs/learner.md)
TYPE_FIRST_REPORT_VALUES = 2.0  # paper-hamrl-report-values: type-first 2 (0, 1, 3 below it)
TYPE_FIRST_LOCAL = 0.0  # paper-hamrl-local: the argmax (type-first 1-3 within 7 on validation)
LOCAL_VALUES = ("train.value_features=true", "train.value_source=local", "train.value_clip=100")
REPORT_VALUES = (  # the values on the leaders' messages as received, the rate annealed
    "train.value_source=reports", "train.report_message=true", "budget.d_msg=23",
    "train.lr_end=0.1",
)  # fmt: skip


def _values_recipe(
    wall_s: int, *source: str, env_steps: int = 2_000_000, algo: str = "hamrl"
) -> tuple[str, ...]:
    """The overrides of the values recipes (``paper-hamrl-values`` and its sources): ``algo``
    at hidden 64, PPO from scratch on ``train.value_features`` at gain 16, clip 100, no bonus,
    ``wall_s`` seconds of wall or ``env_steps``; ``source`` where the values come from and the
    rest (``train.value_source``, ...)."""
    return (
        f"train.algo={algo}", "train.hidden=64", f"train.env_steps={env_steps}",
        f"train.max_wall_s={wall_s}", "train.eval_every=16000", "train.eval_episodes=16",
        "train.value_features=true", *source, "train.value_gain=16", "train.value_clip=100",
        "train.ppo_entropy_coef=0",
    )  # fmt: skip


RECIPES: dict[str, Recipe] = {
    "demo-hamrl": Recipe(
        "configs/demo.toml",
        ("train.algo=hamrl", "train.env_steps=160000", "train.n_envs=32",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMRL from scratch on the demo setting (12 UAVs, 3 groups, 96 tasks); make run's actor",
        type_first=1.0,
    ),
    "paper-hamrl": Recipe(
        "configs/paper.toml",
        _values_recipe(1800, *REPORT_VALUES, "train.seed=2", env_steps=130_000),
        "HAMRL from scratch (PPO, no teacher) at the paper setting (50 UAVs, 10 groups, 400"
        " tasks) whose actor also reads each action's value computed from its own observation"
        " row and the leaders' messages as received (train.value_source=reports: the DP on its"
        " own queue, its mates' reports, and every other group's member valued on the report"
        " its leader's message closes with, train.report_message, budget.d_msg=23), the"
        " learning rate falling linearly to a tenth over 130k env steps (train.lr_end=0.1),"
        " 30 min wall, seed 2 (the best of seeds 0-2 on 64 unused validation episodes); runs in"
        " the swarm's UAV processes",
        type_first=TYPE_FIRST_REPORT_VALUES,
        skip_full=True,  # +5.0 on the 64 unused validation episodes (one episode changed)
    ),
    "paper-hamrl-plain": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMRL from scratch at the paper setting (50 UAVs, 10 groups, 400 tasks), 30 min wall,"
        " the paper's network without the value inputs (models/paper-hamrl until 24 Dec 2026)",
        type_first=1.75,
    ),
    "paper-hamrl-warm": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=16000",
         "train.bc_policy=nntm_horizon", "train.bc_value=false"),
        "HAMRL at the paper setting, warm-started by cloning nntm_horizon (a local rule) for 16k "
        "env steps, then PPO, 30 min wall: a labelled extension, not the paper's from-scratch row",
        type_first=1.0,
    ),
    "paper-hamrl-groups": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=32000",
         "train.bc_policy=nntm_groups", "train.slot_message=true", "train.bc_value=false"),
        "HAMRL with the member-aware message (train.slot_message), warm-started by cloning the "
        "message rule nntm_groups for 32k env steps, then PPO, 30 min wall: a labelled extension "
        "(the cloning teaches the leaders' messages to announce their members' room)",
    ),
    "paper-hamrl-sends": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=3600",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=64000",
         "train.bc_policy=dp_sends", "train.slot_message=true", "train.bc_value=true",
         "train.bc_keep=0.5"),
        "HAMRL with the member-aware message (train.slot_message), cloning the message rule "
        "dp_sends (migrations valued by the two queues' DP) for 64k env steps with the value net "
        "fitted to its returns, then PPO with the teacher's labels of the learner's own states "
        "kept in the loss at 0.5 (train.bc_keep), 60 min wall: a labelled extension",
        type_first=0.7,
    ),
    "paper-hamrl-reports": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=96", "train.env_steps=2000000", "train.max_wall_s=6000",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=64000",
         "train.bc_policy=dp_sends_all", "train.report_message=true", "budget.d_msg=23",
         "train.bc_value=true", "train.bc_keep=0.5"),
        "HAMRL with the members' reports closing each leader's message (train.report_message,"
        " budget.d_msg=23: 8 learned values and 15 reports), hidden 96, cloning the message rule"
        " dp_sends_all for 64k env steps with the value fitted, then PPO with the teacher's labels"
        " kept at 0.5, 100 min wall: a labelled extension",
        type_first=0.7,
    ),
    "paper-hamrl-soft": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=96", "train.env_steps=2000000", "train.max_wall_s=3300",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=160000",
         "train.bc_policy=dp_sends_all", "train.report_message=true", "budget.d_msg=23",
         "train.bc_value=true", "train.bc_keep=0.5", "train.bc_soft=0.1"),
        "paper-hamrl-reports' network (the members' reports closing each leader's message,"
        " hidden 96) cloning dp_sends_all with soft targets from the rule's values"
        " (train.bc_soft=0.1) for up to 160k env steps in a 55 min wall budget (here the budget"
        " ended the cloning at 145k: no RL step), the value fitted: a labelled extension",
        type_first=1.0,
    ),
    "paper-hamrl-values": Recipe(
        "configs/paper.toml",
        _values_recipe(3300),
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value from"
        " the dp_sends_all rule's DP (train.value_features: advantages over keeping the queue,"
        " clipped at 100, slopes learnt from 0; no exploration bonus), 55 min wall: a labelled"
        " extension (engineered inputs); runs in hamrl eval, not in the swarm",
        type_first=TYPE_FIRST_VALUES,
    ),
    "paper-hamrl-local": Recipe(
        "configs/paper.toml",
        _values_recipe(3300, "train.value_source=local"),
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value computed"
        " from its own observation row alone (train.value_source=local, sim.values.local_values:"
        " the"
        " DP on its K smallest tasks and the rest as equal shares, its region's forecast, its"
        " mates' reports; other groups through the leaders' learnt messages), the"
        " paper-hamrl-values recipe otherwise, 55 min wall: a labelled extension (engineered"
        " inputs from the paper's observation); runs in the swarm's UAV processes too",
        type_first=TYPE_FIRST_LOCAL,
    ),
    "paper-hamrl-report-values": Recipe(
        "configs/paper.toml",
        _values_recipe(
            6300, *REPORT_VALUES, env_steps=330_000,
        ),  # fmt: skip
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value computed"
        " from its own observation row and the leaders' messages as received"
        " (train.value_source=reports, sim.values.local_values: paper-hamrl-local's values, and"
        " every"
        " other group's member valued on the report its leader's message closes with,"
        " train.report_message, budget.d_msg=23), the paper-hamrl-values recipe otherwise, the"
        " learning rate falling linearly to a tenth over 330k env steps (train.lr_end=0.1; 93"
        " min wall, selected at 256k): a labelled extension (engineered inputs from the paper's"
        " observation and messages); runs in the swarm's UAV processes too",
        type_first=TYPE_FIRST_REPORT_VALUES,
    ),
    "paper-hama": Recipe(
        "configs/paper.toml",
        _values_recipe(1800, *REPORT_VALUES, "train.seed=2", env_steps=130_000, algo="hama"),
        "HAMA (PPO, from scratch, the same trainer, credit, budget and value inputs as"
        " paper-hamrl: its leaders' unquantised 64 values closed by the members' reports) at the"
        " paper setting, 30 min wall, seed 2 (the best of seeds 0-2 on 64 unused validation"
        " episodes)",
        type_first=2.0,
        skip_full=True,  # +0.25 on the 64 unused validation episodes (three changed)
    ),
    "paper-hama-plain": Recipe(
        "configs/paper.toml",
        ("train.algo=hama", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMA (PPO, from scratch, the same trainer, credit and budget as paper-hamrl-plain) at"
        " the paper setting, 30 min wall, without the value inputs (models/paper-hama until 24"
        " Dec 2026)",
        type_first=2.0,
    ),
    "paper-mappo": Recipe(
        "configs/paper.toml",
        ("train.algo=mappo", "train.hidden=64", "train.env_steps=4000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "MAPPO (agent-relative flat actor, central value, from scratch, the same credit and "
        "budget as paper-hamrl) at the paper setting, 30 min wall; sends no messages",
    ),
    "paper-maac": Recipe(
        "configs/paper.toml",
        ("train.algo=maac", "train.hidden=64", "train.env_steps=8000000", "train.max_wall_s=1500",
         "train.eval_every=16000", "train.eval_episodes=16", "train.updates_per_step=4",
         "maac.n_step=40", "maac.explore=0.1"),
        "MAAC (attention critic, discrete soft actor; agent-relative units, the exact expected"
        " policy gradient and whole-episode (40-step) critic targets, 4 updates per batched step,"
        " 10% of the training actions drawn from the type prior over standby, execute and the"
        " mates (maac.explore), from scratch, the same credit as paper-hamrl) at the paper"
        " setting, 25 min wall; sends no messages",
        type_first=2.0,
    ),
    "paper-mappo-local": Recipe(
        "configs/paper.toml",
        ("train.algo=mappo", "train.hidden=64", "train.env_steps=4000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", *LOCAL_VALUES, "train.value_gain=16",
         "train.seed=2"),
        "MAPPO (paper-mappo) whose actor also reads each action's value from its own observation"
        " row (train.value_features, train.value_source=local: paper-hamrl-local's inputs,"
        " learner.flat_values), 30 min wall, the best of seeds 0-2 on 64 unused validation"
        " episodes; sends no messages",
    ),
    "paper-maac-local": Recipe(
        "configs/paper.toml",
        ("train.algo=maac", "train.hidden=64", "train.env_steps=8000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.updates_per_step=4",
         "maac.n_step=40", "maac.explore=0.1", *LOCAL_VALUES, "train.value_gain=0.25",
         "train.seed=1"),
        "MAAC (paper-maac) whose policy also reads each action's value from its own observation"
        " row (train.value_source=local; gain 0.25: at 16 its first soft policy steps saturated"
        " it), 30 min wall, the best of seeds 0-2 on 64 unused validation episodes; sends no"
        " messages",
    ),
}  # fmt: skip


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def evaluate_folder(
    folder: Path, episodes: int, seed: int, skip: Sequence[str] = ()
) -> dict[str, dict[str, float]]:
    """Mean reward and completion of the shipped actor and every reference on the same seeds
    (the references named in ``skip`` and the bound left out)."""
    from configs.run import load_config
    from learner.runtime.policy import CONFIG_FILE, NumpyPolicy, load_shipped
    from sim.evaluate import run_episodes
    from sim.policies import make_policy
    from sim.policies.bound import bound_episodes

    shipped = load_shipped(folder)
    cfg = load_config(folder / CONFIG_FILE)
    table: dict[str, dict[str, float]] = {}
    policies: dict[str, Any] = {shipped.actor.algo: NumpyPolicy(shipped.actor, cfg.budget)}
    policies |= {name: make_policy(name, seed) for name in REFERENCES if name not in skip}
    for name, policy in policies.items():
        df = run_episodes(cfg.env, cfg.risk, policy, episodes, seed)
        table[name] = {
            "reward": float(df["reward"].mean()),
            "completion_rate": float(df["completion_rate"].mean()),
            "total_cost": float(df["total_cost"].mean()),
        }
    if "bound" not in skip:
        bound = bound_episodes(cfg.env, cfg.risk, episodes, seed)
        table["bound"] = {"reward": float(bound["reward"].mean())}
    return table


def build(
    name: str,
    work: Path,
    extra: Sequence[str] = (),
    models: Path = MODELS,
    recipe: Recipe | None = None,
    test_episodes: int = TEST_EPISODES,
    from_run: Path | None = None,
    commit: str | None = None,
) -> dict[str, Any]:
    """Train recipe ``name`` into ``work/<name>`` and write ``models/<name>/``; its train.json.

    ``from_run``: package a finished run folder instead of training (its ``config.toml`` must be
    the recipe's in the env, risk, budget and train sections; its wall time and steps come from
    its ``metrics.csv``; ``commit`` names the code that trained it).
    """
    from configs.run import load_config
    from learner.runtime.policy import ACTOR_FILE, CONFIG_FILE, TRAIN_FILE
    from learner.train import BEST_ACTOR, BEST_INFO, train

    recipe = recipe or RECIPES[name]
    overrides = (*recipe.overrides, *extra)
    cfg = load_config(ROOT / recipe.config, overrides)
    if from_run is not None:
        run = from_run
        trained = load_config(run / "config.toml")
        sections = ("env", "risk", "budget", "train")  # what training depends on
        if any(getattr(trained, sec) != getattr(cfg, sec) for sec in sections):
            raise SystemExit(f"{run}/config.toml is not recipe {name}'s configuration")
        figures, wall = _run_figures(run)
        commit = commit or _commit()
    else:
        run = work / name
        if run.exists():
            shutil.rmtree(run)
        commit = _commit()  # the code that trains, taken before training starts
        start = time.monotonic()
        figures = train(cfg, run, progress=True)
        wall = time.monotonic() - start
    best = json.loads((run / BEST_INFO).read_text(encoding="utf-8"))
    out = models / name
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / BEST_ACTOR, out / ACTOR_FILE)
    if recipe.type_first > 0 or recipe.skip_full:
        set_decoding(out / ACTOR_FILE, recipe)
    shutil.copyfile(run / "config.toml", out / CONFIG_FILE)
    size = (out / ACTOR_FILE).stat().st_size
    if size > MAX_BYTES:
        raise SystemExit(f"{out / ACTOR_FILE} is {size} bytes: over the {MAX_BYTES}-byte limit")
    record = {
        "name": name,
        "note": recipe.note,
        "command": f"python -m learner.ship --only {name}",
        "config": recipe.config,
        "overrides": list(overrides),
        "commit": commit,
        "algo": cfg.train.algo,
        # MAAC and MAPPO have one trainer each; train.update picks the hybrids' trainer only
        "update": {"maac": "sac", "mappo": "ppo"}.get(cfg.train.algo, cfg.train.update),
        "warm_start": (
            {
                "bc_policy": cfg.train.bc_policy,
                "bc_steps": cfg.train.bc_steps,
                "bc_value": cfg.train.bc_value,
                "bc_keep": cfg.train.bc_keep,
                "bc_soft": cfg.train.bc_soft,
                "bc_lr_end": cfg.train.bc_lr_end,
            }
            if cfg.train.bc_steps
            else None
        ),
        "env_steps": int(figures["env_steps"]),
        "updates": int(figures["updates"]),
        "wall_s": round(wall, 1),
        "selected": {
            "on": f"{cfg.train.eval_episodes} validation episodes, seeds {cfg.train.eval_seed}..",
            "env_steps": best["env_steps"],
            "validation_reward": best["reward"],
            "validation_completion_rate": best["completion_rate"],
        },
        "actor_bytes": size,
        "decoding": decoding_text(recipe),
    }
    (out / TRAIN_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    record["evaluation"] = {
        "seeds": f"{TEST_SEED}..{TEST_SEED + test_episodes - 1}",
        "command": f"hamrl eval --checkpoint models/{name} --episodes {test_episodes} "
        f"--seed {TEST_SEED} --json",
        "table": evaluate_folder(out, test_episodes, TEST_SEED),
    }
    (out / TRAIN_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record


def decoding_text(recipe: Recipe) -> str:
    text = f"type first at temperature {recipe.type_first}" if recipe.type_first else "argmax"
    return text + ("; no send to a reported-full queue" if recipe.skip_full else "")


def redecode(folder: Path, recipe: Recipe) -> dict[str, dict[str, float]]:
    """Write ``recipe``'s decoding into the shipped ``folder`` and re-evaluate it on the test
    seeds; its train.json keeps the training record and the references already in its table
    (deterministic, on the same episodes), and gets the actor's new row and any missing one."""
    from learner.runtime.policy import ACTOR_FILE, TRAIN_FILE

    set_decoding(folder / ACTOR_FILE, recipe)
    record = json.loads((folder / TRAIN_FILE).read_text(encoding="utf-8"))
    record["decoding"] = decoding_text(recipe)
    record["actor_bytes"] = (folder / ACTOR_FILE).stat().st_size
    old = record["evaluation"]["table"]
    table = {**old, **evaluate_folder(folder, TEST_EPISODES, TEST_SEED, skip=list(old))}
    record["evaluation"]["table"] = table
    (folder / TRAIN_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return table


def set_decoding(path: Path, recipe: Recipe) -> None:
    """Write ``recipe``'s decoding (``meta.type_first``, ``meta.skip_full``: ``NumpyActor.act``
    and ``logits``) into the actor file ``path``."""
    import numpy as np

    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["meta.type_first"] = np.asarray(float(recipe.type_first))
    arrays["meta.skip_full"] = np.asarray(int(recipe.skip_full))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _run_figures(run: Path) -> tuple[dict[str, float], float]:
    """Env steps and updates of a finished run (its last metrics row) and its wall seconds."""
    import csv

    with open(run / "metrics.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise SystemExit(f"{run}/metrics.csv has no evaluation rows: the run did not finish one")
    last = rows[-1]
    figures = {"env_steps": float(last["env_steps"]), "updates": float(last["updates"])}
    return figures, float(last["wall_s"])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learner.ship", description=__doc__)
    parser.add_argument("--only", action="append", choices=list(RECIPES), help="recipe(s) to build")
    parser.add_argument(
        "--work", type=Path, default=ROOT / "runs" / "models", help="training run folders"
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="extra SECTION.FIELD=VALUE"
    )
    parser.add_argument(
        "--evaluate", action="store_true", help="only re-evaluate the existing model folders"
    )
    parser.add_argument(
        "--from-run",
        type=Path,
        help="package this finished run folder (trained with the one --only recipe) instead of"
        " training it again",
    )
    parser.add_argument("--commit", help="with --from-run: the commit of the code that trained")
    parser.add_argument(
        "--decoding",
        action="store_true",
        help="only write each recipe's decoding (type_first) into its existing model folder and"
        " re-evaluate it on the test seeds (no training)",
    )
    args = parser.parse_args(argv)
    if args.from_run is not None and len(args.only or []) != 1:
        parser.error("--from-run needs exactly one --only recipe")
    for name in args.only or list(RECIPES):
        if args.evaluate:
            table = evaluate_folder(MODELS / name, TEST_EPISODES, TEST_SEED)
            print(json.dumps({"name": name, "table": table}))
            continue
        if args.decoding:
            print(json.dumps({"name": name, "table": redecode(MODELS / name, RECIPES[name])}))
            continue
        record = build(name, args.work, args.overrides, from_run=args.from_run, commit=args.commit)
        print(json.dumps({"name": name, "table": record["evaluation"]["table"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
