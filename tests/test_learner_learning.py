"""A real learning test: short HAMRL runs on a tiny problem beat random and always-execute clearly.

Two training seeds, 3 and 4: before the type-balanced action prior, seed 4 collapsed to
always-standby (reward 0, completion 0) and seed 3 (after the prior, but with a plain entropy
bonus and one update per step) to endless intra-group migrations (reward -6, completion 0); either
collapse fails every assertion below.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.config import load_config
from learner.train import train
from sim.evaluate import run_episodes
from sim.policies import make_policy

MARGIN = 80.0  # team reward per episode over random (about -125 here); learnt runs reach 33-37
MIN_COMPLETION = 0.2
EXECUTE_MARGIN = 8.0  # over always-execute (about 14 here): a risk-aware policy, not execute-all


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_short_hamrl_run_beats_random_and_always_execute(tmp_path: Path, seed: int) -> None:
    # configs/ci.toml: 2 groups of 3 UAVs, 20 tasks, 20 steps; 2400 env steps, 2 updates per
    # batched step (~1100 updates)
    cfg = load_config(
        "configs/ci.toml",
        [
            "train.env_steps=2400",
            "train.eval_every=2400",
            "train.eval_episodes=16",
            f"train.seed={seed}",
        ],
    )
    figures = train(cfg, tmp_path / "run", progress=False, export=False)
    first = cfg.train.eval_seed
    rand = run_episodes(cfg.env, cfg.risk, make_policy("random", 0), 16, first)
    execute = run_episodes(cfg.env, cfg.risk, make_policy("always_execute", 0), 16, first)
    learnt, random_reward = figures["eval_reward"], float(rand["reward"].mean())
    assert learnt > random_reward + MARGIN, (learnt, random_reward)
    assert learnt > float(execute["reward"].mean()) + EXECUTE_MARGIN, learnt
    # a risk-aware policy completes less than random (risk-threshold: 0.56, random: 0.25) but
    # clearly more than either collapse (0.0)
    assert figures["eval_completion_rate"] > MIN_COMPLETION, figures["eval_completion_rate"]
    assert figures["eval_illegal_actions"] == 0
