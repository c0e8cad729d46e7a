"""``train.value_features``: the actor reads the actions' values (``ValueSends.features``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from configs.errors import ConfigError
from configs.run import load_config, replace
from learner.export import export_actor
from learner.flat_values import value_inputs
from learner.hamrl import split_obs
from learner.hybrid_ppo import HybridPPO
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import NumpyPolicy
from sim.env import BatchEnv
from sim.evaluate import run_episodes
from sim.policies import make_policy, value_rule
from sim.values.value_sends import FEATURE_CLIP, MARGIN, encode_value

CFG = replace(
    load_config("configs/ci.toml"),
    train={"n_envs": 4, "value_features": True, "value_gain": 3.0, "ppo_minibatch": 16},
)


def _env_at(step: int, seed: int = 5) -> tuple[BatchEnv, object]:
    env = BatchEnv(CFG.env, CFG.risk, batch=3, auto_reset=False)
    obs = env.reset(np.arange(3) + seed)
    rule = make_policy("nntm", 0)
    for _ in range(step):
        obs, *_ = env.step(rule(env, obs))
    return env, obs


def test_features_are_the_rule_values() -> None:
    """Advantages over keeping: standby -gain and execute +gain (the better one 0), a send its
    net value; the rule is their argmax with the margin off the sends; within +-FEATURE_CLIP."""
    rule = make_policy("dp_sends_all", 0)
    sends = 0
    for step in (0, 3, 7):
        env, obs = _env_at(step)
        f = rule.features(env, obs)
        B, N = env.B, env.N
        assert f.shape == (B, N, N + 1) and f.dtype == np.float32
        assert np.all(np.abs(f) <= FEATURE_CLIP)
        score, gain, can = rule._choices(env, obs)
        i = np.arange(N)
        exe = can & np.isfinite(gain)
        g = np.clip(np.where(exe, gain, 0.0), -FEATURE_CLIP, FEATURE_CLIP)
        np.testing.assert_allclose(f[:, i, i + 1], np.where(exe, np.minimum(g, 0), -10), atol=1e-5)
        np.testing.assert_allclose(f[..., 0], np.minimum(-g, 0), atol=1e-5)
        keep = np.maximum(f[..., 0], f[:, i, i + 1])
        assert np.all(keep[exe] == 0) and np.all(f[..., 0][~exe] == 0)
        acts = rule(env, obs)
        # the rule is the argmax of the features with the margin taken off the sends
        adv = f.copy()
        adv[..., 1:] -= MARGIN
        adv[:, i, i + 1] += MARGIN
        adv = np.where(obs.action_mask, adv, -np.inf)
        ties = np.isclose(adv, adv.max(-1, keepdims=True), atol=1e-5)
        assert np.take_along_axis(ties, acts[..., None], -1).all()
        for b, a in zip(*np.nonzero((acts > 0) & (acts - 1 != i[None, :])), strict=True):
            j = acts[b, a] - 1
            others = np.delete(f[b, a, 1:], a)
            assert f[b, a, j + 1] == pytest.approx(others.max())
            assert f[b, a, j + 1] > MARGIN or f[b, a, j + 1] == FEATURE_CLIP
            sends += 1
    assert sends > 0, "the rule sent nothing on these states: the test checks nothing"


def test_log_values_keep_the_rule_and_part_the_large_sends() -> None:
    """``value_rule(log=True)`` with a wide clip: the features are ``sign log(1 +
    |v|)`` of the raw values clipped; the rule is still their argmax with the margin encoded the
    same way, and sends a clip ties are told apart (a clip at 1 here: the small CI shape has no
    send worth 10)."""
    raw_rule, log_rule = value_rule(), value_rule(100.0, log=True)
    tied = parted = 0
    for step in (0, 3, 7):
        env, obs = _env_at(step)
        raw = raw_rule.features(env, obs, raw=True)
        f = log_rule.features(env, obs)
        assert f.dtype == np.float32 and np.all(np.abs(f) <= np.log1p(100.0) + 1e-6)
        want = np.sign(np.clip(raw, -100, 100)) * np.log1p(np.abs(np.clip(raw, -100, 100)))
        np.testing.assert_allclose(f, want, atol=1e-5)
        i = np.arange(env.N)
        adv = f.astype(np.float64)
        adv[..., 1:] -= np.log1p(MARGIN)
        adv[:, i, i + 1] += np.log1p(MARGIN)
        adv = np.where(obs.action_mask, adv, -np.inf)
        acts = raw_rule(env, obs)
        ties = np.isclose(adv, adv.max(-1, keepdims=True), atol=1e-5)
        assert np.take_along_axis(ties, acts[..., None], -1).all()
        # where several sends pass a clip it ties them; the log with a wide clip keeps them apart
        big = (np.where(np.isfinite(raw[..., 1:]), raw[..., 1:], -np.inf) > 1.0).sum(-1)
        tied += int((big > 1).sum())
        best = f[..., 1:].max(-1, keepdims=True)
        parted += int(((big > 1) & ((f[..., 1:] == best).sum(-1) == 1)).sum())
    assert tied > 0, "no state with two sends above 1: the test checks nothing"
    assert parted == tied
    assert encode_value(-3.0, 10.0, False) == -3.0 and encode_value(30.0, 10.0, False) == 10.0
    assert encode_value(np.e - 1, 10.0, True) == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="train.value_clip"):
        load_config("configs/ci.toml", ["train.value_features=true", "train.value_clip=0"])


@pytest.mark.parametrize(
    ("clip", "source"),
    [(10.0, "rule"), (100.0, "rule"), (10.0, "local"), (10.0, "local_neutral"), (10.0, "reports")],
)
def test_value_features_reach_the_logits_and_numpy_matches_torch(
    tmp_path: Path, clip: float, source: str
) -> None:
    more = {"report_message": True} if source == "reports" else {}  # reports close messages
    cfg = replace(
        CFG, train={"value_clip": clip, "value_source": source, **more},
        budget={"d_msg": 17} if more else {},
    )  # fmt: skip
    algo = HybridPPO(cfg, "hamrl")
    assert torch.all(algo.actor.value_slope == 0), "the slopes start at 0 (from scratch)"
    algo.iterate()
    with torch.no_grad():
        algo.actor.value_slope.copy_(torch.tensor([0.0, 0.4, -0.3, 0.7]))
    env, obs = _env_at(4)
    parts = split_obs(algo.layout, torch.from_numpy(obs.flat))
    leader = torch.as_tensor(obs.leader, dtype=torch.long)
    channel = algo._channel(env)
    channel.begin_step(np.ones(env.B, bool), obs.leader >= 0)
    snap = {k: torch.as_tensor(v) for k, v in channel.snapshot().items()}
    mask = torch.as_tensor(obs.action_mask)
    with torch.no_grad():
        msgs, avail = algo.messages(algo.actor, parts, leader, snap)[:2]
    vfeat = algo.action_values(env, obs, msgs, avail)
    assert vfeat is not None
    with torch.no_grad():
        logits, _, _ = algo._logits(algo.actor, {**parts, "vfeat": vfeat}, leader, snap, mask)
        # one action's value moves that action's logit alone, by VALUE_GAIN x slope x change
        bumped = vfeat.clone()
        legal = np.argwhere(obs.action_mask[0, 0])[:, 0]
        a = int(legal[-1])
        bumped[0, 0, a] += 1.0
        moved, _, _ = algo._logits(algo.actor, {**parts, "vfeat": bumped}, leader, snap, mask)
    kind = int(algo.actor.action_types(parts)[0, 0, a])
    delta = (moved - logits)[0, 0]
    assert float(delta[a]) == pytest.approx(3.0 * [0.0, 0.4, -0.3, 0.7][kind], abs=1e-4)
    assert float(delta.abs().sum() - delta[a].abs()) < 1e-4
    with pytest.raises(ValueError, match="values"):
        algo._logits(algo.actor, parts, leader, snap, mask)
    # the numpy actor: the same actions as the torch one on whole episodes
    actor = NumpyActor.load(export_actor(algo, tmp_path / "actor.npz"))
    assert actor.value_features and actor.value_gain == 3.0
    assert not actor.value_log and actor.value_clip == cfg.train.value_clip
    assert actor.value_local == (source != "rule")
    assert actor.value_neutral == (source == "local_neutral")
    assert actor.value_reports == (source == "reports")
    assert float(vfeat.abs().max()) <= clip + 1e-5
    if source.startswith("local"):  # each agent's values from its own row (sim.values.local_values)
        other = vfeat.numpy()[..., 1:][:, env.group_of[:, None] != env.group_of]
        assert np.all(other == (0.0 if source == "local_neutral" else -clip))
    if source == "reports":  # another group's member valued on its leader's report
        other = vfeat.numpy()[..., 1:][:, env.group_of[:, None] != env.group_of]
        assert np.any(np.abs(other) < clip)
    rows = run_episodes(CFG.env, CFG.risk, NumpyPolicy(actor, CFG.budget), 2, 1_000_000)
    torch_rows = run_episodes(CFG.env, CFG.risk, algo.act, 2, 1_000_000)
    np.testing.assert_allclose(rows["reward"], torch_rows["reward"], rtol=1e-6)
    with pytest.raises(ValueError, match="values"):
        actor.logits(obs.flat, obs.action_mask, np.zeros((env.B, 1, env.M, actor.msg_dim)),
                     np.zeros((env.B, 1, env.M)))  # fmt: skip


def test_value_net_reads_execute_and_best_send() -> None:
    v = torch.full((1, 3, 4), -FEATURE_CLIP)
    v[0, :, 0] = 0
    v[0, 0, 1], v[0, 0, 3] = 2.0, 5.0  # agent 0: execute 2, best send 5
    v[0, 1, 1] = 9.0  # agent 1: a send to 0 worth 9; its execute (column 2) has no value
    out = value_inputs(torch.zeros(1, 3, 2), v)
    np.testing.assert_allclose(out[0, :, 2:].numpy() * FEATURE_CLIP,
                               [[2, 5], [-10, 9], [-10, -10]])  # fmt: skip
    wide = value_inputs(torch.zeros(1, 3, 2), v, bound=20.0)  # a wider clip: over its bound
    np.testing.assert_allclose(wide[0, 0, 2:].numpy() * 20.0, [2, 5])


def test_value_features_config_and_swarm_refusals(tmp_path: Path) -> None:
    for algo in ("maac", "mappo"):  # the flat learners read them too (learner.flat_values)
        cfg = load_config("configs/ci.toml", ["train.value_features=true", f"train.algo={algo}"])
        assert cfg.train.value_features
    with pytest.raises(ConfigError, match="train.value_features"):
        load_config("configs/ci.toml", ["train.value_features=true", "train.update=maddpg"])
    from agents.actor_adapter import ActorAdapter
    from agents.run_swarm import _check_swarm_actor

    path = export_actor(HybridPPO(CFG, "hamrl"), tmp_path / "actor.npz")
    with pytest.raises(ConfigError, match="swarm's UAV processes do not compute"):
        _check_swarm_actor(str(tmp_path), path)
    with pytest.raises(ConfigError, match="UAV process does not compute"):
        ActorAdapter(CFG, str(path))
    # the local values a UAV process computes from its row: accepted, and a rule actor's
    # weights sent to it later are rejected (counted by the UAV), the old kept
    local = replace(CFG, train={"value_source": "local"})
    here = export_actor(HybridPPO(local, "hamrl"), tmp_path / "local.npz")
    _check_swarm_actor(str(tmp_path), here)
    adapter = ActorAdapter(local, str(here))
    assert adapter.values is not None
    with pytest.raises(ValueError, match="rule's values"):
        adapter.load(dict(np.load(path)), 1)
    assert adapter.actor.value_local and adapter.version == 0
    # with the learner on, the actor must fit the network the launch config builds
    from agents.run_swarm import check_learner_start

    check_learner_start(local, str(here))
    with pytest.raises(ConfigError, match="does not fit the learner .*an extra value_slope"):
        check_learner_start(load_config("configs/ci.toml"), str(here))
    with pytest.raises(ConfigError, match="embed.bias"):
        check_learner_start(replace(local, train={"hidden": 16}), str(here))
    # messages of another width than the run's budget.d_msg: one line, before any process
    with pytest.raises(ConfigError, match=r"messages of 8 values; this run's budget.d_msg is 17"):
        ActorAdapter(replace(local, budget={"d_msg": 17}), str(here))


def test_eval_of_a_run_folder_reads_its_selected_actor(tmp_path: Path) -> None:
    """``hamrl eval --checkpoint RUN`` loads the run's ``best_actor.npz`` (validation-selected),
    a named ``.npz`` that file, a model folder its ``actor.npz``."""
    from learner.runtime.policy import load_shipped

    algo = HybridPPO(CFG, "hamrl")
    (tmp_path / "config.toml").write_text(
        Path("models/paper-hamrl-values/config.toml").read_text(encoding="utf-8"), encoding="utf-8"
    )
    export_actor(algo, tmp_path / "actor.npz")
    assert load_shipped(tmp_path).actor.value_gain == 3.0
    with torch.no_grad():
        algo.actor.value_slope.fill_(0.5)
    export_actor(algo, tmp_path / "best_actor.npz")
    best = load_shipped(tmp_path).actor.p["value_slope"]
    np.testing.assert_allclose(best, 0.5)
    last = load_shipped(tmp_path / "actor.npz").actor.p["value_slope"]
    np.testing.assert_allclose(last, 0.0)


@pytest.mark.parametrize("folder", ["models/paper-hamrl-values"])
def test_shipped_report_values_actor_runs_in_a_uav_and_beats_dp_local(folder: str) -> None:
    """The shipped report-values HAMRL: the UAV policy takes it under its config (messages
    of 23 values) and refuses it under 8; on 2 paper episodes it beats NNTM and ``horizon_dp``
    on each, and ``dp_local`` (the same values without other groups' members) on their mean."""
    from agents.actor_adapter import ActorAdapter
    from learner.runtime.policy import load_shipped

    shipped = load_shipped(folder)
    assert shipped.actor.value_reports and shipped.actor.reports and shipped.actor.value_local
    cfg = load_config(f"{folder}/config.toml")
    adapter = ActorAdapter(cfg, f"{folder}/actor.npz")
    assert adapter.values is not None and adapter.values.reports
    with pytest.raises(ConfigError, match="budget.d_msg=23"):
        ActorAdapter(replace(cfg, budget={"d_msg": 8}), f"{folder}/actor.npz")
    mine = run_episodes(cfg.env, cfg.risk, NumpyPolicy(shipped.actor, cfg.budget), 2, 2_000_000)
    for name in ("nntm", "horizon_dp"):
        ref = run_episodes(cfg.env, cfg.risk, make_policy(name, 0), 2, 2_000_000)
        assert np.all(mine["reward"].to_numpy() > ref["reward"].to_numpy()), name
    local = run_episodes(cfg.env, cfg.risk, make_policy("dp_local", 0), 2, 2_000_000)
    assert mine["reward"].mean() > local["reward"].mean()  # 88 of 128 won: not every one
    assert np.all(mine["cost_inter"].to_numpy() > 0), "no send to another group"
