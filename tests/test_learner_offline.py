"""The MADDPG-style method of ``hamrl replay train``: from a random policy's log alone it learns
to beat random play in the simulator."""

from __future__ import annotations

import math

import pytest

from configs.run import load_config
from learner.offline import fit
from replay.episodes import Dataset
from replay.sim_log import write_sim_log


@pytest.mark.timeout(300)
def test_maddpg_from_a_random_log_beats_random(tmp_path):
    cfg = load_config(
        "configs/ci.toml",
        ["train.updates_per_step=1", "offline.method=maddpg", "offline.epochs=2",
         "offline.select_every=1", "offline.select_episodes=4", "offline.test_episodes=16"],
    )  # fmt: skip
    log_file = tmp_path / "random.mcap"
    n = write_sim_log(log_file, cfg, episodes=30, seed=0, policy="random")
    data = Dataset.load([log_file])
    assert data.counts.used == n and len(data) == 30
    record = fit(data, cfg)
    table = record["evaluation"]["table"]
    assert set(table) == {"learnt", "random", "nntm"}  # the behaviour is random itself
    # the random policy pays for many pointless inter-group migrations: clearly beaten
    assert table["learnt"]["reward"] > table["random"]["reward"] + 50.0, table
    # a log of random play has no scale to normalise on: the score says so rather than invent
    assert math.isnan(record["evaluation"]["score"])
