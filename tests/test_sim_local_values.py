"""``sim.values.local_values``: the ``dp_sends`` values from an agent's own observation row."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from configs.errors import ConfigError
from configs.run import load_config
from learner.quant_ste import quantise_values
from sim.env import BatchEnv
from sim.evaluate import run_episodes
from sim.policies import make_policy, value_rule
from sim.values.local_values import LocalValues, exact_reports

CFG = load_config("configs/ci.toml")
PAPER = load_config("configs/paper.toml")


def _states(cfg, steps=(0, 3, 8), batch=3, seed=11):  # type: ignore[no-untyped-def]
    """(env, obs) at a few steps of episodes run by the dp_sends_all rule."""
    env = BatchEnv(cfg.env, cfg.risk, batch=batch, auto_reset=False)
    obs = env.reset(np.arange(batch) + seed)
    rule = make_policy("dp_sends_all", 0)
    for t in range(max(steps) + 1):
        if t in steps:
            yield env, obs
        obs, *_ = env.step(rule(env, obs))


@pytest.mark.parametrize("cfg", [CFG, PAPER], ids=["ci", "paper"])
def test_local_values_are_the_rules_where_the_row_shows_the_queue(cfg) -> None:  # type: ignore[no-untyped-def]
    """Where the sender's queue is at most K tasks (the row shows all of it), its standby,
    execute and mate values equal ``ValueSends``'; another group's member has none."""
    rule = value_rule(clip=100.0)
    compared = longer = 0
    for env, obs in _states(cfg):
        local = LocalValues(cfg.env, cfg.risk, clip=100.0, series=env.series)
        a, b = rule.features(env, obs, raw=True), local.features(env, obs, raw=True)
        assert b.shape == a.shape
        same = env.group_of[:, None] == env.group_of[None, :]
        short = env.derived.qlen <= cfg.env.queue_obs
        longer += int((~short).sum())
        for bb, i in zip(*np.nonzero(short), strict=True):
            cols = np.concatenate([[0], np.nonzero(same[i])[0] + 1])
            np.testing.assert_array_equal(np.isfinite(a[bb, i, cols]), np.isfinite(b[bb, i, cols]))
            fin = np.isfinite(a[bb, i, cols])
            np.testing.assert_allclose(b[bb, i, cols][fin], a[bb, i, cols][fin], atol=1e-4)
            compared += int(fin.sum())
        assert np.all(b[..., 1:][:, ~same] == -np.inf), "another group's member has a value"
        neutral = LocalValues(cfg.env, cfg.risk, clip=100.0, series=env.series, neutral=True)
        n = neutral.features(env, obs)
        assert np.all(n[..., 1:][:, ~same] == 0), "local_neutral: another group's member is 0"
        enc = local.features(env, obs)
        np.testing.assert_array_equal(n[..., 1:][:, same], enc[..., 1:][:, same])
        np.testing.assert_array_equal(n[..., 0], enc[..., 0])
    assert compared > 100
    assert cfg is CFG or longer > 0, "no queue longer than K: the equal shares go untested"


def test_rows_of_one_agent_are_its_features_and_the_rule_their_argmax() -> None:
    """What a UAV process computes from its one row equals the batch's row for it, encoded
    as trained; the ``dp_local`` rule sends where a mate's value beats the margin."""
    sends = 0
    for env, obs in _states(PAPER, steps=(2, 9)):
        local = LocalValues(PAPER.env, PAPER.risk, clip=100.0, log=True, series=env.series)
        f = local.features(env, obs)
        assert f.dtype == np.float32 and np.all(np.abs(f) <= np.log1p(100.0) + 1e-6)
        for b, i in [(0, 0), (1, 17), (2, env.N - 1)]:
            one = local.rows(obs.flat[b, i][None], np.array([i]), obs.action_mask[b, i][None])
            np.testing.assert_allclose(one[0], f[b, i], atol=1e-5)
        acts = local(env, obs)
        raw = local.features(env, obs, raw=True)
        i = np.arange(env.N)
        sent = (acts > 0) & (acts - 1 != i[None, :])
        for b, a in zip(*np.nonzero(sent), strict=True):
            assert raw[b, a, acts[b, a]] == pytest.approx(np.delete(raw[b, a, 1:], a).max())
            assert raw[b, a, acts[b, a]] > local.margin
            sends += 1
        best = np.where(np.arange(env.N + 1)[None, None] == (i + 1)[None, :, None], -np.inf, raw)
        quiet = best[..., 1:].max(-1) <= local.margin
        # no send: it executes where standby's value, min(-gain, 0), is below 0
        execute = acts == i[None, :] + 1
        np.testing.assert_array_equal(execute[quiet], (raw[..., 0] < 0)[quiet])
    assert sends > 0, "dp_local sent nothing: the test checks nothing"


def test_dp_local_beats_horizon_dp_by_its_sends() -> None:
    """On 4 paper episodes the mates' sends earn more than the DP's timing alone."""
    local = run_episodes(PAPER.env, PAPER.risk, make_policy("dp_local", 0), 4, 1_000_000)
    alone = run_episodes(PAPER.env, PAPER.risk, make_policy("horizon_dp", 0), 4, 1_000_000)
    assert local["reward"].mean() > alone["reward"].mean()
    assert local["migrations"].mean() > alone["migrations"].mean()
    assert np.all(local["cost_inter"] == 0), "dp_local sends to mates only"


def test_value_source_is_checked() -> None:
    cfg = load_config("configs/ci.toml", ["train.value_features=true", "train.value_source=local"])
    assert cfg.train.value_source == "local"
    with pytest.raises(ConfigError, match="train.value_source.*rule \\| local"):
        load_config("configs/ci.toml", ["train.value_features=true", "train.value_source=leader"])


@pytest.mark.parametrize("cfg", [CFG, PAPER], ids=["ci", "paper"])
def test_report_values_are_the_rules_on_every_member(cfg) -> None:  # type: ignore[no-untyped-def]
    """With ``reports`` (``dp_reports``) and the leaders' exact reports, every send of a short
    queue equals ``ValueSends``' (``dp_sends_all``), other groups' members included; a group
    whose message has not arrived has none; quantised reports change the values a little."""
    rule = value_rule(clip=100.0)
    compared = 0
    for env, obs in _states(cfg):
        rep = LocalValues(cfg.env, cfg.risk, clip=100.0, series=env.series, reports=True)
        a, b = rule.features(env, obs, raw=True), rep.features(env, obs, raw=True)
        other = env.group_of[:, None] != env.group_of[None, :]
        short = env.derived.qlen <= cfg.env.queue_obs
        for bb, i in zip(*np.nonzero(short), strict=True):
            np.testing.assert_array_equal(np.isfinite(a[bb, i]), np.isfinite(b[bb, i]))
            fin = np.isfinite(a[bb, i])
            np.testing.assert_allclose(b[bb, i][fin], a[bb, i][fin], atol=1e-4)
            compared += int((fin[1:] & other[i]).sum())
        reports, avail = exact_reports(obs.flat, obs.leader, rep.layout)
        msgs = reports.reshape(*reports.shape[:2], -1)
        np.testing.assert_array_equal(rep.features(env, obs, True, msgs, avail), b)
        none = rep.features(env, obs, True, msgs, np.zeros_like(avail))
        assert np.all(none[..., 1:][:, other] == -np.inf), "a value without a message"
        bits8 = quantise_values(torch.from_numpy(msgs.astype(np.float32)), 8).numpy()
        q = rep.features(env, obs, True, bits8, avail)
        np.testing.assert_array_equal(np.isfinite(q), np.isfinite(b))
    assert compared > 50, "no other group's member compared"


def test_dp_reports_sends_across_groups_and_beats_dp_local() -> None:
    reports = run_episodes(PAPER.env, PAPER.risk, make_policy("dp_reports", 0), 4, 1_000_000)
    local = run_episodes(PAPER.env, PAPER.risk, make_policy("dp_local", 0), 4, 1_000_000)
    assert np.all(reports["cost_inter"] > 0)
    assert reports["reward"].mean() > local["reward"].mean()


def test_report_values_need_the_report_message() -> None:
    with pytest.raises(ConfigError, match="train.value_source.*report_message"):
        load_config("configs/ci.toml", ["train.value_features=true", "train.value_source=reports"])
    with pytest.raises(ValueError, match="pass msgs and avail"):
        env = BatchEnv(CFG.env, CFG.risk, batch=1, auto_reset=False)
        obs = env.reset(np.arange(1))
        LocalValues(CFG.env, CFG.risk, reports=True).rows(obs.flat[0], np.arange(env.N),
                                                          obs.action_mask[0])  # fmt: skip


def test_receiver_keys_are_equal_exactly_where_the_rows_are() -> None:
    from sim.values.local_values import _key

    rows = np.array([[0, 3, 7], [0, 3, 7], [1, 0, 7], [0, 3, 8]])
    for cols in ([rows[:, 0], rows[:, 1], rows[:, 2]],
                 [rows[:, 0] * 2**40, rows[:, 1] * 2**40, rows[:, 2]]):  # fmt: skip
        k = _key(cols)  # the second overflows the mixed radix: ranks instead
        same = k[:, None] == k[None, :]
        np.testing.assert_array_equal(same, (rows[:, None] == rows[None, :]).all(-1))
