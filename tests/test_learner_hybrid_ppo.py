"""The PPO-trained hybrid learners: conformance, credit by hand, warm start, numpy export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from learner_conformance import check_resume

from configs.errors import ConfigError
from configs.run import load_config, replace
from learner.hybrid_ppo import HybridPPO, RunningNorm, make_hamrl
from learner.np_actor import NumpyActor

CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 2, "ppo_minibatch": 8})


def test_default_update_is_ppo() -> None:
    assert isinstance(make_hamrl(CFG), HybridPPO)
    maddpg = replace(CFG, train={"update": "maddpg"})
    assert not isinstance(make_hamrl(maddpg), HybridPPO)


def test_resume_during_warm_start() -> None:
    warm = replace(CFG, train={"bc_steps": 60})
    check_resume(lambda: HybridPPO(warm, "hamrl"), before=1, after=2)


def test_credit_mix_by_hand() -> None:
    # ci.toml: 6 UAVs in 2 groups of 3 (0-2, 3-5)
    cfg = replace(CFG, train={"credit_own": 0.5, "credit_group": 0.3, "credit_team": 0.2})
    algo = HybridPPO(cfg, "hamrl")
    r = torch.tensor([[3.0, 0.0, 0.0, 6.0, 0.0, -3.0]], dtype=torch.float64)
    got = algo.credit(r)[0].numpy()
    group = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    team = 1.0
    expected = 0.5 * r[0].numpy() + 0.3 * group + 0.2 * team
    np.testing.assert_allclose(got, expected)


def test_own_credit_only_keeps_each_agents_reward() -> None:
    cfg = replace(CFG, train={"credit_own": 1.0, "credit_group": 0.0, "credit_team": 0.0})
    r = torch.arange(6, dtype=torch.float64)[None]
    np.testing.assert_allclose(HybridPPO(cfg, "hamrl").credit(r).numpy(), r.numpy())


def test_handoff_moves_a_share_of_the_executors_gain_to_the_sender() -> None:
    from learner.policy_ops import agent_rewards

    info = {
        "reward_agent": np.array([[-1.0, 4.0, 2.0]]),  # 0 sent a task that 1 then executed
        "handoff": np.array([[4.0, -4.0, 0.0]]),
    }
    for phi in (0.0, 0.5, 1.0):
        got = agent_rewards(info, replace(CFG, train={"credit_handoff": phi}).train)
        np.testing.assert_allclose(got, [[-1.0 + 4 * phi, 4.0 - 4 * phi, 2.0]])
        assert got.sum() == info["reward_agent"].sum()  # the team reward is unchanged
    with pytest.raises(ConfigError, match="train.credit_handoff"):
        replace(CFG, train={"credit_handoff": 1.5})


def test_running_norm_tracks_mean_and_std() -> None:
    norm = RunningNorm(beta=0.9)
    gen = torch.Generator().manual_seed(0)
    for _ in range(200):
        norm.update(5.0 + 2.0 * torch.randn(4096, generator=gen))
    mean, std = norm.stats()
    assert abs(float(mean) - 5.0) < 0.1 and abs(float(std) - 2.0) < 0.1


def test_warm_start_clones_the_teacher() -> None:
    """Behaviour cloning from NNTM reaches most of its choices on fresh training episodes."""
    cfg = replace(
        load_config("configs/ci.toml"),
        train={"n_envs": 8, "bc_steps": 4000, "ppo_minibatch": 16, "lr": 3e-3},
    )
    algo = HybridPPO(cfg, "hamrl")
    first = algo.iterate()
    last = first
    while algo.bc_done < cfg.train.bc_steps:
        last = algo.iterate()
    assert last["bc_accuracy"] > 0.9, (first["bc_accuracy"], last["bc_accuracy"])
    assert last["bc_loss"] < first["bc_loss"]


def test_export_runs_in_numpy(tmp_path: Path) -> None:
    from learner.export import export_actor

    algo = HybridPPO(CFG, "hamrl")
    algo.iterate()
    path = export_actor(algo, tmp_path / "actor.npz")
    assert NumpyActor.load(path).hidden == CFG.train.hidden
