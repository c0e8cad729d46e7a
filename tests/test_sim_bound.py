"""The LP upper bound: hand-computed cases, and above every policy on every seed and setting."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from configs.env import EnvConfig, RiskConfig
from configs.run import load_config
from sim.env import BatchEnv
from sim.evaluate import run_episodes
from sim.obs import Observation, execute_actions
from sim.policies import POLICIES, RESEARCH_POLICIES, make_policy
from sim.policies.bound import bound_episodes, tight_upper_bound, upper_bound
from sim.policies.bound_lp import lp_bound

CI = load_config("configs/ci.toml", [])
DEMO = load_config("configs/demo.toml", [])
SETTINGS = {
    "ci": (CI.env, CI.risk),
    "demo": (DEMO.env, DEMO.risk),
    "demo_eta_0.5": (dataclasses.replace(DEMO.env, eta=0.5), DEMO.risk),
    "demo_eta_2": (dataclasses.replace(DEMO.env, eta=2.0), DEMO.risk),
    "small_free_moves": (
        EnvConfig(n_uavs=9, n_groups=3, n_tasks=120, horizon=15, c_intra=0.0, c_inter=0.0),
        RiskConfig(),
    ),  # fmt: skip
    "small_overloaded": (
        EnvConfig(n_uavs=9, n_groups=3, n_tasks=300, horizon=20, kappa=3.0, h_cap=30.0),
        RiskConfig(),
    ),  # fmt: skip
}


def two_uavs() -> BatchEnv:
    """UAV 0 (speed 3) holds a task of 2, UAV 1 (speed 1) one of 3; risk 0.25, 2 steps."""
    cfg = EnvConfig(n_uavs=2, n_groups=1, n_tasks=2, horizon=2, eta=0.5)
    sim = BatchEnv(cfg, RiskConfig(source="constant", constant=0.25), batch=1)
    sim.reset(0)
    st = sim.state
    assert st is not None
    st.speed[0] = [3.0, 1.0]
    st.remaining[0] = [2.0, 3.0]
    st.owner[0] = [0, 1]
    st.cost[0] = [[0.0, 0.1], [0.1, 0.0]]
    sim.refresh()
    return sim


def test_lp_by_hand() -> None:
    sim = two_uavs()
    # fluid: all 5 units at 0.5 - 0.25. The LP must move work off UAV 1, which does at most 2
    # units in 2 steps: sending f units takes f / h_max = f / 3 of a step and costs 0.1 f / 3,
    # so 2 + f - f / 3 >= 3 needs f = 1.5 units, cost 0.05: 1.25 - 0.05
    assert upper_bound(sim)[0] == pytest.approx(1.25)
    assert lp_bound(sim)[0] == pytest.approx(1.2, abs=1e-7)
    sim.state.cost[0] = [[0.0, 0.6], [0.6, 0.0]]  # moving 1.5 units costs 0.3 > their 0.25
    assert lp_bound(sim)[0] == pytest.approx(4 * 0.25, abs=1e-7)


def test_lp_pays_the_overload_it_cannot_shed() -> None:
    cfg = EnvConfig(n_uavs=2, n_groups=1, n_tasks=3, horizon=1, eta=1.0, h_cap=10.0, kappa=1.0)
    sim = BatchEnv(cfg, RiskConfig(source="constant", constant=0.5), batch=1)
    sim.reset(0)
    sim.state.speed[0] = [9.0, 1.0]
    sim.state.remaining[0] = [10.0, 10.0, 10.0]
    sim.state.owner[0] = [0, 0, 0]
    sim.refresh()
    # one step: UAV 0 holds 30 (overload 2, factor 3), executes at most 9 at 0.5 * 3 > eta: idle
    assert lp_bound(sim)[0] == pytest.approx(0.0, abs=1e-9)
    assert upper_bound(sim)[0] == pytest.approx((9 + 1) * 0.5)  # both slots, no overload


@pytest.mark.parametrize("name", list(SETTINGS))
def test_lp_bound_is_above_every_policy_on_every_seed(name: str) -> None:
    env_cfg, risk_cfg = SETTINGS[name]
    bound = bound_episodes(env_cfg, risk_cfg, 8, 40)
    assert bound["lp_solved"].all()
    assert (bound["reward"] <= bound["reward_fluid"] + 1e-9).all()
    for policy in (*POLICIES, *RESEARCH_POLICIES):
        df = run_episodes(env_cfg, risk_cfg, make_policy(policy, 3), 8, 40)
        slack = bound["reward"].to_numpy() - df["reward"].to_numpy()
        assert slack.min() >= -1e-6, f"{policy} beats the LP bound by {-slack.min()} on {name}"


class ThresholdSearch:
    """A random policy family: execute below a per-UAV risk threshold, migrate with some odds."""

    def __init__(self, seed: int, n: int) -> None:
        rng = np.random.default_rng(seed)
        self.theta = rng.uniform(0.0, 1.2, n)
        self.p_move = rng.uniform(0.0, 0.3)
        self.rng = rng

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        calm = env.derived.risk_now < self.theta[None, :]
        act = np.where(calm, execute_actions(env, obs), 0)
        target = self.rng.integers(0, env.N, act.shape)
        ok = np.take_along_axis(obs.action_mask, (target + 1)[:, :, None], 2)[:, :, 0]
        move = ok & (target != np.arange(env.N)) & (self.rng.random(act.shape) < self.p_move)
        return np.where(move, target + 1, act)


def test_lp_bound_is_above_the_best_of_a_random_search() -> None:
    env_cfg, risk_cfg = SETTINGS["small_free_moves"]
    bound = bound_episodes(env_cfg, risk_cfg, 4, 7)["reward"].to_numpy()
    best = np.full(4, -np.inf)
    for k in range(24):
        df = run_episodes(env_cfg, risk_cfg, ThresholdSearch(k, env_cfg.n_uavs), 4, 7)
        best = np.maximum(best, df["reward"].to_numpy())
    assert (best <= bound + 1e-6).all()


def test_tight_bound_falls_back_to_fluid_when_the_lp_stops() -> None:
    sim = BatchEnv(DEMO.env, DEMO.risk, batch=2)
    sim.reset(5)
    bound, solved = tight_upper_bound(sim, time_limit_s=1e-9)
    assert not solved.any() and bound == pytest.approx(upper_bound(sim))
