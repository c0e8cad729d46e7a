"""``make models``: train the shipped actors, select on validation seeds, evaluate on test seeds.

Each recipe trains one algorithm on one config (``learner.train.train``), takes the actor of its
best evaluation on the validation seeds (``train.eval_seed`` = 1,000,000 ..), and writes a model
folder ``models/<name>/``: ``actor.npz`` (the exported numpy actor the swarm and ``hamrl eval``
run), ``config.toml`` (the run's resolved config) and ``train.json`` (the exact command, the
commit, env steps, wall time, where it was selected, and its evaluation on the test seeds
``TEST_SEED ..`` beside NNTM, ``nntm_pays``, ``exec_if_pays``, the planner and the bound, all on
the same episodes). Usage::

    python -m learner.ship                      # the shipped actors (learner.recipes.SHIPPED)
    python -m learner.ship --only demo-hamrl    # one
    python -m learner.ship --only paper-hamrl-local --models runs/recipes   # a research recipe
    python -m learner.ship --ray                # every recipe one Ray task (learner.cluster)
    python -m learner.ship --ray auto --resume  # on a cluster; the folders already built kept

A recipe that fails is reported with its error and the others go on (exit status 1). With
``--ray`` every recipe is one Ray task on its ``train.threads`` CPUs: it trains on the worker
(its run folder under ``--work`` there) and sends its model folder's files back here.
``--resume`` skips every recipe whose ``train.json`` holds its config hash (the resolved config,
the decoding and the test episodes).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from learner.cluster import ClusterError, Task, add_ray_argument, config_hash
from learner.cluster import run as run_tasks
from learner.recipes import RECIPES, SHIPPED, Recipe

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
    stage: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train recipe ``name`` into ``work/<name>`` and write ``models/<name>/``; its train.json.

    ``from_run``: package a finished run folder instead of training (its ``config.toml`` must be
    the recipe's in the env, risk, budget and train sections; its wall time and steps come from
    its ``metrics.csv``; ``commit`` names the code that trained it). ``stage``: write the folder
    into ``stage/<name>`` instead (a Ray worker's; ``build_files``), its record still naming
    ``models/<name>``.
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
        figures = train(cfg, run, progress=progress)
        wall = time.monotonic() - start
    best = json.loads((run / BEST_INFO).read_text(encoding="utf-8"))
    out = (stage or models) / name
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
        "command": f"python -m learner.ship --only {name}"
        + ("" if models == MODELS else f" --models {models}"),
        "config": recipe.config,
        "overrides": list(overrides),
        "config_hash": recipe_hash(cfg, recipe, test_episodes),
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
        "command": f"hamrl eval --checkpoint {_shown(models / name)} --episodes {test_episodes} "
        f"--seed {TEST_SEED} --json",
        "table": evaluate_folder(out, test_episodes, TEST_SEED),
    }
    (out / TRAIN_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record


def recipe_hash(cfg: Any, recipe: Recipe, test_episodes: int) -> str:
    """What a recipe builds, but its seed: the resolved config (``train.seed`` apart), the
    decoding, the test episodes (``--resume`` keeps a folder whose train.json holds it)."""
    from configs.run import replace

    decoding = (recipe.type_first, recipe.skip_full)
    return config_hash(replace(cfg, train={"seed": 0}), decoding, test_episodes)


def build_files(
    name: str,
    work: Path,
    extra: Sequence[str],
    models: Path,
    test_episodes: int = TEST_EPISODES,
    recipe: Recipe | None = None,
) -> tuple[dict[str, Any], dict[str, bytes]]:
    """``build`` where a Ray worker runs it: the folder staged in a temporary folder there; its
    record and its files (name -> bytes), which the process that asked writes into
    ``models/<name>``."""
    with tempfile.TemporaryDirectory(prefix="hamrl-ship-") as tmp:
        record = build(name, work, extra, models, recipe, test_episodes, stage=Path(tmp),
                       progress=False)  # fmt: skip
        files = {p.name: p.read_bytes() for p in sorted((Path(tmp) / name).iterdir())}
    return record, files


def _shown(path: Path) -> str:
    """``path`` relative to the repository where it lies inside it (as commands are typed)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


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
    parser.add_argument(
        "--only",
        action="append",
        choices=list(RECIPES),
        metavar="NAME",
        help=f"recipe(s) to build (default: the shipped ones, {', '.join(SHIPPED)}); any recipe"
        " of learner/recipes.py, research ones with --models",
    )
    parser.add_argument(
        "--models",
        type=Path,
        default=MODELS,
        help="where the model folders are written (default: models/, the shipped actors only)",
    )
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
    add_ray_argument(parser)
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep every model folder whose train.json holds its recipe's config hash",
    )
    parser.add_argument(
        "--decoding",
        action="store_true",
        help="only write each recipe's decoding (type_first) into its existing model folder and"
        " re-evaluate it on the test seeds (no training)",
    )
    args = parser.parse_args(argv)
    if args.from_run is not None and len(args.only or []) != 1:
        parser.error("--from-run needs exactly one --only recipe")
    names = args.only or list(SHIPPED)
    research = [n for n in names if n not in SHIPPED]
    if research and args.models.resolve() == MODELS.resolve():
        parser.error(
            f"{', '.join(research)}: research recipe(s), not shipped in models/; build them"
            " elsewhere with --models DIR (e.g. --models runs/recipes)"
        )
    if args.evaluate or args.decoding:
        if args.ray is not None or args.resume:
            parser.error("--evaluate and --decoding run here, without --ray or --resume")
        for name in names:
            table = (
                evaluate_folder(args.models / name, TEST_EPISODES, TEST_SEED)
                if args.evaluate
                else redecode(args.models / name, RECIPES[name])
            )
            print(json.dumps({"name": name, "table": table}))
        return 0
    if args.from_run is not None and args.ray is not None:
        parser.error("--from-run packages a folder of this machine: run it without --ray")
    return _build_all(args, names)


def _build_all(args: argparse.Namespace, names: Sequence[str]) -> int:
    """Every recipe of ``names`` one task (``learner.cluster.run``); 1 if any failed."""
    from configs.run import load_config
    from learner.runtime.policy import CONFIG_FILE, TRAIN_FILE

    tasks = []
    for name in names:
        recipe = RECIPES[name]
        cfg = load_config(ROOT / recipe.config, (*recipe.overrides, *args.overrides))
        key = recipe_hash(cfg, recipe, TEST_EPISODES)
        if args.ray is None:
            fn: Any = build
            call: tuple[Any, ...] = (name, args.work, args.overrides, args.models, None,
                                     TEST_EPISODES, args.from_run, args.commit)  # fmt: skip
        else:
            fn = build_files
            call = (name, args.work, args.overrides, args.models, TEST_EPISODES, recipe)
        tasks.append(Task(config_hash=key, seed=cfg.train.seed, label=name, fn=fn, args=call,
                          num_cpus=max(1, cfg.train.threads)))  # fmt: skip
    todo = []
    for task in tasks:
        folder = args.models / task.label
        record = folder / TRAIN_FILE
        if args.resume and record.is_file() and (folder / CONFIG_FILE).is_file():
            held = json.loads(record.read_text(encoding="utf-8")).get("config_hash")
            if (held, load_config(folder / CONFIG_FILE).train.seed) == task.key:
                continue
        todo.append(task)
    if args.resume:
        print(f"resumed: {len(tasks) - len(todo)} built recipes kept, {len(todo)} to build")

    def done(task: Task, result: Any) -> None:
        record, files = result if args.ray is not None else (result, {})
        if files:  # from a Ray worker: the folder written here
            folder = args.models / task.label
            folder.mkdir(parents=True, exist_ok=True)
            for file_name, data in files.items():
                (folder / file_name).write_bytes(data)
        print(json.dumps({"name": task.label, "table": record["evaluation"]["table"]}), flush=True)

    def actor_reward(result: Any) -> tuple[str, float]:
        record = result[0] if args.ray is not None else result
        return record["name"], float(record["evaluation"]["table"][record["algo"]]["reward"])

    try:
        failures = run_tasks(todo, done, args.ray, "recipes", actor_reward)
    except ClusterError as e:  # no Ray, or none to join: one line
        print(f"python -m learner.ship: error: {e}", file=sys.stderr)
        return 2
    for failure in failures:
        print(f"failed: {failure.task.label}: {failure.error}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
