"""Per-step message budget of the trainer: buckets, skip vs degrade, stale messages from replay."""

from __future__ import annotations

import numpy as np
import torch

from bus.quant import payload_bytes
from configs.bus import BudgetConfig
from configs.run import load_config, replace
from learner.hamrl import HybridAC, split_obs
from learner.runtime.message_budget import MSG_OVERHEAD_BYTES, MessageChannel


def _bytes(d: int, bits: int) -> int:
    return int(payload_bytes(d, bits)) + MSG_OVERHEAD_BYTES


def test_skip_policy_hand_computed() -> None:
    # 8 values at 8 bits = 8 + O bytes (O: the wire overhead of a GroupMsg); the budget refills
    # half a message per step and holds one and a half: step_s * rate = m / 2, depth = 1.5 m
    m = _bytes(8, 8)
    assert m == 8 + MSG_OVERHEAD_BYTES and m % 2 == 0
    c = BudgetConfig(inter_bytes_per_s=float(m), burst_s=1.5, step_s=0.5, d_msg=8, bits=8)
    ch = MessageChannel(c, batch=1, n_groups=1, msg_dim=8)
    sent = []
    for t in range(6):
        ch.begin_step(np.array([t == 0]), np.ones((1, 1), bool))
        sent.append(bool(ch.delivered[0, 0]))
        ch.receive(np.full((1, 1, 8), float(t), np.float32))
    # tokens: 1.5m -> send(.5m) -> +.5m=m send(0) -> .5m skip -> m send(0) -> .5m skip -> m send
    assert sent == [True, True, False, True, False, True]
    assert ch.age[0, 0] == 0 and ch.held[0, 0, 0] == 5.0


def test_degrade_policy_sends_fewer_bits() -> None:
    # a bucket of O + 3 bytes: 8 bits need O + 8, the most that fits is 3 bits (3 bytes of codes)
    c = BudgetConfig(
        inter_bytes_per_s=float(MSG_OVERHEAD_BYTES + 3),
        burst_s=1.0,
        step_s=0.1,
        d_msg=8,
        bits=8,
        policy="degrade",
        min_bits=2,
    )
    ch = MessageChannel(c, batch=1, n_groups=1, msg_dim=8)
    ch.begin_step(np.ones(1, bool), np.ones((1, 1), bool))
    assert ch.delivered[0, 0] and ch.bits[0, 0] == 3
    skip = MessageChannel(replace_policy(c, "skip"), batch=1, n_groups=1, msg_dim=8)
    skip.begin_step(np.ones(1, bool), np.ones((1, 1), bool))
    assert not skip.delivered[0, 0]


def replace_policy(c: BudgetConfig, policy: str) -> BudgetConfig:
    import dataclasses

    return dataclasses.replace(c, policy=policy)


def test_no_leader_no_message_and_unlimited_always() -> None:
    ch = MessageChannel(BudgetConfig(), batch=2, n_groups=3, msg_dim=4)
    has = np.array([[True, False, True], [True, True, True]])
    ch.begin_step(np.ones(2, bool), has)
    np.testing.assert_array_equal(ch.delivered, has)


def test_replay_rebuilds_the_messages_agents_saw_under_a_budget() -> None:
    """Under a tight budget, messages rebuilt from the buffer (fresh where delivered, held where
    skipped) give the very actions the agents chose while collecting (same Gumbel noise)."""
    cfg = replace(
        load_config("configs/ci.toml"),
        budget={"inter_bytes_per_s": 1000.0, "burst_s": 0.2, "bits": 4},
        train={"n_envs": 2, "warmup_steps": 10_000},
    )
    fresh = HybridAC(cfg, "hamrl")
    noise_gen = torch.Generator()
    noise_gen.set_state(fresh.generator.get_state())
    fresh.iterate()  # warm-up only: collection, no update
    B, N, T = 2, cfg.env.n_uavs, cfg.env.horizon
    n = fresh.buffer.size
    assert n == B * T, "episodes ended early; pick a config where all run the full horizon"
    data = {k: torch.from_numpy(v[:n]) for k, v in fresh.buffer.data.items()}
    delivered = data["msg_delivered"].numpy()
    assert 0 < delivered.mean() < 1, "the budget should skip some messages and deliver others"
    assert (data["msg_age"].numpy()[~delivered] >= 0).all()
    parts = split_obs(fresh.layout, data["obs"])
    snap = {k: data[f"msg_{k}"] for k in ("held", "avail", "age", "delivered", "bits")}
    with torch.no_grad():
        msgs, avail, ages, _, _ = fresh.messages(fresh.actor, parts, data["leader"].long(), snap)
        logits, _ = fresh.actor(parts, msgs, avail, ages, data["mask"])
    u = torch.stack(
        [torch.rand((B, N, N + 1), generator=noise_gen).clamp_(1e-20, 1.0 - 1e-7) for _ in range(T)]
    ).reshape(n, N, N + 1)
    actions = (logits - torch.log(-torch.log(u))).argmax(-1)
    np.testing.assert_array_equal(actions.numpy(), data["action"].numpy())
    # the next step's held messages are what the receivers hold at that step
    np.testing.assert_array_equal(data["next_msg_held"][:-B].numpy(), data["msg_held"][B:].numpy())
