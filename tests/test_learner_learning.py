"""A real learning test: a short HAMRL run on a tiny problem beats the random policy clearly."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.config import load_config
from learner.train import train
from sim.evaluate import run_episodes
from sim.policies import make_policy

MARGIN = 80.0  # team reward per episode; random scores about -125 here, always-execute about 14


@pytest.mark.slow
def test_short_hamrl_run_beats_random(tmp_path: Path) -> None:
    # configs/ci.toml: 2 groups of 3 UAVs, 20 tasks, 20 steps; 2400 env steps, ~550 updates
    cfg = load_config(
        "configs/ci.toml",
        ["train.env_steps=2400", "train.eval_every=2400", "train.eval_episodes=16", "train.seed=3"],
    )
    figures = train(cfg, tmp_path / "run", progress=False, export=False)
    rand = run_episodes(cfg.env, cfg.risk, make_policy("random", 0), 16, cfg.train.eval_seed)
    learnt, random_reward = figures["eval_reward"], float(rand["reward"].mean())
    assert learnt > random_reward + MARGIN, (learnt, random_reward)
    assert figures["eval_completion_rate"] > float(rand["completion_rate"].mean()) + 0.2
    assert figures["eval_illegal_actions"] == 0
