"""Reference policies, the planners and the bounds (LP and fluid) on the same seeds."""

from __future__ import annotations

import numpy as np
import pytest

from configs.env import EnvConfig, RiskConfig
from sim.env import BatchEnv
from sim.errors import SimError
from sim.evaluate import format_table, run_episodes, summarise
from sim.policies import (
    HORIZON_FRAC,
    POLICIES,
    RESEARCH_POLICIES,
    group_offers,
    make_policy,
    nntm_groups,
    nntm_horizon_targets,
)
from sim.policies.bound import bound_episodes, completion_bound, upper_bound

PAPER = EnvConfig()
SMALL = EnvConfig(n_uavs=8, n_groups=2, n_tasks=40, horizon=15)


@pytest.fixture(scope="module")
def paper_runs() -> dict:
    return {name: run_episodes(PAPER, RiskConfig(), make_policy(name, 0), 6, 100)
            for name in (*POLICIES, *RESEARCH_POLICIES)}  # fmt: skip


def test_bound_is_above_every_policy(paper_runs: dict) -> None:
    bound = bound_episodes(PAPER, RiskConfig(), 6, 100)
    assert bound["lp_solved"].all()
    assert (bound["reward"] <= bound["reward_fluid"] + 1e-9).all()
    for name, df in paper_runs.items():
        assert (df["seed"].to_numpy() == bound["seed"].to_numpy()).all()
        assert (df["reward"].to_numpy() <= bound["reward"].to_numpy() + 1e-6).all(), name
        assert (df["completion_rate"] <= bound["completion_rate"] + 1e-12).all(), name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bound_above_policies_on_small_varied_settings(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, w, eta = int(rng.integers(3, 10)), int(rng.integers(5, 60)), float(rng.uniform(0.2, 1))
    cfg = EnvConfig(n_uavs=n, n_groups=2, n_tasks=w, horizon=10, eta=eta, c_inter=0.0, c_intra=0.0)
    bound = bound_episodes(cfg, RiskConfig(), 8, seed)
    for name in (*POLICIES, *RESEARCH_POLICIES):
        df = run_episodes(cfg, RiskConfig(), make_policy(name, seed), 8, seed)
        assert (df["reward"].to_numpy() <= bound["reward"].to_numpy() + 1e-6).all(), name


def test_planner_beats_every_reference_on_the_same_seeds(paper_runs: dict) -> None:
    planner = paper_runs["planner"]["reward"].to_numpy()
    for name in ("nntm", "nntm_pays", "nntm_horizon", "nntm_groups", "exec_if_pays",
                 "planner_greedy"):  # fmt: skip
        assert (planner > paper_runs[name]["reward"].to_numpy()).all(), name
    greedy, nntm = paper_runs["planner_greedy"], paper_runs["nntm"]
    assert (greedy["completion_rate"] > nntm["completion_rate"]).all()


def test_policies_only_take_legal_actions(paper_runs: dict) -> None:
    for name, df in paper_runs.items():
        assert (df["illegal_actions"] == 0).all(), name
    assert (paper_runs["standby"]["completion_rate"] == 0).all()
    assert (paper_runs["always_execute"]["migrations"] == 0).all()
    assert (paper_runs["nntm"]["migrations_inter"] == 0).all()
    assert (paper_runs["nntm_horizon"]["migrations_inter"] == 0).all()


def test_nntm_horizon_sends_only_what_cannot_be_done_to_the_mate_with_most_room() -> None:
    env = BatchEnv(PAPER, RiskConfig(), batch=3)
    obs = env.reset(7)
    st, dv = env.state, env.derived
    assert st is not None and dv is not None
    target = nntm_horizon_targets(env, obs)
    room = HORIZON_FRAC * st.speed * env.T - dv.load
    senders = np.argwhere(target > 0)
    assert len(senders) > 0
    for b, i in senders:
        j = target[b, i] - 1
        mates = np.flatnonzero((env.group_of == env.group_of[i]) & (np.arange(env.N) != i))
        assert room[b, i] < 0 and env.group_of[j] == env.group_of[i]
        assert room[b, j] == room[b, mates].max() and room[b, j] >= dv.head_work[b, i]
    keep = (target == 0) & (room < 0)
    for b, i in np.argwhere(keep):
        mates = (env.group_of == env.group_of[i]) & (np.arange(env.N) != i)
        assert dv.head_work[b, i] == 0 or room[b, mates].max() < dv.head_work[b, i]


def test_nntm_groups_sends_abroad_only_to_an_offer_when_no_mate_has_room(paper_runs: dict) -> None:
    assert (paper_runs["nntm_groups"]["migrations_inter"] > 0).all()
    env = BatchEnv(PAPER, RiskConfig(), batch=3)
    obs = env.reset(7)
    sent = 0
    for _ in range(PAPER.horizon):
        st, dv = env.state, env.derived
        assert st is not None and dv is not None
        room = HORIZON_FRAC * st.speed[:, :] * (env.T - st.t)[:, None] - dv.load
        offer = group_offers(env, room)
        for b, m in np.ndindex(offer.shape):  # the offer is the member with the most room
            members = np.flatnonzero((env.group_of == m) & st.alive[b])
            assert env.group_of[offer[b, m]] == m
            assert room[b, offer[b, m]] == room[b, members].max()
        act, own = nntm_groups(env, obs), nntm_horizon_targets(env, obs)
        np.testing.assert_array_equal(act[own > 0], own[own > 0])  # intra: nntm_horizon's
        target = np.clip(act - 1, 0, None)
        abroad = (act > 0) & (env.group_of[target] != env.group_of[None, :])
        for b, i in np.argwhere(abroad):
            j = target[b, i]
            assert own[b, i] == 0 and room[b, i] < 0 and j == offer[b, env.group_of[j]]
            assert room[b, j] >= dv.head_work[b, i]
            mates = (env.group_of == env.group_of[i]) & (np.arange(env.N) != i) & st.alive[b]
            assert room[b, mates].max() < dv.head_work[b, i]  # no mate could take it
        sent += int(abroad.sum())
        obs, *_ = env.step(act)
    assert sent > 0


def test_handoff_pays_the_sender_and_sums_to_zero() -> None:
    env = BatchEnv(SMALL, RiskConfig(), batch=2)
    obs = env.reset(3)
    policy = make_policy("nntm_horizon")
    paid, moved = 0.0, 0
    while not env.state.done.all():  # type: ignore[union-attr]
        obs, team, _, info = env.step(policy(env, obs))
        h = info["handoff"]
        np.testing.assert_allclose(h.sum(1), 0.0, atol=1e-9)
        np.testing.assert_allclose(info["reward_agent"].sum(1), team, atol=1e-9)
        paid += h.clip(min=0).sum()
        moved += int(info["migrated"].sum())
    assert moved > 0 and paid > 0


def test_risk_threshold_executes_only_below_eta() -> None:
    sim = BatchEnv(SMALL, RiskConfig(), batch=4)
    obs = sim.reset(0)
    policy = make_policy("risk_threshold")
    for _ in range(SMALL.horizon):
        a = policy(sim, obs)
        assert ((a > 0) <= (sim.derived.risk_now < SMALL.eta)).all()
        obs, *_ = sim.step(a)


def test_random_is_seeded_and_legal() -> None:
    a = run_episodes(SMALL, RiskConfig(), make_policy("random", 4), 3, 0)
    b = run_episodes(SMALL, RiskConfig(), make_policy("random", 4), 3, 0)
    assert a.equals(b) and (a["illegal_actions"] == 0).all()


def test_unknown_policy_lists_allowed_names() -> None:
    allowed = r"allowed nntm, exec_if_pays, nntm_pays, nntm_horizon, risk_threshold, .*planner"
    with pytest.raises(SimError, match=allowed + r" \(research rules: standby, nntm_groups"):
        make_policy("greedy")


def test_run_episodes_independent_of_batch() -> None:
    pol = make_policy("nntm")
    a = run_episodes(SMALL, RiskConfig(), pol, 5, 3, batch=2)
    b = run_episodes(SMALL, RiskConfig(), pol, 5, 3, batch=5)
    assert a.equals(b) and a["seed"].tolist() == [3, 4, 5, 6, 7]
    table = format_table({"nntm": summarise(a)})
    assert "nntm" in table and "completion" in table


def test_bound_by_hand() -> None:
    cfg = EnvConfig(n_uavs=2, n_groups=1, n_tasks=2, horizon=2, eta=0.5)
    sim = BatchEnv(cfg, RiskConfig(source="constant", constant=0.25), batch=1)
    sim.reset(0)
    sim.state.speed[0] = [3, 1]
    sim.state.remaining[0] = [2.0, 3.0]
    # capacity 8 > workload 5: all 5 units at value 0.25 each
    assert upper_bound(sim)[0] == pytest.approx(1.25)
    sim.state.remaining[0] = [6.0, 5.0]  # 11 > capacity 8: 8 units; only the 5 fits
    assert upper_bound(sim)[0] == pytest.approx(2.0)
    assert completion_bound(sim)[0] == 0.5


@pytest.mark.parametrize("env", [SMALL, EnvConfig(n_uavs=12, n_groups=3, n_tasks=96, horizon=20)])
def test_uav_rule_on_one_row_is_the_vectorised_rule(env: EnvConfig) -> None:
    """agents.local_policy: a UAV process's plain-Python NNTM row gives the batched rule's action,
    on the simulator's rows and on rows pushed to the thresholds (loads at 1, tied costs)."""
    from agents.local_policy import nntm_local
    from sim.obs import MateField, ObsLayout, OwnField

    rule = nntm_local(env)
    one = rule.one  # type: ignore[attr-defined]
    layout = ObsLayout.from_config(env)
    rng = np.random.default_rng(7)
    batch = BatchEnv(env, RiskConfig(), batch=4)
    obs = batch.reset([0, 1, 2, 3])
    rows = []
    for _ in range(env.horizon):
        rows.append(obs.flat.reshape(-1, obs.flat.shape[-1]).copy())
        obs, *_ = batch.step(make_policy("nntm", 0)(batch, obs))
    flat = np.concatenate(rows)
    edited = flat.copy()
    start, width = layout.own_dim, len(MateField)
    for r in edited:
        r[layout.own_col(OwnField.LOAD)] = rng.choice([0.5, 1.0, np.nextafter(1.0, 2.0), 2.0])
        for j in range(layout.max_group):
            m = start + j * width
            r[m + MateField.LOAD] = rng.choice([0.2, np.nextafter(1.0, 0.0), 1.0])
            r[m + MateField.INTRA_COST] = rng.choice([1.0, 2.0])  # ties: the lower slot wins
    flat = np.concatenate([flat, edited]).astype(np.float32)
    ids = np.tile(np.arange(env.n_uavs), len(flat) // env.n_uavs)
    want = rule(flat, ids)
    got = np.array([one(row, int(i)) for row, i in zip(flat, ids, strict=True)])
    assert (want > 0).any() and (want != ids + 1).any(), "no migration among the rows"
    np.testing.assert_array_equal(got, want)
