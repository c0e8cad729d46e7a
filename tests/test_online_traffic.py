"""The traffic learner (``learner.online``): V-trace by hand, every step record counted, the
learner's probability of a recorded action equal to the UAV's, rounds, staleness and seeding."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.behaviour import EpsilonGreedy
from bus import messages
from configs.run import load_config, replace
from learner.online import StepAssembler, TrafficCounts, TrafficLearner, vtrace
from learner.traffic_sim import sampled_steps
from learner.train import make_algorithm

CFG = replace(load_config("configs/ci.toml"), train={"ppo_minibatch": 8})


def gae_returns(value: np.ndarray, reward: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """GAE(lambda) returns of a terminated episode, the textbook loop."""
    T = len(value)
    adv, last = np.zeros_like(value), np.zeros_like(value[0])
    for t in reversed(range(T)):
        nxt = value[t + 1] if t + 1 < T else np.zeros_like(value[0])
        last = reward[t] + gamma * nxt - value[t] + gamma * lam * last
        adv[t] = last
    return adv + value


def test_vtrace_on_policy_is_gae_lambda() -> None:
    rng = np.random.default_rng(0)
    value, reward = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    v, r = torch.from_numpy(value), torch.from_numpy(reward)
    target, adv = vtrace(v, r, torch.zeros_like(v), True, 0.9, 0.8)
    np.testing.assert_allclose(target.numpy(), gae_returns(value, reward, 0.9, 0.8), atol=1e-12)
    nxt = np.concatenate([target.numpy()[1:], np.zeros((1, 3))])
    np.testing.assert_allclose(adv.numpy(), reward + 0.9 * nxt - value, atol=1e-12)


def test_vtrace_truncates_the_ratios_at_one() -> None:
    # two steps, one agent: pi/mu = 0.5 then 3 (truncated to 1); gamma 0.5, lambda 1
    value = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    reward = torch.tensor([[3.0], [4.0]], dtype=torch.float64)
    log_ratio = torch.log(torch.tensor([[0.5], [3.0]], dtype=torch.float64))
    target, adv = vtrace(value, reward, log_ratio, True, 0.5, 1.0)
    # t=1: rho 1, delta = 4 + 0 - 2 = 2 -> v_1 = 4
    # t=0: rho 0.5, delta = 3 + 0.5*2 - 1 = 3 -> v_0 = 1 + 0.5*3 + 0.5*0.5*(4 - 2) = 3
    assert target[:, 0].tolist() == [3.0, 4.0]
    assert adv[:, 0].tolist() == [3.0 + 0.5 * 4.0 - 1.0, 4.0 - 2.0]


def test_a_cut_episode_bootstraps_from_its_last_value() -> None:
    value = torch.tensor([[1.0], [2.0], [5.0]], dtype=torch.float64)
    reward = torch.tensor([[1.0], [1.0], [99.0]], dtype=torch.float64)
    target, adv = vtrace(value, reward, torch.zeros_like(value), False, 0.5, 1.0)
    # the last step only bootstraps: v_2 = V_2 = 5, its reward unread
    assert target[:, 0].tolist() == [1.0 + 0.5 * 3.5, 1.0 + 0.5 * 5.0, 5.0]
    assert adv[2, 0] == 0.0


def episode_steps(seed: int, version: int = 0, episode: int = 0) -> list[messages.Step]:
    algo = make_algorithm(CFG)
    rng = np.random.default_rng(seed)
    return sampled_steps(CFG, algo.export_actor(), seed, rng, version=version, episode=episode)


def test_every_record_is_used_dropped_or_pending() -> None:
    counts = TrafficCounts()
    flat_dim = episode_steps(0)[0].obs.shape[1]
    asm = StepAssembler(CFG.env.n_uavs, flat_dim, counts)
    first, second = episode_steps(1, episode=0), episode_steps(2, episode=1)
    episodes = []
    for k, s in enumerate(first):
        episodes += asm.add(s)
        if k == 5:
            episodes += asm.add(s)  # a duplicate: late
    assert len(episodes) == 1 and episodes[0].terminated and len(episodes[0]) == len(first)
    episodes += asm.add(first[3])  # an episode already closed: late
    bad = dataclasses.replace(second[0], obs=second[0].obs[:, :-1])
    episodes += asm.add(bad)  # not this swarm's shape
    schema1 = dataclasses.replace(second[0], version=np.zeros(0, np.int64))
    episodes += asm.add(schema1)  # no behaviour probabilities
    for k, s in enumerate(second):
        if k != 4:  # a gap: the stretch before it closes cut
            episodes += asm.add(s)
    assert [len(e) for e in episodes] == [len(first), 4, len(second) - 5]
    assert [e.terminated for e in episodes] == [True, False, True]
    assert counts.dropped == {"late": 2, "malformed": 1, "no behaviour": 1, "no successor": 1}
    assert counts.received == len(first) + len(second) + 3
    learner = TrafficLearner(make_algorithm(CFG), CFG, counts)
    for e in episodes:
        learner.add(e)
    assert learner.pending == len(first) + 3 + len(second) - 5
    learner.round(version=0)
    summary = counts.as_dict(learner.pending + asm.pending)
    assert summary["unaccounted"] == 0, summary
    assert summary["used"] == len(first) + 3 + len(second) - 5


def test_the_learners_probability_of_a_recorded_action_is_the_uavs() -> None:
    """With the behaviour's own weights, pi/mu = 1 on every recorded action: the learner
    rebuilds the agents' view (messages as delivered, fresh ones recomputed) exactly."""
    algo = make_algorithm(CFG)
    learner = TrafficLearner(algo, CFG)
    counts = TrafficCounts()
    asm = StepAssembler(CFG.env.n_uavs, algo.layout.flat_dim, counts)
    rng = np.random.default_rng(3)
    for seed in (3, 4):
        for step in sampled_steps(CFG, algo.export_actor(), seed, rng):
            for episode in asm.add(step):
                entry = learner.entry(episode)
                logp, _ = learner._forward(entry.steps)
                diff = (logp - entry.mu_logp)[entry.known]
                assert entry.known.sum() > 10
                assert float(diff.abs().max()) < 1e-3, float(diff.abs().max())


def test_a_round_trains_counts_the_lag_and_drops_stale_steps() -> None:
    algo = make_algorithm(CFG)
    learner = TrafficLearner(algo, replace(CFG, swarm={"max_lag": 1, "round_episodes": 2}))
    counts = learner.counts
    asm = StepAssembler(CFG.env.n_uavs, algo.layout.flat_dim, counts)
    before = {k: v.clone() for k, v in algo.actor.state_dict().items()}
    n = 0
    for e in range(2):
        for s in episode_steps(10 + e, version=0, episode=e):
            n += 1
            for episode in asm.add(s):
                learner.add(episode)
    stats = learner.round(version=1)
    assert stats["updates"] > 0 and stats["new_episodes"] == 2
    assert counts.used == n and counts.batched_rounds == 1
    assert counts.lag == {1: n} and counts.lag_quantile(0.5) == 1
    changed = any(not torch.equal(before[k], v) for k, v in algo.actor.state_dict().items())
    assert changed, "a round left the actor as it was"
    late = episode_steps(12, version=0, episode=2)  # two versions behind the learner
    for s in late:
        for episode in asm.add(s):
            learner.add(episode)
    stats = learner.round(version=2)
    assert counts.dropped == {"stale": len(late)}
    assert stats["updates"] == 0  # the earlier episodes are as stale: no step to learn from
    assert counts.as_dict(learner.pending)["unaccounted"] == 0


def test_seeding_from_a_rule_recording_trains_a_round(tmp_path: Path) -> None:
    from replay.episodes import Dataset
    from replay.sim_log import write_sim_log

    path = tmp_path / "nntm.mcap"
    write_steps = write_sim_log(path, CFG, episodes=2, policy="nntm")
    learner = TrafficLearner(make_algorithm(CFG), CFG)
    stats = learner.seed(Dataset.load([path]).episodes, version=0)
    assert stats["updates"] > 0 and learner.counts.seeded == write_steps
    assert learner.counts.received == learner.counts.used == 0  # a recording is not traffic
    assert len(learner.window) == min(CFG.swarm.round_episodes, 2)  # kept for reuse like traffic


def test_sampling_draws_from_the_softmax_and_records_its_probability() -> None:
    logits = np.array([0.0, 1.0, -1e10, 2.0])
    mask = np.array([True, True, True, True])  # the third is masked by its logit (a full queue)
    p = np.exp(logits - logits.max())
    p /= p.sum()
    for eps in (0.0, 0.3):
        draw = EpsilonGreedy(eps, 7)
        choices = [draw.sample(logits, mask) for _ in range(10_000)]
        freq = np.bincount([c.action for c in choices], minlength=4) / len(choices)
        want = (1 - eps) * p + eps / 4
        np.testing.assert_allclose(freq, want, atol=0.02)
        for c in choices[:50]:
            assert c.logp == pytest.approx(math.log(want[c.action]))
        assert any(c.explore for c in choices) == (eps > 0)


def test_the_uavs_sample_exactly_while_the_learner_learns_from_the_traffic() -> None:
    from configs.run import uav_samples

    ci = "configs/ci.toml"
    assert uav_samples(load_config(ci))  # the default: traffic, PPO
    assert not uav_samples(load_config(ci, ["swarm.learn=false"]))
    assert not uav_samples(load_config(ci, ['swarm.online="simulator"']))
    assert not uav_samples(load_config(ci, ['train.update="maddpg"']))  # the log mode runs
    assert uav_samples(load_config(ci, ["swarm.learn=false", 'swarm.behaviour="sample"']))
    assert not uav_samples(load_config(ci, ['swarm.behaviour="decode"']))


def test_the_off_policy_trainer_learns_from_the_records_in_the_log_mode(tmp_path: Path) -> None:
    from agents.learner_proc import OnlineLearner

    learner = OnlineLearner(load_config("configs/ci.toml", ['train.update="maddpg"']), tmp_path)
    assert learner.mode == "log" and learner.traffic is None
    steps = episode_steps(5)
    assert sum(learner.add(s) for s in steps) == len(steps) == learner.transitions
    assert learner.stats()["unaccounted"] == 0
