"""``hamrl eval --against``: references on the checkpoint's own episodes, paired figures."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from agents.cli import main as hamrl
from agents.comparison import paired
from configs.run import load_config
from sim.evaluate import run_episodes
from sim.policies import make_policy


def test_paired_figures_by_hand() -> None:
    ours = pd.DataFrame({"seed": [3, 1, 2], "reward": [10.0, 4.0, 5.0]})
    theirs = pd.DataFrame({"seed": [1, 2, 3], "reward": [2.0, 5.0, 7.0]})  # diffs 2, 0, 3
    fig = paired(ours, theirs)
    assert fig["reward"] == pytest.approx(14 / 3)
    assert fig["diff"] == pytest.approx(5 / 3)
    assert fig["ratio"] == pytest.approx(19 / 14)
    assert fig["wins"] == 2.5 and fig["episodes"] == 3
    sd = pd.Series([2.0, 0.0, 3.0]).std()
    assert fig["diff_ci95"] == pytest.approx(4.303 * sd / 3**0.5, rel=1e-3)
    with pytest.raises(ValueError, match="same episodes"):
        paired(ours, theirs.assign(seed=[1, 2, 4]))


def test_eval_against_runs_the_references_on_the_same_episodes(capsys) -> None:
    rc = hamrl(["eval", "--checkpoint", "models/paper-maac", "--episodes", "3", "--seed",
                "2000000", "--against", "nntm,nntm_pays", "--json", "--no-progress"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(out[-1])
    cfg = load_config("configs/paper.toml")
    for ref in ("nntm", "nntm_pays"):
        theirs = run_episodes(cfg.env, cfg.risk, make_policy(ref), 3, 2000000)
        fig = figures["against"][ref]
        assert fig["reward"] == pytest.approx(theirs["reward"].mean())
        assert fig["diff"] == pytest.approx(figures["reward"] - theirs["reward"].mean())
        assert 0 <= fig["wins"] <= 3
        assert any(line.startswith(f"maac - {ref}: ") for line in out)


def test_eval_against_an_unknown_policy_is_a_one_line_error(capsys) -> None:
    rc = hamrl(["eval", "--checkpoint", "models/paper-maac", "--episodes", "2",
                "--against", "nntm,nosuch", "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1
    assert "nosuch" in err[0] and "nntm_pays" in err[0]


def test_eval_type_first_overrides_the_shipped_decoding(capsys) -> None:
    """``--type-first 0`` is the argmax of the numpy actor, whatever its file says; another
    temperature decodes differently; a negative one is a one-line error."""
    from learner.runtime.policy import NumpyPolicy, load_shipped

    def reward(t: str) -> float:
        rc = hamrl(["eval", "--checkpoint", "models/paper-hamrl", "--episodes", "2", "--seed",
                    "1000000", "--type-first", t, "--json", "--no-progress"])  # fmt: skip
        assert rc == 0
        return float(json.loads(capsys.readouterr().out.strip().splitlines()[-1])["reward"])

    shipped = load_shipped("models/paper-hamrl")
    shipped.actor.type_first = 0.0
    cfg = load_config("models/paper-hamrl/config.toml")
    plain = run_episodes(cfg.env, cfg.risk, NumpyPolicy(shipped.actor, cfg.budget), 2, 1000000)
    assert reward("0") == pytest.approx(plain["reward"].mean())
    assert reward("2.5") != pytest.approx(plain["reward"].mean())
    with pytest.raises(SystemExit) as stop:
        hamrl(["eval", "--checkpoint", "models/paper-hamrl", "--type-first", "-1"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--type-first -1.0 is not allowed" in err[-1]
    with pytest.raises(SystemExit) as stop:  # not a temperature either
        hamrl(["eval", "--checkpoint", "models/paper-hamrl", "--type-first", "nan"])
    assert stop.value.code == 2
    assert "--type-first nan is not allowed" in capsys.readouterr().err
