"""MAPPO: value normalisation, GAE, masks in training and evaluation, exact resume, learning."""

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

from configs.run import RunConfig, load_config
from learner.mappo import Mappo, ValueNorm, global_state

LEARN_ITERATIONS = 60  # 60 x 4 episodes x 20 steps = 4800 environment steps
MARGIN = 100.0  # held-out reward over the random policy's (random: about -124 on ci.toml)


@pytest.fixture(scope="module")
def cfg() -> RunConfig:
    return load_config("configs/ci.toml")


def test_value_norm_inverts_and_tracks_targets() -> None:
    norm = ValueNorm(beta=0.9)
    x = torch.tensor([10.0, 12.0, 14.0])
    for _ in range(200):
        norm.update(x)
    assert torch.allclose(norm.denormalize(norm.normalize(x)), x, atol=1e-4)
    assert abs(norm.normalize(x).mean().item()) < 1e-3


def test_gae_hand_computed(cfg: RunConfig) -> None:
    algo = Mappo(cfg)
    gamma, lam = algo.tc.gamma, algo.tc.gae_lambda
    N = algo.N
    # one episode of 3 steps then one inactive step; values constant 1, rewards 1, 2, 3
    roll = {
        "value": torch.ones(4, 1, N),
        "reward": torch.tensor([[1.0], [2.0], [3.0], [0.0]]),
        "active": torch.tensor([[True], [True], [True], [False]]),
    }
    adv, ret = algo._advantages(roll)
    d2 = 3.0 - 1.0
    d1 = 2.0 + gamma - 1.0
    d0 = 1.0 + gamma - 1.0
    want = torch.tensor(
        [d0 + gamma * lam * (d1 + gamma * lam * d2), d1 + gamma * lam * d2, d2, 0.0]
    )
    assert torch.allclose(adv[:, 0, 0], want, atol=1e-5)
    assert torch.allclose(ret[:3], adv[:3] + 1.0)


def test_global_state_shape(cfg: RunConfig) -> None:
    algo = Mappo(cfg)
    obs = algo.env.reset(0)
    assert global_state(obs).shape == (algo.env.B, algo.G)


def test_masks_in_training_and_evaluation(cfg: RunConfig) -> None:
    algo = Mappo(cfg)
    check_training_masks(algo, iterations=2)
    assert algo.total_updates > 0
    check_eval_masks(algo, cfg)


def test_state_dict_round_trip_resumes_identically(cfg: RunConfig) -> None:
    check_resume(lambda: Mappo(cfg), before=2, after=2)


def test_short_run_beats_random_on_held_out_seeds(cfg: RunConfig) -> None:
    algo = Mappo(cfg)
    for _ in range(LEARN_ITERATIONS):
        algo.iterate()
    learnt, baseline = held_out_reward(cfg, algo), random_reward(cfg)
    assert learnt > baseline + MARGIN, f"MAPPO {learnt:.1f} vs random {baseline:.1f}"
    assert learnt > 0.0, f"MAPPO {learnt:.1f} does not beat standing by (0)"


def test_relative_orders_put_execute_and_own_group_first() -> None:
    from learner.mappo import relative_orders
    from sim.obs import ObsLayout

    sizes = (2, 3, 1)
    lay = ObsLayout(6, 3, 3, 4, 8)
    unit, obs_index = relative_orders(sizes, lay.sizes)
    N = sum(sizes)
    for i in range(N):
        assert unit[i, 0] == 0 and unit[i, i + 1] == 1, i  # standby, execute
        assert sorted(unit[i].tolist()) == list(range(N + 1)), i  # a permutation
    # agent 2 (group 1, mates 3 and 4): then group 2 (UAV 5), then group 0 (UAVs 0, 1)
    assert [int(unit[2, a + 1]) for a in (2, 3, 4, 5, 0, 1)] == [1, 2, 3, 4, 5, 6]
    groups = slice(sum(list(lay.sizes.values())[:3]), sum(list(lay.sizes.values())[:4]))
    flat = np.arange(lay.flat_dim)
    rel = flat[obs_index[2]][groups].reshape(3, 2)
    absolute = flat[groups].reshape(3, 2)
    np.testing.assert_array_equal(rel, absolute[[1, 2, 0]])  # own group's row first


def test_a_warm_start_is_refused_for_mappo() -> None:
    from configs.errors import ConfigError

    with pytest.raises(ConfigError, match=r"train.bc_steps=100 is not allowed: expected 0 with"):
        load_config("configs/ci.toml", ["train.algo=mappo", "train.bc_steps=100"])
