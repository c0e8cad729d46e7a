"""MAAC: shapes, masks in training and evaluation, exact resume, and a real learning test."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from learner_conformance import (
    check_eval_masks,
    check_resume,
    check_training_masks,
    held_out_reward,
    random_reward,
)

from configs.errors import ConfigError
from configs.run import RunConfig, load_config, replace
from learner.maac import Maac
from learner.maac_nets import AttentionCritic
from learner.maac_replay import n_step_targets

LEARN_ITERATIONS = 60  # 60 x 4 episodes x 20 steps = 4800 environment steps
MARGIN = 100.0  # held-out reward over the random policy's (random: about -124 on ci.toml)


@pytest.fixture(scope="module")
def cfg() -> RunConfig:
    return load_config("configs/ci.toml")


def test_critic_shapes_and_attention_excludes_self() -> None:
    torch.manual_seed(0)
    critic = AttentionCritic(obs_dim=5, n_actions=4, hidden=8, heads=4)
    obs = torch.randn(3, 4, 5)
    actions = torch.randint(0, 4, (3, 4))
    q_all, logits = critic(obs, actions)
    assert q_all.shape == (3, 4, 4)
    assert logits.shape == (3, 4, 4, 4)
    # agent 0's Q must not depend on its own action (only on the others' through attention)
    changed = actions.clone()
    changed[:, 0] = (changed[:, 0] + 1) % 4
    q_changed, _ = critic(obs, changed)
    assert torch.allclose(q_all[:, 0], q_changed[:, 0])
    assert not torch.allclose(q_all[:, 1:], q_changed[:, 1:])


def test_masks_in_training_and_evaluation(cfg: RunConfig) -> None:
    algo = Maac(replace(cfg, train={"warmup_steps": 80}))
    check_training_masks(algo, iterations=3)
    assert algo.total_updates > 0
    buf = algo.buffer
    chosen = np.take_along_axis(
        buf.data["mask"][: buf.size], buf.data["action"][: buf.size, :, None], 2
    )
    assert chosen.all(), "the replay buffer holds an action its mask forbade"
    check_eval_masks(algo, cfg)


def test_state_dict_round_trip_resumes_identically(cfg: RunConfig) -> None:
    small = replace(cfg, train={"warmup_steps": 80})
    check_resume(lambda: Maac(small), before=2, after=2)


def test_short_run_beats_random_on_held_out_seeds(cfg: RunConfig) -> None:
    algo = Maac(cfg)
    for _ in range(LEARN_ITERATIONS):
        algo.iterate()
    learnt, baseline = held_out_reward(cfg, algo), random_reward(cfg)
    assert learnt > baseline + MARGIN, f"MAAC {learnt:.1f} vs random {baseline:.1f}"
    assert learnt > 0.0, f"MAAC {learnt:.1f} does not beat standing by (0)"


def test_type_prior_gives_every_legal_type_equal_mass() -> None:
    cfg = load_config("configs/ci.toml")  # 6 UAVs in 2 groups of 3
    algo = Maac(cfg)
    mask = torch.ones(1, 6, 7, dtype=torch.bool)
    probs = torch.softmax(algo.type_prior(mask), -1)[0, 0]  # agent 0: mates 1, 2; others 3-5
    by_type = [probs[0], probs[1], probs[2] + probs[3], probs[4:].sum()]
    torch.testing.assert_close(torch.stack(by_type), torch.full((4,), 0.25))


def test_fixed_entropy_weight_is_the_reference(cfg: RunConfig) -> None:
    algo = Maac(replace(cfg, train={"warmup_steps": 80}))
    for _ in range(2):
        stats = algo.iterate()
    assert algo.total_updates > 0
    assert stats["alpha"] == pytest.approx(1.0 / algo.mc.reward_scale)


def test_warm_start_clones_the_teacher_then_hands_over(cfg: RunConfig) -> None:
    """train.bc_steps: the teacher acts and the policy learns its actions, then MAAC's own."""
    from sim.policies import make_policy

    algo = Maac(replace(cfg, train={"warmup_steps": 80, "bc_steps": 800, "bc_policy": "nntm"}))
    teacher = make_policy("nntm", 0)

    def agreement() -> float:  # on the teacher's own episodes, held-out seeds
        env = algo.env
        obs = env.reset(list(range(10**6, 10**6 + env.B)))
        same = []
        assert env.state is not None
        while not env.state.done.all():
            want, active = teacher(env, obs), ~env.state.done
            same.append((algo.act(env, obs) == want)[active])
            obs, *_ = env.step(want)
        return float(np.concatenate(same).mean())

    before = agreement()
    while algo.bc_done < 800:
        algo.iterate()
    after = agreement()
    assert algo.total_updates > 0
    assert after > 0.85 and after > before + 0.2, f"agreement {before:.3f} -> {after:.3f}"
    algo.iterate()  # past bc_steps: its own stochastic policy acts, SAC's loss
    assert not algo._cloning and algo.bc_done < 800 + 200


def test_n_step_targets_by_hand(cfg: RunConfig) -> None:
    """maac.n_step=3 over 2 envs: env 0 ends after step 1, env 1 after step 3 (gamma 0.5)."""
    from types import SimpleNamespace

    algo = Maac(replace(cfg, train={"gamma": 0.5}, maac={"n_step": 3}))
    N = 2

    def obs(t: int) -> SimpleNamespace:  # the observation after step t: its values say t
        return SimpleNamespace(
            flat=np.full((2, N, 1), t, np.float32), action_mask=np.full((2, N, 1), t > 0)
        )

    credit = [np.array([[1.0, 2.0], [10.0, 20.0]], np.float32) * (t + 1) for t in range(4)]
    done = [np.array([False, False]), np.array([True, False]), np.array([True, False]),
            np.array([True, True])]  # fmt: skip
    active = [np.array([True, True]), np.array([True, True]), np.array([False, True]),
              np.array([False, True])]  # fmt: skip
    steps = [(obs(t - 1), None, credit[t], obs(t), done[t], active[t]) for t in range(4)]
    rows = n_step_targets(steps, algo.mc.n_step, algo.tc.gamma)  # type: ignore[arg-type]
    ret, nxt, ended, discount = rows[0]
    # env 0: steps 0, 1, then the end -> 1 + 0.5 * 2 (x [1, 2]); env 1: steps 0..2, bootstrap
    np.testing.assert_allclose(ret[0], [2.0, 4.0])
    np.testing.assert_allclose(ret[1], np.array([10.0, 20.0]) * (1 + 0.5 * 2 + 0.25 * 3))
    assert list(ended) == [True, False]
    np.testing.assert_allclose(discount, [0.0, 0.125])
    assert nxt.flat[1, 0, 0] == 2  # env 1 bootstraps from the observation after step 2
    ret, nxt, ended, discount = rows[2]  # env 1 only: steps 2, 3, then the end
    np.testing.assert_allclose(ret[1], np.array([10.0, 20.0]) * (3 + 0.5 * 4))
    assert ended[1] and discount[1] == 0.0


def test_n_step_learns_and_resumes(cfg: RunConfig) -> None:
    small = replace(cfg, train={"warmup_steps": 80}, maac={"n_step": 5})
    algo = Maac(small)
    for _ in range(2):
        algo.iterate()
    buf = algo.buffer
    d = buf.data
    kept = slice(0, buf.size)
    assert algo.total_updates > 0
    assert ((d["discount"][kept] == 0) == (d["done"][kept] > 0)).all()
    assert (d["discount"][kept][d["done"][kept] == 0] <= algo.tc.gamma**1 + 1e-6).all()
    check_resume(lambda: Maac(small), before=2, after=2)


def test_explore_draws_that_share_from_the_type_prior(cfg: RunConfig) -> None:
    """maac.explore replaces that share of the training actions by legal draws that give
    standby, execute and the mates equal mass (never another group); 0 leaves them as they are."""
    algo = Maac(replace(cfg, maac={"explore": 0.0}))
    obs = algo.env.reset(list(range(algo.env.B)))
    mask = obs.action_mask
    actions = np.zeros(mask.shape[:-1], dtype=np.int64)  # standby everywhere
    assert np.array_equal(algo._explore(obs, actions), actions)
    for share in (1.0, 0.3):
        algo.mc = replace(cfg, maac={"explore": share}).maac
        draws = np.stack([algo._explore(obs, actions) for _ in range(400)])  # [400, B, N]
        legal = np.broadcast_to(mask, (*draws.shape, mask.shape[-1]))
        assert np.take_along_axis(legal, draws[..., None], -1).all(), "an illegal action was drawn"
        kind = algo._action_type.numpy()[np.arange(algo.N), draws]  # [400, B, N] types
        all_legal = np.stack([((algo._action_type.numpy() == k) & mask).any(-1)
                              for k in range(4)]).all(0)  # fmt: skip
        shares = np.array([(kind[:, all_legal] == k).mean() for k in range(4)])
        expected = np.array([1 - share + share / 3, share / 3, share / 3, 0.0])  # no other group
        np.testing.assert_allclose(shares, expected, atol=0.02)
    with pytest.raises(ConfigError, match="maac.explore"):
        replace(cfg, maac={"explore": 1.5})
