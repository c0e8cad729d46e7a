"""Training from recordings: the dataset of episodes, ``hamrl replay train`` end to end, and the
behaviour's probabilities that a recording carries."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest

from agents.behaviour import EpsilonGreedy, behaviour_logp
from agents.cli import main as hamrl
from bus import messages
from configs.errors import ConfigError
from configs.run import RunConfig, load_config
from learner.offline import fit, message_state, offline_config
from learner.offline_eval import EpsilonPolicy, normalised_score
from replay.episodes import Dataset
from replay.reader import McapLog
from replay.sim_log import write_sim_log
from replay.sink import McapSink

CI = Path(__file__).resolve().parent.parent / "configs" / "ci.toml"
FAST = [
    "offline.epochs=6", "offline.select_every=3", "offline.select_episodes=2",
    "offline.test_episodes=3", "offline.critic_epochs=3",
]  # fmt: skip


@pytest.fixture(scope="module")
def cfg() -> RunConfig:
    return load_config(CI, ["bus.run=offline-ci"])


@pytest.fixture(scope="module")
def nntm_log(tmp_path_factory: pytest.TempPathFactory, cfg: RunConfig) -> Path:
    path = tmp_path_factory.mktemp("off") / "nntm.mcap"
    write_sim_log(path, cfg, episodes=6, seed=3, policy="nntm")
    return path


def test_the_dataset_reads_episodes_and_counts_every_step(nntm_log: Path, cfg: RunConfig) -> None:
    data = Dataset.load([nntm_log])
    c = data.counts
    assert len(data) == 6 and c.read == c.used == 6 * cfg.env.horizon and c.unaccounted == 0
    e = data.episodes[0]
    assert e.terminated and not e.truncated and e.t0 == 0 and len(e) == cfg.env.horizon
    assert e.per_agent and e.behaviour_known and data.behaviour[0]["policy"] == "nntm"
    # each agent's own parts sum to the team reward, the hand-off credit to zero
    np.testing.assert_allclose(e.rewards.sum(1), e.reward, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(e.handoff.sum(1), 0.0, atol=1e-4)
    assert data.config is not None and offline_config(data).env == cfg.env


def test_a_damaged_record_and_a_duplicate_are_counted_not_lost(
    nntm_log: Path, cfg: RunConfig, tmp_path: Path
) -> None:
    """One step record that is not msgpack and one sent twice: both in ``dropped``."""
    out = tmp_path / "bad.mcap"
    sink = McapSink(out, cfg.record, {})
    records = list(McapLog(nntm_log).messages())
    for i, m in enumerate(records):
        sink.write(m.topic, m.log_time, m.publish_time, i, m.data)
        if i == 3:
            sink.write(m.topic, m.log_time, m.publish_time, i, m.data)  # a duplicate
        if i == 5:
            sink.write(m.topic, m.log_time, m.publish_time, i, b"\xc1 not msgpack")
    sink.close({})
    data = Dataset.load([out])
    assert data.counts.dropped == {"duplicate": 1, "undecodable": 1}
    assert data.counts.unaccounted == 0 and data.counts.used == len(records)


def test_a_schema_1_log_reads_and_awbc_refuses_it(cfg: RunConfig, tmp_path: Path) -> None:
    """A recording of schema 1 (no probabilities, no per-agent rewards) still loads; BC can use
    it, advantage-weighted cloning says in one line what it lacks."""
    new = tmp_path / "new.mcap"
    write_sim_log(new, cfg, episodes=2, seed=1, policy="nntm")
    old = tmp_path / "old.mcap"
    sink = McapSink(old, cfg.record, {})
    for i, m in enumerate(McapLog(new).messages()):
        plain = msgpack.unpackb(m.data, raw=False)
        plain["v"] = 1
        for name in messages.ADDED_IN_2["step"]:
            del plain[name]
        sink.write(m.topic, m.log_time, m.publish_time, i, msgpack.packb(plain))
    sink.close({})
    data = Dataset.load([old])
    assert data.counts.used == 2 * cfg.env.horizon
    assert not data.episodes[0].per_agent and not data.episodes[0].behaviour_known
    with pytest.raises(ConfigError, match="per-agent rewards"):
        fit(data, load_config(CI, ["offline.method=awbc", *FAST]))


def test_replay_train_writes_a_model_folder_that_eval_and_launch_take(
    nntm_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "D"
    args = ["replay", "train", str(nntm_log), "--algo", "hamrl", "--method", "awbc",
            "--out", str(out), "--json", "--no-progress"]  # fmt: skip
    for item in FAST:
        args += ["--set", item]
    assert hamrl(args) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {p.name for p in out.iterdir()} == {"actor.npz", "config.toml", "train.json"}
    saved = json.loads((out / "train.json").read_text())
    assert saved["method"] == "awbc" and saved["logs"][0]["sha256"] and saved["wall_s"] > 0
    assert saved["steps"]["unaccounted"] == 0 and saved["updates"] > 0
    ev = record["evaluation"]
    assert set(ev["table"]) == {"learnt", "nntm", "random"}  # the behaviour is NNTM itself
    table = ev["table"]
    want = normalised_score(
        table["learnt"]["reward"], table["nntm"]["reward"], table["random"]["reward"]
    )
    assert ev["score"] == pytest.approx(want)
    # hamrl eval of the folder reprints the learnt row on the same seeds
    assert hamrl(["eval", "--checkpoint", str(out), "--episodes", "3", "--seed", "2000000",
                  "--json", "--no-progress", "--out", str(tmp_path / "e")]) == 0  # fmt: skip
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["reward"] == pytest.approx(table["learnt"]["reward"])


def test_cloning_learns_the_rule(nntm_log: Path) -> None:
    """BC on NNTM's steps: the cloned actor takes NNTM's action on most recorded decisions,
    where the untrained one does not."""
    import torch

    from learner.hamrl import split_obs
    from learner.offline import build_steps, clone
    from learner.train import make_algorithm

    data = Dataset.load([nntm_log])
    run = load_config(CI, ["offline.method=bc", "offline.epochs=40", "offline.select_every=40"])
    algo = make_algorithm(run)
    steps = build_steps(algo, data.episodes, run)
    assert int(steps.choice.sum()) > 50, "too few decisions: the test checks nothing"

    def agreement() -> float:
        with torch.no_grad():
            logits, _, _ = algo._logits(algo.actor, split_obs(algo.layout, steps.obs),
                                        steps.leader, steps.snap, steps.mask)  # fmt: skip
        hit = (logits.argmax(-1) == steps.action)[steps.choice]
        return float(hit.float().mean())

    before = agreement()
    result = clone(algo, steps, run, select=lambda: 0.0)
    assert result["updates"] == 40 * math.ceil(len(steps) / run.offline.batch_steps)
    after = agreement()
    assert after > 0.8 and after > before + 0.2, (before, after)


def test_message_state_reads_fresh_and_stale_messages() -> None:
    """Fresh (age 0): recomputed by the learner; stale (age a): held, read at age a."""
    msg = np.arange(6, dtype=np.float32).reshape(1, 3, 2)
    age = np.array([[0, 2, -1]])
    s = message_state(msg, age, d=2, bits=8)
    assert s["delivered"].tolist() == [[True, False, False]]
    assert s["avail"].tolist() == [[True, True, False]]
    assert s["age"].tolist() == [[0.0, 1.0, 0.0]]  # the learner's step adds 1 to the held ones
    np.testing.assert_array_equal(s["held"], msg)


def test_epsilon_exploration_probabilities_sum_to_one() -> None:
    mask = np.array([True, False, True, True, False, True])
    for eps in (0.0, 0.2, 1.0):
        total = sum(math.exp(behaviour_logp(a, 2, 4, eps)) for a in np.flatnonzero(mask))
        assert total == pytest.approx(1.0)
    explorer = EpsilonGreedy(0.5, 7)
    picks = [explorer.choose(2, mask) for _ in range(400)]
    assert all(mask[c.action] for c in picks)
    drawn = [c for c in picks if c.explore]
    assert 150 < len(drawn) < 250
    kept = [c for c in picks if c.action == 2]
    assert all(c.logp == pytest.approx(math.log(0.5 + 0.5 / 4)) for c in kept)
    with pytest.raises(ValueError, match="epsilon"):
        EpsilonGreedy(1.5, 0)
    with pytest.raises(ConfigError, match="swarm.epsilon"):
        load_config(CI, ["swarm.epsilon=-0.1"])


def test_epsilon_policy_explores_legal_actions_only(cfg: RunConfig) -> None:
    from sim.env import BatchEnv
    from sim.policies import make_policy

    env = BatchEnv(cfg.env, cfg.risk, batch=4, auto_reset=False)
    obs = env.reset(np.arange(4))
    policy = EpsilonPolicy(make_policy("nntm"), 1.0, 0)
    for _ in range(5):
        actions = policy(env, obs)
        assert np.take_along_axis(obs.action_mask, actions[..., None], -1).all()
        obs, *_ = env.step(actions)


def test_a_sampling_behaviour_is_evaluated_sampled() -> None:
    """A recording whose UAVs sampled the actor's softmax (``behaviour = sample``) is scored by
    drawing from the same softmax, legal actions only, not by the actor's decoding."""
    from learner.offline_eval import behaviour_policy
    from sim.env import BatchEnv

    cfg = load_config("models/demo-hamrl/config.toml")
    meta = {"policy": "actor", "weights": "models/demo-hamrl/actor.npz", "behaviour": "sample"}
    label, policy, why = behaviour_policy(meta, cfg, 0)
    assert (label, why) == ("demo-hamrl sampled", "") and policy is not None
    decoded_label, decoded, _ = behaviour_policy({**meta, "behaviour": "decode"}, cfg, 0)
    assert decoded_label == "demo-hamrl" and decoded is not None
    env = BatchEnv(cfg.env, cfg.risk, batch=4, auto_reset=False)
    obs = env.reset(np.arange(4))
    differ = 0
    for _ in range(8):
        drawn, greedy = policy(env, obs), decoded(env, obs)
        assert np.take_along_axis(obs.action_mask, drawn[..., None], -1).all()
        differ += int((drawn != greedy).sum())
        obs, *_ = env.step(drawn)
    assert differ > 0  # a draw, not the decoding


def test_the_swarm_records_what_learning_needs(tmp_path: Path) -> None:
    """A real swarm (one episode, NNTM, epsilon 0.5): each step carries the acts' probabilities
    and versions and the per-agent rewards, and the recording names its behaviour."""
    from agents.run_swarm import run_swarm

    cfg = load_config(CI, ["swarm.epsilon=0.5", "swarm.learn=false", "bus.run=eps-ci"])
    run_swarm(cfg, tmp_path / "run", policy="nntm")
    log = McapLog(tmp_path / "run" / "traffic.mcap")
    assert log.metadata_dict("hamrl.behaviour") == {"policy": "nntm", "epsilon": "0.5"}
    data = Dataset.load([tmp_path / "run" / "traffic.mcap"])
    e = data.episodes[0]
    assert e.per_agent and e.terminated and (e.version == 0).all()  # every act arrived in time
    assert 0 < e.explore.sum() < e.explore.size
    legal = e.mask.sum(-1)
    kept = ~e.explore & (legal > 1)  # not drawn: NNTM's action, at probability 1 - eps + eps/n
    np.testing.assert_allclose(e.logp[kept], np.log(0.5 + 0.5 / legal[kept]), rtol=1e-5)
    assert dataclasses.asdict(data.counts)["dropped"] == {}
