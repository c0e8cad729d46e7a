"""bench/rule_search.py: its family holds the ``dp_sends_all`` rule, whose argmax it is."""

from __future__ import annotations

import numpy as np
from bench_loader import load_bench

from configs.run import load_config
from sim.env import BatchEnv
from sim.policies import make_policy

rule_search = load_bench("rule_search")


def test_the_rules_weights_give_the_rules_actions() -> None:
    cfg = load_config("configs/ci.toml")
    env = BatchEnv(cfg.env, cfg.risk, batch=3, auto_reset=False)
    obs = env.reset(np.arange(3) + 11)
    rule, weighted = make_policy("dp_sends_all", 0), rule_search.WeightedRule(rule_search.RULE)
    other = rule_search.WeightedRule(rule_search.RULE + np.array([0, 0, 0, 0, -50.0, -50.0]))
    sends = differ = 0
    for _ in range(12):
        want = rule(env, obs)
        np.testing.assert_array_equal(weighted(env, obs), want)
        is_send = (want > 0) & (want - 1 != np.arange(env.N))
        sends += int(is_send.sum())
        differ += int((other(env, obs) != want).sum())  # no sends at a bias of -50
        obs, *_ = env.step(want)
    assert sends > 0 and differ >= sends, "the rule sent nothing: the test checks nothing"
