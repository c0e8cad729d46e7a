"""The swarm's row arithmetic: a UAV's row from its mates' reports is the simulator's row."""

from __future__ import annotations

import numpy as np

from agents.swarm_core import RowCodec
from configs.env import EnvConfig, RiskConfig
from sim.env import BatchEnv
from sim.policies import make_policy

ENV = EnvConfig(n_uavs=12, n_groups=3, n_tasks=96, horizon=12, group_sizes=(5, 4, 3))


def test_assembled_rows_are_the_simulators_and_a_missing_mate_is_padding() -> None:
    codec = RowCodec(ENV)
    env = BatchEnv(ENV, RiskConfig(), batch=1)
    obs = env.reset([3])
    policy = make_policy("nntm", 0)
    rng = np.random.default_rng(0)
    checked_missing = 0
    for _ in range(ENV.horizon):
        flat = obs.flat[0]
        stripped = codec.strip(flat)
        for uav in range(ENV.n_uavs):
            mates = [int(m) for m in codec.mate_ids[uav] if m >= 0]
            every = {m: stripped[m] for m in mates}
            np.testing.assert_array_equal(codec.assemble(uav, stripped[uav], every), flat[uav])
            gone = int(rng.choice([m for m in mates if m != uav]))
            some = {m: row for m, row in every.items() if m != gone}
            row = codec.assemble(uav, stripped[uav], some)
            slot = list(codec.mate_ids[uav]).index(gone)
            assert (row[codec.slot_cols[slot]] == 0).all() and row[codec.mask_cols[slot]] == 0
            keep = np.ones(row.size, bool)
            keep[codec.slot_cols[slot]] = keep[codec.mask_cols[slot]] = False
            np.testing.assert_array_equal(row[keep], flat[uav][keep])
            checked_missing += 1
        obs, *_ = env.step(policy(env, obs))
    assert checked_missing == ENV.horizon * ENV.n_uavs
