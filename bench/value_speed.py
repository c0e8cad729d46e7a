"""The queue DP's speed, where the value inputs and the planner spend their time.

``sim.values.queue_dp.queue_values`` runs under every DP rule (``dp_local``, ``dp_reports``, the
planner) and under the value inputs of ``train.value_features``. It updates only the
states a schedule can reach (by step t at most t executions, no more than the longest queue
holds), execution-first so that each step's slices are contiguous. The baseline measured in the
same run is the square DP on row-major arrays (``square_queue_values`` below, every step by
every execution count). Workloads at the paper setting, each with the baseline then the current DP:

- ``dp_reports``: the rule on ``--episodes`` episodes from ``--seed`` (its values are the ones
  ``train.value_source = "reports"`` feeds the actor), env steps/s; the rewards must be equal;
- ``planner``: the full-information planner on ``--planner-episodes`` episodes;
- ``train``: one training iteration (20 episodes of rollout, then the PPO updates) of the
  ``paper-hamrl-values`` recipe, env steps/s.

Prints a table and one JSON line; CSV in results/bench/value_speed.csv.

    .venv/bin/python bench/value_speed.py [--episodes 20] [--planner-episodes 4] [--no-train]
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

import sim.policies.planner_reward
import sim.values.local_values
import sim.values.value_sends
from configs.run import load_config
from learner.train import make_algorithm
from sim.equations import agent_reward, execution_cost, execution_work, overload
from sim.evaluate import run_episodes
from sim.policies import make_policy
from sim.values.queue_dp import QueueValues, queue_values

OUT = Path("results") / "bench"
USERS = (sim.values.local_values, sim.policies.planner_reward, sim.values.value_sends)
RECIPE = [
    "train.hidden=64", "train.value_features=true", "train.value_source=reports",
    "train.report_message=true", "budget.d_msg=23", "train.value_gain=16",
    "train.value_clip=100", "train.ppo_entropy_coef=0", "train.lr_end=0.1",
]  # fmt: skip


def square_works(works: np.ndarray, speed: np.ndarray, steps: int) -> np.ndarray:
    """The baseline's ``execution_works``: a [V, steps, Q] comparison per execution."""
    V = works.shape[0]
    h = works[:, :steps]
    if h.shape[1] == 0:
        return np.zeros((V, steps))
    s = speed[:, None]
    n = np.ceil(h / s)
    cum = np.cumsum(n, axis=1)
    start = cum - n
    k = np.arange(steps, dtype=float)
    task = (cum[:, None, :] <= k[None, :, None]).sum(axis=2)
    valid = k[None, :] < cum[:, -1:]
    rows, task = np.arange(V)[:, None], np.minimum(task, h.shape[1] - 1)
    w = execution_work(s, h[rows, task] - s * (k[None, :] - start[rows, task]))
    return np.where(valid, w, 0.0)


def square_queue_values(works: np.ndarray, load: np.ndarray, speed: np.ndarray, risk: np.ndarray,
                        eta: float, kappa: float, h_cap: float) -> QueueValues:  # fmt: skip
    """The baseline: every (step, executions done) state on [V, S] row-major arrays."""
    V, S = risk.shape
    w = square_works(works, speed, S)
    before = load[:, None] - (np.cumsum(w, axis=1) - w)
    factor = execution_cost(speed[:, None], 1.0, overload(before, h_cap), kappa)
    value = np.zeros((V, S + 1))
    value_from = np.zeros((V, S + 1))
    execute_gain = np.full(V, -np.inf)
    has = w > 0
    for t in range(S - 1, -1, -1):
        reward = np.where(has, agent_reward(eta, w, factor * risk[:, t : t + 1]), -np.inf)
        take = reward + value[:, 1:]
        nxt = value.copy()
        np.maximum(value[:, :S], take, out=nxt[:, :S])
        if t == 0:
            execute_gain = take[:, 0] - value[:, 0]
        value = nxt
        value_from[:, t] = value[:, 0]
    return QueueValues(value_from, execute_gain > 0, execute_gain)


@contextmanager
def dp(fn: Callable[..., QueueValues]) -> Iterator[None]:
    """Every user of the queue DP runs ``fn`` inside the block."""
    for module in USERS:
        module.queue_values = fn  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for module in USERS:
            module.queue_values = queue_values  # type: ignore[attr-defined]


def episodes(cfg: Any, policy: str, n: int, seed: int) -> tuple[float, int, np.ndarray]:
    """(seconds, env steps, rewards) of ``policy`` on ``n`` episodes from ``seed``."""
    start = time.monotonic_ns()
    reward = run_episodes(cfg.env, cfg.risk, make_policy(policy), n, seed)["reward"].to_numpy()
    return (time.monotonic_ns() - start) / 1e9, n * cfg.env.horizon, reward


def second_iteration(cfg: Any) -> tuple[float, int, None]:
    """(seconds, env steps, None) of a training iteration, the second (the first pays one-off
    costs); its updates sample, so only the time is compared."""
    algorithm = make_algorithm(cfg)
    algorithm.iterate()
    start = time.monotonic_ns()
    steps = int(algorithm.iterate()["env_steps"])
    return (time.monotonic_ns() - start) / 1e9, steps, None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/paper.toml")
    parser.add_argument("--episodes", type=int, default=20, help="dp_reports episodes")
    parser.add_argument("--planner-episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--no-train", action="store_true", help="skip the training iteration")
    args = parser.parse_args()
    cfg = load_config(args.config, RECIPE)
    rows: list[dict[str, Any]] = []
    work: dict[str, Callable[[], tuple[float, int, Any]]] = {
        "dp_reports": lambda: episodes(cfg, "dp_reports", args.episodes, args.seed),
        "planner": lambda: episodes(cfg, "planner", args.planner_episodes, args.seed),
    }
    if not args.no_train:
        work["train"] = lambda: second_iteration(cfg)
    for name, fn in work.items():
        out = []
        for label, impl in (("square", square_queue_values), ("reachable", queue_values)):
            with dp(impl):
                seconds, n, result = fn()
            out.append(result)
            rows.append(dict(workload=name, dp=label, seconds=seconds, env_steps_per_s=n / seconds))
        if out[0] is not None and not np.array_equal(out[0], out[1]):  # the same floats
            raise SystemExit(f"{name}: the two DPs gave different rewards: {out[0]} vs {out[1]}")
    OUT.mkdir(parents=True, exist_ok=True)
    with (OUT / "value_speed.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    fmt = "{:<11} {:<16} {:>8} {:>12} {:>9}"
    table = [fmt.format("workload", "queue DP", "seconds", "env steps/s", "speed-up")]
    for i, r in enumerate(rows):
        up = f"{rows[i - 1]['seconds'] / r['seconds']:.2f}x" if i % 2 else ""
        rate = f"{r['env_steps_per_s']:.1f}"
        table.append(fmt.format(r["workload"], r["dp"], f"{r['seconds']:.2f}", rate, up))
    print("\n".join(table))
    print(json.dumps({"config": args.config, "rows": rows}))


if __name__ == "__main__":
    main()
