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
from learner.runtime.actor import NumpyActor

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


def test_warm_start_fits_the_value_to_the_teachers_returns() -> None:
    """``train.bc_value``: the cloning passes train the value net too (its loss falls); off,
    the value net is left as initialised."""
    cfg = replace(CFG, train={"n_envs": 4, "bc_steps": 10_000})
    algo = HybridPPO(cfg, "hamrl")
    losses = [algo.iterate()["v_loss"] for _ in range(6)]
    assert losses[-1] < losses[0], losses
    off = HybridPPO(replace(cfg, train={"bc_value": False}), "hamrl")
    before = [p.detach().clone() for p in off.value.parameters()]
    assert "v_loss" not in off.iterate()
    assert all(torch.equal(a, b) for a, b in zip(before, off.value.parameters(), strict=True))


def test_keep_term_labels_the_learners_own_states() -> None:
    """``train.bc_keep``: after cloning, the learner acts (its own sampled actions are stored)
    and the teacher only labels those states; the term is in the loss."""
    cfg = replace(CFG, train={"n_envs": 2, "bc_steps": 1, "bc_keep": 0.5})
    algo = HybridPPO(cfg, "hamrl")
    assert "bc_loss" in algo.iterate()  # the one cloning rollout
    data = algo._rollout(None, labeller=algo_teacher(cfg))
    assert data["teacher_action"].shape == data["action"].shape
    assert not torch.equal(data["teacher_action"], data["action"])  # the actor acted
    stats = algo.iterate()
    assert "keep_loss" in stats and "pi_loss" in stats
    pure = HybridPPO(replace(cfg, train={"bc_keep": 0.0}), "hamrl")
    pure.iterate()
    assert "pi_loss" in (after := pure.iterate()) and "keep_loss" not in after


def algo_teacher(cfg: object) -> object:
    from sim.policies import make_policy

    return make_policy(cfg.train.bc_policy, cfg.train.seed)  # type: ignore[attr-defined]


def test_export_runs_in_numpy(tmp_path: Path) -> None:
    from learner.export import export_actor

    algo = HybridPPO(CFG, "hamrl")
    algo.iterate()
    path = export_actor(algo, tmp_path / "actor.npz")
    assert NumpyActor.load(path).hidden == CFG.train.hidden


def test_soft_targets_clone_the_teachers_values() -> None:
    """``train.bc_soft``: the rollout stores the teacher's soft targets beside its actions, and
    the cloning loss is their cross-entropy: the hard loss as the temperature goes to 0, another
    one above it; the logged accuracy stays against the teacher's actions."""
    base = {"n_envs": 2, "bc_steps": 10_000, "bc_value": False, "bc_policy": "dp_sends_all"}
    seeds = np.array([3, 4])
    losses = {}
    for tau in (0.0, 1e-6, 0.5):
        algo = HybridPPO(replace(CFG, train={**base, "bc_soft": tau}), "hamrl")  # one init
        data = algo._rollout(algo_teacher(algo.cfg), seeds)
        assert ("teacher_probs" in data) == (tau > 0)
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in data.items()}
        rows = torch.nonzero(flat["active"])[:, 0]
        losses[tau] = algo._minibatch_loss({k: v[rows] for k, v in flat.items()}, bc=True)[1]
    assert losses[1e-6]["bc_loss"] == pytest.approx(losses[0.0]["bc_loss"], rel=1e-3)
    assert losses[0.5]["bc_loss"] != pytest.approx(losses[0.0]["bc_loss"], rel=1e-3)
    assert losses[0.5]["bc_accuracy"] == pytest.approx(losses[0.0]["bc_accuracy"])
    with pytest.raises(ConfigError, match="train.bc_soft"):
        replace(CFG, train={"bc_soft": 0.25, "bc_policy": "nntm"})
    with pytest.raises(ConfigError, match="train.bc_soft"):
        replace(CFG, train={"bc_soft": 0.25, "bc_policy": "dp_sends", "algo": "maac"})
    with pytest.raises(ConfigError, match="train.bc_soft"):
        replace(CFG, train={"bc_soft": -1.0, "bc_policy": "dp_sends"})


def test_cloning_runs_at_lr_then_rl_falls_from_it() -> None:
    """The warm start runs at ``train.lr``; the RL after it starts there too."""
    cfg = replace(CFG, train={"n_envs": 2, "bc_steps": 60, "lr_end": 0.5, "lr": 1e-3})
    algo = HybridPPO(cfg, "hamrl")
    algo.iterate()  # the warm start: 40 env steps
    assert algo.bc_done == 40 and algo.opt.param_groups[0]["lr"] == 1e-3
    algo.iterate()
    assert algo.opt.param_groups[0]["lr"] == 1e-3  # done: 80 >= 60
    assert "pi_loss" in algo.iterate()
    assert algo.opt.param_groups[0]["lr"] < 1e-3


def test_rl_learning_rate_falls_linearly_to_lr_end_at_env_steps() -> None:
    """``train.lr_end``: the RL's rate falls linearly with the env steps trained, from lr at the
    RL's first step (after the warm start) to lr * lr_end at ``train.env_steps``, then stays."""
    cfg = replace(CFG, train={"n_envs": 2, "env_steps": 200, "lr_end": 0.1, "lr": 1e-3})
    algo = HybridPPO(cfg, "hamrl")
    assert algo.rl_lr() == pytest.approx(1e-3)
    algo.iterate()
    done = algo.total_env_steps
    assert 0 < done < 200
    assert algo.opt.param_groups[0]["lr"] == pytest.approx(1e-3 * (1 - 0.9 * done / 200))
    algo.total_env_steps = 1_000
    assert algo.rl_lr() == pytest.approx(1e-4)
    warm = replace(cfg, train={"bc_steps": 100, "env_steps": 300})
    algo = HybridPPO(warm, "hamrl")
    algo.total_env_steps = 100  # the warm start done: the RL starts at lr
    assert algo.rl_lr() == pytest.approx(1e-3)
    algo.total_env_steps = 200
    assert algo.rl_lr() == pytest.approx(0.55e-3)
    with pytest.raises(ConfigError, match="train.lr_end"):
        replace(CFG, train={"lr_end": 0.0})
    with pytest.raises(ConfigError, match="train.lr_end"):
        replace(CFG, train={"lr_end": 0.5, "algo": "maac"})
