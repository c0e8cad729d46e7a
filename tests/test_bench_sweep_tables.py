"""``bench/sweep_tables.py`` reads a sweep's run log as it stands: means and stds over the seeds
finished, the ratio to NNTM, the CSV and PNG beside the log; a folder without a log is one line."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

from agents.experiments.points import LOG, append_rows

ROOT = Path(__file__).resolve().parent.parent


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "bench" / "sweep_tables.py"), *args],
                          capture_output=True, text=True, cwd=ROOT, check=False)  # fmt: skip


def test_a_partial_log_gives_its_tables(tmp_path: Path) -> None:
    rows = [
        {"point": "g8", "method": "nntm", "seed": -1, "env_steps": 0, "reward": 100.0,
         "completion_rate": 0.5, "total_cost": 10.0, "config_hash": "a"},
        {"point": "g8", "method": "hamrl", "seed": 0, "env_steps": 800, "reward": 150.0,
         "completion_rate": 0.6, "total_cost": 8.0, "config_hash": "b"},
        {"point": "g8", "method": "hamrl", "seed": 1, "env_steps": 800, "reward": 250.0,
         "completion_rate": 0.7, "total_cost": 6.0, "config_hash": "b"},
        {"point": "g10", "method": "nntm", "seed": -1, "env_steps": 0, "reward": 200.0,
         "completion_rate": 0.8, "total_cost": 9.0, "config_hash": "c"},
    ]  # fmt: skip
    append_rows(tmp_path / LOG, rows)
    done = _run(str(tmp_path), "--methods", "hamrl,nntm")
    assert done.returncode == 0, done.stderr
    assert "| hamrl | 200 ±70.7 (n=2) |  |" in done.stdout  # g8 first, g10 not run yet
    assert "| hamrl x NNTM | 2.000 |  |" in done.stdout
    line = json.loads(done.stdout.strip().splitlines()[-1])
    assert line["rows"] == 4 and line["points"] == 2
    with open(line["csv"], newline="") as f:
        table = {(r["point"], r["method"]): r for r in csv.DictReader(f)}
    assert abs(float(table[("g8", "hamrl")]["completion_rate_mean"]) - 0.65) < 1e-12
    assert Path(line["png"]).stat().st_size > 0
    done = _run(str(tmp_path), "--methods", "hamrl,nntm", "--compact")
    assert "| hamrl | 200 / 0.650 ±70.7 (n=2) |  |" in done.stdout, done.stdout
    assert "| hamrl x NNTM (reward) | 2.000 |  |" in done.stdout


def test_no_log_and_unknown_methods_are_one_line(tmp_path: Path) -> None:
    done = _run(str(tmp_path))
    assert done.returncode != 0 and "no run log" in done.stderr
    append_rows(tmp_path / LOG, [{"point": "g8", "method": "nntm", "seed": -1, "env_steps": 0,
                                  "reward": 1.0, "completion_rate": 0.5, "total_cost": 1.0,
                                  "config_hash": "a"}])  # fmt: skip
    done = _run(str(tmp_path), "--methods", "hamrl")
    assert done.returncode != 0 and "hamrl not in the log" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def _row(point: str, seed: int, reward: float, h: str) -> dict[str, object]:
    return {"point": point, "method": "hamrl", "seed": seed, "env_steps": 800, "reward": reward,
            "completion_rate": 0.5, "total_cost": 1.0, "config_hash": h}  # fmt: skip


def test_points_of_one_hash_are_shared_under_the_targets_label(tmp_path: Path) -> None:
    """``bench/sweep_share.py``: the source's rows of a hash the target holds (another seed) are
    appended relabelled, the target's own (hash, seed) never again, other hashes never."""
    src, dst = tmp_path / "groups", tmp_path / "tasks"
    third = 1 / 3  # a float that must round-trip
    append_rows(src / LOG, [_row("g10", 0, 1.0, "h"), _row("g10", 1, third, "h"),
                            _row("g10", 2, 3.0, "h"), _row("g8", 1, 4.0, "other")])  # fmt: skip
    append_rows(dst / LOG, [_row("t400", 0, 1.0, "h"), _row("t200", 0, 5.0, "mine")])
    script = str(ROOT / "bench" / "sweep_share.py")
    done = subprocess.run([sys.executable, script, str(src), str(dst)],
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["copied"] == {"t400": 2}
    with open(dst / LOG, newline="") as f:
        rows = list(csv.DictReader(f))
    got = [(r["point"], r["seed"]) for r in rows]
    assert got == [("t400", "0"), ("t200", "0"), ("t400", "1"), ("t400", "2")]
    assert float(rows[2]["reward"]) == third
    again = subprocess.run([sys.executable, script, str(src), str(dst)],
                           capture_output=True, text=True, check=False)  # fmt: skip
    assert json.loads(again.stdout)["copied"] == {}
    gone = subprocess.run([sys.executable, script, str(tmp_path / "none"), str(dst)],
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert gone.returncode == 2 and gone.stderr.count("\n") == 1
    assert "runs_so_far.csv" in gone.stderr
