"""The UAV step's own shortcuts are the rules they stand for: the group messages unpacked and
dequantised together are each one's ``GroupMsg.values``, and the leader a UAV finds on plain
floats is ``RowCodec.leader_of``'s (Eq. 12)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agents.swarm_core import RowCodec
from agents.uav import Uav, dequantise_many, unpack_many
from bus import messages, quant
from configs.run import load_config
from sim.env import BatchEnv
from sim.obs import OwnField

CFG = load_config("configs/paper.toml")


@given(
    bits=st.integers(1, 32),
    n=st.integers(1, 40),
    k=st.integers(1, 10),
    seed=st.integers(0, 2**32 - 1),
)
def test_messages_unpacked_together_are_each_ones_values(bits: int, n: int, k: int, seed: int
                                                          ) -> None:  # fmt: skip
    rng = np.random.default_rng(seed)
    got = []
    for g in range(k):
        values = (rng.normal(size=n) * rng.choice([1e-3, 1.0, 1e3])).astype(np.float32)
        if g == 1:
            values[:] = values[0]  # every value the same: a zero span
        got.append(messages.GroupMsg.build(group=g, leader=g, episode=0, t=0, values=values,
                                           bits=bits))  # fmt: skip
    codes = unpack_many(got)
    for i, m in enumerate(got):
        assert codes[i].tobytes() == quant.unpack_codes(m.codes, n, bits).tobytes()
    lo, hi = np.array([m.lo for m in got]), np.array([m.hi for m in got])
    together = quant.dequantise(codes, lo, hi, bits)
    for i, m in enumerate(got):
        assert together[i].tobytes() == m.values().tobytes(), f"message {i} at {bits} bits"
    fast = dequantise_many(got)  # what Uav._receive writes
    for i, m in enumerate(got):
        assert fast[i].tobytes() == m.values().tobytes(), f"message {i} at {bits} bits"


class _Node:
    budget = object()  # what a UAV's constructor reads of its node


@given(data=st.data())
def test_the_leader_on_plain_floats_is_leader_of(data: st.DataObject) -> None:
    """Every subset of reports, lost processes, dead members and tied speeds."""
    cfg = dataclasses.replace(CFG, swarm=dataclasses.replace(CFG.swarm, learn=False))
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    rows = RowCodec(cfg.env)
    stripped = rows.strip(env.reset([data.draw(st.integers(0, 1000))]).flat[0])
    uav = data.draw(st.integers(0, cfg.env.n_uavs - 1))
    u = Uav(cfg, _Node(), uav, None)  # type: ignore[arg-type]  # the leader needs no policy
    speed, alive = (rows.layout.own_col(f) for f in (OwnField.SPEED, OwnField.ALIVE))
    got, lost = {}, set()
    for m in u.member_list:
        row = stripped[m].copy()
        row[speed] = data.draw(st.sampled_from([0.2, 0.6, 0.6, 1.0, np.float32(1 / 3)]))
        row[alive] = data.draw(st.sampled_from([0.0, 1.0]))
        if data.draw(st.booleans()):
            got[m] = row
        if data.draw(st.integers(0, 4)) == 0:
            lost.add(m)
    assert u.leader(got, lost) == rows.leader_of(u.group, got, lost)
