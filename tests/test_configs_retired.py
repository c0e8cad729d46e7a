"""Retired config keys: a person's old key is a one-line error naming the new one; a run's stored
config written with them reads into this version with the same meaning (the shipped models)."""

from __future__ import annotations

from pathlib import Path

import pytest

from configs.errors import ConfigError
from configs.retired import MERGED, REMOVED
from configs.run import config_from_data, load_config
from configs.schema import to_dict
from configs.train import TrainConfig

ROOT = Path(__file__).resolve().parent.parent


def test_mappo_reads_the_ppo_fields_of_train_with_its_own_defaults() -> None:
    hybrid, mappo = TrainConfig(), TrainConfig(algo="mappo")
    assert (hybrid.epochs, hybrid.value_weight) == (4, 0.5)
    assert (mappo.epochs, mappo.value_weight) == (10, 1.0)
    assert TrainConfig(algo="mappo", ppo_epochs=3, value_coef=0.25).epochs == 3
    assert TrainConfig(algo="mappo", ppo_epochs=3, value_coef=0.25).value_weight == 0.25


@pytest.mark.parametrize("key", [*MERGED, *REMOVED])
def test_an_old_key_in_set_or_a_toml_names_what_replaced_it(key: str, tmp_path: Path) -> None:
    new = MERGED.get(key, "was removed")
    with pytest.raises(ConfigError, match=rf"^--set {key} (is now {new}|was removed)") as err:
        load_config("configs/ci.toml", [f"{key}=1"])
    assert "\n" not in str(err.value)
    section, name = key.split(".")
    path = tmp_path / "old.toml"
    path.write_text(f"[{section}]\n{name} = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"^{key} (is now {new}|was removed)"):
        load_config(path)


def _old_dump(algo: str, **mappo: float) -> dict:
    """A stored config as the version before the merge wrote it: every section, the removed
    keys at their defaults, MAPPO's PPO fields in its own section, the hybrids' in train."""
    data = to_dict(load_config("configs/ci.toml", [f"train.algo={algo}"]))
    data["train"] |= {"ppo_epochs": 4, "value_coef": 0.5}
    old = {"clip": 0.2, "epochs": 10, "gae_lambda": 0.95, "entropy_coef": 0.01, "value_coef": 1.0}
    data["mappo"] |= old | mappo
    for key, value in REMOVED.items():
        section, name = key.split(".")
        data[section][name] = value
    return data


@pytest.mark.parametrize("algo", ["hamrl", "mappo", "maac"])
def test_a_stored_config_at_the_old_defaults_reads_as_a_fresh_one(algo: str) -> None:
    fresh = load_config("configs/ci.toml", [f"train.algo={algo}"])
    assert config_from_data(_old_dump(algo)) == fresh


def test_a_stored_mappo_config_keeps_its_ppo_settings() -> None:
    cfg = config_from_data(_old_dump("mappo", epochs=12, clip=0.3, value_coef=1.0))
    assert (cfg.train.epochs, cfg.train.ppo_clip, cfg.train.value_weight) == (12, 0.3, 1.0)
    hybrid = config_from_data(_old_dump("hamrl", epochs=12, clip=0.3))  # MAPPO's, unread
    assert (hybrid.train.epochs, hybrid.train.ppo_clip) == (4, 0.2)


def test_a_stored_config_with_a_removed_setting_is_refused() -> None:
    data = _old_dump("maac")
    data["maac"]["twin_q"] = True
    with pytest.raises(ConfigError, match="maac.twin_q=true: this run was trained with"):
        config_from_data(data)


def test_the_shipped_models_read_as_their_recipes() -> None:
    """What ``python -m learner.ship --from-run`` compares: each model's stored config is its
    recipe's in every section training depends on."""
    from learner.recipes import RECIPES, SHIPPED

    for name in SHIPPED:
        recipe = RECIPES[name]
        stored = load_config(ROOT / "models" / name / "config.toml")
        built = load_config(ROOT / recipe.config, recipe.overrides)
        for section in ("env", "risk", "budget", "train"):
            assert getattr(stored, section) == getattr(built, section), (name, section)
