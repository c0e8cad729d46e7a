"""The shared training loop: registry, CLI smoke runs, metrics CSV, checkpoints and resume."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.cli import main as hamrl
from configs.run import load_config, replace
from configs.train import ALGOS
from learner.checkpoint import CheckpointError, load_checkpoint
from learner.train import ALGORITHMS, restore, train

CI = "configs/ci.toml"


def _tiny(**train_fields: object):
    fields = {
        "env_steps": 240,
        "warmup_steps": 80,
        "eval_every": 120,
        "checkpoint_every": 120,
        "eval_episodes": 2,
        "n_envs": 2,
    } | train_fields
    return replace(load_config(CI), train=fields)


def test_registry_covers_every_algo() -> None:
    from configs.train import ABLATIONS, FLAT_ALGOS, HYBRID_ALGOS, LEARNERS
    from learner.hamrl import VARIANTS

    assert tuple(ALGORITHMS) == (*HYBRID_ALGOS, *FLAT_ALGOS) and set(ALGOS) == set(ALGORITHMS)
    assert set(VARIANTS) == set(HYBRID_ALGOS) and set(ABLATIONS) < set(HYBRID_ALGOS)
    assert set(LEARNERS) == {"hamrl", "hama", *FLAT_ALGOS}


def test_cli_train_then_eval_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    code = hamrl(
        [
            "train",
            "--algo",
            "hamrl",
            "--config",
            CI,
            "--set",
            "train.env_steps=200",
            "--set",
            "train.eval_every=100",
            "--out",
            str(run),
            "--no-progress",
        ]
    )
    assert code == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["env_steps"] >= 200 and figures["updates"] > 0
    for name in ("config.toml", "metrics.csv", "checkpoint.pt", "actor.npz"):
        assert (run / name).is_file(), name
    assert 'algo = "hamrl"' in (run / "config.toml").read_text()
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    steps = [int(r["env_steps"]) for r in rows]  # iterations are whole episodes: 4 x 20 steps
    assert steps == [160, 240] and figures["env_steps"] == 240
    code = hamrl(
        [
            "eval",
            "--checkpoint",
            str(run / "checkpoint.pt"),
            "--episodes",
            "3",
            "--json",
            "--no-progress",
            "--out",
            str(tmp_path / "eval"),
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["policy"] == "hamrl" and out["episodes"] == 3
    assert {"completion_rate", "reward", "total_cost", "reward_ci95_low"} <= set(out)


@pytest.mark.parametrize("algo", ["hamrl", "hama"])
def test_resume_continues_identically(algo: str, tmp_path: Path) -> None:
    full = train(_tiny(algo=algo), tmp_path / "full", progress=False, export=False)
    half_cfg = _tiny(algo=algo, env_steps=120)
    train(half_cfg, tmp_path / "split", progress=False, export=False)
    resumed = train(_tiny(algo=algo), tmp_path / "split", resume=True, progress=False, export=False)
    keys = [k for k in full if k.startswith("eval_")] + ["env_steps", "updates"]
    assert {k: full[k] for k in keys} == {k: resumed[k] for k in keys}
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["state"]
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pt")["state"]
    parts = [p for p in ("actor", "critic", "target_actor", "target_critic", "value") if p in a]
    assert "actor" in parts and len(parts) >= 2, parts
    for part in parts:
        for name, tensor in a[part].items():
            assert torch.equal(tensor, b[part][name]), f"{part}.{name} differs after resume"
    with (
        (tmp_path / "full" / "metrics.csv").open() as f,
        (tmp_path / "split" / "metrics.csv").open() as g,
    ):
        rows_a, rows_b = list(csv.DictReader(f)), list(csv.DictReader(g))
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows_a]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in rows_b]


def test_checkpoint_round_trip_acts_the_same(tmp_path: Path) -> None:
    cfg = _tiny(env_steps=120)
    train(cfg, tmp_path / "r", progress=False, export=False)
    algo, cfg2, extra = restore(tmp_path / "r" / "checkpoint.pt")
    assert cfg2 == cfg and int(extra["env_steps"]) >= 120
    from sim.env import BatchEnv

    env = BatchEnv(cfg.env, cfg.risk, batch=3)
    obs = env.reset(99)
    again, _, _ = restore(tmp_path / "r" / "checkpoint.pt")
    env2 = BatchEnv(cfg.env, cfg.risk, batch=3)
    obs2 = env2.reset(99)
    for _ in range(5):
        a, b = algo.act(env, obs), again.act(env2, obs2)
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
        obs2, *_ = env2.step(b)


def test_bad_checkpoint_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be loaded"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
