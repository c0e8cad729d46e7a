"""The online learner's gate: new weights reach the UAVs only when they score no worse (paired)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agents.learner_proc import OnlineLearner
from agents.run_swarm import compare_to_references
from configs.run import load_config, replace

CFG = replace(
    load_config("configs/ci.toml"),
    train={"n_envs": 2, "ppo_minibatch": 8},
    swarm={"gate_episodes": 4, "online_iters": 1, "online": "simulator"},
)


def test_a_worse_candidate_is_rejected_and_the_learner_goes_back(tmp_path: Path) -> None:
    learner = OnlineLearner(CFG, tmp_path)
    assert learner.simulator
    before = {k: v.copy() for k, v in learner.current.items()}
    with torch.no_grad():  # a candidate that always stands by: reward 0, below the current one
        learner.algo.actor.standby.bias.fill_(1e6)
    assert not learner.gate()
    assert learner.rejections == 1 and learner.promotions == 0
    assert learner.last_gate["candidate_reward"] < learner.last_gate["current_reward"]
    after = learner.algo.export_actor()  # restored to the UAVs' weights
    for k, v in before.items():
        np.testing.assert_array_equal(after[k], v, err_msg=k)


def test_an_equal_candidate_is_promoted_and_counted(tmp_path: Path) -> None:
    learner = OnlineLearner(CFG, tmp_path)
    assert learner.gate()  # same weights: the paired scores are equal, so no worse
    learner.write_stats()
    stats = (tmp_path / "learner.json").read_text()
    assert '"promotions": 1' in stats and '"rejections": 0' in stats


def test_training_on_a_swarm_episode_seed_counts_updates(tmp_path: Path) -> None:
    learner = OnlineLearner(CFG, tmp_path)
    n = learner.train_episode(12)
    assert n > 0 and learner.updates == n


def test_ratios_to_references_by_thirds() -> None:
    rows = [{"reward": r} for r in (10.0, 10.0, 20.0, 30.0, 30.0, 30.0)]
    refs = {"nntm": {"mean_reward": 10.0, "per_episode": {"reward": [10.0] * 6}}}
    out = compare_to_references(rows, refs)
    assert out["ratio_to"]["nntm"] == pytest.approx(130.0 / 60.0)
    assert out["ratio_to_nntm_by_third"] == {"first": 1.0, "last": 3.0}


def test_a_learner_from_a_shipped_actor_promotes_weights_decoded_as_it(tmp_path: Path) -> None:
    cfg = replace(load_config("configs/demo.toml"), swarm={"gate_episodes": 0})
    shipped = Path("models/demo-hamrl/actor.npz")
    with np.load(shipped) as f:
        want = float(f["meta.type_first"])
    assert want > 0, "the shipped demo actor decodes type-first"
    learner = OnlineLearner(cfg, tmp_path, shipped)
    assert learner.gate()  # promoted: what the UAVs now run decodes as the shipped actor did
    assert float(learner.current["meta.type_first"]) == want
    learner.save_actor()
    with np.load(tmp_path / "learner_actor.npz") as f:
        assert float(f["meta.type_first"]) == want
