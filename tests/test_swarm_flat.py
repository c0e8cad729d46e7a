"""A MAPPO actor in every UAV process: the swarm acts as the in-process flat actor does."""

from __future__ import annotations

from pathlib import Path

import pytest
from swarm_helpers import CI, Swarm
from test_swarm import PATIENT, assert_equal_to_inprocess, read_rows, swarms  # noqa: F401

from configs.errors import ConfigError
from configs.run import load_config
from learner.export import export_actor
from learner.mappo import Mappo
from learner.runtime.policy import NumpyPolicy, load_actor
from sim.evaluate import run_episodes


@pytest.mark.timeout(150)
def test_flat_actor_swarm_equals_inprocess(tmp_path: Path, swarms: list[Swarm]) -> None:  # noqa: F811
    cfg = load_config(CI)
    path = export_actor(Mappo(cfg), tmp_path / "mappo.npz")
    actor = load_actor(path)
    ref = run_episodes(cfg.env, cfg.risk, NumpyPolicy(actor, cfg.budget), episodes=2, seed=0)
    s = Swarm(
        tmp_path / "run",
        ["--episodes", "2", "--no-record", "--policy", "actor", "--no-learn",
         "--checkpoint", str(path), *PATIENT],
    )  # fmt: skip
    swarms.append(s)
    s.wait(140)
    rows = read_rows(s.run_dir / "metrics.csv")
    assert all(r["missed_actions"] == 0 for r in rows)
    assert_equal_to_inprocess(rows, ref)


def test_a_flat_actor_with_the_learner_on_is_one_line(tmp_path: Path) -> None:
    from agents.run_swarm import run_swarm

    cfg = load_config(CI)
    path = export_actor(Mappo(cfg), tmp_path / "mappo.npz")
    with pytest.raises(ConfigError, match="--no-learn only"):
        run_swarm(cfg, tmp_path / "run", policy="actor", weights=str(path))
