"""Agent-steps per second of the batch simulator (B = 20 and 1) and of the PettingZoo wrapper."""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy loads

import argparse  # noqa: E402  # after the thread limits above
import csv  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from sim.config import EnvConfig, RiskConfig  # noqa: E402
from sim.env import BatchEnv  # noqa: E402
from sim.pettingzoo_env import UavParallelEnv  # noqa: E402

TARGET_BATCH = 1_000_000  # agent-steps/s at B = 20, N = 50
TARGET_RATIO = 30.0  # batch path over the PettingZoo path


def random_legal_table(env: BatchEnv, steps: int, seed: int) -> np.ndarray:
    """Precomputed uniform draws, turned into legal actions with the live mask (cheap)."""
    return np.random.default_rng(seed).random((steps, env.B, env.N))


def batch_rate(batch: int, steps: int, cfg: EnvConfig) -> float:
    env = BatchEnv(cfg, RiskConfig(), batch=batch, auto_reset=True)
    obs = env.reset(0)
    draws = random_legal_table(env, steps, 1)
    n = env.N
    start = time.monotonic_ns()
    for k in range(steps):
        # execute with prob. 0.7 where legal, else migrate to a pseudo-random UAV
        target = (draws[k] * n).astype(np.int64)
        execute = np.arange(n) + 1
        a = np.where(draws[k] < 0.7, execute, target + 1)
        legal = np.take_along_axis(obs.action_mask, a[:, :, None], 2)[:, :, 0]
        obs, _, _, _ = env.step(np.where(legal, a, 0))
        _ = obs.flat
    seconds = (time.monotonic_ns() - start) / 1e9
    return batch * n * steps / seconds


def pettingzoo_rate(steps: int, cfg: EnvConfig) -> float:
    env = UavParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(2)
    done_steps = 0
    start = time.monotonic_ns()
    while done_steps < steps:
        if not env.agents:
            obs, _ = env.reset()
        actions = {a: int(rng.integers(cfg.n_uavs + 1)) for a in env.agents}
        obs, *_ = env.step(actions)
        done_steps += 1
    seconds = (time.monotonic_ns() - start) / 1e9
    return cfg.n_uavs * steps / seconds


def main(steps: int, out: Path) -> dict[str, float]:
    cfg = EnvConfig()  # the paper's setting: N = 50, 10 groups, 400 tasks
    batch_rate(20, 20, cfg)  # warm-up
    figures = {
        "batch20_agent_steps_per_s": batch_rate(20, steps, cfg),
        "batch1_agent_steps_per_s": batch_rate(1, steps, cfg),
        "pettingzoo_agent_steps_per_s": pettingzoo_rate(max(steps // 4, 50), cfg),
    }
    figures["batch_over_pettingzoo"] = (
        figures["batch20_agent_steps_per_s"] / figures["pettingzoo_agent_steps_per_s"]
    )
    figures["meets_targets"] = float(
        figures["batch20_agent_steps_per_s"] >= TARGET_BATCH
        and figures["batch_over_pettingzoo"] >= TARGET_RATIO
    )
    out.mkdir(parents=True, exist_ok=True)
    with (out / "sim_throughput.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["figure", "value"])
        writer.writerows(figures.items())
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=400, help="steps per measurement")
    parser.add_argument("--out", type=Path, default=Path("results") / "bench")
    args = parser.parse_args()
    figures = main(args.steps, args.out)
    for key, value in figures.items():
        print(f"{key:32s} {value:,.1f}")
    print(json.dumps({"bench": "sim_throughput", **figures}))
