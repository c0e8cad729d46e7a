"""The causal risk forecast and the planner without foresight (``planner_causal``)."""

from __future__ import annotations

import numpy as np
import pytest

from configs.env import EnvConfig, RiskConfig
from sim.env import BatchEnv
from sim.errors import SimError
from sim.evaluate import run_episodes
from sim.policies.planner_reward import RewardPlanner
from sim.values.forecast import RiskForecast

SMALL = EnvConfig(n_uavs=9, n_groups=3, n_tasks=90, horizon=15)


def ar1(n: int, phi: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros(n)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + 0.02 * rng.standard_normal()
    return 0.5 + x


def test_forecast_recovers_an_ar1_series() -> None:
    # stride 1: one step is one sample, so the best forecast of k steps is 0.5 + phi^k (x - 0.5)
    fc = RiskForecast(ar1(60_000, 0.9), stride=1, history=4, horizon=3)
    for k in (1, 2, 3):
        newest = fc.coef[k, -1]
        assert newest == pytest.approx(0.9**k, abs=0.02)
        assert np.abs(fc.coef[k, 1:-1]).max() < 0.02  # older values add nothing to an AR(1)
        assert fc.coef[k, 0] == pytest.approx(0.5 * (1 - 0.9**k), abs=0.02)
    assert fc.coef[0].tolist() == [0, 0, 0, 0, 1]  # k = 0 is the newest value itself


def test_the_error_spread_is_the_ar1_one_and_the_shift_adds_it() -> None:
    # the k-step error of an AR(1) with innovations of std e has std e * sqrt(sum_{i<k} phi^2i)
    series = ar1(60_000, 0.9)
    plain = RiskForecast(series, stride=1, history=4, horizon=3)
    for k in (1, 2, 3):
        want = 0.02 * np.sqrt(sum(0.81**i for i in range(k)))
        assert plain.sigma[k] == pytest.approx(want, rel=0.03)
    assert plain.sigma[0] == 0.0  # the newest value is known
    cautious = RiskForecast(series, stride=1, history=4, horizon=3, shift=0.5)
    past = series[:4][None, :]
    assert np.allclose(cautious.predict(past) - plain.predict(past), 0.5 * plain.sigma)


def test_forecast_of_a_constant_series_is_exact() -> None:
    fc = RiskForecast(np.full(500, 0.3), stride=2, history=3, horizon=10)
    assert np.allclose(fc.predict(np.full((2, 3), 0.3)), 0.3)


def test_too_short_a_series_is_a_clear_error() -> None:
    with pytest.raises(SimError, match="risk series has 10 samples"):
        RiskForecast(np.zeros(10), stride=6, history=8, horizon=40)


def fresh(seed: int = 5) -> BatchEnv:
    env = BatchEnv(SMALL, RiskConfig(), batch=2)
    env.reset(seed)
    return env


def test_window_keeps_the_past_and_never_reads_the_future() -> None:
    env = fresh()
    st = env.state
    assert st is not None
    fc = RiskForecast(env.series, env.risk_cfg.stride, env.L, env.T)
    t = np.array([0, 6])
    known = env.L - 1 + t
    win = fc.window(st.risk, t)
    for b in range(2):
        assert np.array_equal(win[b, :, : known[b] + 1], st.risk[b, :, : known[b] + 1])
    changed = st.risk.copy()
    for b in range(2):
        changed[b, :, known[b] + 1 :] = 1.0 - changed[b, :, known[b] + 1 :]
    assert np.array_equal(fc.window(changed, t), win)
    assert not np.array_equal(win, st.risk)  # the future is replaced


def test_causal_planner_acts_the_same_on_any_future() -> None:
    """Two episodes equal up to now, with different futures: the causal planner cannot tell
    them apart; the full-information one can (so the comparison can fail)."""
    a, b = fresh(), fresh()
    assert a.state is not None and b.state is not None
    now = a.L - 1  # step 0
    b.state.risk[:, :, now + 1 :] = 0.0  # a perfectly calm future
    obs_a, obs_b = a.observe(), b.observe()
    assert np.array_equal(
        RewardPlanner(causal=True)(a, obs_a), RewardPlanner(causal=True)(b, obs_b)
    )
    assert not np.array_equal(RewardPlanner()(a, obs_a), RewardPlanner()(b, obs_b))


def test_causal_planner_matches_the_planner_on_a_constant_risk() -> None:
    """A constant future is forecast exactly (to rounding); only ties between equally calm
    steps, broken by that rounding, may part the two plans."""
    risk = RiskConfig(source="constant", constant=0.3)
    env = BatchEnv(SMALL, risk, batch=2)
    env.reset(3)
    assert env.state is not None
    fc = RiskForecast(env.series, risk.stride, env.L, env.T)
    assert np.allclose(fc.window(env.state.risk, np.array([0, 4])), 0.3, atol=1e-9)
    full = run_episodes(SMALL, risk, RewardPlanner(), 3, 11)
    causal = run_episodes(SMALL, risk, RewardPlanner(causal=True), 3, 11)
    assert np.allclose(full["reward"], causal["reward"], rtol=0.01)
    assert full["reward"].abs().sum() > 0


def test_causal_planner_is_legal_and_below_the_full_information_one() -> None:
    full = run_episodes(SMALL, RiskConfig(), RewardPlanner(), 6, 11)
    causal = run_episodes(SMALL, RiskConfig(), RewardPlanner(causal=True), 6, 11)
    assert causal["illegal_actions"].sum() == 0
    assert causal["reward"].mean() < full["reward"].mean()


def test_horizon_dp_is_local_and_times_its_executions() -> None:
    from sim.policies import nntm_horizon, nntm_horizon_targets
    from sim.policies.local_dp import HorizonDP

    a, b = fresh(), fresh()
    assert a.state is not None and b.state is not None
    b.state.risk[:, :, a.L :] = 0.0  # another future, the same past
    obs_a, obs_b = a.observe(), b.observe()
    act = HorizonDP(nntm_horizon_targets)(a, obs_a)
    assert np.array_equal(act, HorizonDP(nntm_horizon_targets)(b, obs_b))
    migrate = nntm_horizon_targets(a, obs_a)
    assert np.array_equal(act[migrate > 0], migrate[migrate > 0])  # nntm_horizon's migrations
    timed = run_episodes(SMALL, RiskConfig(), HorizonDP(nntm_horizon_targets), 6, 11)
    plain = run_episodes(SMALL, RiskConfig(), nntm_horizon, 6, 11)
    assert timed["illegal_actions"].sum() == 0
    assert timed["reward"].mean() > plain["reward"].mean()  # timing pays
    assert timed["mean_exec_risk"].mean() < plain["mean_exec_risk"].mean()


def test_forecast_fit_on_another_series() -> None:
    """risk.forecast_fit: the forecast is fitted on the named source's series, not the episodes'
    own; naming the own source changes nothing; anything else is a one-line ConfigError."""
    from configs.errors import ConfigError
    from sim.values.forecast import ForecastCache

    own = fresh()
    same = BatchEnv(SMALL, RiskConfig(forecast_fit="synthetic"), batch=2)
    same.reset(5)
    np.testing.assert_array_equal(ForecastCache().window(own), ForecastCache().window(same))
    # a constant episode risk, its forecast fitted on the synthetic series: the future it
    # expects is not the constant, where the own fit predicts the constant exactly
    flat = RiskConfig(source="constant", constant=0.3)
    flat_own = BatchEnv(SMALL, flat, batch=2)
    flat_fit = BatchEnv(
        SMALL, RiskConfig(source="constant", constant=0.3, forecast_fit="synthetic"), batch=2
    )
    for env in (flat_own, flat_fit):
        env.reset(5)
    L = flat_own.L
    np.testing.assert_allclose(ForecastCache().window(flat_own)[..., L:], 0.3)
    fitted = ForecastCache().window(flat_fit)
    np.testing.assert_allclose(fitted[..., :L], 0.3)  # the past is kept
    assert np.abs(fitted[..., L:] - 0.3).max() > 0.01
    with pytest.raises(ConfigError, match="risk.forecast_fit='waves' is not allowed"):
        RiskConfig(forecast_fit="waves")
