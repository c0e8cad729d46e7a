"""``make models`` end to end on a tiny recipe: a model folder that ``hamrl eval`` runs (numpy)."""

from __future__ import annotations

import json
from pathlib import Path

from agents.cli import main as hamrl
from learner.runtime.actor import NumpyActor
from learner.ship import Recipe, build


def test_build_writes_a_model_folder_that_hamrl_eval_runs(tmp_path: Path, capsys) -> None:
    recipe = Recipe(
        "configs/ci.toml",
        ("train.env_steps=400", "train.eval_every=200", "train.eval_episodes=2", "train.n_envs=2"),
        "a tiny test recipe",
        type_first=0.7,
    )
    record = build("ci-hamrl", tmp_path / "work", models=tmp_path / "models", recipe=recipe,
                   test_episodes=2)  # fmt: skip
    folder = tmp_path / "models" / "ci-hamrl"
    assert {p.name for p in folder.iterdir()} == {"actor.npz", "config.toml", "train.json"}
    saved = json.loads((folder / "train.json").read_text())
    assert (
        saved["command"] == f"python -m learner.ship --only ci-hamrl --models {tmp_path / 'models'}"
    )
    assert saved["algo"] == "hamrl" and saved["update"] == "ppo"
    assert saved["env_steps"] >= 400 and saved["wall_s"] > 0 and len(saved["commit"]) >= 7
    assert saved["selected"]["env_steps"] in (200, 400) or saved["selected"]["env_steps"] > 0
    table = saved["evaluation"]["table"]
    assert {"hamrl", "nntm", "nntm_pays", "exec_if_pays", "planner", "bound"} <= set(table)
    assert table["bound"]["reward"] >= max(v["reward"] for k, v in table.items() if k != "bound")
    assert record["evaluation"] == saved["evaluation"]
    # the recipe's decoding is in the shipped file, so hamrl eval (below) decodes the same way
    assert saved["decoding"] == "type first at temperature 0.7"
    assert NumpyActor.load(folder / "actor.npz").type_first == 0.7
    capsys.readouterr()
    rc = hamrl(["eval", "--checkpoint", str(folder), "--episodes", "2", "--seed", "2000000",
                "--json", "--no-progress", "--out", str(tmp_path / "eval")])  # fmt: skip
    assert rc == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(figures["reward"] - table["hamrl"]["reward"]) < 1e-6


def test_models_ships_exactly_the_shipped_recipes() -> None:
    """``models/`` holds one folder per ``learner.recipes.SHIPPED`` name, each under 2 MiB,
    whose ``train.json`` names it and carries its recipe's command and overrides; every other
    recipe is research, buildable only into another folder."""
    from learner.recipes import RECIPES, RESEARCH, SHIPPED
    from learner.ship import MODELS
    from learner.ship import main as ship

    assert sorted(p.name for p in MODELS.iterdir() if p.is_dir()) == sorted(SHIPPED)
    assert len(SHIPPED) <= 6 and set(SHIPPED) | set(RESEARCH) == set(RECIPES)
    for name in SHIPPED:
        record = json.loads((MODELS / name / "train.json").read_text())
        assert (
            record["name"] == name and record["command"] == f"python -m learner.ship --only {name}"
        )
        assert tuple(record["overrides"]) == RECIPES[name].overrides, name
        assert (MODELS / name / "actor.npz").stat().st_size < 2 * 1024 * 1024
    import pytest

    with pytest.raises(SystemExit):
        ship(["--only", RESEARCH[0]])  # a research recipe is never written into models/
