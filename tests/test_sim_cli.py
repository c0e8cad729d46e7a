"""Smoke tests of ``hamrl sim eval | compare`` and ``hamrl run`` through the real entry point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from agents.cli import main
from configs.run import POLICY_NAMES

ROOT = Path(__file__).resolve().parent.parent
DEMO = str(ROOT / "configs" / "demo.toml")


def test_eval_json_last_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "eval", "--policy", "nntm", "--config", DEMO, "--episodes", "3",
               "--seed", "5", "--json", "--out", str(tmp_path), "--no-progress"])  # fmt: skip
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["policy"] == "nntm" and figures["episodes"] == 3
    for key in ("completion_rate", "cost_exec", "cost_intra", "cost_inter", "total_cost",
                "reward", "migrations", "migrations_failed"):  # fmt: skip
        assert key in figures and f"{key}_ci95_low" in figures
    df = pd.read_csv(figures["csv"])
    assert df["seed"].tolist() == [5, 6, 7]
    assert figures["completion_rate"] == pytest.approx(df["completion_rate"].mean())
    assert figures["reward"] <= figures["bound_reward"] <= figures["bound_fluid_reward"]
    assert figures["reward_over_bound"] == pytest.approx(
        figures["reward"] / figures["bound_reward"]
    )


def test_eval_planner_reports_its_time_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["sim", "eval", "--policy", "planner", "--config", DEMO, "--episodes", "2",
               "--json", "--out", str(tmp_path), "--no-progress", "--time-limit", "0"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(out[-1])
    assert figures["planner_time_limit_hits"] > 0 and "gap_to_bound" in figures
    assert any("hit its time limit" in line for line in out)


def test_unknown_policy_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "eval", "--policy", "nope", "--config", DEMO]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "allowed nntm" in err[0]


def test_compare_writes_csv_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "compare", "--config", DEMO, "--episodes", "2", "--out", str(tmp_path),
               "--no-progress", "--set", "env.n_tasks=40"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert f"CSV: {tmp_path / 'compare.csv'}" in out and "PNG:" in out
    assert "/ planner" in out and "/ bound" in out
    df = pd.read_csv(tmp_path / "compare.csv")
    assert set(df["policy"]) == {*POLICY_NAMES, "bound", "bound_fluid"}
    assert (tmp_path / "compare.png").stat().st_size > 1000


def test_console_script_run(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "agents.cli",
            "run",
            "--config",
            "configs/ci.toml",
            "--set",
            "swarm.episodes=2",
            "--checkpoint",
            "",  # the shipped demo actor is for demo.toml's 12 UAVs: a fresh one for ci's 6
            "--out",
            str(tmp_path),
        ],  # fmt: skip
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 2, summary
    assert summary["restarts"] == {}, summary  # no process failed and was restarted
    assert f"hamrl replay info {tmp_path / 'traffic.mcap'}" in proc.stdout
    assert (tmp_path / "episodes.png").is_file()
    assert (tmp_path / "traffic.mcap").is_file()
