"""The shared training loop: registry of algorithms, evaluation, metrics CSV, checkpoints, resume.

``ALGORITHMS`` maps ``train.algo`` to ``"module:factory"``; a factory takes the ``RunConfig`` and
returns a ``learner.base.Algorithm``. Modules are imported only when their algorithm is used, so
each learner lives in its own file (``learner/maac.py::make_maac``,
``learner/mappo.py::make_mappo``).

A run folder holds ``config.toml`` (the resolved config), ``metrics.csv`` (one row per evaluation),
``checkpoint.pt`` (the latest; ``--resume`` continues from it exactly), ``actor.npz`` (the
exported actor for the swarm, where the algorithm supports it) and ``best_actor.npz`` with
``best.json``: the actor of the best evaluation on the validation seeds (``train.eval_seed ..``,
1,000,000 by default), which is what model selection ships; report on other seeds.
"""

from __future__ import annotations

import csv
import importlib
import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from configs.run import RunConfig
from configs.schema import dump_toml
from configs.train import HYBRID_ALGOS
from learner.checkpoint import CheckpointError, config_of, load_checkpoint, save_checkpoint
from learner.runtime.policy import BEST_ACTOR_FILE

if TYPE_CHECKING:
    from learner.base import Algorithm

log = logging.getLogger(__name__)

ALGORITHMS: dict[str, str] = {
    **{algo: "learner.hybrid_ppo:make_hamrl" for algo in HYBRID_ALGOS},
    "maac": "learner.maac:make_maac",
    "mappo": "learner.mappo:make_mappo",
}
"""``train.algo`` -> its factory, for every name of ``configs.train.ALGOS``."""
EVAL_METRICS = (
    "reward",
    "completion_rate",
    "total_cost",
    "cost_exec",
    "cost_intra",
    "cost_inter",
    "migrations",
    "migrations_failed",
    "illegal_actions",
)
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
BEST_ACTOR = BEST_ACTOR_FILE  # the actor of the best evaluation on the validation seeds
BEST_INFO = "best.json"


def _best_reward(run: Path) -> float:
    """The validation reward of ``run``'s best actor so far (-inf if none)."""
    info = run / BEST_INFO
    if not info.is_file():
        return -math.inf
    return float(json.loads(info.read_text(encoding="utf-8"))["reward"])


def make_algorithm(cfg: RunConfig) -> Algorithm:
    """A fresh algorithm for ``cfg.train.algo`` from the registry."""
    algo = cfg.train.algo
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown train.algo={algo!r}; registered: {', '.join(ALGORITHMS)}")
    module, factory = ALGORITHMS[algo].split(":")
    return getattr(importlib.import_module(module), factory)(cfg)  # type: ignore[no-any-return]


def evaluate(
    cfg: RunConfig, algorithm: Algorithm, episodes: int | None = None, seed: int | None = None
) -> dict[str, float]:
    """Mean metrics of deterministic actions on the held-out seeds ``eval_seed ..``."""
    from sim.evaluate import run_episodes

    n = episodes or cfg.train.eval_episodes
    first = cfg.train.eval_seed if seed is None else seed
    df = run_episodes(cfg.env, cfg.risk, lambda env, obs: algorithm.act(env, obs, True), n, first)
    return {m: float(df[m].mean()) for m in EVAL_METRICS}


def _read_rows(path: Path, up_to: int) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if int(float(r["env_steps"])) <= up_to]


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def train(
    cfg: RunConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    export: bool = True,
) -> dict[str, Any]:
    """Train ``cfg.train.algo`` for ``train.env_steps`` into run folder ``out``; final figures.

    Every ``eval_every`` environment steps the deterministic policy is evaluated on
    ``eval_episodes`` held-out seeds; every ``checkpoint_every`` steps (and at the end) the state
    is saved. ``resume`` loads ``out/checkpoint.pt`` and continues exactly where it stopped.
    """
    import torch

    tc = cfg.train
    run = Path(out)
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.toml").write_text(dump_toml(cfg) + "\n", encoding="utf-8")
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    algorithm = make_algorithm(cfg)
    env_steps = updates = 0
    wall_before = 0.0
    rows: list[dict[str, Any]] = []
    # ----------------------------------------------------------------- resume
    if resume:
        payload = load_checkpoint(run / CHECKPOINT)
        if payload["algo"] != tc.algo:
            raise CheckpointError(
                f"{run / CHECKPOINT} holds algo={payload['algo']!r}, not train.algo={tc.algo!r}"
            )
        algorithm.load_state_dict(payload["state"])
        extra = payload["extra"]
        env_steps, updates = int(extra["env_steps"]), int(extra["updates"])
        wall_before = float(extra["wall_s"])
        rows = list(_read_rows(run / METRICS, env_steps))
        log.info("resumed %s at %d env steps, %d updates", tc.algo, env_steps, updates)
    next_eval = (env_steps // tc.eval_every + 1) * tc.eval_every
    next_ckpt = (env_steps // tc.checkpoint_every + 1) * tc.checkpoint_every
    start = time.monotonic_ns()

    def wall() -> float:
        return wall_before + (time.monotonic_ns() - start) / 1e9

    def checkpoint() -> None:
        save_checkpoint(
            run / CHECKPOINT,
            algorithm,
            cfg,
            {"env_steps": env_steps, "updates": updates, "wall_s": wall()},
        )

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=tc.env_steps,
            initial=min(env_steps, tc.env_steps),
            unit="step",
            desc=tc.algo,
            leave=False,
        )
    sums: dict[str, float] = {}
    n_iter = 0
    from learner.tensorboard import TB_DIR, ScalarBoard

    board = ScalarBoard(run / TB_DIR, purge_step=env_steps if resume else None)
    best = _best_reward(run) if resume else -math.inf
    # ----------------------------------------------------------------- loop
    while env_steps < tc.env_steps and not (tc.max_wall_s > 0 and wall() >= tc.max_wall_s):
        stats = algorithm.iterate()
        board.iteration(stats)
        steps = int(stats["env_steps"])
        env_steps += steps
        updates += int(stats["updates"])
        n_iter += 1
        for k, v in stats.items():
            if k not in ("env_steps", "updates") and math.isfinite(v):
                sums[k] = sums.get(k, 0.0) + float(v)
        if bar is not None:
            bar.update(steps)
        last = env_steps >= tc.env_steps or (tc.max_wall_s > 0 and wall() >= tc.max_wall_s)
        if env_steps >= next_eval or last:
            figures = evaluate(cfg, algorithm)
            board.evaluation(env_steps, figures, algorithm)
            row: dict[str, Any] = {
                "env_steps": env_steps,
                "updates": updates,
                "wall_s": round(wall(), 3),
            }
            row |= {
                (k if k.startswith("train_") else f"train_{k}"): v / max(n_iter, 1)
                for k, v in sums.items()
            }
            row |= {f"eval_{k}": v for k, v in figures.items()}
            rows.append(row)
            _write_rows(run / METRICS, rows)
            sums, n_iter = {}, 0
            next_eval = (env_steps // tc.eval_every + 1) * tc.eval_every
            if export and hasattr(algorithm, "export_actor") and figures["reward"] > best:
                # model selection on the validation seeds (eval_seed ..), never on reported ones
                from learner.export import export_actor

                best = figures["reward"]
                export_actor(algorithm, run / BEST_ACTOR)
                (run / BEST_INFO).write_text(
                    json.dumps({"env_steps": env_steps, "wall_s": round(wall(), 3)} | figures)
                    + "\n",
                    encoding="utf-8",
                )
            if bar is not None:
                bar.set_postfix(
                    reward=f"{figures['reward']:.1f}", done=f"{figures['completion_rate']:.3f}"
                )
        if env_steps >= next_ckpt or last:
            checkpoint()
            next_ckpt = (env_steps // tc.checkpoint_every + 1) * tc.checkpoint_every
    if bar is not None:
        bar.close()
    board.close()
    if not rows:  # resumed past the budget: evaluate what there is
        rows.append(
            {"env_steps": env_steps, "updates": updates, "wall_s": round(wall(), 3)}
            | {f"eval_{k}": v for k, v in evaluate(cfg, algorithm).items()}
        )
        _write_rows(run / METRICS, rows)
        checkpoint()
    actor_path = None
    if export and hasattr(algorithm, "export_actor"):
        from learner.export import export_actor

        actor_path = str(export_actor(algorithm, run / "actor.npz"))
    final = {k: float(v) for k, v in rows[-1].items() if k.startswith("eval_")}
    return {
        "algo": tc.algo,
        "seed": tc.seed,
        "run": str(run),
        "env_steps": env_steps,
        "updates": updates,
        "wall_s": round(wall(), 3),
        "actor": actor_path,
        **final,
    }


def restore(path: str | Path) -> tuple[Algorithm, RunConfig, dict[str, Any]]:
    """(algorithm with the checkpoint's state, its config, the extra dict) from ``path``."""
    payload = load_checkpoint(path)
    cfg = config_of(payload)
    algorithm = make_algorithm(cfg)
    algorithm.load_state_dict(payload["state"])
    return algorithm, cfg, payload["extra"]
