"""bench/learning_curves.py keeps every finished run as it ends and resumes a sweep cut off."""

from __future__ import annotations

import os
import subprocess
import sys

import pandas as pd
import pytest
from bench_loader import ROOT, load_bench

curves = load_bench("learning_curves")


def row(algo: str, seed: int, steps: int, split: str | None, budget: float = 60.0) -> dict:
    return {"algo": algo, "seed": seed, "env_steps": steps, "cpu_s": 1.0, "reward": 10.0 + steps,
            "completion_rate": 0.5, "budget_s": budget, "split": split,
            "config_hash": f"{algo}-{budget:g}"}  # fmt: skip


WANTED = {("hamrl-60", 0), ("hama-60", 0), ("mappo-60", 0)}  # the runs at a 60 s budget


def test_resume_keeps_only_runs_that_reached_their_test_row_at_the_same_config_hash(tmp_path):
    log = tmp_path / "runs.csv"
    pd.DataFrame(
        [
            row("hamrl", 0, 100, None),
            row("hamrl", 0, 200, "test"),  # finished
            row("hama", 0, 100, None),  # cut off before its test row
            row("mappo", 0, 100, None, budget=30.0),
            row("mappo", 0, 150, "test", budget=30.0),
        ]  # fmt: skip
    ).to_csv(log, index=False)
    kept = curves.finished_runs(log, WANTED, resume=True)
    assert {(r["algo"], r["seed"]) for r in kept} == {("hamrl", 0)}
    assert len(kept) == 2
    assert len(pd.read_csv(log)) == 2  # the log now holds only what is reused
    fresh = curves.finished_runs(log, WANTED, resume=False)
    assert fresh == [] and not log.exists()


def test_an_unreadable_run_log_is_one_clear_error(tmp_path):
    log = tmp_path / "runs.csv"
    log.write_text("algo,seed\nhamrl,0\n")
    with pytest.raises(SystemExit, match="lacks columns"):
        curves.finished_runs(log, WANTED, resume=True)


def test_a_sweep_writes_its_runs_as_they_finish_and_resume_reruns_nothing(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, str(ROOT / "bench/learning_curves.py"), "--config",
            str(ROOT / "configs/ci.toml"), "--algos", "hamrl", "--seeds", "1",
            "--budget-minutes", "0.03", "--eval-every", "400", "--eval-episodes", "1"]  # fmt: skip
    first = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    log = tmp_path / "results/bench/learning_curves_runs.csv"
    before = pd.read_csv(log)
    assert (before["split"] == "test").sum() == 1 and before["env_steps"].max() > 0
    again = subprocess.run(
        [*args, "--resume"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert again.returncode == 0, again.stderr[-2000:]
    assert "resumed: 1 finished runs kept, 0 to run" in again.stdout
    pd.testing.assert_frame_equal(pd.read_csv(log), before)
    final = pd.read_csv(tmp_path / "results/bench/learning_curves_final.csv")
    assert final["reward"].tolist() == before[before["split"] == "test"]["reward"].tolist()
