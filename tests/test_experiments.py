"""Smoke tests of ``hamrl experiment``: a tiny fig2 on configs/ci.toml and the pure helpers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from agents.cli import main
from agents.experiments.core import REFERENCES, add_ratios, aggregate

ROOT = Path(__file__).resolve().parent.parent
CI = str(ROOT / "configs" / "ci.toml")


def test_fig2_tiny_writes_curves_finals_png_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fig. 2: each (learner, seed) run on its share of the CPU budget, curves on the validation
    seeds ending at the final weights, which the test seeds evaluate beside the references."""
    rc = main(["experiment", "fig2", "--config", CI, "--algos", "hamrl,mappo", "--seeds", "2",
               "--budget-minutes", "0.04", "--eval-every", "200", "--episodes", "2",
               "--out", str(tmp_path)])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["seeds_per_algo"] == {"hamrl": 2, "mappo": 2}
    assert summary["cpu_s_per_run"] > 0 and Path(summary["png"]).stat().st_size > 0
    curves = pd.read_csv(tmp_path / "fig2.csv")
    final = pd.read_csv(tmp_path / "fig2_final.csv")
    runs = pd.read_csv(tmp_path / "fig2_runs.csv")
    assert set(summary["reference"]) == set(REFERENCES)
    for algo in ("hamrl", "mappo"):
        t = summary["final"][algo]
        f = final[final["algo"] == algo]
        assert sorted(f["seed"]) == [0, 1]
        assert t["reward_mean"] == pytest.approx(f["reward"].mean())
        assert t["ratio_to_nntm"] == pytest.approx(
            t["reward_mean"] / summary["reference"]["nntm"]["reward"]
        )
        for s in (0, 1):  # the curve (validation seeds) ends at the final weights' step count
            c = curves[(curves["algo"] == algo) & (curves["seed"] == s)]
            assert len(c) >= 1 and c["env_steps"].is_monotonic_increasing
            assert c["env_steps"].iloc[-1] == f[f["seed"] == s]["env_steps"].iloc[0]
    assert (runs["split"] == "test").sum() == 4  # every run, written as it finished


def test_aggregate_and_ratios() -> None:
    rows = [{"point": "p", "method": m, "seed": s, "reward": r, "completion_rate": c,
             "total_cost": 1.0}
            for m, s, r, c in [("planner", -1, 10.0, 0.8), ("bound", -1, 20.0, 1.0),
                               ("x", 0, 4.0, 0.4), ("x", 1, 6.0, 0.6)]]  # fmt: skip
    table = {t["method"]: t for t in add_ratios(aggregate(rows))}
    assert table["x"]["n"] == 2 and table["x"]["reward_mean"] == 5.0
    assert table["x"]["reward_std"] == pytest.approx(math.sqrt(2.0))
    assert table["x"]["reward_over_planner"] == 0.5 and table["x"]["reward_over_bound"] == 0.25
    assert table["x"]["completion_rate_over_planner"] == pytest.approx(0.625)


def test_bandwidth_tiny_table_matches_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["experiment", "bandwidth", "--config", CI, "--budgets", "0", "--seeds", "2",
               "--env-steps", "80", "--episodes", "2", "--out", str(tmp_path)])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["env_steps_per_run"] == {"hamrl": 80} and summary["fixed_env_steps"] == 80
    table = pd.read_csv(tmp_path / "bandwidth.csv")
    runs = pd.read_csv(tmp_path / "bandwidth_runs.csv")
    assert list(table["label"]) == ["none", runs["label"].iloc[-1]] and len(runs) == 4
    assert len(pd.read_csv(tmp_path / "runs_so_far.csv")) == 4  # written as the runs finished
    assert table["bytes_per_step"].iloc[0] == 0 and table["bytes_per_step"].iloc[1] > 0
    for _, row in table.iterrows():
        r = runs[runs["label"] == row["label"]]
        assert row["completion_rate_mean"] == pytest.approx(r["completion_rate"].mean())
        assert 0.0 <= row["completion_rate_mean"] <= 1.0
    assert (tmp_path / "bandwidth.png").stat().st_size > 0


def test_bandwidth_through_the_swarm_equals_the_simulator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--mode swarm``: the shipped actor through the process swarm (12 UAV processes) scores
    what it scores in-process on the same test episode, with and without messages."""
    actor = ROOT / "models" / "demo-hamrl"
    common = ["--actor", str(actor), "--budgets", "0", "--episodes", "1"]
    tables = {}
    for mode in ("inproc", "swarm"):
        out = tmp_path / mode
        assert main(["experiment", "bandwidth", "--mode", mode, *common, "--out", str(out)]) == 0
        tables[mode] = pd.read_csv(out / "bandwidth.csv").set_index("label")
    capsys.readouterr()
    assert list(tables["swarm"].index) == ["none", "d8-b8-unlimited"]
    pd.testing.assert_series_equal(tables["swarm"]["reward_mean"], tables["inproc"]["reward_mean"])
    assert main(["experiment", "bandwidth", "--mode", "swarm", "--config", CI]) == 2
    assert "give --actor" in capsys.readouterr().err
    assert main(["ablate", "bandwidth"]) == 2
    assert "hamrl experiment bandwidth" in capsys.readouterr().err


def test_sweep_with_a_shipped_actor_reports_test_seeds_paired(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--actor`` without training: the actor and every reference on the same test episodes,
    which are the test seeds (the NNTM row is ``hamrl sim eval``'s on those seeds)."""
    from configs.run import load_config
    from sim.evaluate import run_episodes
    from sim.policies import make_policy

    actor = ROOT / "models" / "demo-hamrl"
    rc = main(["experiment", "eta", "--actor", str(actor), "--algos", "none", "--episodes", "2",
               "--test-seed", "2000100", "--out", str(tmp_path)])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["test_seed"] == 2000100 and summary["config"].endswith("config.toml")
    table = pd.read_csv(tmp_path / "eta.csv")
    assert list(dict.fromkeys(table["point"])) == ["eta0.5", "eta1", "eta2"]
    methods = {"nntm", "nntm_pays", "nntm_horizon", "horizon_dp", "dp_sends", "exec_if_pays"}
    methods |= {"planner", "bound"}
    methods |= {"actor:demo-hamrl"}
    for _, rows in table.groupby("point"):
        assert set(rows["method"]) == methods
        by = rows.set_index("method")
        assert (by["reward_mean"].drop("bound") <= by.loc["bound", "reward_mean"] + 1e-6).all()
    cfg = load_config(actor / "config.toml", ["env.eta=2.0"])
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", 2000100), 2, 2000100)
    row = table[(table["point"] == "eta2") & (table["method"] == "nntm")].iloc[0]
    assert row["reward_mean"] == pytest.approx(nntm["reward"].mean())
    # the same actor, the same episodes: completion does not depend on eta, reward does
    actor_rows = table[table["method"] == "actor:demo-hamrl"]
    assert actor_rows["completion_rate_mean"].nunique() == 1
    assert actor_rows["reward_mean"].is_monotonic_increasing


def test_a_wrong_actor_folder_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["experiment", "tasks", "--actor", "models", "--algos", "none"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--actor models: not a model folder" in err[0], err


def test_type_first_decodes_every_actor_at_that_temperature(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--type-first T``: the shipped actors are scored at that decoding (0: the argmax), as
    ``hamrl eval --type-first T`` scores them; without it, at their shipped decoding. A value
    that is not a temperature, no ``--actor`` or ``--mode swarm`` is one line."""
    from configs.run import load_config
    from learner.runtime.policy import NumpyPolicy, load_shipped
    from sim.evaluate import run_episodes

    actor = ROOT / "models" / "demo-hamrl"
    shipped = load_shipped(actor)
    assert shipped.actor.type_first > 0  # else the two decodings below could not differ
    cfg = load_config(actor / "config.toml")
    got = {}
    for t in (None, 0.0):
        out = tmp_path / f"t{t}"
        extra = [] if t is None else ["--type-first", str(t)]
        rc = main(["experiment", "bandwidth", "--actor", str(actor), "--budgets", "0",
                   "--episodes", "2", "--out", str(out), *extra])  # fmt: skip
        assert rc == 0
        table = pd.read_csv(out / "bandwidth.csv").set_index("label")
        got[t] = table.loc["d8-b8-unlimited", "reward_mean"]
        a = load_shipped(actor).actor
        if t is not None:
            a.type_first = t
        want = run_episodes(cfg.env, cfg.risk, NumpyPolicy(a, cfg.budget), 2, 2_000_000)
        assert got[t] == pytest.approx(want["reward"].mean(), rel=1e-12)
    assert got[None] != got[0.0]
    capsys.readouterr()
    for bad in (["--type-first", "-1"], ["--type-first", "nan"]):
        assert main(["experiment", "bandwidth", "--actor", str(actor), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "expected a temperature >= 0" in err[0], err
    assert main(["experiment", "tasks", "--type-first", "0", "--algos", "none"]) == 2
    assert "for the --actor folders" in capsys.readouterr().err
    rc = main(["experiment", "bandwidth", "--mode", "swarm", "--actor", str(actor),
               "--type-first", "0"])  # fmt: skip
    assert rc == 2 and "not allowed with --mode swarm" in capsys.readouterr().err
