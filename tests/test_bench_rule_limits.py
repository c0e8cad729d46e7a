"""bench/rule_limits.py: the paired sends are a matching, the foresight reads the true risk."""

from __future__ import annotations

import numpy as np
from bench_loader import load_bench

from configs.run import load_config
from sim.env import BatchEnv
from sim.policies import value_rule

rule_limits = load_bench("rule_limits")


def test_paired_sends_give_each_receiver_one_task_and_keep_the_rest() -> None:
    cfg = load_config("configs/ci.toml")
    env = BatchEnv(cfg.env, cfg.risk, batch=4, auto_reset=False)
    obs = env.reset(np.arange(4) + 3)
    rule, paired = value_rule(), rule_limits.PairedSends(value_rule())
    N, sends, kept = env.N, 0, 0
    for _ in range(15):
        want, got = rule(env, obs), paired(env, obs)
        i = np.arange(N)
        sent = (got > 0) & (got - 1 != i[None, :])
        for b in range(env.B):
            to = got[b][sent[b]] - 1
            assert len(set(to)) == len(to), "two tasks sent to one receiver in a step"
            assert not (set(to) & set(np.nonzero(sent[b])[0])), "a receiver also sent"
        # agents that neither send nor are sent to keep the rule's own action or its DP one
        plain = ~((want > 0) & (want - 1 != i[None, :])) & ~sent
        kept += int((got[plain] == want[plain]).sum())
        sends += int(sent.sum())
        obs, *_ = env.step(got)
    assert sends > 0 and kept > 0, "nothing sent or kept: the test checks nothing"


def test_foresight_reads_the_true_coming_risk() -> None:
    cfg = load_config("configs/ci.toml")
    env = BatchEnv(cfg.env, cfg.risk, batch=2, auto_reset=False)
    env.reset(np.arange(2) + 7)
    plain, seer = value_rule(), rule_limits.with_foresight(value_rule())
    guess, true = plain.forecast.window(env), seer.forecast.window(env)
    np.testing.assert_array_equal(true, env.state.risk)
    future = slice(env.L, None)
    assert not np.allclose(guess[..., future], true[..., future])
