"""The online learner on a real swarm (Zenoh on loopback, real processes): every step record the
world publishes is received and used or counted, in the traffic mode (seeded from a recording)
and the log mode; the UAVs sample, and the learner's probability of their actions is theirs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from swarm_helpers import Swarm

from configs.run import load_config
from learner.checkpoint import actor_state
from learner.online import TrafficLearner
from learner.train import make_algorithm
from replay.episodes import Dataset

EPISODES = 4


@pytest.fixture
def swarms() -> Any:
    started: list[Swarm] = []
    yield started
    for s in started:
        s.close()


def assert_every_step_counted(learner: dict[str, Any], steps: int) -> None:
    assert learner["published"] == steps, learner
    assert learner["received"] == steps and learner["not_received"] == 0, learner
    assert learner["used"] + sum(learner["dropped"].values()) == learner["received"], learner
    assert learner["unaccounted"] == 0 and learner["pending"] == 0, learner


@pytest.mark.timeout(240)
def test_traffic_learner_uses_every_step_and_the_uavs_sample(
    tmp_path: Path, swarms: list[Swarm]
) -> None:
    from replay.sim_log import write_sim_log

    seed_log = tmp_path / "nntm.mcap"
    seeded = write_sim_log(seed_log, load_config("configs/ci.toml"), episodes=2, policy="nntm")
    s = Swarm(
        tmp_path / "run",
        ["--episodes", str(EPISODES), "--replay", str(seed_log), "--set", "swarm.weights_every=5",
         "--set", "swarm.gate_episodes=0"],
    )  # fmt: skip
    swarms.append(s)
    s.wait(220)
    summary = json.loads((s.run_dir / "summary.json").read_text())
    learner = summary["learner"]
    assert learner["mode"] == "traffic"
    data = Dataset.load([s.run_dir / "traffic.mcap"])
    steps = data.steps()
    assert_every_step_counted(learner, steps)
    assert learner["used"] == steps and learner["transitions"] == steps  # nothing lost here
    assert learner["seeded"] == seeded and learner["samples"] == steps + seeded
    assert learner["lag_p50"] is not None and learner["lag_p99"] <= 5
    assert learner["promotions"] >= 1 and (s.run_dir / "learner_actor.npz").is_file()
    # the UAVs sampled: their behaviour probabilities are below 1 where they had a choice,
    # and the recording says so
    from replay.reader import McapLog

    meta = McapLog(s.run_dir / "traffic.mcap").metadata_dict("hamrl.behaviour")
    assert meta["policy"] == "actor" and meta["behaviour"] == "sample", meta
    first = data.episodes[0]
    choice = first.mask.sum(-1) > 1
    assert (first.logp[choice] < 0).mean() > 0.5
    # and on the steps the first weights chose, the learner's probability is the UAVs'
    cfg = load_config(s.config)
    algo = make_algorithm(cfg)
    algo.actor.load_state_dict(actor_state(dict(np.load(s.run_dir / "initial_actor.npz"))))
    entry = TrafficLearner(algo, cfg).entry(first)
    logp, _ = TrafficLearner(algo, cfg)._forward(entry.steps)
    own = entry.known & torch.from_numpy(first.version == 0)
    assert int(own.sum()) > 10
    # float32 rounding of the messages' values on the way (1e-3 at most seen; a view rebuilt
    # wrongly, a message or a mate's report amiss, is off by tenths)
    assert float((logp - entry.mu_logp)[own].abs().max()) < 1e-2
    text = (s.run_dir / "logs" / "learner.log").read_text()
    assert "Traceback" not in text and "seeded from 1 recording" in text


@pytest.mark.timeout(200)
def test_log_learner_keeps_up_and_counts_every_step(tmp_path: Path, swarms: list[Swarm]) -> None:
    s = Swarm(
        tmp_path / "run",
        ["--episodes", str(EPISODES), "--set", "swarm.online=log", "--set",
         "train.updates_per_step=4", "--set", "train.warmup_steps=0"],
    )  # fmt: skip
    swarms.append(s)
    s.wait(180)
    learner = json.loads((s.run_dir / "summary.json").read_text())["learner"]
    assert learner["mode"] == "log"
    steps = Dataset.load([s.run_dir / "traffic.mcap"]).steps()
    assert_every_step_counted(learner, steps)
    assert learner["used"] == steps and learner["updates"] > 0
    # the UAVs decode (no learner learning from the traffic): probability 1 recorded
    episodes = Dataset.load([s.run_dir / "traffic.mcap"]).episodes
    assert not any((e.logp != 0).any() for e in episodes)


def test_replay_is_refused_in_one_line_where_no_traffic_learner_takes_it(tmp_path: Path) -> None:
    from agents.run_swarm import check_replay
    from configs.errors import ConfigError

    log = tmp_path / "log.mcap"
    log.write_bytes(b"")
    ci = "configs/ci.toml"
    with pytest.raises(ConfigError, match="swarm.online='simulator' is not allowed"):
        check_replay(load_config(ci, ['swarm.online="simulator"']), "actor", [str(log)])
    with pytest.raises(ConfigError, match="an actor swarm that learns"):
        check_replay(load_config(ci, ["swarm.learn=false"]), "actor", [str(log)])
    with pytest.raises(ConfigError, match="an actor swarm that learns"):
        check_replay(load_config(ci), "nntm", [str(log)])
    with pytest.raises(ConfigError, match="no such recording"):
        check_replay(load_config(ci), "actor", [str(tmp_path / "missing.mcap")])
    check_replay(load_config(ci), "actor", [str(log)])  # the traffic learner takes it
