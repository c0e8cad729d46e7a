"""``hamrl launch --checkpoint models/NAME`` takes what the actor needs from its own config."""

from __future__ import annotations

import dataclasses

import pytest

from agents.run_swarm import check_actor_shape
from configs.errors import ConfigError
from configs.run import RunConfig, load_config
from learner.actor_settings import ACTOR_SETTINGS, adopt_actor_settings


def test_every_adopted_setting_is_a_config_field() -> None:
    cfg = RunConfig()
    for key in ACTOR_SETTINGS:
        section, name = key.split(".")
        names = {f.name for f in dataclasses.fields(getattr(cfg, section))}
        assert name in names, f"{key} is not a config field: update ACTOR_SETTINGS"


def test_the_value_actor_brings_its_message_width_and_network() -> None:
    cfg = load_config("configs/paper.toml")
    assert cfg.budget.d_msg != 23
    with pytest.raises(ConfigError, match="budget.d_msg"):
        check_actor_shape(cfg, "models/paper-hamrl-values/actor.npz")
    adopted_cfg, adopted = adopt_actor_settings(cfg, "models/paper-hamrl-values")
    assert adopted["budget.d_msg"] == 23 and adopted_cfg.budget.d_msg == 23
    assert adopted["train.value_source"] == "reports" and adopted_cfg.train.value_features
    check_actor_shape(adopted_cfg, "models/paper-hamrl-values/actor.npz")  # no error now
    # the same from the .npz path (its folder's config.toml)
    assert adopt_actor_settings(cfg, "models/paper-hamrl-values/actor.npz")[1] == adopted


def test_what_the_user_sets_is_kept_and_a_matching_config_adopts_nothing() -> None:
    cfg = load_config("configs/paper.toml", ["budget.d_msg=8"])
    kept, adopted = adopt_actor_settings(cfg, "models/paper-hamrl-values", ["budget.d_msg"])
    assert kept.budget.d_msg == 8 and "budget.d_msg" not in adopted and adopted
    plain = load_config("models/paper-hamrl/config.toml")
    assert adopt_actor_settings(plain, "models/paper-hamrl") == (plain, {})
    assert adopt_actor_settings(cfg, None) == (cfg, {})


def test_the_shape_is_not_adopted() -> None:
    """A 50-UAV actor on the demo's 12 UAVs stays a one-line error."""
    demo = load_config("configs/demo.toml")
    cfg, _ = adopt_actor_settings(demo, "models/paper-hamrl-values")
    assert cfg.env == demo.env
    with pytest.raises(ConfigError, match="50 UAVs"):
        check_actor_shape(cfg, "models/paper-hamrl-values/actor.npz")


def test_the_message_width_is_the_actor_files() -> None:
    """HAMA's messages are its 64 unquantised values, whatever its config's budget says: the
    width is read from the actor file."""
    cfg, adopted = adopt_actor_settings(
        load_config("configs/paper.toml"), "models/paper-hama-values"
    )
    assert adopted["budget.d_msg"] == 64 and cfg.budget.d_msg == 64
    check_actor_shape(cfg, "models/paper-hama-values/actor.npz")
