"""HAMRL networks: shapes, masks, the quantiser mirror of bus.quant, gradients through messages."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bus.quant import roundtrip
from configs.errors import ConfigError
from configs.run import load_config, replace
from learner.hamrl import VARIANTS, HybridAC, gather_leaders, gumbel_st, split_obs
from learner.networks import REPORT_FIELDS
from learner.quant_ste import quantise_ste, quantise_values
from sim.obs import ObsLayout

CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 3, "warmup_steps": 0})


@pytest.mark.parametrize("bits", [1, 2, 3, 5, 8, 12, 16, 31, 32])
def test_torch_quantiser_equals_bus_quant(bits: int) -> None:
    rng = np.random.default_rng(bits)
    x = (rng.normal(size=(64, 8)) * rng.uniform(0.01, 100, size=(64, 1))).astype(np.float32)
    x[0] = 3.25  # a constant message is sent exactly
    x[1, :4] = x[1, 4:]  # ties and repeated values
    got = quantise_values(torch.from_numpy(x), bits).numpy()
    np.testing.assert_array_equal(got, roundtrip(x, bits))


def test_quantiser_per_message_bits_and_straight_through() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 6)).astype(np.float32)
    bits = np.array([1, 2, 4, 8, 32])
    got = quantise_values(torch.from_numpy(x), torch.from_numpy(bits)).numpy()
    np.testing.assert_array_equal(got, roundtrip(x, bits))
    xt = torch.from_numpy(x).requires_grad_(True)
    weights = torch.arange(30.0).reshape(5, 6)
    (quantise_ste(xt, 2) * weights).sum().backward()
    assert xt.grad is not None
    np.testing.assert_array_equal(xt.grad.numpy(), weights.numpy())  # identity gradient
    assert not torch.equal(quantise_ste(xt, 2), xt)  # and the forward really quantises


def _batch(algo: HybridAC, seed: int = 5, steps: int = 3):
    env = algo.env
    obs = env.reset(seed)
    for _ in range(steps):
        obs, *_ = env.step(algo.act(env, obs, deterministic=False))
    return env, obs


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_shapes_and_illegal_actions_never_chosen(variant: str) -> None:
    algo = HybridAC(CFG, variant)
    env, obs = _batch(algo)
    B, N, M = env.B, env.N, env.M
    flat = torch.from_numpy(obs.flat)
    parts = split_obs(algo.layout, flat)
    raw, sent = algo.actor.message(gather_leaders(parts, torch.as_tensor(obs.leader)), 4)
    assert raw.shape == sent.shape == (B, M, algo.spec.msg_dim)
    # a random mask far sparser than the simulator's, standby always legal
    rng = np.random.default_rng(1)
    mask = rng.random((B, N, N + 1)) < 0.2
    mask[..., 0] = True
    logits, ctx = algo.actor(
        parts, sent, torch.ones(B, M, dtype=torch.bool), torch.zeros(B, M), torch.from_numpy(mask)
    )
    assert logits.shape == (B, N, N + 1) and ctx.shape == (B, N, algo.spec.hidden)
    greedy = logits.argmax(-1).numpy()
    assert np.take_along_axis(mask, greedy[..., None], -1).all(), "argmax chose an illegal action"
    gen = torch.Generator().manual_seed(0)
    for _ in range(200):
        sample = gumbel_st(logits, gen).argmax(-1).numpy()
        assert np.take_along_axis(mask, sample[..., None], -1).all(), "sample chose an illegal one"
    # and in the simulator, training and evaluation, never an illegal action counted
    for deterministic in (False, True):
        obs = env.reset(7)
        illegal = 0
        while not env.state.done.all():
            obs, _, _, info = env.step(algo.act(env, obs, deterministic=deterministic))
            illegal += int(info["illegal"].sum())
        assert illegal == 0


@pytest.mark.parametrize("variant", ["hamrl", "hamrl_noleader", "hama"])
def test_gradient_reaches_leader_encoder_through_message(variant: str) -> None:
    """Loss on agents of group 1 only: its gradient reaches group 0's leader observation and the
    shared encoder only through the (quantised, straight-through) message of group 0."""
    algo = HybridAC(CFG, variant)
    env, obs = _batch(algo)
    B, M = env.B, env.M
    parts = split_obs(algo.layout, torch.from_numpy(obs.flat))
    leader_parts = {
        k: v.clone().requires_grad_(True)
        for k, v in gather_leaders(parts, torch.as_tensor(obs.leader)).items()
    }
    _, sent = algo.actor.message(leader_parts, 2)
    others = torch.from_numpy(env.group_of == 1)
    detached_parts = {k: v.detach() for k, v in parts.items()}
    logits, _ = algo.actor(
        detached_parts,
        sent,
        torch.ones(B, M, dtype=torch.bool),
        torch.zeros(B, M),
        torch.from_numpy(obs.action_mask),
    )
    legal = torch.from_numpy(obs.action_mask)
    loss = torch.where(legal, logits, 0.0)[:, others].pow(2).sum()
    loss.backward()
    g_mates = leader_parts["mates"].grad  # the members' rows the leader attends over
    assert g_mates is not None
    assert g_mates[:, 0].abs().sum() > 0, "no gradient reached group 0's leader observation"
    if algo.spec.leader_attention:  # the leader's own embedding is the attention query
        g_own = leader_parts["own"].grad
        assert g_own is not None and g_own[:, 0].abs().sum() > 0
    assert algo.actor.embed.weight.grad is not None
    assert algo.actor.embed.weight.grad.abs().sum() > 0
    if algo.spec.quantise:  # without straight-through, rounding would give zero gradient
        assert algo.actor.proj.weight.grad is not None
        assert algo.actor.proj.weight.grad.abs().sum() > 0


def test_no_message_ablation_ignores_other_groups_messages() -> None:
    algo = HybridAC(CFG, "hamrl_nomsg")
    env, obs = _batch(algo)
    B, M = env.B, env.M
    parts = split_obs(algo.layout, torch.from_numpy(obs.flat))
    mask = torch.from_numpy(obs.action_mask)
    a, _ = algo.actor(
        parts,
        torch.zeros(B, M, algo.spec.msg_dim),
        torch.zeros(B, M, dtype=bool),
        torch.zeros(B, M),
        mask,
    )
    b, _ = algo.actor(
        parts,
        torch.randn(B, M, algo.spec.msg_dim),
        torch.zeros(B, M, dtype=bool),
        torch.zeros(B, M),
        mask,
    )
    torch.testing.assert_close(a, b)  # unavailable messages are masked out entirely
    assert algo.budget.no_messages


def _report_algo(learned: int = 2) -> HybridAC:
    reports = len(REPORT_FIELDS) * ObsLayout.from_config(CFG.env).max_group
    cfg = replace(CFG, train={"report_message": True}, budget={"d_msg": reports + learned})
    return HybridAC(cfg, "hamrl")


def test_report_message_ends_with_the_members_reports() -> None:
    """The leader's raw message closes with its mate rows' speed, load and queue length, slot
    by slot; sent at 32 bits a receiver reads them exactly."""
    algo = _report_algo()
    env, obs = _batch(algo)
    parts = split_obs(algo.layout, torch.from_numpy(obs.flat))
    leaders = gather_leaders(parts, torch.as_tensor(obs.leader))
    with torch.no_grad():
        raw, sent = algo.actor.message(leaders, 32)
    want = leaders["mates"][..., list(REPORT_FIELDS)].flatten(-2)
    d0 = algo.spec.learned_dim
    assert d0 == 2 and raw.shape[-1] == d0 + want.shape[-1]
    torch.testing.assert_close(raw[..., d0:], want, rtol=0, atol=0)
    torch.testing.assert_close(sent, raw, rtol=0, atol=0)
    assert want.abs().sum() > 0  # the rows are real, not zeros


def test_another_groups_member_is_scored_from_its_own_report() -> None:
    """Changing one member's report in its group's message moves the logit of migrating to that
    member, for agents of other groups, and no other logit (the message's way into the
    inter-group context is cut here, so that the report score is its only way in)."""
    algo = _report_algo()
    with torch.no_grad():
        algo.actor.tok_enc.weight[:, : algo.spec.msg_dim] = 0.0
    env, obs = _batch(algo)
    B, M, G = env.B, env.M, algo.spec.max_group
    parts = split_obs(algo.layout, torch.from_numpy(obs.flat))
    mask = torch.ones_like(torch.from_numpy(obs.action_mask))
    avail, ages = torch.ones(B, M, dtype=torch.bool), torch.zeros(B, M)
    with torch.no_grad():
        _, sent = algo.actor.message(gather_leaders(parts, torch.as_tensor(obs.leader)), 32)
        base, _ = algo.actor(parts, sent, avail, ages, mask)
        slot = 1  # group 0, slot 1: its queue length doubled plus one
        moved = sent.clone()
        col = algo.spec.learned_dim + slot * len(REPORT_FIELDS) + REPORT_FIELDS.index(2)
        moved[:, 0, col] = moved[:, 0, col] * 2 + 0.5
        after, _ = algo.actor(parts, moved, avail, ages, mask)
    target = int(np.flatnonzero(algo.spec.slot_of_uav() == 0 * G + slot)[0]) + 1  # action index
    outside = torch.from_numpy(env.group_of != 0)
    diff = (after - base)[:, outside]
    assert diff[..., target].abs().min() > 0, "the member's own report did not reach its logit"
    others = [a for a in range(env.N + 1) if a != target]
    assert diff[..., others].abs().max() == 0


def test_report_message_needs_room_for_the_reports() -> None:
    need = len(REPORT_FIELDS) * ObsLayout.from_config(CFG.env).max_group
    cfg = replace(CFG, train={"report_message": True}, budget={"d_msg": need - 1})
    with pytest.raises(
        ConfigError, match=rf"needs budget.d_msg >= 3 x .* = {need}; got .* {need - 1}$"
    ):
        HybridAC(cfg, "hamrl")
