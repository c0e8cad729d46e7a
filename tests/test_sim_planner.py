"""The single-UAV DP and the reward-maximising planner: hand-computed cases, limits, legality."""

from __future__ import annotations

import numpy as np
import pytest

from configs.env import EnvConfig, RiskConfig
from sim.evaluate import run_episodes
from sim.policies.planner import Planner
from sim.policies.planner_reward import RewardPlanner
from sim.values.queue_dp import execution_works, queue_values
from tests.test_sim_bound import two_uavs

SMALL = EnvConfig(n_uavs=9, n_groups=3, n_tasks=90, horizon=15)


def test_execution_works_follow_the_head() -> None:
    works = np.array([[5.0, 7.0, 0.0], [0.0, 0.0, 0.0]])
    w = execution_works(works, np.array([3.0, 2.0]), 6)
    assert w.tolist() == [[3, 2, 3, 3, 1, 0], [0, 0, 0, 0, 0, 0]]


def test_queue_values_by_hand() -> None:
    # a task of 5 at speed 3: executions of 3 then 2; calmest steps 1 and 2
    risk = np.array([[0.9, 0.1, 0.2]])
    res = queue_values(np.array([[5.0]]), np.array([5.0]), np.array([3.0]), risk, 1.0, 0.0, 80.0)
    assert res.value_from[0, 0] == pytest.approx((3 - 0.3) + (2 - 0.6))
    assert res.value_from[0, 2] == pytest.approx(3 - 0.6)  # one step left: one execution
    assert not res.execute_now[0]
    # executing at 0.9 first: (3 - 2.7) + (2 - 0.3), against the best schedule's 4.1
    assert res.execute_gain[0] == pytest.approx((3 - 2.7) + (2 - 0.3) - 4.1)
    # overloaded, kappa 2: load 100 (factor 1 + 2 * 20 / 80), then 97 (1 + 2 * 17 / 80)
    load = np.array([100.0])
    res = queue_values(np.array([[5.0]]), load, np.array([3.0]), risk, 1.0, 2.0, 80.0)
    first, second = 3 - 3 * 0.1 * (1 + 2 * 20 / 80), 2 - 3 * 0.2 * (1 + 2 * 17 / 80)
    assert res.value_from[0, 0] == pytest.approx(first + second)


def _queue_dp_by_loops(works, load, speed, risk, eta, kappa, h_cap):
    """One queue at a time, plain loops: the executions' works, then the full (t, k) DP."""
    V, S = risk.shape
    value_from, gain = np.zeros((V, S + 1)), np.full(V, -np.inf)
    for v in range(V):
        rest, w = [x for x in works[v] if x > 0], []
        while rest and len(w) < S and speed[v] > 0:
            w.append(min(speed[v], rest[0]))
            rest[0] -= w[-1]
            rest = rest[1:] if rest[0] <= 0 else rest
        before = load[v] - np.concatenate([[0.0], np.cumsum(w)[:-1]]) if w else []
        cost = [speed[v] * (1 + kappa * max(b - h_cap, 0.0) / h_cap) for b in before]
        nxt = [0.0] * (len(w) + 1)  # value after the last step, k executions done
        for t in range(S - 1, -1, -1):
            cur = list(nxt)
            for k in range(len(w)):
                cur[k] = max(nxt[k], eta * w[k] - cost[k] * risk[v, t] + nxt[k + 1])
            if t == 0 and w:
                gain[v] = eta * w[0] - cost[0] * risk[v, 0] + nxt[1] - nxt[0]
            nxt = cur
            value_from[v, t] = cur[0]
    return value_from, gain


def test_queue_values_equal_plain_loops_on_random_queues() -> None:
    """The triangular, execution-first DP against the square one written as loops: random
    queues with empty ones, zero speeds (a dead row's), overloads and steps past the horizon."""
    rng = np.random.default_rng(3)
    for S, Q in [(1, 1), (6, 3), (17, 9), (40, 41)]:
        V = 60
        works = np.sort(rng.integers(1, 21, (V, Q)).astype(float), axis=1)
        works[rng.random((V, Q)) < 0.3] = 0.0
        works = np.sort(np.where(works > 0, works, np.inf), axis=1)
        works = np.where(np.isfinite(works), works, 0.0)
        works[:5] = 0.0  # empty queues
        load = works.sum(1) + rng.integers(0, 120, V) * (rng.random(V) < 0.5)
        speed = rng.integers(1, 10, V).astype(float)
        speed[5:8] = 0.0
        risk = rng.random((V, S))
        risk[8:12, S // 2 :] = np.inf  # the steps past an episode's end
        with np.errstate(divide="ignore", invalid="ignore"):  # the zero speeds' h / 0
            res = queue_values(works, load, speed, risk, 1.0, 2.0, 80.0)
        want, gain = _queue_dp_by_loops(works, load, speed, risk, 1.0, 2.0, 80.0)
        assert np.allclose(res.value_from, want, rtol=1e-12, atol=1e-9)
        assert np.array_equal(np.isfinite(res.execute_gain), np.isfinite(gain))
        ok = np.isfinite(gain)
        assert np.allclose(res.execute_gain[ok], gain[ok], rtol=1e-12, atol=1e-9)
        assert (res.execute_now == (res.execute_gain > 0)).all()


def test_planner_sends_where_it_pays_by_hand() -> None:
    sim = two_uavs()
    planner = RewardPlanner()
    obs = sim.observe()
    total = 0.0
    for _ in range(2):
        actions = planner(sim, obs)
        obs, reward, _done, _info = sim.step(actions)
        total += float(reward[0])
    # UAV 1 sends its 3 to UAV 0 (0.1), UAV 0 executes 2 then 3 at 0.25 * 3 per step
    assert total == pytest.approx((1.0 - 0.75) + (1.5 - 0.75) - 0.1)


def test_planner_is_legal_and_beats_the_greedy_one() -> None:
    planner = RewardPlanner()
    df = run_episodes(SMALL, RiskConfig(), planner, 6, 11)
    greedy = run_episodes(SMALL, RiskConfig(), Planner(), 6, 11)
    assert (df["illegal_actions"] == 0).all() and (df["migrations_failed"] == 0).all()
    assert df["reward"].mean() > greedy["reward"].mean()
    stats = planner.stats()
    assert stats["plans"] > 0 and stats["time_limit_hits"] == 0


def test_planner_time_limit_is_counted_and_still_acts() -> None:
    planner = RewardPlanner(time_limit_s=0.0)
    df = run_episodes(SMALL, RiskConfig(), planner, 2, 11)
    stats = planner.stats()
    assert 0 < stats["time_limit_hits"] <= stats["plans"]  # the last step has nothing to plan
    assert (df["illegal_actions"] == 0).all() and (df["migrations"] == 0).all()
    assert (df["work_done"] > 0).all()  # executions are still timed by the DP


def test_planner_same_seed_same_episode() -> None:
    a = run_episodes(SMALL, RiskConfig(), RewardPlanner(), 3, 2, batch=3)
    b = run_episodes(SMALL, RiskConfig(), RewardPlanner(), 3, 2, batch=1)
    assert np.allclose(a["reward"], b["reward"])
