"""Logic of ``hamrl experiment``: budgeted training per point, reference lines, CSV, plots."""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.experiments.points import Outcome, PointResult, run_sweep
from configs import train as train_config
from configs.run import RunConfig, replace
from learner.cluster import Task, config_hash, torch_threads

LEARNERS = train_config.LEARNERS  # the paper's four
ABLATIONS = ("hamrl", *train_config.ABLATIONS)  # HAMRL beside its three ablations
# reference policies: the local rules, the message rule dp_sends, the full-information planner
POLICIES = (
    "nntm", "nntm_pays", "nntm_horizon", "horizon_dp", "dp_sends", "exec_if_pays", "planner"
)  # fmt: skip
REFERENCES = (*POLICIES, "bound")
METRICS = ("reward", "completion_rate", "total_cost")
TEST_SEED = 2_000_000  # reported seeds: neither trained on (policy_ops) nor selected on (eval_seed)


def iteration_steps(cfg: RunConfig) -> int:
    """Environment steps of one trainer iteration (whole episodes of every parallel env)."""
    return int(cfg.env.horizon * cfg.train.n_envs)


def measure_speed(cfg: RunConfig, algo: str) -> float:
    """Env steps/s of the second ``iterate()`` with gradient updates (warm-up skipped).

    The first call pays one-off costs; the second, with a fuller replay buffer, is closer to the
    steady state (later iterations on a loaded machine are still slower: see the budget margin).
    """
    from learner.train import make_algorithm

    algorithm = make_algorithm(replace(cfg, train={"algo": algo, "warmup_steps": 0}))
    algorithm.iterate()
    start = time.monotonic()
    steps = float(algorithm.iterate()["env_steps"])
    return steps / max(time.monotonic() - start, 1e-6)


def plan_steps(
    cfg: RunConfig,
    algos: Sequence[str],
    runs_per_algo: int,
    budget_s: float,
    full: bool,
    min_iters: int = 2,
    fixed: int | None = None,
) -> tuple[dict[str, int], dict[str, float]]:
    """Training env steps per run of each algorithm so all runs fit ``budget_s``.

    ``full`` keeps ``cfg.train.env_steps``. Otherwise every algorithm gets the same env steps
    (the paper compares at equal env steps), chosen from the measured speeds so that all runs
    take half the budget (the rest is held back for evaluation and the slow-down as the buffer
    fills), rounded down to whole iterations and at least ``min_iters`` (two for a curve).
    ``fixed`` (``--env-steps``) skips the measurement: reruns then train exactly as long.
    """
    it = iteration_steps(cfg)
    if fixed is not None:
        return {a: fixed for a in algos}, {}
    if full:
        return {a: cfg.train.env_steps for a in algos}, {}
    speeds = {a: measure_speed(cfg, a) for a in dict.fromkeys(algos)}
    per_step_s = sum(1.0 / max(v, 1e-9) for v in speeds.values()) * max(runs_per_algo, 1)
    n = max(min_iters, int(0.5 * budget_s / per_step_s // it)) * it
    steps = {a: n for a in speeds}
    return steps, speeds


def train_run(
    cfg: RunConfig, algo: str, seed: int, env_steps: int, test_seed: int = TEST_SEED
) -> tuple[dict[str, Any], list[dict[str, float]]]:
    """Train one run for ``env_steps``; its final weights on the test seeds and its curve.

    The curve: five evaluations on the validation seeds ``train.eval_seed ..``; the returned
    figures (``eval_<metric>``): the final weights' on ``train.eval_episodes`` test episodes from
    ``test_seed``, where the references run.
    """
    from learner.train import evaluate, make_algorithm

    it = iteration_steps(cfg)
    every = max(it, (env_steps // 5) // it * it)
    c = replace(cfg, train={"algo": algo, "seed": seed, "env_steps": env_steps})
    algorithm = make_algorithm(c)
    curve: list[dict[str, float]] = []
    steps, next_eval, start = 0, every, time.monotonic()
    while steps < env_steps:
        steps += int(algorithm.iterate()["env_steps"])
        if steps >= next_eval or steps >= env_steps:
            v = evaluate(c, algorithm)
            row = {"env_steps": float(steps), "wall_s": time.monotonic() - start}
            curve.append(row | {f"eval_{m}": float(v[m]) for m in METRICS})
            next_eval = (steps // every + 1) * every
    test = evaluate(c, algorithm, seed=test_seed)
    result = {"env_steps": steps, "wall_s": time.monotonic() - start}
    return result | {f"eval_{m}": float(test[m]) for m in METRICS}, curve


def train_point(
    cfg: RunConfig, label: str, algo: str, seed: int, env_steps: int, test_seed: int
) -> PointResult:
    """One training point (``train_run`` of seed ``train.seed + seed`` on ``train.threads``
    torch threads): its row, and its curve as ``LABEL/runs/ALGO-sSEED/curve.csv``."""
    with torch_threads(cfg.train.threads):
        result, curve = train_run(cfg, algo, cfg.train.seed + seed, env_steps, test_seed)
    row = {"point": label, "method": algo, "seed": seed, "env_steps": result["env_steps"],
           **{m: result[f"eval_{m}"] for m in METRICS}}  # fmt: skip
    return [row], {f"{label}/runs/{algo}-s{cfg.train.seed + seed}/curve.csv": curve}


def references(
    cfg: RunConfig, episodes: int, seed: int = TEST_SEED, names: Sequence[str] = REFERENCES
) -> dict[str, dict[str, float]]:
    """Means of the reference policies and the LP bound on the seeds ``seed ..`` (paired)."""
    from sim.evaluate import run_episodes
    from sim.policies import make_policy
    from sim.policies.bound import bound_episodes

    out: dict[str, dict[str, float]] = {}
    for name in (n for n in names if n != "bound"):
        df = run_episodes(cfg.env, cfg.risk, make_policy(name, seed), episodes, seed)
        out[name] = {m: float(df[m].mean()) for m in METRICS}
    if "bound" in names:
        df = bound_episodes(cfg.env, cfg.risk, episodes, seed)
        out["bound"] = {
            "reward": float(df["reward"].mean()),
            "completion_rate": float(df["completion_rate"].mean()),
            "total_cost": math.nan,
        }
    return out


def actor_figures(cfg: RunConfig, actor: Any, episodes: int, seed: int) -> dict[str, float]:
    """A shipped actor (``load_shipped(models/<name>).actor``) at this config, messages under
    ``cfg.budget``."""
    from learner.runtime.policy import NumpyPolicy
    from sim.evaluate import run_episodes

    policy = NumpyPolicy(actor, cfg.budget)
    policy.check(cfg.env.n_uavs, cfg.env.n_groups, tuple(cfg.env.sizes))
    df = run_episodes(cfg.env, cfg.risk, policy, episodes, seed)
    return {m: float(df[m].mean()) for m in METRICS}


def reference_point(
    cfg: RunConfig, label: str, episodes: int, test_seed: int, actors: Sequence[tuple[str, Any]]
) -> PointResult:
    """One setting's references and shipped ``actors`` (name, actor; method ``actor:<name>``,
    not retrained): their rows, seed -1."""
    rows = [
        {"point": label, "method": name, "seed": -1, "env_steps": 0, **figs}
        for name, figs in references(cfg, episodes, test_seed).items()
    ]
    for name, actor in actors:
        figs = actor_figures(cfg, actor, episodes, test_seed)
        rows.append({"point": label, "method": f"actor:{name}", "seed": -1, "env_steps": 0,
                     **figs})  # fmt: skip
    return rows, {}


def load_actors(folders: Sequence[Path], type_first: float | None = None) -> list[tuple[str, Any]]:
    """Each shipped actor folder's name and actor, read here (a Ray task gets the arrays);
    ``type_first``: its decoding's temperature instead of the shipped one (0: the argmax)."""
    from learner.runtime.policy import load_shipped

    loaded = [(folder.name, load_shipped(folder).actor) for folder in folders]
    if type_first is not None:
        for _, actor in loaded:
            actor.type_first = type_first
    return loaded


def decoding_part(type_first: float | None) -> tuple[Any, ...]:
    """What a decoding override adds to a point's config hash (nothing without one, so the
    points of earlier logs keep their hash)."""
    return () if type_first is None else (("type_first", float(type_first)),)


def best_learned(result: PointResult) -> tuple[str, float] | None:
    """A point's best reward of a trained or shipped actor (the progress bar's running best)."""
    rows = [r for r in result[0] if r["method"] not in REFERENCES]
    best = max(rows, key=lambda r: r["reward"], default=None)
    return None if best is None else (f"{best['method']}@{best['point']}", float(best["reward"]))


def run_points(
    cfg: RunConfig,
    points: Sequence[tuple[str, RunConfig]],
    algos: Sequence[str],
    seeds: int,
    budget_s: float,
    full: bool,
    out: Path,
    episodes: int,
    fixed: int | None = None,
    actors: Sequence[Path] = (),
    test_seed: int = TEST_SEED,
    ray: str | None = None,
    resume: bool = False,
    type_first: float | None = None,
) -> tuple[Outcome, dict[str, Any]]:
    """Train ``algos`` x ``seeds`` at every point; evaluate them, the references and ``actors``
    (decoded at ``type_first`` where given).

    Rows: one per (point, method, seed), all on the same test episodes from ``test_seed``;
    references and the shipped ``actors`` (method ``actor:<name>``, not retrained) have seed -1.
    Steps are planned on the largest point so every point's runs fit the budget. Each point's
    references and each (point, algorithm, seed) is one task (``points.run_sweep``: on Ray with
    ``ray``, resumed from ``OUT/runs_so_far.csv`` with ``resume``).
    """
    big = max((c for _, c in points), key=lambda c: c.env.n_uavs * c.env.n_tasks)
    steps, speeds = (
        plan_steps(big, algos, seeds * len(points), budget_s, full, min_iters=1, fixed=fixed)
        if algos
        else ({}, {})
    )
    loaded = load_actors(actors, type_first)
    shipped = [(a.name, hashlib.sha256((a / "actor.npz").read_bytes()).hexdigest()) for a in actors]
    decoding = decoding_part(type_first)
    tasks: list[Task] = []
    for label, c in points:
        c = replace(c, train={"eval_episodes": episodes})
        key = config_hash(c, "references", episodes, test_seed, shipped, *decoding)
        args: tuple[Any, ...] = (c, label, episodes, test_seed, loaded)
        tasks.append(Task(config_hash=key, seed=-1, label=f"references@{label}",
                          fn=reference_point, args=args))  # fmt: skip
        for algo in algos:
            key = config_hash(c, algo, steps[algo], test_seed)
            for s in range(seeds):
                args = (c, label, algo, s, steps[algo], test_seed)
                tasks.append(Task(config_hash=key, seed=s, label=f"{algo}@{label} seed {s}",
                                  fn=train_point, args=args,
                                  num_cpus=max(1, c.train.threads)))  # fmt: skip
    outcome = run_sweep(tasks, out, resume, ray, best_learned)
    return outcome, {"env_steps_per_run": steps, "measured_env_steps_per_s": speeds}


def aggregate(
    rows: Sequence[dict[str, Any]], keys: Sequence[str] = ("point", "method")
) -> list[dict[str, Any]]:
    """Mean and sample std over seeds of every metric, per ``keys``, in first-seen order."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for key, rs in groups.items():
        agg: dict[str, Any] = dict(zip(keys, key, strict=True)) | {"n": len(rs)}
        for m in METRICS:
            x = np.array([float(r[m]) for r in rs], dtype=float)
            agg[f"{m}_mean"] = float(x.mean())
            agg[f"{m}_std"] = float(x.std(ddof=1)) if len(x) > 1 else 0.0
        out.append(agg)
    return out


def add_ratios(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each row's reward and completion relative to the planner and the bound at its point.

    Ratio = method mean / reference mean; read the reward ratio only where both rewards are
    positive (with negative rewards a ratio > 1 means worse).
    """
    ref = {(r["point"], r["method"]): r for r in table}
    for r in table:
        for name in ("planner", "bound"):
            base = ref.get((r["point"], name))
            if base is None:
                continue
            for m in ("reward", "completion_rate"):
                b = base[f"{m}_mean"]
                r[f"{m}_over_{name}"] = r[f"{m}_mean"] / b if b else math.nan
    return table


def bandwidth_table(
    rows: Sequence[dict[str, Any]], pts: Sequence[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Mean and std of reward and completion per bandwidth point, in point order."""
    table = []
    for point in pts:
        rs = [
            {"point": r["label"], "method": "hamrl", **r, "total_cost": math.nan}
            for r in rows
            if r["label"] == point["label"]
        ]
        agg = aggregate(rs)[0]
        keep = {
            k: v
            for k, v in agg.items()
            if not k.startswith("total_cost") and k not in ("point", "method")
        }
        table.append({"label": point["label"], "bytes_per_step": point["bytes_per_step"], **keep})
    return table
