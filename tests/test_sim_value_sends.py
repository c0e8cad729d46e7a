"""``dp_sends``: migrations valued by the two queues' DP, executions timed by the DP (a message
rule: local information plus the leaders' offers)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from configs.env import EnvConfig, RiskConfig
from sim.env import BatchEnv
from sim.evaluate import run_episodes
from sim.policies import group_offers, horizon_room, make_policy
from sim.policies.planner_reward import dp_execute
from sim.values.value_sends import ValueSends

SMALL = EnvConfig(n_uavs=9, n_groups=3, n_tasks=90, horizon=15)


def fresh(seed: int = 5) -> BatchEnv:
    env = BatchEnv(SMALL, RiskConfig(), batch=4)
    env.reset(seed)
    return env


def sends(rule: ValueSends) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Run ``rule`` on a fresh batch, checking every send is legal; per step, for each send:
    its receiver j, the offer of j's group as the step began, and whether j is in another
    group than the sender."""
    env = fresh()
    assert env.state is not None
    obs = env.observe()
    while not env.state.done.all():
        act = rule(env, obs)
        offer = group_offers(env, horizon_room(env))  # [B, M]
        b, i = np.nonzero((act > 0) & (act != np.arange(env.N) + 1))
        j = act[b, i] - 1
        assert obs.action_mask[b, i, j + 1].all()
        yield j, offer[b, env.group_of[j]], env.group_of[j] != env.group_of[i]
        obs, *_ = env.step(act)


def test_sends_go_to_mates_or_offered_members_only() -> None:
    sent = 0
    for j, offer, other in sends(ValueSends(group_offers, horizon_room)):
        assert not (other & (j != offer)).any(), "a send to no one offered"
        sent += len(j)
    assert sent > 0


def test_every_member_reaches_beyond_the_offers() -> None:
    """``every_member``: sends to any legal member of another group, some not its offer."""
    rule = ValueSends(group_offers, horizon_room, every_member=True)
    assert sum(int((other & (j != offer)).sum()) for j, offer, other in sends(rule)) > 0


@pytest.mark.parametrize("name", ["dp_sends", "dp_sends_all"])
def test_it_cannot_see_the_future(name: str) -> None:
    a, b = fresh(), fresh()
    assert a.state is not None and b.state is not None
    b.state.risk[:, :, a.L :] = 0.0  # another future, the same past
    assert np.array_equal(make_policy(name)(a, a.observe()), make_policy(name)(b, b.observe()))


def test_a_cautious_forecast_waits_less() -> None:
    """Raising the forecast makes later steps look worse, so on the plain rule's own states the
    cautious one executes more often (not everywhere: the DP's whole schedule moves)."""
    env = fresh()
    assert env.state is not None
    obs = env.observe()
    plain = ValueSends(group_offers, horizon_room, margin=np.inf)
    cautious = ValueSends(group_offers, horizon_room, margin=np.inf, shift=1.0)
    more = fewer = 0
    while not env.state.done.all():
        a, c = plain(env, obs) > 0, cautious(env, obs) > 0
        more, fewer = more + int((c & ~a).sum()), fewer + int((a & ~c).sum())
        obs, *_ = env.step(np.where(a, np.arange(env.N) + 1, 0))
    assert more > fewer


def test_with_no_send_worth_it_it_is_the_dp_timing_alone() -> None:
    env = fresh()
    obs = env.observe()
    act = ValueSends(group_offers, horizon_room, margin=np.inf)(env, obs)
    timed = dp_execute(env, obs, ValueSends(group_offers, horizon_room).forecast.window(env))
    assert np.array_equal(act, np.where(timed, np.arange(env.N) + 1, 0))


def test_valued_sends_beat_the_capacity_rule() -> None:
    """On the same episodes: above horizon_dp (same timing, nntm_horizon's migrations), with
    inter-group migrations, and legal."""
    sends = run_episodes(SMALL, RiskConfig(), make_policy("dp_sends"), 6, 11)
    timed = run_episodes(SMALL, RiskConfig(), make_policy("horizon_dp"), 6, 11)
    assert sends["illegal_actions"].sum() == 0
    assert sends["cost_inter"].sum() > 0
    assert sends["reward"].mean() > timed["reward"].mean()


def test_soft_targets_keep_the_rules_choices() -> None:
    """``ValueSends.targets`` (``train.bc_soft``): distributions over the legal actions whose
    mode is the rule's action; near 0 they are the rule, and a higher temperature spreads them."""
    rule = ValueSends(group_offers, horizon_room, every_member=True)
    env = fresh()
    assert env.state is not None
    obs = env.observe()
    spread = {0.1: [], 1.0: []}  # type: dict[float, list[float]]
    while not env.state.done.all():
        act = rule(env, obs)
        for tau in (1e-6, 0.1, 1.0):
            got, probs = rule.targets(env, obs, tau)
            np.testing.assert_array_equal(got, act)
            np.testing.assert_allclose(probs.sum(-1), 1.0)
            assert (probs >= 0).all() and (probs[~obs.action_mask] == 0).all()
            mine = np.take_along_axis(probs, act[..., None], 2)[..., 0]
            own = np.take_along_axis(probs, (np.arange(env.N) + 1)[None, :, None], 2)[..., 0]
            send_mass = 1 - probs[..., 0] - own
            is_send = (act > 0) & (act != np.arange(env.N) + 1)
            assert (send_mass[is_send] >= 0.5 - 1e-9).all()  # the rule's decision keeps
            assert (send_mass[~is_send] <= 0.5 + 1e-9).all()  # at least half the mass
            if tau < 0.01:  # the rule's action, but for exact ties (equal reports) it splits
                top = np.sort(probs, -1)[..., -2:]
                assert ((mine > 0.99) | np.isclose(top[..., 0], top[..., 1])).all()
            else:
                spread[tau].append(float(mine.mean()))
        obs, *_ = env.step(act)
    assert np.mean(spread[1.0]) < np.mean(spread[0.1]) < 1.0
