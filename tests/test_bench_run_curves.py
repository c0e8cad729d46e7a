"""bench/run_curves.py: curves of finished runs pooled by label, the references beside them."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from bench_loader import ROOT, load_bench

run_curves = load_bench("run_curves")


def metrics(path, rewards: list[float]) -> str:
    steps = [400 * (k + 1) for k in range(len(rewards))]
    pd.DataFrame({"env_steps": steps, "updates": steps, "eval_reward": rewards}).to_csv(
        path, index=False
    )
    return str(path)


def test_runs_are_pooled_by_label_with_the_references_on_the_same_episodes(tmp_path, capsys):
    a0 = metrics(tmp_path / "a0.csv", [10.0, 30.0, 20.0])
    a1 = metrics(tmp_path / "a1.csv", [14.0, 18.0, 26.0])
    run = tmp_path / "run"
    run.mkdir()
    metrics(run / "metrics.csv", [5.0, 7.0, 9.0])  # a run folder reads its metrics.csv
    out = tmp_path / "curves"
    rc = run_curves.main(["--config", str(ROOT / "configs/ci.toml"), "--run", f"a={a0},{a1}",
                          "--run", f"b={run}", "--episodes", "1", "--out", str(out)])  # fmt: skip
    assert rc == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    a = last["curves"]["a"]
    assert a["seeds"] == 2 and a["last_mean"] == pytest.approx(23.0)
    assert a["best_mean"] == pytest.approx(28.0)  # 30 and 26: each run's best, then the mean
    assert a["curve"] == {"400": 12.0, "800": 24.0, "1200": 23.0}
    assert last["curves"]["b"]["seeds"] == 1 and last["curves"]["b"]["last_mean"] == 9.0
    curves = pd.read_csv(out.with_suffix(".csv"))
    assert len(curves) == 9 and set(curves["algo"]) == {"a", "b"}
    refs = pd.read_csv(tmp_path / "curves_refs.csv")
    assert list(refs["policy"]) == list(run_curves.REFERENCES)
    from configs.run import load_config
    from sim.evaluate import run_episodes
    from sim.policies import make_policy

    cfg = load_config(ROOT / "configs/ci.toml")
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", 0), 1, 1_000_000)
    assert refs.set_index("policy").loc["nntm", "reward"] == pytest.approx(nntm["reward"].mean())
    assert out.with_suffix(".png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("spec", "message"),
    [("nolabel", "expected LABEL=PATH"), ("a=", "expected LABEL=PATH"),
     ("a=/nowhere/metrics.csv", "no metrics.csv there")],
)  # fmt: skip
def test_a_bad_run_is_one_clear_error(spec: str, message: str) -> None:
    with pytest.raises(SystemExit, match=message):
        run_curves.read_runs([spec])


def test_a_csv_without_the_curve_columns_is_one_clear_error(tmp_path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("env_steps,reward\n1,2\n")
    with pytest.raises(SystemExit, match="env_steps and eval_reward"):
        run_curves.read_runs([f"a={bad}"])
